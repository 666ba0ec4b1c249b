"""The emulated robot: plant state, sensor faults, the push, and network faults.

:class:`Emulator` advances the plant one control period per command (zero-order hold of the
command over the period) and produces the :class:`~jaxacrobot.runtime.SensorFrame` the robot
would send. :class:`Faults` describes what can go wrong, all off by default:

* sensors: ``nan_at_s`` (every reading NaN from that time on, which the runtime must catch),
  ``stuck_at_s`` (angle readings frozen from that time), ``noise_q_rad`` / ``noise_p_pa``
  (Gaussian noise, standard deviations);
* the push: ``push_at_s`` and ``push_q1dot`` (rad/s), a velocity impulse on link 1 added at
  the start of the period containing ``push_at_s`` -- a hand shoving the robot;
* the network (UDP only, :class:`Link`): ``loss`` (probability each datagram, either
  direction, is dropped), ``duplicate`` (probability a sensor datagram is sent twice),
  ``reorder`` (probability a sensor datagram is held back ``reorder_s`` so later ones overtake
  it), ``delay_s`` (a fixed transit delay of sensor datagrams).
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import jax.numpy as jnp
import numpy as np

from jaxacrobot.emulator.plant import make_stepper
from jaxacrobot.model.plant import RobotPlant
from jaxacrobot.runtime import SensorFrame
from jaxacrobot.spec import FieldError

__all__ = ["Faults", "Emulator", "Link"]


@dataclasses.dataclass(frozen=True)
class Faults:
    """Fault injection (see the module docstring); all off by default."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.003
    delay_s: float = 0.0
    nan_at_s: float | None = None
    stuck_at_s: float | None = None
    noise_q_rad: float = 0.0
    noise_p_pa: float = 0.0
    push_at_s: float | None = None
    push_q1dot: float = 0.0

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise FieldError("Faults", name, f"a probability in [0, 1), got {v!r}")
        for name in ("reorder_s", "delay_s", "noise_q_rad", "noise_p_pa"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise FieldError("Faults", name, f"must be >= 0, got {v!r}")
        for name in ("nan_at_s", "stuck_at_s", "push_at_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise FieldError("Faults", name, f"must be >= 0, got {v!r}")
        if not math.isfinite(self.push_q1dot):
            raise FieldError("Faults", "push_q1dot", "must be finite")


class Emulator:
    """The robot, one control period at a time.

    Args:
        p: robot parameters (``p.actuator`` for pneumatic mode).
        x0: (6,) initial state ``[q1, q2, q1dot, q2dot, P1, P2]``.
        dt: control period (s).
        mode: ``"pneumatic"`` (commands are valve commands) or ``"torque"``.
        faults: sensor faults and the push (network faults are :class:`Link`'s).
        seed: random seed of the noise.
        substeps: RK4 steps per period.

    The robot falls when ``q1`` leaves ``(0, pi)``: the state then freezes on the ground and
    :attr:`fallen` is set.
    """

    def __init__(self, p, x0, dt: float, *, mode: str = "pneumatic", faults: Faults = Faults(),
                 seed: int = 0, substeps: int = 4):
        self.p, self.dt, self.mode, self.faults = p, float(dt), mode, faults
        self.x = np.asarray(x0, dtype=float).copy()
        if self.x.shape != (6,):
            raise ValueError(f"x0: expected shape (6,), got {self.x.shape}")
        # compiled ahead of time for (6,) float64 and a float64 scalar, so a call skips
        # jit's dispatch (argument checks and cache lookup), which matters at 1 kHz in real time
        if mode not in ("pneumatic", "torque"):
            raise ValueError(f"mode: expected 'pneumatic' or 'torque', got {mode!r}")
        plant = RobotPlant(p, "valve" if mode == "pneumatic" else "torque")
        self._step = make_stepper(plant, dt, substeps).lower(jnp.asarray(self.x), np.float64(0.0)).compile()
        self.k = 0
        self.fallen = False
        self.pushed = False
        self._rng = np.random.default_rng(seed)
        self._stuck: tuple[float, float] | None = None

    @property
    def t(self) -> float:
        """Time of the present sample (s): ``k dt``."""
        return self.k * self.dt

    def sensor_frame(self) -> SensorFrame:
        """The reading at the present sample, faults applied."""
        f = self.faults
        t = self.t
        q1, q2, _, _, p1, p2 = (float(v) for v in self.x)
        if f.noise_q_rad > 0:
            q1 += f.noise_q_rad * self._rng.standard_normal()
            q2 += f.noise_q_rad * self._rng.standard_normal()
        if f.noise_p_pa > 0:
            p1 += f.noise_p_pa * self._rng.standard_normal()
            p2 += f.noise_p_pa * self._rng.standard_normal()
        if f.stuck_at_s is not None and t >= f.stuck_at_s - 1e-12:
            if self._stuck is None:
                self._stuck = (q1, q2)
            q1, q2 = self._stuck
        if f.nan_at_s is not None and t >= f.nan_at_s - 1e-12:
            q1 = q2 = p1 = p2 = math.nan
        return SensorFrame(t, q1, q2, p1, p2)

    def warm_up(self) -> None:
        """Compiles the stepper (the first call jits), leaving the state unchanged."""
        self._step(self.x, np.float64(0.0)).block_until_ready()

    def hold(self) -> None:
        """Advances the clock one period with the robot held still (before the start)."""
        self.k += 1

    def advance(self, u: float) -> None:
        """Holds command ``u`` (valve, or torque in torque mode) over one period."""
        f = self.faults
        t = self.t
        if not self.pushed and f.push_at_s is not None and f.push_at_s < t + self.dt - 1e-12:
            self.x[2] += f.push_q1dot
            self.pushed = True
        if not self.fallen:
            u = float(u) if math.isfinite(u) else 0.0
            x = np.array(self._step(self.x, np.float64(u)), dtype=float)
            if not (0.0 < x[0] < math.pi) or not np.all(np.isfinite(x)):
                self.fallen = True
                x = self.x.copy()
                x[0] = 0.0 if self.x[0] < math.pi / 2 else math.pi
                x[2:4] = 0.0
            self.x = x
        self.k += 1


class Link:
    """Network faults on outgoing datagrams: a release-time queue.

    Args:
        faults: ``loss``, ``duplicate``, ``reorder``, ``reorder_s``, ``delay_s``.
        rng: random generator.
    """

    def __init__(self, faults: Faults, rng: np.random.Generator):
        self.f = faults
        self.rng = rng
        self._q: list[tuple[float, int, bytes]] = []
        self._n = 0
        self.counts = {"sent": 0, "lost": 0, "duplicated": 0, "reordered": 0}

    def lose(self) -> bool:
        """Whether a datagram (either direction) is lost."""
        if self.f.loss > 0 and self.rng.random() < self.f.loss:
            self.counts["lost"] += 1
            return True
        return False

    def push(self, now: float, data: bytes) -> None:
        """Queues a datagram sent at ``now`` (s)."""
        if self.lose():
            return
        copies = 1
        if self.f.duplicate > 0 and self.rng.random() < self.f.duplicate:
            copies = 2
            self.counts["duplicated"] += 1
        release = now + self.f.delay_s
        if self.f.reorder > 0 and self.rng.random() < self.f.reorder:
            release += self.f.reorder_s
            self.counts["reordered"] += 1
        for _ in range(copies):
            heapq.heappush(self._q, (release, self._n, data))
            self._n += 1

    def due(self, now: float) -> list[bytes]:
        """Datagrams whose release time has come, in release order."""
        out = []
        while self._q and self._q[0][0] <= now:
            out.append(heapq.heappop(self._q)[2])
        self.counts["sent"] += len(out)
        return out
