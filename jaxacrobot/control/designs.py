"""Controller designs: the recipes a config names, and the syntheses behind them.

A design is a small frozen dataclass (the config's ``[controller]`` table, tagged by
``kind``) whose ``build(model, q1, fidelity)`` returns a
:class:`~jaxacrobot.control.controllers.Controller` for the design model ``model`` at the
link-1 set point ``q1`` (rad; None for upright), to run on a plant of ``fidelity``:

* :class:`Gains` (``kind = "state_feedback"``): a given gain ``K``;
* :class:`LQR` (``kind = "lqr"``): an LQR on the set point's linearization; ``len(Q)`` picks
  the design plant, 4 states (ideal torque) or 5 (the torque-lag plant, which measures the
  joint torque); :func:`paper_lqr` gives the paper's weights for the robot;
* :class:`Hinf` (``kind = "hinf"``): the paper's Sec. V H-infinity design, one controller for
  a range of set points (:func:`design_hinf`), placed at the set point (:func:`hinf_controller`);
* :class:`OutputFeedback` (``kind = "output_feedback"``): a fixed-order dynamic controller
  measuring only ``(q1, q2)``, given by its matrices or started from an observer-based design
  (:class:`ObserverInit`, :func:`observer_design`: an LQR gain and a Kalman observer);
* :class:`ScheduledGains` (``kind = "gain_schedule"``): state feedback whose gain is
  interpolated, at the set point, between gains given at knots of the link-1 set point (or the
  LQR gains there).

Also here: :func:`robot_lqr` (the LQR design with its linearization, differentiable in the
model), and the gain schedules of :func:`gain_schedule`.
"""

import dataclasses
import math
from typing import Any, ClassVar, Literal, NamedTuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._pytree import is_traced
from jaxacrobot._types import Array, ArrayLike, Scalar
from jaxacrobot.control.controllers import Controller, LinearController, Measured, StateFeedback
from jaxacrobot.control.hinf import hinfsyn
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.control.reduce import reduce
from jaxacrobot.control.uncertain import generalized_plant, uncertain_linearization
from jaxacrobot.control.weights import Weights
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import make_plant, torque_measurement
from jaxacrobot.spec import FieldError

__all__ = [
    "Gains",
    "LQR",
    "Hinf",
    "OutputFeedback",
    "ScheduledGains",
    "ObserverInit",
    "ObserverDesign",
    "observer_design",
    "Design",
    "DESIGNS",
    "paper_lqr",
    "PAPER_Q5",
    "PAPER_R5",
    "ROBOT_Q4",
    "ROBOT_R4",
    "RobotLQR",
    "robot_lqr",
    "HinfSynthesis",
    "design_hinf",
    "reduce_design",
    "hinf_controller",
    "GainSchedule",
    "gain_schedule",
    "scheduled_gain",
]

#: The paper's 5-state LQR weights (Sec. IV): Q = diag(15, 15, 1, 1, 1), R = 0.1.
PAPER_Q5 = (15.0, 15.0, 1.0, 1.0, 1.0)
PAPER_R5 = 0.1
#: 4-state weights for the ideal-torque design. The paper prints the gain
#: [11.93 17.26 6.58 4.0716] but no Q, R; on the fitted model at q1 = 45 deg this diagonal Q
#: (R = 0.1, q4 -> 0) is the closest diagonal choice, reproducing it to 1 % (robot_fit result.json "k4").
ROBOT_Q4 = (0.848, 0.307, 0.511, 0.0)
ROBOT_R4 = 0.1


def _fidelity_of(n: int) -> str:
    return "ideal" if n == 4 else "lag"


# ---------------------------------------------------------------------------------------
# LQR
# ---------------------------------------------------------------------------------------


class RobotLQR(NamedTuple):
    """Result of :func:`robot_lqr`.

    Attributes:
        K: (n,) gain for ``u = u_eq - K (x - x_eq)`` (N m per rad, rad/s, N m).
        x_eq: (n,) set point (the 5-state one ends with ``tau2 = u_eq``).
        u_eq: holding input (N m).
        A: (n, n) and B: (n, 1) linearization about ``(x_eq, u_eq)``.
        poles: (n,) complex closed-loop eigenvalues of ``A - B K``.
        ok: () bool, True when a stabilizing solution was found.
    """

    K: Array
    x_eq: Array
    u_eq: Array
    A: Array
    B: Array
    poles: Array
    ok: Array


def _weights(fidelity: str, Q, R):
    if Q is None:
        Q = PAPER_Q5 if fidelity == "lag" else ROBOT_Q4
    Q = jnp.asarray(Q, dtype=jnp.result_type(float))
    if Q.ndim == 1:
        Q = jnp.diag(Q)
    if R is None:
        R = PAPER_R5 if fidelity == "lag" else ROBOT_R4
    R = jnp.reshape(jnp.asarray(R, dtype=jnp.result_type(float)), (1, 1))
    return Q, R


def _check_set_point_in_range(p: AcrobotParams, q1, x_eq) -> None:
    """Outside jit: the balance pose's q2 must lie in the cylinder's working range."""
    if p.actuator is None or q1 is None or is_traced(x_eq, q1):
        return
    q2 = float(x_eq[1])
    lo, hi = (float(v) for v in p.actuator.q2_range)
    if not lo <= q2 <= hi:
        raise ValueError(
            f"q1: the balance pose at q1 = {math.degrees(float(q1)):.4g} deg has q2 = {math.degrees(q2):.4g} deg, "
            f"outside the cylinder's working range [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg")


def robot_lqr(
    p: AcrobotParams,
    q1: Scalar | None,
    fidelity: str = "lag",
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
) -> RobotLQR:
    """LQR balance design at the set point ``q1`` of link 1 (paper Sec. IV).

    The plant is linearized (``jax.jacfwd``) about the balance point of
    :func:`~jaxacrobot.model.equilibrium` with its holding torque (upright when ``q1`` is
    None): for ``"lag"`` the 5-state model with input ``u = J F_d`` (including the
    ``tau_eq (dJ/dq2) / J`` term of the lag), for ``"ideal"`` the 4-state model with the joint
    torque as input. Pure JAX, differentiable in ``p`` (the LQR solve is differentiated
    implicitly) and vmappable.

    Args:
        p: parameters (``p.actuator`` required for ``"lag"``).
        q1: link-1 set point (rad), or None for upright.
        fidelity: ``"lag"`` (5 states) or ``"ideal"`` (4 states).
        Q: (n,) diagonal or (n, n) state weight; default the paper's ``diag(15, 15, 1, 1, 1)``
            for ``"lag"`` and :data:`ROBOT_Q4` for ``"ideal"``.
        R: scalar input weight; default 0.1 (paper) / :data:`ROBOT_R4`.

    Returns:
        :class:`RobotLQR`.
    """
    if fidelity not in ("lag", "ideal"):
        raise ValueError(f"robot_lqr: fidelity must be 'lag' or 'ideal', got {fidelity!r}")
    plant = make_plant(p, fidelity)
    x_eq, u_eq = plant.set_point(q1)
    _check_set_point_in_range(p, q1, x_eq)
    A, B = linearize(plant, x_eq, u_eq)
    Qm, Rm = _weights(fidelity, Q, R)
    res = lqr(A, B, Qm, Rm)
    return RobotLQR(K=res.K[0], x_eq=x_eq, u_eq=u_eq, A=A, B=B, poles=res.poles, ok=res.ok)


@dataclasses.dataclass(frozen=True)
class Gains:
    """A given state-feedback gain: ``u = u_eq - K (x - x_eq)`` at the set point.

    Attributes:
        K: gain for ``[q1, q2, q1dot, q2dot]`` (4 numbers) or with ``tau2`` (5, the torque-lag
            plant's state); used exactly as given.
    """

    K: tuple[float, ...]
    kind: ClassVar[str] = "state_feedback"

    def __post_init__(self):
        if len(self.K) not in (4, 5):
            raise FieldError("Gains", "K", f"expected 4 or 5 numbers, got {len(self.K)}")

    @property
    def states(self) -> int:
        return len(self.K)

    def build(self, model: AcrobotParams, q1: Scalar | None = None, fidelity: str = "ideal") -> Controller:
        x_eq, u_eq = make_plant(model, _fidelity_of(self.states)).set_point(q1)
        return _measured_on(StateFeedback(jnp.asarray(self.K), x_eq, u_eq), model, fidelity)


@dataclasses.dataclass(frozen=True)
class LQR:
    """An LQR on the set point's linearization (``u = u_eq - K (x - x_eq)``).

    Attributes:
        Q: state weight: the diagonal (4 or 5 numbers) or the full matrix (rows). Four states
            design on the ideal-torque plant, five on the torque-lag plant (which needs a
            model with an actuator; on the pneumatic plant the torque is then measured as
            ``J(q2) F(P1, P2)`` from the chamber pressures).
        R: input weight (> 0).
    """

    Q: tuple[float, ...] | tuple[tuple[float, ...], ...] = (1.0, 1.0, 1.0, 1.0)
    R: float = 1.0
    kind: ClassVar[str] = "lqr"

    def __post_init__(self):
        n = len(self.Q)
        if n not in (4, 5):
            raise FieldError("LQR", "Q", f"expected 4 or 5 diagonal entries or rows, got {n}")
        full = all(isinstance(r, (tuple, list)) for r in self.Q)
        if full and any(len(r) != n for r in self.Q):
            raise FieldError("LQR", "Q", f"expected {n} rows of {n} numbers")
        if not full and not is_traced(self.Q) and any(not float(q) >= 0 for q in self.Q):
            raise FieldError("LQR", "Q", f"diagonal entries must be >= 0, got {list(self.Q)}")
        if not is_traced(self.R) and not float(self.R) > 0:
            raise FieldError("LQR", "R", f"must be > 0, got {self.R!r}")

    @property
    def states(self) -> int:
        return len(self.Q)

    def solve(self, model: AcrobotParams, q1: Scalar | None = None) -> RobotLQR:
        """The design with its linearization (:func:`robot_lqr`)."""
        Q = jnp.asarray(self.Q, dtype=jnp.result_type(float))
        return robot_lqr(model, q1, _fidelity_of(self.states), Q, self.R)

    def build(self, model: AcrobotParams, q1: Scalar | None = None, fidelity: str = "ideal") -> Controller:
        res = self.solve(model, q1)
        if not is_traced(res.ok) and not bool(res.ok):
            raise ValueError("controller: the LQR found no stabilizing gain at this set point")
        return _measured_on(StateFeedback(res.K, res.x_eq, res.u_eq), model, fidelity)


def paper_lqr(states: int) -> LQR:
    """The robot's LQR weights: the paper's 5-state ones, or :data:`ROBOT_Q4` for 4 states."""
    if states == 5:
        return LQR(PAPER_Q5, PAPER_R5)
    if states == 4:
        return LQR(ROBOT_Q4, ROBOT_R4)
    raise ValueError(f"states: expected 4 or 5, got {states!r}")


def _measured_on(law: StateFeedback, model: AcrobotParams, fidelity: str) -> Controller:
    """A 5-state law on the pneumatic plant measures tau2 = J(q2) F(P1, P2) (Sec. VI)."""
    n = np.shape(law.x_eq)[0]
    if n == 5 and fidelity == "pneumatic":
        return Measured(law, model, torque_measurement)
    if n == 5 and fidelity == "ideal":
        raise ValueError("controller: a 5-state design measures tau2, which the ideal-torque plant lacks "
                         "(use the lag or pneumatic plant)")
    return law


# ---------------------------------------------------------------------------------------
# H-infinity
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Hinf:
    """The paper's H-infinity design (Sec. V, docs/hinf.md): one controller for a range.

    The uncertainty model spans the linearizations at ``points`` equally spaced set points
    in ``q1_range_deg``; the weights are Butterworth filters; the controller is synthesized at
    ``(1 + margin) gamma_opt`` and, when ``order > 0``, reduced to that order by balanced
    truncation.

    Attributes:
        weights: the weighting filters (cutoffs in Hz).
        q1_range_deg: set-point range of the uncertainty model (deg), ``0 < low < high < 90``.
        points: linearizations of the uncertainty model (>= 2).
        margin: the controller's level above ``gamma_opt`` (>= 0).
        order: 0 for the full controller, else the order of the balanced truncation.
    """

    weights: Weights = Weights()
    q1_range_deg: tuple[float, float] = (30.0, 60.0)
    points: int = 7
    margin: float = 0.01
    order: int = 0
    kind: ClassVar[str] = "hinf"

    def __post_init__(self):
        lo, hi = self.q1_range_deg
        if not 0.0 < lo < hi < 90.0:
            raise FieldError("Hinf", "q1_range_deg", f"expected 0 < low < high < 90, got {list(self.q1_range_deg)}")
        if self.points < 2:
            raise FieldError("Hinf", "points", f"expected an integer >= 2, got {self.points!r}")
        if not self.margin >= 0:
            raise FieldError("Hinf", "margin", f"must be >= 0, got {self.margin!r}")
        full = 4 + self.weights.order
        if not 0 <= self.order < full:
            raise FieldError("Hinf", "order", f"must be in 0 .. {full - 1} (0 = the full order {full}), "
                             f"got {self.order!r}")

    @property
    def states(self) -> int:
        return 4

    def build(self, model: AcrobotParams, q1: Scalar | None = None, fidelity: str = "ideal") -> Controller:
        if q1 is None:
            raise ValueError("setpoint.q1_deg: an H-infinity design is placed at a set point of the robot")
        return hinf_controller(design_hinf(model, self), model, math.degrees(float(q1)))


# ---------------------------------------------------------------------------------------
# Fixed-order dynamic output feedback
# ---------------------------------------------------------------------------------------

#: A matrix in a config: a list of rows.
Matrix = tuple[tuple[float, ...], ...]
#: The measured outputs of an output-feedback design: q1 and q2.
MEASURED = 2


@dataclasses.dataclass(frozen=True)
class ObserverInit:
    """An observer-based start for :class:`OutputFeedback`: an LQR gain and a Kalman observer.

    The design model is the set point's linearization, 4 states (the ideal-torque plant) or 5
    (the torque-lag plant), picked by ``len(Q)`` as for :class:`LQR`. The observer estimates
    every design state from ``y = (q1, q2)`` and the known input (the steady-state Kalman
    filter: process-noise intensities ``W`` on the states, measurement-noise intensities ``V``
    on ``q1, q2``); the controller feeds the estimate back through the LQR gain
    (:func:`observer_design`).

    Attributes:
        Q: the LQR's diagonal state weight (4 or 5 entries, >= 0); default :data:`ROBOT_Q4`.
        R: the LQR's input weight (> 0).
        W: process-noise intensities, one per design state (>= 0); default 1 on the two
            velocities, 0 elsewhere (noise enters as unknown accelerations).
        V: measurement-noise intensities on ``q1``, ``q2`` (> 0, rad^2 s).
    """

    Q: tuple[float, ...] = ROBOT_Q4
    R: float = ROBOT_R4
    W: tuple[float, ...] | None = None
    V: tuple[float, float] = (1e-4, 1e-4)

    def __post_init__(self):
        n = len(self.Q)
        if n not in (4, 5):
            raise FieldError("ObserverInit", "Q", f"expected 4 or 5 diagonal entries, got {n}")
        if any(not float(q) >= 0 for q in self.Q):
            raise FieldError("ObserverInit", "Q", f"entries must be >= 0, got {list(self.Q)}")
        if not float(self.R) > 0:
            raise FieldError("ObserverInit", "R", f"must be > 0, got {self.R!r}")
        if self.W is not None:
            if len(self.W) != n:
                raise FieldError("ObserverInit", "W", f"expected {n} entries (one per state of Q), got {len(self.W)}")
            if any(not float(w) >= 0 for w in self.W):
                raise FieldError("ObserverInit", "W", f"entries must be >= 0, got {list(self.W)}")
        if any(not float(v) > 0 for v in self.V):
            raise FieldError("ObserverInit", "V", f"entries must be > 0, got {list(self.V)}")

    @property
    def states(self) -> int:
        return len(self.Q)

    @property
    def process_noise(self) -> tuple[float, ...]:
        """``W``, or its default (1 on the velocities)."""
        if self.W is not None:
            return tuple(float(w) for w in self.W)
        return (0.0, 0.0, 1.0, 1.0) + (0.0,) * (self.states - 4)


class ObserverDesign(NamedTuple):
    """Result of :func:`observer_design` (numpy).

    Attributes:
        A: (n, n), B: (n, 2), C: (1, n), D: (1, 2): the controller (``u = u_eq + C z + D y``,
            ``zdot = A z + B y``, ``y = (q1, q2) - set point``); its state ``z`` is the estimate
            of the design state's deviation.
        K: (n,) the LQR gain; L: (n, 2) the observer gain.
        plant_A: (n, n), plant_B: (n, 1): the design linearization.
        lqr_poles: (n,) ``eig(A - B K)``; observer_poles: (n,) ``eig(A - L C_y)``.
        x_eq: (n,) the design set point; u_eq: its holding input.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    L: np.ndarray
    plant_A: np.ndarray
    plant_B: np.ndarray
    lqr_poles: np.ndarray
    observer_poles: np.ndarray
    x_eq: np.ndarray
    u_eq: float


def observer_design(p: AcrobotParams, q1: Scalar | None, init: ObserverInit = ObserverInit()) -> ObserverDesign:
    """The observer-based output-feedback controller of ``init`` at the set point ``q1``.

    With the design linearization ``(A, B)`` (:func:`robot_lqr`), ``C_y = [I_2 0]``, the LQR
    gain ``K`` and the Kalman gain ``L = P C_y^T V^-1`` (``P`` of the filter Riccati equation,
    solved as the LQR of the dual pair ``(A^T, C_y^T)`` with weights ``W``, ``V``), the
    controller is ``zdot = (A - B K - L C_y) z + L y``, ``u = u_eq - K z``. By the separation
    principle its closed loop with the design plant has the poles ``eig(A - B K)`` and
    ``eig(A - L C_y)``.

    Raises:
        ValueError: no stabilizing LQR gain or observer gain at this set point.
    """
    fidelity = _fidelity_of(init.states)
    res = robot_lqr(p, q1, fidelity, jnp.asarray(init.Q, dtype=jnp.result_type(float)), init.R)
    if not bool(res.ok):
        raise ValueError("controller.observer: the LQR found no stabilizing gain at this set point")
    A, B, K = np.asarray(res.A), np.asarray(res.B), np.asarray(res.K)
    n = A.shape[0]
    Cy = np.eye(MEASURED, n)
    obs = lqr(jnp.asarray(A.T), jnp.asarray(Cy.T), jnp.diag(jnp.asarray(init.process_noise)),
              jnp.diag(jnp.asarray(init.V, dtype=jnp.result_type(float))))
    if not bool(obs.ok):
        raise ValueError("controller.observer: no stabilizing observer gain (W, V) at this set point")
    L = np.asarray(obs.K).T
    Ak = A - B @ K[None, :] - L @ Cy
    return ObserverDesign(A=Ak, B=L, C=-K[None, :], D=np.zeros((1, MEASURED)), K=K, L=L, plant_A=A, plant_B=B,
                          lqr_poles=np.linalg.eigvals(A - B @ K[None, :]), observer_poles=np.linalg.eigvals(A - L @ Cy),
                          x_eq=np.asarray(res.x_eq), u_eq=float(res.u_eq))


def _rows(m) -> Matrix:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(m, dtype=float))


@dataclasses.dataclass(frozen=True)
class OutputFeedback:
    """A fixed-order dynamic controller that measures only ``y = (q1, q2) - set point``.

    ``zdot = A z + B y``, ``u = u_eq + C z + D y`` (python-control's lower LFT, as
    :class:`~jaxacrobot.control.controllers.LinearController`), placed at the set point with its
    holding torque; no velocity is measured. Every matrix entry is a field a tuning run can vary
    (``controller.A[0][1]``; ``[[variable]] path = "controller.A"`` names them all).

    Attributes:
        A: (k, k) rows, k >= 1 (the order); B: (k, 2); C: (1, k); D: (1, 2).
        init: ``"matrices"`` (the matrices as given) or ``"observer"``: computed from the
            design model at the set point by :func:`observer_design` with ``observer`` (leave
            the matrices out); :meth:`resolve` replaces such a design by its matrices, which is
            what a tuning config's resolved form holds. Default: ``"matrices"`` when they are
            given, else ``"observer"``.
        observer: the observer-based start's weights (used with ``init = "observer"``).
    """

    A: Matrix = ()
    B: Matrix = ()
    C: Matrix = ()
    D: Matrix = ()
    init: Literal["matrices", "observer"] | None = None
    observer: ObserverInit = ObserverInit()
    kind: ClassVar[str] = "output_feedback"

    def __post_init__(self):
        owner = "OutputFeedback"
        if self.init is None:
            object.__setattr__(self, "init", "matrices" if any(getattr(self, m) for m in "ABCD") else "observer")
        if self.init not in ("matrices", "observer"):
            raise FieldError(owner, "init", f"expected 'matrices' or 'observer', got {self.init!r}")
        if self.init == "observer":
            for name in "ABCD":
                if getattr(self, name):
                    raise FieldError(owner, name, "leave the matrices out with init = \"observer\" (they are computed "
                                     "from the model at the set point)")
            return
        k = len(self.A)
        if k == 0:
            raise FieldError(owner, "A", "required with init = \"matrices\": k rows of k numbers (k >= 1), "
                             "or init = \"observer\"")
        for name, shape in (("A", (k, k)), ("B", (k, MEASURED)), ("C", (1, k)), ("D", (1, MEASURED))):
            m = getattr(self, name)
            if len(m) != shape[0] or any(len(row) != shape[1] for row in m):
                got = f"{len(m)} rows of " + ", ".join(str(len(r)) for r in m) if m else "no rows"
                raise FieldError(owner, name, f"expected {shape[0]} rows of {shape[1]} numbers (k = {k}: y = q1, q2), "
                                 f"got {got}")
            if not is_traced(m) and not np.all(np.isfinite(np.asarray(m, dtype=float))):
                raise FieldError(owner, name, "entries must be finite")

    @property
    def states(self) -> int:
        """Plant states the design needs: the 4 mechanical ones (it measures q1, q2 only)."""
        return 4

    @property
    def order(self) -> int:
        """The controller's order k (0 while ``init = "observer"`` is unresolved)."""
        return len(self.A)

    def resolve(self, model: AcrobotParams, q1: Scalar | None = None) -> "OutputFeedback":
        """The design with its matrices: itself with ``init = "matrices"``, else the observer-based
        start at ``q1`` (:func:`observer_design`) as ``init = "matrices"``."""
        if self.init == "matrices":
            return self
        d = observer_design(model, q1, self.observer)
        return dataclasses.replace(self, A=_rows(d.A), B=_rows(d.B), C=_rows(d.C), D=_rows(d.D), init="matrices")

    def build(self, model: AcrobotParams, q1: Scalar | None = None, fidelity: str = "ideal") -> Controller:
        d = self.resolve(model, q1)
        x4, tau = upright(model) if q1 is None else equilibrium(model, q1)
        mats = (jnp.asarray(m, dtype=jnp.result_type(float)) for m in (d.A, d.B, d.C, d.D))
        return LinearController(*mats, x4[:MEASURED], tau)


# ---------------------------------------------------------------------------------------
# Gain schedule over the set point
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ScheduledGains:
    """State feedback scheduled on the set point: ``u = u_eq - K(q1*) (x - x_eq)``.

    At the link-1 set point ``q1*`` the gain is linearly interpolated, entry by entry, between
    the gains given at the knots ``q1_deg`` (the end gains held outside them, as
    :func:`scheduled_gain`); ``x_eq`` and ``u_eq`` are the set point's own balance point and
    holding input. Every gain entry is a field a tuning run can vary (``controller.K[1][0]``;
    ``[[variable]] path = "controller.K"`` names them all).

    Attributes:
        q1_deg: the knots (deg): at least 2, strictly increasing, each in (0, 90).
        K: one row per knot: the gain for ``[q1, q2, q1dot, q2dot]`` (4 numbers, the ideal-torque
            plant) or with ``tau2`` (5, the torque-lag plant); used exactly as given.
        init: ``"gains"`` (``K`` as given) or ``"lqr"``: the LQR gain of ``Q``, ``R`` at every
            knot (:func:`gain_schedule`; leave ``K`` out); :meth:`resolve` replaces such a
            design by its gains, which is what a tuning config's resolved form holds. Default:
            ``"gains"`` when ``K`` is given, else ``"lqr"``.
        Q: ``init = "lqr"``: the LQR's diagonal state weight (4 or 5 entries, >= 0; the length
            picks the design plant, as for :class:`LQR`); default the paper's
            ``diag(15, 15, 1, 1, 1)``.
        R: ``init = "lqr"``: the LQR's input weight (> 0).
    """

    q1_deg: tuple[float, ...] = (30.0, 40.0, 50.0, 60.0)
    K: Matrix = ()
    init: Literal["gains", "lqr"] | None = None
    Q: tuple[float, ...] = PAPER_Q5
    R: float = PAPER_R5
    kind: ClassVar[str] = "gain_schedule"

    def __post_init__(self):
        owner = "ScheduledGains"
        if len(self.q1_deg) < 2:
            raise FieldError(owner, "q1_deg", f"expected at least 2 knots (deg), got {len(self.q1_deg)}")
        if not is_traced(self.q1_deg):
            knots = [float(q) for q in self.q1_deg]
            if any(not 0.0 < q < 90.0 for q in knots) or any(b <= a for a, b in zip(knots, knots[1:])):
                raise FieldError(owner, "q1_deg", f"expected strictly increasing set points in (0, 90) deg, got {knots}")
        if self.init is None:
            object.__setattr__(self, "init", "gains" if self.K else "lqr")
        if self.init not in ("gains", "lqr"):
            raise FieldError(owner, "init", f"expected 'gains' or 'lqr', got {self.init!r}")
        if len(self.Q) not in (4, 5):
            raise FieldError(owner, "Q", f"expected 4 or 5 diagonal entries, got {len(self.Q)}")
        if self.init == "lqr":
            if self.K:
                raise FieldError(owner, "K", "leave the gains out with init = \"lqr\" (they are the LQR gains at "
                                 "the knots)")
            if any(not float(q) >= 0 for q in self.Q):
                raise FieldError(owner, "Q", f"entries must be >= 0, got {list(self.Q)}")
            if not float(self.R) > 0:
                raise FieldError(owner, "R", f"must be > 0, got {self.R!r}")
            return
        n = len(self.K[0]) if self.K else 0
        if len(self.K) != len(self.q1_deg) or n not in (4, 5) or any(len(row) != n for row in self.K):
            shape = ", ".join(str(len(r)) for r in self.K) or "none"
            raise FieldError(owner, "K", f"expected {len(self.q1_deg)} rows (one per knot) of 4 or 5 numbers, got rows "
                             f"of {shape}")
        if not is_traced(self.K) and not np.all(np.isfinite(np.asarray(self.K, dtype=float))):
            raise FieldError(owner, "K", "entries must be finite")

    @property
    def states(self) -> int:
        return len(self.K[0]) if self.init == "gains" else len(self.Q)

    def resolve(self, model: AcrobotParams, q1: Scalar | None = None) -> "ScheduledGains":
        """The design with its gains: itself with ``init = "gains"``, else the LQR gains of
        ``Q``, ``R`` at the knots (``q1`` is not used: the knots are the design points).

        Raises:
            ValueError: no stabilizing LQR gain at some knot, or a knot without a balance point.
        """
        if self.init == "gains":
            return self
        s = gain_schedule(model, np.radians(np.asarray(self.q1_deg, dtype=float)), _fidelity_of(len(self.Q)),
                          jnp.asarray(self.Q, dtype=jnp.result_type(float)), self.R)
        bad = [q for q, ok in zip(self.q1_deg, np.asarray(s.ok)) if not ok]
        if bad:
            raise ValueError(f"controller.q1_deg: the LQR found no stabilizing gain at the knot {bad[0]:g} deg")
        return dataclasses.replace(self, K=_rows(s.K), init="gains")

    def gain_at(self, q1: Scalar) -> Array:
        """(n,) the gain at the set point ``q1`` (rad): linear in the knots, the end gains held outside."""
        knots = jnp.radians(jnp.asarray(self.q1_deg, dtype=jnp.result_type(float)))
        K = jnp.asarray(self.K, dtype=jnp.result_type(float))
        return jax.vmap(lambda col: jnp.interp(q1, knots, col), in_axes=1)(K)

    def build(self, model: AcrobotParams, q1: Scalar | None = None, fidelity: str = "ideal") -> Controller:
        if q1 is None:
            raise ValueError("setpoint.q1_deg: a gain schedule is placed at a set point of the robot")
        d = self.resolve(model)
        x_eq, u_eq = make_plant(model, _fidelity_of(d.states)).set_point(q1)
        return _measured_on(StateFeedback(d.gain_at(q1), x_eq, u_eq), model, fidelity)


#: The designs a config's ``[controller]`` table can name, by ``kind``.
Design = Union[Gains, LQR, Hinf, OutputFeedback, ScheduledGains]
DESIGNS = {c.kind: c for c in (Gains, LQR, Hinf, OutputFeedback, ScheduledGains)}


class HinfSynthesis(NamedTuple):
    """One H-infinity synthesis (numpy arrays; continuous time).

    Attributes:
        spec: the design.
        gamma: the level the controller was synthesized at, ``(1 + margin) gamma_opt``.
        gamma_opt: the bisection's optimal level.
        full: ``(Ak, Bk, Ck, Dk)`` of the central controller, ``u = K y``, ``y = dx`` (4).
        reduced: the balanced truncation to ``spec.order`` states, or None (``order = 0``).
        hsv: Hankel singular values of the full controller's stable part (None without
            reduction); ``bound``: the truncation's a-priori error bound; ``n_unstable``:
            unstable controller modes kept.
        plant: ``(A, B, C, D)`` of the generalized plant it was designed on.
        uncertainty: the :class:`~jaxacrobot.control.uncertain.UncertainLinearization`.
        weights: the :class:`~jaxacrobot.control.weights.Weights`.
    """

    spec: Hinf
    gamma: float
    gamma_opt: float
    full: tuple
    reduced: tuple | None
    hsv: np.ndarray | None
    bound: float | None
    n_unstable: int | None
    plant: tuple
    uncertainty: Any
    weights: Any

    @property
    def controller(self) -> tuple:
        """The controller a map uses: the reduced one when ``spec.order > 0``."""
        return self.full if self.reduced is None else self.reduced


def design_hinf(p: AcrobotParams, spec: Hinf = Hinf()) -> HinfSynthesis:
    """Synthesize the H-infinity controller of ``spec`` for the robot model ``p``.

    Raises:
        ValueError: an assumption of the synthesis fails (named), or no level up to the
            bisection's bound is feasible.
    """
    lo, hi = (math.radians(v) for v in spec.q1_range_deg)
    unc = uncertain_linearization(p, lo, hi, spec.points)
    P = generalized_plant(unc, spec.weights)
    res = hinfsyn(P, nmeas=4, ncon=1, margin=spec.margin)
    if not bool(res.ok):
        raise ValueError("controller: the H-infinity synthesis found no stabilizing controller "
                         f"for gamma up to 1e6 (weights {spec.weights})")
    base = HinfSynthesis(dataclasses.replace(spec, order=0), float(res.gamma), float(res.gamma_opt),
                         tuple(np.asarray(m) for m in res.controller), None, None, None, None,
                         tuple(np.asarray(m) for m in P), unc, spec.weights)
    return reduce_design(base, spec.order) if spec.order else base


def reduce_design(design: HinfSynthesis, order: int) -> HinfSynthesis:
    """The synthesis with its full controller reduced to ``order`` states (balanced truncation)."""
    red = reduce(design.full, order)
    return design._replace(spec=dataclasses.replace(design.spec, order=order),
                           reduced=tuple(np.asarray(m) for m in red.controller), hsv=np.asarray(red.hsv),
                           bound=float(red.bound), n_unstable=int(red.n_unstable))


def hinf_controller(design: HinfSynthesis, p: AcrobotParams, q1_deg: float) -> LinearController:
    """The design's controller at the set point ``q1_deg``: acting on deviations,
    ``u = tau_eq + K y`` with the equilibrium and holding torque of ``q1_deg``."""
    x4, tau = equilibrium(p, math.radians(q1_deg))
    return LinearController(*design.controller, x4, tau)


# ---------------------------------------------------------------------------------------
# Gain schedules
# ---------------------------------------------------------------------------------------


class GainSchedule(NamedTuple):
    """LQR designs over a grid of link-1 set points (see :func:`scheduled_gain`).

    Attributes:
        q1: (N,) increasing set points (rad).
        K: (N, n) gains.
        x_eq: (N, n) set points.
        u_eq: (N,) holding torques (N m).
        ok: (N,) per-design success flags.
    """

    q1: Array
    K: Array
    x_eq: Array
    u_eq: Array
    ok: Array


def gain_schedule(
    p: AcrobotParams,
    q1_grid: ArrayLike,
    fidelity: str = "lag",
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
) -> GainSchedule:
    """:func:`robot_lqr` at every point of an increasing grid of set points (vmapped).

    Args:
        p: parameters.
        q1_grid: (N,) increasing link-1 set points (rad), e.g. 30..60 deg.
        fidelity, Q, R: as for :func:`robot_lqr`.

    Returns:
        :class:`GainSchedule`; failures are flagged per point in ``ok``, never raised.
    """
    q1_grid = jnp.asarray(q1_grid, dtype=jnp.result_type(float))
    if q1_grid.ndim != 1 or q1_grid.shape[0] < 2:
        raise ValueError(f"gain_schedule: q1_grid must be (N,) with N >= 2, got shape {q1_grid.shape}")
    if not is_traced(q1_grid) and not bool(jnp.all(jnp.diff(q1_grid) > 0)):
        raise ValueError("gain_schedule: q1_grid must be strictly increasing")
    if not is_traced(q1_grid):
        for q in np.asarray(q1_grid):
            equilibrium(p, float(q))  # raises, naming the first infeasible set point
    design = jax.vmap(lambda q: robot_lqr(p, q, fidelity, Q, R))(q1_grid)
    return GainSchedule(q1=q1_grid, K=design.K, x_eq=design.x_eq, u_eq=design.u_eq, ok=design.ok)


def scheduled_gain(schedule: GainSchedule, q1: Scalar) -> tuple[Array, Array, Array]:
    """Gain, set point and holding torque at ``q1``, linearly interpolated in the schedule.

    Outside the grid the end values are held. Pure JAX (``jnp.interp`` per column).

    Args:
        schedule: from :func:`gain_schedule`.
        q1: link-1 set point (rad).

    Returns:
        ``(K (n,), x_eq (n,), u_eq ())``.
    """
    interp = lambda col: jnp.interp(q1, schedule.q1, col)
    K = jax.vmap(interp, in_axes=1)(schedule.K)
    x_eq = jax.vmap(interp, in_axes=1)(schedule.x_eq)
    return K, x_eq, interp(schedule.u_eq)
