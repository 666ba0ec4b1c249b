"""JAX designs -> runtime artifacts (``docs/runtime.md``, format version 2): ``jaxacrobot export``.

:func:`export_artifact` turns robot parameters (with their pneumatic actuator) and a 4-state
controller -- a :class:`~jaxacrobot.control.controllers.StateFeedback` or a
:class:`~jaxacrobot.control.controllers.LinearController` -- into the runtime's versioned
artifact document, whose ``controller`` group is the controller's one JSON form
(:func:`~jaxacrobot.control.controllers.to_dict`) plus the sample period;
:func:`~jaxacrobot.runtime.write_artifact` validates it, adds the checksum and writes it.

Default limits (SI units; every one can be overridden with ``limits={...}``):

* ``torque_max``: 90 % of the smallest torque the cylinder can hold over the actuator's q2 range,
  ``min |J(q2)| (Ps - P0) min(A1, A2)`` (pneumatic), or ``max(2 |u_eq|, 1)`` N m (torque mode);
  never below ``|u_eq|``.
* ``valve_max``, ``q2_min``, ``q2_max``: the actuator's (``runtime_groups()["limits"]``) in
  pneumatic mode; ``q2 = q2* +- 1 rad`` in torque mode.
* ``q1_min``, ``q1_max``: ``q1* -+ 0.7 rad`` (40 deg), clipped to ``[0.02, pi - 0.02]``
  (link 1 on the ground on either side).
* ``p_min = P0 / 2``, ``p_max = 1.5 Ps`` (a chamber compressed by the piston can exceed ``Ps``).
* ``max_frame_age_s = 20 dt``, ``max_step_s = 2 ms`` (generous: a shared host preempts),
  ``valve_safe = 0`` (valve centred: the cylinder holds its air).
* ``velocity_filter.cutoff_hz = 50`` (``velocity_cutoff_hz=``).

A dynamic controller is discretized with python-control's ``sample_system`` (``"zoh"`` or
``"tustin"``, no prewarping), the same realization the runtime's loader checks against.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from jaxacrobot import __version__
from jaxacrobot.control.controllers import LinearController, StateFeedback, from_dict, to_dict
from jaxacrobot.drivers.roa import RoaSpec, setup
from jaxacrobot.drivers.tune import RESULT_FORMAT as TUNE_RESULT_FORMAT
from jaxacrobot.drivers.tune import RESULT_VERSION as TUNE_RESULT_VERSION
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.equilibria import equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.runtime import from_document
from jaxacrobot.runtime.artifact import FORMAT, FORMAT_VERSION
from jaxacrobot.spec import ConfigError, dump, load

__all__ = ["export_artifact", "discretize_controller", "default_limits", "export_from_spec", "export_from_result"]


def discretize_controller(A, B, C, D, dt: float, method: str = "zoh"):
    """``control.sample_system`` of ``(A, B, C, D)``; returns numpy ``(Ad, Bd, Cd, Dd)``."""
    if method not in ("zoh", "tustin"):
        raise ValueError(f"method: expected 'zoh' or 'tustin', got {method!r}")
    import control  # python-control and scipy.signal load only when a controller is discretized

    sysc = control.ss(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float), np.asarray(D, float))
    sysd = control.sample_system(sysc, dt, method=method)
    return (np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.D))


def _min_moment_arm(act) -> float:
    q2 = np.linspace(float(act.linkage.q2_min), float(act.linkage.q2_max), 201)
    return float(np.min(np.abs(np.asarray(pn.moment_arm(act, q2)))))


def default_limits(p: AcrobotParams, x_eq, u_eq: float, dt: float, mode: str) -> dict[str, float]:
    """The default ``limits`` group (see the module docstring)."""
    q1 = float(x_eq[0])
    q2 = float(x_eq[1])
    lim = {
        "q1_min": max(0.02, q1 - 0.7),
        "q1_max": min(math.pi - 0.02, q1 + 0.7),
        "max_frame_age_s": 20.0 * dt,
        "max_step_s": 2e-3,
        "valve_safe": 0.0,
        "valve_max": 1.0,
        "p_min": 5e4,
        "p_max": 9e5,
    }
    if mode == "pneumatic":
        act = p.actuator
        lim.update(act.runtime_groups()["limits"])
        ch = act.chambers
        cap = _min_moment_arm(act) * (ch.Ps - ch.P0) * min(ch.A1, ch.A2)
        lim["torque_max"] = max(0.9 * cap, abs(u_eq) * 1.05)
        lim["p_min"] = 0.5 * ch.P0
        lim["p_max"] = 1.5 * ch.Ps
    else:
        lim["q2_min"], lim["q2_max"] = q2 - 1.0, q2 + 1.0
        lim["torque_max"] = max(2.0 * abs(u_eq), 1.0)
    return {k: float(v) for k, v in lim.items()}


def export_artifact(
    p: AcrobotParams,
    controller,
    *,
    dt: float,
    method: Literal["zoh", "tustin"] = "zoh",
    limits: dict[str, float] | None = None,
    mode: Literal["pneumatic", "torque"] = "pneumatic",
    velocity_cutoff_hz: float = 50.0,
    model_info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The runtime artifact document of a design (without ``sha256``; validated).

    Args:
        p: the model; ``p.actuator`` required for ``mode="pneumatic"``.
        controller: a 4-state ``StateFeedback`` or ``LinearController`` (its ``x_eq`` and
            ``u_eq`` are the set point). A 5-state (lag) design is refused: the runtime
            measures ``[q1, q2, q1dot, q2dot]`` only.
        dt: controller sample period (s).
        method: discretization of a dynamic controller, ``"zoh"`` or ``"tustin"``.
        limits: overrides of :func:`default_limits` (keys of the artifact's ``limits``).
        mode: ``"pneumatic"`` (valve commands through the force loop) or ``"torque"``.
        velocity_cutoff_hz: the runtime's rate-estimate low-pass corner (Hz).
        model_info: extra informational entries for the ``model`` group.

    Returns:
        A JSON-ready dict; :func:`~jaxacrobot.runtime.write_artifact` writes it.

    Raises:
        ValueError: wrong controller size, unknown mode/method/limit key, or a document the
            runtime's loader rejects (its message names the key path).
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
    if mode not in ("pneumatic", "torque"):
        raise ValueError(f"mode: expected 'pneumatic' or 'torque', got {mode!r}")
    if method not in ("zoh", "tustin"):
        raise ValueError(f"method: expected 'zoh' or 'tustin', got {method!r}")
    if not isinstance(controller, (StateFeedback, LinearController)):
        raise ValueError(f"controller: expected StateFeedback or LinearController, got {type(controller).__name__}")
    x_eq = np.asarray(controller.x_eq, dtype=float).ravel()
    if x_eq.shape != (4,):
        raise ValueError(
            f"controller: the runtime measures 4 states [q1, q2, q1dot, q2dot]; this design has "
            f"{x_eq.shape[0]} (export a 4-state design)")
    u_eq = float(controller.u_eq)
    ctrl = {**to_dict(controller), "dt": float(dt)}
    if isinstance(controller, LinearController):
        Ad, Bd, Cd, Dd = discretize_controller(*(np.asarray(m, float) for m in
                                                 (controller.A, controller.B, controller.C, controller.D)), dt, method)
        ctrl["discrete"] = {"method": method, "dt": float(dt), "Ad": Ad.tolist(), "Bd": Bd.tolist(),
                            "Cd": Cd.tolist(), "Dd": Dd.tolist()}
        del ctrl["dt"]
    if mode == "pneumatic":
        if p.actuator is None:
            raise ValueError("mode 'pneumatic' needs p.actuator (a PneumaticActuator)")
        g = p.actuator.runtime_groups()
        act: dict[str, Any] = {"mode": "pneumatic", "cylinder": g["cylinder"], "pneumatic": g["pneumatic"],
                               "force_loop": g["force_loop"]}
    else:
        act = {"mode": "torque"}
    lim = default_limits(p, x_eq, u_eq, dt, mode)
    for key, value in (limits or {}).items():
        if key not in lim:
            raise ValueError(f"limits.{key}: unknown limit (known: {', '.join(sorted(lim))})")
        lim[key] = float(value)
    model = {**dump(p), **(model_info or {})}
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxacrobot_version": __version__,
        "model": model,
        "controller": ctrl,
        "limits": lim,
        "velocity_filter": {"cutoff_hz": float(velocity_cutoff_hz)},
        "actuator": act,
    }
    try:
        from_document(doc, verify_checksum=False)
    except Exception as err:
        raise ValueError(str(err)) from None
    return doc


def export_from_spec(spec: RoaSpec, *, dt: float = 1e-3, method: str = "zoh",
                     limits: dict[str, float] | None = None) -> dict[str, Any]:
    """The artifact of an ROA experiment (the robot, a 4-state controller).

    ``plant.fidelity = "pneumatic"`` exports pneumatic mode (valve commands), anything else
    torque mode.
    """
    controller = setup(spec).controller
    mode = "pneumatic" if spec.plant.fidelity == "pneumatic" else "torque"
    info = {"name": spec.name, "setpoint_q1_deg": spec.setpoint.q1_deg, "fidelity": spec.plant.fidelity}
    return export_artifact(spec.model, controller, dt=dt, method=method, limits=limits, mode=mode,
                           model_info={k: v for k, v in info.items() if v is not None})


def _model_of(doc: dict) -> AcrobotParams:
    if not isinstance(doc.get("model"), dict):
        raise ValueError("model: the result has no model parameters")
    try:
        return load(AcrobotParams, doc["model"], "model")
    except ConfigError as err:
        raise ValueError(str(err)) from None


def export_from_result(doc: dict, *, set_point_deg: float | None = None, reduced: bool = False,
                       mode: str | None = None, dt: float = 1e-3, method: str = "zoh",
                       limits: dict[str, float] | None = None) -> dict[str, Any]:
    """The artifact of a ``jaxacrobot synth`` ``controller.json`` or a ``jaxacrobot tune`` ``result.json``.

    Args:
        doc: the parsed document.
        set_point_deg: synth results: the set point to place the controller at (deg); may be
            omitted when the result lists one set point. Tune results carry their own.
        reduced: synth results: export the balanced truncation instead of the full controller.
        mode: ``"pneumatic"`` or ``"torque"``; default pneumatic when the model has an actuator.

    Raises:
        ValueError: an unknown document, a missing or out-of-range set point, or anything
            :func:`export_artifact` rejects (the message names it).
    """
    if not isinstance(doc, dict):
        raise ValueError("source: expected a JSON object")
    if doc.get("format") == "jaxacrobot.hinf_controller":
        if doc.get("version") != 2:
            raise ValueError(f"source: a synth result of version {doc.get('version')!r}; this version reads 2 "
                             "(run jaxacrobot synth again)")
        p = _model_of(doc)
        listed = [sp["q1_deg"] for sp in doc.get("set_points", [])]
        if set_point_deg is None:
            if len(listed) != 1:
                raise ValueError(f"--set-point: the synth result lists set points {listed} deg; choose one")
            set_point_deg = listed[0]
        lo, hi = doc["design"]["q1_range_deg"]
        if not lo <= set_point_deg <= hi:
            raise ValueError(f"--set-point: {set_point_deg:g} deg is outside the design range [{lo:g}, {hi:g}] deg")
        if reduced and doc.get("reduced") is None:
            raise ValueError("--reduced: the synth result has no reduced controller")
        placed = from_dict(doc["reduced"]["controller"] if reduced else doc["controller"])
        x4, tau = equilibrium(p, math.radians(set_point_deg))
        controller = LinearController(placed.A, placed.B, placed.C, placed.D, x4, tau)
        info = {"source": "synth", "name": doc.get("name", ""), "setpoint_q1_deg": set_point_deg,
                "order": int(controller.state_size), "gamma": doc.get("gamma")}
    elif doc.get("format") == TUNE_RESULT_FORMAT or "count_after" in doc:
        if doc.get("version") != TUNE_RESULT_VERSION:
            raise ValueError(f"source: a tune result of version {doc.get('version', 1)!r}; this version reads "
                             f"{TUNE_RESULT_VERSION} (run jaxacrobot tune again)")
        if reduced:
            raise ValueError("--reduced: applies to synth results only")
        p = _model_of(doc)
        controller = from_dict(doc["controller"])
        info = {"source": "tune", "name": doc.get("name", "")}
    else:
        raise ValueError("source: not a jaxacrobot synth controller.json or tune result.json")
    if mode is None:
        mode = "pneumatic" if p.actuator is not None else "torque"
    return export_artifact(p, controller, dt=dt, method=method, limits=limits, mode=mode,
                           model_info={k: v for k, v in info.items() if v is not None})
