"""The balance runtime: one sensor frame in, one bounded actuator command out.

Per step (all on plain Python floats; the dynamic controller uses one preallocated
matrix-vector product):

1. Safety checks on the frame (finite, time increasing by at most ``max_frame_age_s``, angles
   and pressures within limits). Any failure latches the safe state in the same step.
2. Joint rates by filtered differencing: the finite difference ``(q - q_prev) / dt`` (the mean
   rate over the interval) through a first-order low-pass of corner ``cutoff_hz``, discretized
   exactly for the frame's own ``dt``: ``v <- exp(-w dt) v + (1 - exp(-w dt)) (q - q_prev) / dt``
   with ``w = 2 pi cutoff_hz``. The first frame after a reset has rate estimates 0.
3. Controller on ``y = x_hat - x_eq``: ``torque = u_eq - K y`` (state feedback) or
   ``du = Cd xk + Dd y``, ``xk <- Ad xk + Bd y``, ``torque = u_eq + du`` (dynamic).
4. Torque saturation to ``[-torque_max, torque_max]``. Optional anti-windup of the dynamic
   controller (off by default, so that the runtime is the exported design exactly):
   ``xk <- xk + L (torque_sat - torque)`` (observer-form back-calculation,
   :mod:`~jaxacrobot.runtime.antiwindup`). A NaN or infinite torque, next controller state or
   rate estimate trips the safe state (it is not saturated into a normal command).
5. Pneumatic mode: desired piston force ``F_d = torque / J(q2)`` and the feedback-linearizing
   force law (paper eq. 11, corrected),
   ``u = kg(x) [ -(kp/k1) (F - F_d) + kv (k/k1) (P1 V1dot A1 / V1 - P2 V2dot A2 / V2) ]``,
   ``kg = V1 V2 / (A1 V2 + A2 V1)``, ``k1 = k R_gas T c1``, saturated to ``[-valve_max,
   valve_max]``; a NaN or infinite ``u`` (it carries any non-finite rate estimate or piston
   force into it) trips the safe state. Torque mode: valve 0.
6. Overrun check: a step whose wall time exceeds ``max_step_s`` (or a non-finite clock
   reading) returns the safe command.

The safe state (valve ``valve_safe``, torque 0, ``Command.safe`` True) is latched until
:meth:`BalanceRuntime.reset`; every failure, an exception included, enters it in the step
where it happens. ``step`` never returns a non-finite or out-of-limits command and never raises
an ``Exception`` (a ``KeyboardInterrupt`` or ``SystemExit`` inside it latches the safe state,
``Reason.SHUTDOWN``, then propagates).

Cost of the non-finite checks on the normal path: none for the saturations (the infinity tests
sit inside the saturating branches, the NaN tests were there before) and, for the dynamic
controller, one dot product of its two ``[xk; y]`` buffers with zeros (NaN iff any entry is NaN
or infinite, IEEE ``inf * 0``), i.e. of the rate estimates, the next state and ``du``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np

from ._types import Command, Reason, SensorFrame, Telemetry
from .antiwindup import check_gain, observer_gain
from .artifact import Artifact, LinearController, load_artifact

_new = tuple.__new__  # builds a NamedTuple without the Python-level __new__ (hot path)
_OK = Reason.OK
_INF = math.inf
_NINF = -math.inf
_NAN = math.nan
_isfinite = math.isfinite


class BalanceRuntime:
    """Runs a controller artifact step by step.

    Args:
        artifact: a validated :class:`~jaxacrobot.runtime.artifact.Artifact`.
        clock: monotonic clock (s) used to time each step against ``limits.max_step_s``;
            ``time.perf_counter`` unless a test injects one.
        anti_windup: dynamic controllers only. ``None`` (default): none, the controller runs
            exactly as exported (and as the JAX simulation runs it). ``"observer"``: back-
            calculation ``xk <- xk + L (torque_sat - torque)`` with the Kalman predictor gain
            of :func:`~jaxacrobot.runtime.antiwindup.observer_gain`; or an explicit gain ``L``
            of shape (n,) with ``Ad - L Cd`` Schur stable. Acts only while the torque
            saturates; the valve saturation of the force loop is not fed back.

    Example:
        >>> rt = BalanceRuntime.from_file("controller.json")  # doctest: +SKIP
        >>> cmd = rt.step(SensorFrame(t, q1, q2, p1, p2))  # doctest: +SKIP
    """

    __slots__ = (
        "_artifact", "_clock", "_pneumatic", "_linear",
        # limits
        "_q1_lo", "_q1_hi", "_q2_lo", "_q2_hi", "_p_lo", "_p_hi", "_max_age", "_max_step",
        "_tmax", "_vmax", "_valve_safe",
        # set point, controller
        "_xe0", "_xe1", "_xe2", "_xe3", "_u_eq", "_k0", "_k1", "_k2", "_k3",
        "_n", "_M", "_Mdot", "_zz", "_zzdot", "_zero", "_za", "_zb", "_outa", "_outb", "_xa",
        "_xb", "_aw", "_awtmp",
        "_c0",
        # velocity filter
        "_w",
        # cylinder / pneumatics
        "_s_off", "_cf", "_c2f2", "_two_cf", "_S0", "_stroke", "_A1", "_A2", "_A1sq", "_A2sq",
        "_P0A0", "_V10", "_V20", "_V1c", "_V2c", "_kp_k1", "_kvk_k1",
        # state
        "_fault", "_safe_cmd", "_t_prev", "_q1p", "_q2p", "_v1", "_v2", "_force", "_fd",
        "last_exception",
    )

    def __init__(self, artifact: Artifact, *, clock: Callable[[], float] = time.perf_counter,
                 anti_windup=None):
        self._artifact = artifact
        self._clock = clock
        lim = artifact.limits
        self._q1_lo, self._q1_hi = lim.q1_min, lim.q1_max
        self._q2_lo, self._q2_hi = lim.q2_min, lim.q2_max
        self._p_lo, self._p_hi = lim.p_min, lim.p_max
        self._max_age = lim.max_frame_age_s
        self._max_step = lim.max_step_s
        self._tmax = lim.torque_max
        self._vmax = lim.valve_max
        self._valve_safe = lim.valve_safe

        sp = artifact.set_point
        self._xe0, self._xe1, self._xe2, self._xe3 = (float(v) for v in sp.x_eq)
        self._u_eq = sp.u_eq

        c = artifact.controller
        self._linear = isinstance(c, LinearController)
        if self._linear:
            n = c.n_states
            self._n = n
            # One product gives both the next state and the output: [xk'; du] = M [xk; y].
            M = np.zeros((n + 1, n + 4))
            M[:n, :n], M[:n, n:] = c.Ad, c.Bd
            M[n:, :n], M[n:, n:] = c.Cd, c.Dd
            self._M = np.ascontiguousarray(M)
            # the bound method skips np.dot's keyword and dispatch overhead on every step
            self._Mdot = self._M.dot
            # Two [xk; y] buffers used in turn; the product writes into the other's first n+1.
            # Both are halves of one array so that one dot product with zeros checks them all.
            self._zz = np.zeros(2 * (n + 4))
            self._zzdot = self._zz.dot
            self._zero = np.zeros(2 * (n + 4))
            self._za = self._zz[: n + 4]
            self._zb = self._zz[n + 4:]
            self._outa = self._za[: n + 1]
            self._outb = self._zb[: n + 1]
            self._xa = self._za[:n]
            self._xb = self._zb[:n]
            self._k0 = self._k1 = self._k2 = self._k3 = 0.0
            self._c0 = 0.0
            if anti_windup is None:
                self._aw = None
            else:
                if isinstance(anti_windup, str):
                    if anti_windup != "observer":
                        raise ValueError(f"anti_windup: expected None, 'observer' or a gain "
                                         f"vector, got {anti_windup!r}")
                    self._aw = observer_gain(c.Ad, c.Cd)
                else:
                    self._aw = check_gain(c.Ad, c.Cd, anti_windup)
            self._awtmp = np.zeros(n)
        else:
            if anti_windup is not None:
                raise ValueError("anti_windup: applies to dynamic (linear) controllers only; "
                                 "state feedback has no controller state")
            self._n = 0
            self._M = self._Mdot = self._za = self._zb = self._outa = self._outb = None
            self._zz = self._zzdot = self._zero = None
            self._xa = self._xb = self._aw = self._awtmp = None
            self._k0, self._k1, self._k2, self._k3 = (float(v) for v in c.K)
            # torque = u_eq - K (x - x_eq) = c0 - K x: the set point folded into one constant
            self._c0 = self._u_eq + (self._k0 * self._xe0 + self._k1 * self._xe1
                                     + self._k2 * self._xe2 + self._k3 * self._xe3)

        self._w = 2.0 * math.pi * artifact.velocity_filter.cutoff_hz

        act = artifact.actuator
        self._pneumatic = act.mode == "pneumatic"
        if self._pneumatic:
            cyl, pn, fl = act.cylinder, act.pneumatic, act.force_loop
            self._s_off = math.atan(cyl.A / cyl.B) - math.atan(cyl.D / cyl.E)
            self._cf = cyl.C * cyl.F
            self._c2f2 = cyl.C**2 + cyl.F**2
            self._two_cf = 2.0 * cyl.C * cyl.F
            self._S0, self._stroke = cyl.S0, cyl.stroke
            self._A1, self._A2 = pn.A1, pn.A2
            self._A1sq, self._A2sq = pn.A1**2, pn.A2**2
            self._P0A0 = pn.P0 * pn.A0
            self._V10, self._V20 = pn.V10, pn.V20
            # chamber volumes as affine functions of the cylinder length S (x = S - S0):
            # V1 = A1 x + V10 = A1 S + V1c, V2 = A2 (stroke - x) + V20 = V2c - A2 S
            self._V1c = pn.V10 - pn.A1 * cyl.S0
            self._V2c = pn.A2 * (cyl.stroke + cyl.S0) + pn.V20
            k1 = pn.k * pn.R_gas * pn.T * pn.c1  # N m/s: force rate per unit valve command
            self._kp_k1 = fl.kp / k1
            self._kvk_k1 = fl.kv * pn.k / k1
        else:
            self._s_off = self._cf = self._c2f2 = self._two_cf = 0.0
            self._S0 = self._stroke = self._A1 = self._A2 = self._A1sq = self._A2sq = 0.0
            self._P0A0 = self._V10 = self._V20 = self._kp_k1 = self._kvk_k1 = 0.0
            self._V1c = self._V2c = 0.0
        self.reset()

    @classmethod
    def from_file(
        cls, path: str | os.PathLike, *, clock: Callable[[], float] = time.perf_counter,
        anti_windup=None,
    ) -> BalanceRuntime:
        """Loads an artifact with :func:`load_artifact` and builds a runtime on it."""
        return cls(load_artifact(path), clock=clock, anti_windup=anti_windup)

    # ----------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Clears the latched fault, the rate estimates and the controller state."""
        self._fault = None
        self._safe_cmd = _new(Command, (self._valve_safe, 0.0, True, Reason.EXTERNAL))
        self._t_prev = None
        self._q1p = self._q2p = 0.0
        self._v1 = self._v2 = 0.0
        self._force = self._fd = _NAN
        self.last_exception = None
        if self._linear:
            self._zz.fill(0.0)

    def trip(self, reason: Reason = Reason.EXTERNAL) -> Command:
        """Latches the safe state (if not already latched) and returns the safe command.

        Args:
            reason: why; ignored when a fault is already latched (the first reason is kept).
        """
        if self._fault is None:
            return self._trip(reason)
        return self._safe_cmd

    def _trip(self, reason: Reason) -> Command:
        self._fault = reason
        self._safe_cmd = cmd = _new(Command, (self._valve_safe, 0.0, True, reason))
        return cmd

    @property
    def fault(self) -> Reason | None:
        """The latched fault reason, or None while running."""
        return self._fault

    @property
    def safe_command(self) -> Command:
        """The command issued in the safe state (carries the latched reason once tripped)."""
        return self._safe_cmd

    @property
    def artifact(self) -> Artifact:
        """The artifact this runtime executes."""
        return self._artifact

    @property
    def dt(self) -> float:
        """Nominal controller sample period (s)."""
        return self._artifact.controller.dt

    def telemetry(self) -> Telemetry:
        """Rate estimates and piston forces of the last successful step."""
        return Telemetry(self._v1, self._v2, self._force, self._fd)

    @property
    def anti_windup_gain(self) -> np.ndarray | None:
        """Copy of the back-calculation gain L (n,), or None when anti-windup is off."""
        return None if self._aw is None else self._aw.copy()

    def controller_state(self) -> np.ndarray:
        """Copy of the dynamic controller's state xk, shape (n,); (0,) for state feedback."""
        if not self._linear:
            return np.zeros(0)
        return self._za[: self._n].copy()

    # ----------------------------------------------------------------------------------------

    def _classify(self, frame) -> Reason:
        """Names the first check a frame fails (slow path, taken once per fault)."""
        t, q1, q2, p1, p2 = frame
        values = (t, q1, q2, p1, p2) if self._pneumatic else (t, q1, q2)
        if not all(math.isfinite(v) for v in values):
            return Reason.NONFINITE_SENSOR
        if self._t_prev is not None:
            dt = t - self._t_prev
            if not dt > 0.0:
                return Reason.TIME_NOT_INCREASING
            if not dt <= self._max_age:
                return Reason.STALE_FRAME
        if not self._q1_lo <= q1 <= self._q1_hi:
            return Reason.Q1_LIMIT
        if not self._q2_lo <= q2 <= self._q2_hi:
            return Reason.Q2_LIMIT
        if self._pneumatic:
            return Reason.PRESSURE_RANGE
        return Reason.EXCEPTION  # unreachable: the fast check and this one disagree

    def _back_calculate(self, excess: float) -> bool:
        """Anti-windup: ``xk' += L (torque_sat - torque)`` on the freshly computed next state
        (only while saturated; no allocation). False when that made the state non-finite."""
        tmp = self._awtmp
        np.multiply(self._aw, excess, out=tmp)
        np.add(self._xb, tmp, out=self._xb)
        return _isfinite(self._zzdot(self._zero))

    def _nonfinite(self, v1: float, v2: float, force: float = 0.0, fd: float = 0.0) -> Command:
        """Trips on a NaN/inf intermediate, naming the first one in the order of computation:
        rate estimates, then the controller (state, torque), then the piston forces, then the
        valve command (slow path, taken once per fault)."""
        if not (_isfinite(v1) and _isfinite(v2) and _isfinite(force) and _isfinite(fd)):
            return self._trip(Reason.NONFINITE_INTERNAL)
        return self._trip(Reason.NONFINITE_COMMAND)

    def step(self, frame: SensorFrame) -> Command:
        """Computes the command for one sensor frame.

        Args:
            frame: ``SensorFrame(t, q1, q2, p1, p2)`` (s, rad, rad, Pa, Pa); any 5-sequence.

        Returns:
            The command: bounded, finite; the safe command when a check fails now or a fault
            was latched earlier.
        """
        if self._fault is not None:
            return self._safe_cmd
        try:
            start = self._clock()
            t, q1, q2, p1, p2 = frame
            tp = self._t_prev
            if tp is None:
                dt = 0.0
                ok = -_INF < t < _INF
            else:
                dt = t - tp
                ok = 0.0 < dt <= self._max_age
            if not (
                ok
                and self._q1_lo <= q1 <= self._q1_hi
                and self._q2_lo <= q2 <= self._q2_hi
                and (
                    not self._pneumatic
                    or (self._p_lo <= p1 <= self._p_hi and self._p_lo <= p2 <= self._p_hi)
                )
            ):
                return self._trip(self._classify(frame))

            # Rate estimate: exact discretization of a first-order low-pass for this dt.
            # g = (1 - exp(-w dt)) / dt <= w, so the estimate stays bounded even for tiny dt.
            if tp is None:
                v1 = v2 = 0.0
            else:
                a = -math.expm1(-self._w * dt)
                g = a / dt
                v1 = self._v1
                v2 = self._v2
                v1 = v1 - a * v1 + g * (q1 - self._q1p)
                v2 = v2 - a * v2 + g * (q2 - self._q2p)

            if self._linear:
                n = self._n
                z = self._za
                z[n] = q1 - self._xe0  # y = x_hat - x_eq
                z[n + 1] = q2 - self._xe1
                z[n + 2] = v1 - self._xe2
                z[n + 3] = v2 - self._xe3
                self._Mdot(z, self._outb)  # [xk'; du] = [[Ad, Bd], [Cd, Dd]] [xk; y]
                # NaN iff a rate estimate (in y), the next state or du is NaN or infinite
                if not _isfinite(self._zzdot(self._zero)):
                    return self._nonfinite(v1, v2)
                torque = self._u_eq + self._zb.item(n)
            else:
                torque = self._c0 - (self._k0 * q1 + self._k1 * q2 + self._k2 * v1
                                     + self._k3 * v2)

            # saturation; a NaN or infinite torque (diverged or overflowing controller, or a
            # non-finite rate estimate: 0 * inf is NaN) trips instead of being clipped
            tmax = self._tmax
            if torque > tmax:
                if torque == _INF or (self._aw is not None
                                      and not self._back_calculate(tmax - torque)):
                    return self._nonfinite(v1, v2)
                torque = tmax
            elif torque < -tmax:
                if torque == _NINF or (self._aw is not None
                                       and not self._back_calculate(-tmax - torque)):
                    return self._nonfinite(v1, v2)
                torque = -tmax
            elif torque != torque:
                return self._nonfinite(v1, v2)

            if self._pneumatic:
                s = q2 + self._s_off
                S = math.sqrt(self._c2f2 - self._two_cf * math.cos(s))  # cylinder length (m)
                J = self._cf * math.sin(s) / S  # moment arm dS/dq2 (m)
                A1 = self._A1
                A2 = self._A2
                V1 = A1 * S + self._V1c  # chamber volumes (m^3) at piston position S - S0
                V2 = self._V2c - A2 * S
                force = p1 * A1 - p2 * A2 - self._P0A0  # piston force (N)
                fd = torque / J  # desired piston force (N)
                xdot = J * v2  # piston velocity (m/s)
                # P1 V1dot A1 / V1 - P2 V2dot A2 / V2 with V1dot = A1 xdot, V2dot = -A2 xdot
                ff = xdot * (p1 * self._A1sq / V1 + p2 * self._A2sq / V2)
                kg = V1 * V2 / (A1 * V2 + A2 * V1)  # nonlinear loop gain (m)
                u = kg * (self._kvk_k1 * ff - self._kp_k1 * (force - fd))
                # a NaN/inf in v2, force or fd makes u NaN or infinite (also through a zero
                # gain: 0 * inf is NaN), as does an overflow of u itself: trip, don't clip
                vmax = self._vmax
                if u > vmax:
                    if u == _INF:
                        return self._nonfinite(v1, v2, force, fd)
                    u = vmax
                elif u < -vmax:
                    if u == _NINF:
                        return self._nonfinite(v1, v2, force, fd)
                    u = -vmax
                elif u != u:
                    return self._nonfinite(v1, v2, force, fd)
                self._force = force
                self._fd = fd
            else:
                u = 0.0

            self._t_prev = t
            self._q1p = q1
            self._q2p = q2
            self._v1 = v1
            self._v2 = v2
            if self._linear:
                self._za, self._zb = self._zb, self._za
                self._outa, self._outb = self._outb, self._outa
                self._xa, self._xb = self._xb, self._xa
            elapsed = self._clock() - start
            if not _NINF < elapsed <= self._max_step:
                return self._trip(Reason.OVERRUN if _isfinite(elapsed)
                                  else Reason.NONFINITE_INTERNAL)
            return _new(Command, (u, torque, False, _OK))
        except Exception as e:  # a malformed frame, a raising clock, a bug: fail safe, keep it
            self.last_exception = e
            return self._trip(Reason.EXCEPTION)
        except BaseException as e:  # KeyboardInterrupt, SystemExit: safe first, then stop
            self.last_exception = e
            self._trip(Reason.SHUTDOWN)
            raise
