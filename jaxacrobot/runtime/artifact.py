"""Controller artifacts: the versioned JSON document that carries a design onto the robot.

An artifact is one JSON object (``format = "jaxacrobot.controller"``, ``format_version = 2``)
holding the controller (static state feedback, or a dynamic linear controller with its
continuous-time realization and its discretization) with its set point, the safety limits, the
velocity filter, the actuator (ideal torque, or the pneumatic cylinder with its force loop) and
a SHA-256 checksum of the rest of the document. The full schema is in ``docs/runtime.md``.

The ``controller`` group is the package's one JSON form of a controller
(``jaxacrobot.control.controllers.to_dict``: ``kind``, ``K`` or ``A, B, C, D``, ``x_eq``,
``u_eq``) with the runtime's sample period ``dt`` (and, for a dynamic controller, its
``discrete`` realization); this loader reads it with numpy alone.

:func:`load_artifact` refuses anything it does not fully understand: a missing or unknown key,
a wrong shape, a non-finite number, limits out of order, a non-positive area or volume, a
discrete controller that is not the stated discretization of the continuous one, or a checksum
that does not match. Every :class:`ArtifactError` message starts with the key path at fault,
e.g. ``controller.discrete.Ad: expected shape (19, 19), got (19, 18)``.

Only ``json``, ``hashlib`` and numpy are used; nothing is ever unpickled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import types
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

FORMAT = "jaxacrobot.controller"
FORMAT_VERSION = 2

_TOP_KEYS = (
    "format",
    "format_version",
    "jaxacrobot_version",
    "model",
    "controller",
    "limits",
    "velocity_filter",
    "actuator",
    "sha256",
)
_LIMIT_KEYS = (
    "torque_max",
    "valve_max",
    "q1_min",
    "q1_max",
    "q2_min",
    "q2_max",
    "p_min",
    "p_max",
    "max_frame_age_s",
    "max_step_s",
    "valve_safe",
)
_CYLINDER_KEYS = ("A", "B", "C", "D", "E", "F", "S0", "stroke")
_PNEUMATIC_KEYS = ("A1", "A2", "A0", "V10", "V20", "P0", "Ps", "k", "R_gas", "T", "c1")

# Points on the unit circle (rad/sample) where a discretization is checked; irregular values so
# that a pole of a sensible controller is unlikely to sit exactly on one of them.
_CHECK_THETAS = (0.0137, 0.0731, 0.3119, 1.1173, 2.4271)
_DISCRETIZATION_RTOL = 1e-6
# Piston positions may exceed [0, stroke] by this much (m) at the q2 limits (float rounding).
_STROKE_TOL = 1e-9


class ArtifactError(ValueError):
    """An artifact is malformed; the message starts with the offending key path."""


# --------------------------------------------------------------------------------------------
# Parsed artifact
# --------------------------------------------------------------------------------------------


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclasses.dataclass(frozen=True, slots=True)
class SetPoint:
    """Equilibrium the controller regulates to.

    Attributes:
        x_eq: (4,) state ``[q1, q2, q1dot, q2dot]`` (rad, rad/s).
        u_eq: equilibrium joint-2 torque (N m).
    """

    x_eq: np.ndarray
    u_eq: float


@dataclasses.dataclass(frozen=True, slots=True)
class StateFeedback:
    """Static state feedback ``torque = u_eq - K (x - x_eq)``.

    Attributes:
        K: (4,) gain (N m/rad, N m s/rad).
        dt: nominal sample period (s).
    """

    K: np.ndarray
    dt: float
    kind: Literal["state_feedback"] = "state_feedback"


@dataclasses.dataclass(frozen=True, slots=True)
class LinearController:
    """Dynamic linear controller (python-control lower-LFT convention, ``u = K y``).

    Runs as ``xk[k+1] = Ad xk + Bd y``, ``du = Cd xk + Dd y`` with ``y = x_hat - x_eq``
    and ``torque = u_eq + du``.

    Attributes:
        A, B, C, D: continuous-time realization, shapes (n, n), (n, 4), (1, n), (1, 4).
        method: discretization method, ``"zoh"`` or ``"tustin"``.
        dt: sample period (s).
        Ad, Bd, Cd, Dd: discrete-time realization, same shapes as A, B, C, D.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    method: Literal["zoh", "tustin"]
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    kind: Literal["linear"] = "linear"

    @property
    def n_states(self) -> int:
        """Number of controller states n."""
        return int(self.A.shape[0])


@dataclasses.dataclass(frozen=True, slots=True)
class Limits:
    """Safety limits; leaving any of them puts the runtime in its safe state.

    Attributes:
        torque_max: torque saturation (N m), > 0.
        valve_max: valve command saturation, in (0, 1].
        q1_min, q1_max: allowed range of q1 (rad).
        q2_min, q2_max: allowed range of q2 (rad).
        p_min, p_max: allowed range of the absolute chamber pressures (Pa).
        max_frame_age_s: largest accepted gap between consecutive sensor frames (s).
        max_step_s: loop overrun budget: largest accepted wall time of one step (s).
        valve_safe: valve command in the safe state, in [-valve_max, valve_max].
    """

    torque_max: float
    valve_max: float
    q1_min: float
    q1_max: float
    q2_min: float
    q2_max: float
    p_min: float
    p_max: float
    max_frame_age_s: float
    max_step_s: float
    valve_safe: float


@dataclasses.dataclass(frozen=True, slots=True)
class VelocityFilter:
    """First-order low-pass on the finite-difference joint rates.

    Attributes:
        cutoff_hz: corner frequency (Hz), > 0.
    """

    cutoff_hz: float


@dataclasses.dataclass(frozen=True, slots=True)
class Cylinder:
    """Cylinder linkage geometry (paper Sec. III; all lengths in m).

    ``a = atan(A/B)``, ``d = atan(D/E)``, ``s = q2 + a - d``,
    ``S = sqrt(C^2 + F^2 - 2 C F cos s)``, piston position ``x = S - S0`` in ``[0, stroke]``.

    Attributes:
        A, B: legs of the link-2 triangle (m).
        C: cylinder mount distance on link 2 (m).
        D, E: legs of the link-1 triangle (m).
        F: cylinder mount distance on link 1 (m) -- a length, not a force.
        S0: cylinder length at piston position x = 0 (m).
        stroke: piston stroke (m).
    """

    A: float
    B: float
    C: float
    D: float
    E: float
    F: float
    S0: float
    stroke: float


@dataclasses.dataclass(frozen=True, slots=True)
class Pneumatic:
    """Pneumatic cylinder and valve (paper Sec. VI).

    Attributes:
        A1: piston area on side 1 (m^2).
        A2: piston area on side 2 (m^2).
        A0: rod area, exposed to atmosphere (m^2).
        V10, V20: dead volumes of sides 1 and 2 (m^3).
        P0: atmospheric pressure (Pa, absolute).
        Ps: supply pressure (Pa, absolute).
        k: ratio of specific heats (dimensionless).
        R_gas: specific gas constant (J/(kg K)).
        T: gas temperature (K).
        c1: valve mass flow at full command (kg/s).
    """

    A1: float
    A2: float
    A0: float
    V10: float
    V20: float
    P0: float
    Ps: float
    k: float
    R_gas: float
    T: float
    c1: float


@dataclasses.dataclass(frozen=True, slots=True)
class ForceLoop:
    """Feedback-linearizing force law gains (eq. 11, corrected).

    Attributes:
        kp: force-loop rate (1/s): the force error decays as exp(-kp t) when the model matches.
        kv: fraction of the piston-motion feed-forward applied (1 = exact cancellation).
    """

    kp: float
    kv: float


@dataclasses.dataclass(frozen=True, slots=True)
class Actuator:
    """How the torque command reaches the joint.

    Attributes:
        mode: ``"torque"`` (ideal torque actuator) or ``"pneumatic"``.
        cylinder, pneumatic, force_loop: present in pneumatic mode, None in torque mode.
    """

    mode: Literal["torque", "pneumatic"]
    cylinder: Cylinder | None = None
    pneumatic: Pneumatic | None = None
    force_loop: ForceLoop | None = None


@dataclasses.dataclass(frozen=True, slots=True)
class Artifact:
    """A validated controller artifact (all arrays read-only float64).

    Attributes:
        format_version: document format version (2).
        jaxacrobot_version: version of the package that wrote it.
        model: read-only mapping of the model parameters the design used (informational).
        set_point: the equilibrium (the controller group's ``x_eq``, ``u_eq``).
        controller: :class:`StateFeedback` or :class:`LinearController`.
        limits: safety limits.
        velocity_filter: rate estimator settings.
        actuator: actuator description.
        sha256: checksum of the document (hex).
    """

    format_version: int
    jaxacrobot_version: str
    model: Mapping[str, Any]
    set_point: SetPoint
    controller: StateFeedback | LinearController
    limits: Limits
    velocity_filter: VelocityFilter
    actuator: Actuator
    sha256: str

    @property
    def dt(self) -> float:
        """Nominal sample period of the controller (s)."""
        return self.controller.dt


# --------------------------------------------------------------------------------------------
# Canonical JSON and checksum
# --------------------------------------------------------------------------------------------


def _plain(obj: Any, path: str) -> Any:
    """Converts numpy scalars/arrays and tuples to JSON types; rejects anything else."""
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise ArtifactError(f"{path or '<root>'}: keys must be strings, got {key!r}")
            out[key] = _plain(value, f"{path}.{key}" if path else key)
        return out
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist(), path)
    if isinstance(obj, (list, tuple)):
        return [_plain(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        return _plain(obj.item(), path)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise ArtifactError(f"{path or '<root>'}: {type(obj).__name__} is not a JSON type")


def canonical_json(doc: Mapping[str, Any]) -> bytes:
    """Canonical UTF-8 JSON of ``doc`` without its ``sha256`` key.

    Sorted keys, compact separators ``(",", ":")``, ASCII only, no NaN/Infinity, floats in
    Python's shortest round-trip form.

    Args:
        doc: the artifact document (JSON types, numpy values are converted).

    Returns:
        The bytes that :func:`checksum` hashes.
    """
    body = {k: v for k, v in _plain(doc, "").items() if k != "sha256"}
    try:
        text = json.dumps(
            body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
        )
    except ValueError as e:  # NaN/inf
        raise ArtifactError(f"<root>: not representable as strict JSON ({e})") from None
    return text.encode("utf-8")


def checksum(doc: Mapping[str, Any]) -> str:
    """Hex SHA-256 of :func:`canonical_json` of ``doc``."""
    return hashlib.sha256(canonical_json(doc)).hexdigest()


# --------------------------------------------------------------------------------------------
# Validation helpers; each takes the key path used in error messages
# --------------------------------------------------------------------------------------------


def _fail(path: str, msg: str) -> ArtifactError:
    return ArtifactError(f"{path}: {msg}")


def _keys(obj: Any, path: str, required: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(obj, Mapping):
        raise _fail(path, f"expected an object, got {type(obj).__name__}")
    for key in required:
        if key not in obj:
            raise _fail(f"{path}.{key}" if path else key, "missing required key")
    for key in obj:
        if key not in required:
            raise _fail(f"{path}.{key}" if path else key, "unknown key")
    return obj


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _num(obj: Mapping[str, Any], key: str, path: str) -> float:
    p = f"{path}.{key}"
    v = obj[key]
    if not _is_number(v):
        raise _fail(p, f"expected a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise _fail(p, f"must be finite, got {v}")
    return v


def _positive(obj: Mapping[str, Any], key: str, path: str) -> float:
    v = _num(obj, key, path)
    if not v > 0:
        raise _fail(f"{path}.{key}", f"must be > 0, got {v}")
    return v


def _nonnegative(obj: Mapping[str, Any], key: str, path: str) -> float:
    v = _num(obj, key, path)
    if not v >= 0:
        raise _fail(f"{path}.{key}", f"must be >= 0, got {v}")
    return v


def _str(obj: Mapping[str, Any], key: str, path: str, choices: tuple[str, ...] | None = None):
    p = f"{path}.{key}" if path else key
    v = obj[key]
    if not isinstance(v, str):
        raise _fail(p, f"expected a string, got {type(v).__name__}")
    if choices is not None and v not in choices:
        raise _fail(p, f"expected one of {list(choices)}, got {v!r}")
    return v


def _shape_of(obj: Any, path: str) -> tuple[int, ...]:
    """Shape of a rectangular nested list of numbers."""
    if _is_number(obj):
        return ()
    if not isinstance(obj, list):
        raise _fail(path, f"expected a number or a nested list of numbers, got {type(obj).__name__}")
    if not obj:
        return (0,)
    inner = [_shape_of(v, path) for v in obj]
    if any(s != inner[0] for s in inner):
        raise _fail(path, "ragged nested list (rows of different lengths)")
    return (len(obj), *inner[0])


def _array(obj: Mapping[str, Any], key: str, path: str, shapes: tuple[tuple[int, ...], ...]):
    p = f"{path}.{key}"
    v = obj[key]
    shape = _shape_of(v, p)
    if shape not in shapes:
        want = " or ".join(str(s) for s in shapes)
        raise _fail(p, f"expected shape {want}, got {shape}")
    a = np.array(v, dtype=np.float64).reshape(shape)
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        raise _fail(p, f"non-finite entry at index {tuple(int(i) for i in bad[0])}")
    return _frozen(a)


def _json_value(v: Any, path: str) -> None:
    """Checks a free-form model value: finite numbers, strings, bools, lists and objects."""
    if isinstance(v, Mapping):
        for key, item in v.items():
            if not isinstance(key, str):
                raise _fail(path, f"keys must be strings, got {key!r}")
            _json_value(item, f"{path}.{key}")
    elif isinstance(v, list):
        for i, item in enumerate(v):
            _json_value(item, f"{path}[{i}]")
    elif isinstance(v, bool) or isinstance(v, str) or v is None:
        pass
    elif isinstance(v, (int, float)):
        if not math.isfinite(v):
            raise _fail(path, f"must be finite, got {v}")
    else:
        raise _fail(path, f"{type(v).__name__} is not a JSON type")


# --------------------------------------------------------------------------------------------
# Discretization check (numpy only)
# --------------------------------------------------------------------------------------------


# Higham (2005), "The scaling and squaring method for the matrix exponential revisited",
# SIAM J. Matrix Anal. Appl. 26(4): degree-13 Pade coefficients and its 1-norm bound theta_13.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with the degree-13 Pade approximant.

    Numpy only, so the runtime needs no scipy; the algorithm of ``scipy.linalg.expm`` for
    matrices of 1-norm above ``theta_13`` (Higham 2005), used here at every norm.

    Args:
        M: (n, n) real matrix.

    Returns:
        (n, n) ``exp(M)``.

    References:
        N. J. Higham, SIAM J. Matrix Anal. Appl. 26(4):1179-1193, 2005.
    """
    M = np.asarray(M, dtype=np.float64)
    n = M.shape[0]
    norm = float(np.max(np.sum(np.abs(M), axis=0))) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm / _THETA13))) if norm > _THETA13 else 0
    X = M / (2.0**s)
    b = _PADE13
    eye = np.eye(n)
    X2 = X @ X
    X4 = X2 @ X2
    X6 = X4 @ X2
    U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2) + b[7] * X6 + b[5] * X4 + b[3] * X2
             + b[1] * eye)
    V = X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2) + b[6] * X6 + b[4] * X4 + b[2] * X2 \
        + b[0] * eye
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


def discretize(A, B, C, D, dt: float, method: str):
    """Discretizes a continuous-time realization (numpy only).

    ``"zoh"``: ``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)``, ``Cd = C``, ``Dd = D``.
    ``"tustin"``: scipy's bilinear form (``cont2discrete(method="bilinear")``), which
    python-control's ``sample_system(method="tustin")`` also produces.

    Args:
        A, B, C, D: (n, n), (n, m), (p, n), (p, m) continuous-time realization.
        dt: sample period (s).
        method: ``"zoh"`` or ``"tustin"``.

    Returns:
        ``(Ad, Bd, Cd, Dd)``.
    """
    A, B, C, D = (np.asarray(m, dtype=np.float64) for m in (A, B, C, D))
    n, m = B.shape
    if method == "zoh":
        M = np.zeros((n + m, n + m))
        M[:n, :n] = A * dt
        M[:n, n:] = B * dt
        E = expm(M)
        return E[:n, :n], E[:n, n:], C.copy(), D.copy()
    if method == "tustin":
        ima = np.eye(n) - 0.5 * dt * A
        Ad = np.linalg.solve(ima, np.eye(n) + 0.5 * dt * A)
        Bd = np.linalg.solve(ima, dt * B)
        Cd = np.linalg.solve(ima.T, C.T).T
        Dd = D + 0.5 * (C @ Bd)
        return Ad, Bd, Cd, Dd
    raise ValueError(f"unknown discretization method {method!r}")


def _freqresp(Ad, Bd, Cd, Dd, thetas) -> np.ndarray:
    """(len(thetas), p, m) discrete frequency response at z = exp(i theta)."""
    n = Ad.shape[0]
    out = []
    for th in thetas:
        z = complex(math.cos(th), math.sin(th))
        out.append(Cd @ np.linalg.solve(z * np.eye(n) - Ad, Bd) + Dd)
    return np.array(out)


def _check_discretization(c: LinearController, path: str) -> None:
    """The stored (Ad, Bd, Cd, Dd) must realize the same transfer function as the stated
    discretization of (A, B, C, D); comparing frequency responses (not matrices) accepts any
    similarity transform of the discrete realization."""
    ref = discretize(c.A, c.B, c.C, c.D, c.dt, c.method)
    with np.errstate(all="ignore"):
        h_ref = _freqresp(*ref, _CHECK_THETAS)
        h = _freqresp(c.Ad, c.Bd, c.Cd, c.Dd, _CHECK_THETAS)
    scale = max(1.0, float(np.max(np.abs(h_ref))))
    err = float(np.max(np.abs(h - h_ref))) / scale
    if not err <= _DISCRETIZATION_RTOL:
        raise _fail(
            path,
            f"(Ad, Bd, Cd, Dd) is not the {c.method} discretization of (A, B, C, D) at "
            f"dt = {c.dt}: relative frequency-response error {err:.3g} > {_DISCRETIZATION_RTOL}",
        )


# --------------------------------------------------------------------------------------------
# Cylinder range check
# --------------------------------------------------------------------------------------------


def _s_offset(cyl: Cylinder) -> float:
    return math.atan(cyl.A / cyl.B) - math.atan(cyl.D / cyl.E)


def _piston_position(cyl: Cylinder, q2: float) -> float:
    s = q2 + _s_offset(cyl)
    return math.sqrt(cyl.C**2 + cyl.F**2 - 2 * cyl.C * cyl.F * math.cos(s)) - cyl.S0


def _check_cylinder_range(cyl: Cylinder, lim: Limits) -> None:
    """Over [q2_min, q2_max] the moment arm J must keep one sign (no zero: F_d = torque / J)
    and the piston must stay within its stroke (chamber volumes positive)."""
    off = _s_offset(cyl)
    s_lo, s_hi = lim.q2_min + off, lim.q2_max + off
    k_lo = math.floor(s_lo / math.pi)
    if s_lo == k_lo * math.pi or math.floor(s_hi / math.pi) != k_lo or math.sin(s_hi) == 0.0:
        raise _fail(
            "actuator.cylinder",
            f"moment arm J(q2) vanishes in [limits.q2_min, limits.q2_max] = [{lim.q2_min}, "
            f"{lim.q2_max}]: s = q2 + a - d spans [{s_lo:.6g}, {s_hi:.6g}] rad, which reaches a "
            "multiple of pi",
        )
    for name, q2 in (("q2_min", lim.q2_min), ("q2_max", lim.q2_max)):
        x = _piston_position(cyl, q2)
        if not -_STROKE_TOL <= x <= cyl.stroke + _STROKE_TOL:
            raise _fail(
                "actuator.cylinder",
                f"piston position x(limits.{name} = {q2}) = {x:.6g} m is outside "
                f"[0, stroke = {cyl.stroke}] (check S0, stroke and the q2 limits)",
            )


# --------------------------------------------------------------------------------------------
# Document -> Artifact
# --------------------------------------------------------------------------------------------


def _parse_limits(doc: Mapping[str, Any]) -> Limits:
    path = "limits"
    d = _keys(doc, path, _LIMIT_KEYS)
    v = {k: _num(d, k, path) for k in _LIMIT_KEYS}
    lim = Limits(**v)
    if not lim.torque_max > 0:
        raise _fail("limits.torque_max", f"must be > 0, got {lim.torque_max}")
    if not 0 < lim.valve_max <= 1:
        raise _fail("limits.valve_max", f"must be in (0, 1], got {lim.valve_max}")
    for lo, hi in (("q1_min", "q1_max"), ("q2_min", "q2_max"), ("p_min", "p_max")):
        if not v[lo] < v[hi]:
            raise _fail(f"limits.{hi}", f"must exceed limits.{lo} = {v[lo]}, got {v[hi]}")
    if not lim.p_min >= 0:
        raise _fail("limits.p_min", f"absolute pressure must be >= 0, got {lim.p_min}")
    if not lim.max_frame_age_s > 0:
        raise _fail("limits.max_frame_age_s", f"must be > 0, got {lim.max_frame_age_s}")
    if not lim.max_step_s > 0:
        raise _fail("limits.max_step_s", f"must be > 0, got {lim.max_step_s}")
    if not abs(lim.valve_safe) <= lim.valve_max:
        raise _fail(
            "limits.valve_safe",
            f"must lie in [-valve_max, valve_max] = [{-lim.valve_max}, {lim.valve_max}], "
            f"got {lim.valve_safe}",
        )
    return lim


def _parse_set_point(d: Mapping[str, Any]) -> SetPoint:
    return SetPoint(x_eq=_array(d, "x_eq", "controller", ((4,),)), u_eq=_num(d, "u_eq", "controller"))


def _parse_controller(doc: Any) -> tuple[StateFeedback | LinearController, SetPoint]:
    path = "controller"
    if not isinstance(doc, Mapping):
        raise _fail(path, f"expected an object, got {type(doc).__name__}")
    if "kind" not in doc:
        raise _fail("controller.kind", "missing required key")
    kind = _str(doc, "kind", path, ("state_feedback", "linear"))
    if kind == "state_feedback":
        d = _keys(doc, path, ("kind", "K", "x_eq", "u_eq", "dt"))
        K = _array(d, "K", path, ((4,),))
        return StateFeedback(K=_frozen(K), dt=_positive(d, "dt", path)), _parse_set_point(d)
    d = _keys(doc, path, ("kind", "A", "B", "C", "D", "x_eq", "u_eq", "discrete"))
    A_shape = _shape_of(d["A"], "controller.A")
    if len(A_shape) != 2 or A_shape[0] != A_shape[1] or A_shape[0] < 1:
        raise _fail("controller.A", f"expected a square matrix (n, n) with n >= 1, got {A_shape}")
    n = A_shape[0]
    shapes = {"A": (n, n), "B": (n, 4), "C": (1, n), "D": (1, 4)}
    mats = {k: _array(d, k, path, (s,)) for k, s in shapes.items()}
    set_point = _parse_set_point(d)
    dpath = "controller.discrete"
    dd = _keys(d["discrete"], dpath, ("method", "dt", "Ad", "Bd", "Cd", "Dd"))
    method = _str(dd, "method", dpath, ("zoh", "tustin"))
    dt = _positive(dd, "dt", dpath)
    dmats = {k + "d": _array(dd, k + "d", dpath, (s,)) for k, s in shapes.items()}
    c = LinearController(method=method, dt=dt, **mats, **dmats)
    _check_discretization(c, dpath)
    return c, set_point


def _parse_actuator(doc: Any) -> Actuator:
    path = "actuator"
    if not isinstance(doc, Mapping):
        raise _fail(path, f"expected an object, got {type(doc).__name__}")
    if "mode" not in doc:
        raise _fail("actuator.mode", "missing required key")
    mode = _str(doc, "mode", path, ("torque", "pneumatic"))
    if mode == "torque":
        _keys(doc, path, ("mode",))
        return Actuator(mode="torque")
    d = _keys(doc, path, ("mode", "cylinder", "pneumatic", "force_loop"))
    cp = "actuator.cylinder"
    c = _keys(d["cylinder"], cp, _CYLINDER_KEYS)
    cyl = Cylinder(
        A=_nonnegative(c, "A", cp),
        B=_positive(c, "B", cp),
        C=_positive(c, "C", cp),
        D=_nonnegative(c, "D", cp),
        E=_positive(c, "E", cp),
        F=_positive(c, "F", cp),
        S0=_positive(c, "S0", cp),
        stroke=_positive(c, "stroke", cp),
    )
    pp = "actuator.pneumatic"
    p = _keys(d["pneumatic"], pp, _PNEUMATIC_KEYS)
    pn = Pneumatic(
        A1=_positive(p, "A1", pp),
        A2=_positive(p, "A2", pp),
        A0=_nonnegative(p, "A0", pp),
        V10=_positive(p, "V10", pp),
        V20=_positive(p, "V20", pp),
        P0=_positive(p, "P0", pp),
        Ps=_positive(p, "Ps", pp),
        k=_num(p, "k", pp),
        R_gas=_positive(p, "R_gas", pp),
        T=_positive(p, "T", pp),
        c1=_positive(p, "c1", pp),
    )
    if not pn.Ps > pn.P0:
        raise _fail("actuator.pneumatic.Ps", f"supply must exceed P0 = {pn.P0}, got {pn.Ps}")
    if not pn.k > 1:
        raise _fail("actuator.pneumatic.k", f"ratio of specific heats must be > 1, got {pn.k}")
    fp = "actuator.force_loop"
    f = _keys(d["force_loop"], fp, ("kp", "kv"))
    fl = ForceLoop(kp=_nonnegative(f, "kp", fp), kv=_nonnegative(f, "kv", fp))
    return Actuator(mode="pneumatic", cylinder=cyl, pneumatic=pn, force_loop=fl)


def from_document(doc: Mapping[str, Any], *, verify_checksum: bool = True) -> Artifact:
    """Validates an artifact document and returns the parsed :class:`Artifact`.

    Args:
        doc: the decoded JSON object.
        verify_checksum: check ``sha256`` against the contents (turn off only to validate a
            document before its checksum exists, as :func:`write_artifact` does).

    Returns:
        The artifact.

    Raises:
        ArtifactError: the first problem found, its message prefixed by the key path.
    """
    if not isinstance(doc, Mapping):
        raise _fail("<root>", f"expected a JSON object, got {type(doc).__name__}")
    # Identify the format before anything else so a foreign file fails with a clear message.
    for key in ("format", "format_version"):
        if key not in doc:
            raise _fail(key, "missing required key")
    if doc["format"] != FORMAT:
        raise _fail("format", f"expected {FORMAT!r}, got {doc['format']!r}")
    version = doc["format_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        raise _fail(
            "format_version",
            f"unsupported version {version!r} (this runtime reads {FORMAT_VERSION}; re-export the design "
            "with `jaxacrobot export`)",
        )
    required = _TOP_KEYS if verify_checksum else tuple(k for k in _TOP_KEYS if k != "sha256")
    for key in required:
        if key not in doc:
            raise _fail(key, "missing required key")
    for key in doc:
        if key not in _TOP_KEYS:
            raise _fail(key, "unknown key")

    jv = _str(doc, "jaxacrobot_version", "")
    model = doc["model"]
    if not isinstance(model, Mapping):
        raise _fail("model", f"expected an object, got {type(model).__name__}")
    _json_value(model, "model")

    limits = _parse_limits(doc["limits"])

    controller, set_point = _parse_controller(doc["controller"])
    if not abs(set_point.u_eq) <= limits.torque_max:
        raise _fail(
            "controller.u_eq",
            f"|u_eq| = {abs(set_point.u_eq)} exceeds limits.torque_max = {limits.torque_max}",
        )
    q1e, q2e = float(set_point.x_eq[0]), float(set_point.x_eq[1])
    if not limits.q1_min <= q1e <= limits.q1_max:
        raise _fail("controller.x_eq", f"q1 = {q1e} outside [limits.q1_min, limits.q1_max]")
    if not limits.q2_min <= q2e <= limits.q2_max:
        raise _fail("controller.x_eq", f"q2 = {q2e} outside [limits.q2_min, limits.q2_max]")

    if not limits.max_frame_age_s > controller.dt:
        raise _fail(
            "limits.max_frame_age_s",
            f"must exceed the controller period dt = {controller.dt}, got {limits.max_frame_age_s}",
        )

    vf = _keys(doc["velocity_filter"], "velocity_filter", ("cutoff_hz",))
    velocity_filter = VelocityFilter(cutoff_hz=_positive(vf, "cutoff_hz", "velocity_filter"))

    actuator = _parse_actuator(doc["actuator"])
    if actuator.cylinder is not None:
        _check_cylinder_range(actuator.cylinder, limits)

    digest = checksum(doc)
    if verify_checksum:
        stored = doc["sha256"]
        if not isinstance(stored, str):
            raise _fail("sha256", f"expected a hex string, got {type(stored).__name__}")
        if stored != digest:
            raise _fail(
                "sha256",
                f"checksum mismatch: the document says {stored!r} but its contents hash to "
                f"{digest!r} (edited or corrupted)",
            )

    return Artifact(
        format_version=FORMAT_VERSION,
        jaxacrobot_version=jv,
        model=types.MappingProxyType(json.loads(json.dumps(_plain(model, "model")))),
        set_point=set_point,
        controller=controller,
        limits=limits,
        velocity_filter=velocity_filter,
        actuator=actuator,
        sha256=digest,
    )


def _reject_constant(name: str):
    raise ArtifactError(f"<root>: non-standard JSON constant {name} (NaN/Infinity not allowed)")


def loads_artifact(text: str | bytes) -> Artifact:
    """Parses and validates an artifact from JSON text (see :func:`load_artifact`)."""
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise ArtifactError(f"<root>: invalid JSON ({e})") from None
    return from_document(doc)


def load_artifact(path: str | os.PathLike) -> Artifact:
    """Reads and validates a controller artifact.

    Args:
        path: the JSON file written by :func:`write_artifact`.

    Returns:
        The validated :class:`Artifact`.

    Raises:
        ArtifactError: malformed file; the message names the key path at fault.
        OSError: the file cannot be read.
    """
    with open(path, "rb") as f:
        data = f.read()
    return loads_artifact(data)


def write_artifact(doc: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Validates ``doc``, adds its checksum and writes it atomically (temp file + rename).

    Numpy arrays and scalars in ``doc`` are written as JSON lists and numbers; any ``sha256``
    key in ``doc`` is replaced.

    Args:
        doc: the artifact document without (or with a stale) ``sha256``.
        path: destination file; its directory must exist.

    Returns:
        The hex SHA-256 stored in the file.

    Raises:
        ArtifactError: ``doc`` is not a valid artifact (nothing is written).
    """
    body = {k: v for k, v in _plain(doc, "").items() if k != "sha256"}
    from_document(body, verify_checksum=False)
    digest = checksum(body)
    out = dict(body, sha256=digest)
    text = json.dumps(out, sort_keys=True, indent=1, allow_nan=False) + "\n"
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".artifact-", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return digest
