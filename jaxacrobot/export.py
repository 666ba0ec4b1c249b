"""JAX designs -> runtime artifacts (``docs/runtime.md``, format version 1).

:func:`export_artifact` turns robot parameters (with their :class:`PneumaticActuator`) and a
4-state controller -- a :class:`~jaxacrobot.control.controllers.StateFeedback` (e.g. from
:func:`~jaxacrobot.model.robot.robot_lqr` with ``fidelity="ideal"``) or a
:class:`~jaxacrobot.control.controllers.LinearController` -- into the runtime's versioned
artifact document; :func:`write_artifact` (re-exported from the runtime) validates it, adds the
checksum and writes it.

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

from jaxacrobot.runtime import write_artifact
from jaxacrobot.runtime.artifact import FORMAT, FORMAT_VERSION

__all__ = ["export_artifact", "discretize_controller", "default_limits", "write_artifact"]


def _version() -> str:
    try:
        from jaxacrobot import __version__

        return str(__version__)
    except Exception:  # pragma: no cover
        return "0.0.0"


def discretize_controller(A, B, C, D, dt: float, method: str = "zoh"):
    """``control.sample_system`` of ``(A, B, C, D)``; returns numpy ``(Ad, Bd, Cd, Dd)``."""
    import control

    if method not in ("zoh", "tustin"):
        raise ValueError(f"method: expected 'zoh' or 'tustin', got {method!r}")
    sysc = control.ss(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float),
                      np.asarray(D, float))
    sysd = control.sample_system(sysc, dt, method=method)
    return (np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.D))


def _min_moment_arm(act) -> float:
    from jaxacrobot.model import pneumatic as pn

    q2 = np.linspace(float(act.q2_min), float(act.q2_max), 201)
    return float(np.min(np.abs(np.asarray(pn.moment_arm(act, q2)))))


def default_limits(p, x_eq, u_eq: float, dt: float, mode: str) -> dict[str, float]:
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
        g = act.runtime_groups()
        lim.update(g["limits"])
        cap = _min_moment_arm(act) * (act.Ps - act.P0) * min(act.A1, act.A2)
        lim["torque_max"] = max(0.9 * cap, abs(u_eq) * 1.05)
        lim["p_min"] = 0.5 * act.P0
        lim["p_max"] = 1.5 * act.Ps
    else:
        lim["q2_min"], lim["q2_max"] = q2 - 1.0, q2 + 1.0
        lim["torque_max"] = max(2.0 * abs(u_eq), 1.0)
    return {k: float(v) for k, v in lim.items()}


def export_artifact(
    p,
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
        p: :class:`~jaxacrobot.model.params.AcrobotParams`; ``p.actuator`` required for
            ``mode="pneumatic"``.
        controller: a 4-state ``StateFeedback`` or ``LinearController`` (its ``x_eq`` and
            ``u_eq`` become the set point). A 5-state (lag) design is refused: the runtime
            measures ``[q1, q2, q1dot, q2dot]`` only.
        dt: controller sample period (s).
        method: discretization of a dynamic controller, ``"zoh"`` or ``"tustin"``.
        limits: overrides of :func:`default_limits` (keys of the artifact's ``limits``).
        mode: ``"pneumatic"`` (valve commands through the force loop) or ``"torque"``.
        velocity_cutoff_hz: the runtime's rate-estimate low-pass corner (Hz).
        model_info: extra informational entries for the ``model`` group.

    Returns:
        A JSON-ready dict; :func:`write_artifact` writes it.

    Raises:
        ValueError: wrong controller size, unknown mode/method/limit key, or a document the
            runtime's loader rejects (its message names the key path).
    """
    from jaxacrobot.control.controllers import LinearController, StateFeedback
    from jaxacrobot.runtime import from_document

    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
    if mode not in ("pneumatic", "torque"):
        raise ValueError(f"mode: expected 'pneumatic' or 'torque', got {mode!r}")
    if method not in ("zoh", "tustin"):
        raise ValueError(f"method: expected 'zoh' or 'tustin', got {method!r}")
    x_eq = np.asarray(controller.x_eq, dtype=float).ravel()
    u_eq = float(controller.u_eq)
    if x_eq.shape != (4,):
        raise ValueError(
            f"controller: the runtime measures 4 states [q1, q2, q1dot, q2dot]; this design has "
            f"{x_eq.shape[0]} (export a 4-state design, e.g. robot_lqr(..., 'ideal'))")
    if isinstance(controller, StateFeedback):
        ctrl: dict[str, Any] = {"kind": "state_feedback",
                                "K": [np.asarray(controller.K, float).ravel().tolist()],
                                "dt": float(dt)}
    elif isinstance(controller, LinearController):
        A, B, C, D = (np.asarray(m, float) for m in
                      (controller.A, controller.B, controller.C, controller.D))
        Ad, Bd, Cd, Dd = discretize_controller(A, B, C, D, dt, method)
        ctrl = {"kind": "linear", "A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
                "D": D.tolist(),
                "discrete": {"method": method, "dt": float(dt), "Ad": Ad.tolist(),
                             "Bd": Bd.tolist(), "Cd": Cd.tolist(), "Dd": Dd.tolist()}}
    else:
        raise ValueError(f"controller: expected StateFeedback or LinearController, got "
                         f"{type(controller).__name__}")
    if mode == "pneumatic":
        if p.actuator is None:
            raise ValueError("mode 'pneumatic' needs p.actuator (a PneumaticActuator)")
        g = p.actuator.runtime_groups()
        act: dict[str, Any] = {"mode": "pneumatic", "cylinder": g["cylinder"],
                               "pneumatic": g["pneumatic"], "force_loop": g["force_loop"]}
    else:
        act = {"mode": "torque"}
    lim = default_limits(p, x_eq, u_eq, dt, mode)
    for key, value in (limits or {}).items():
        if key not in lim:
            raise ValueError(f"limits.{key}: unknown limit (known: {', '.join(sorted(lim))})")
        lim[key] = float(value)
    model = {k: float(v) for k, v in p.to_dict().items()}
    if p.actuator is not None:
        model["actuator"] = p.actuator.to_dict()
    model.update(model_info or {})
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxacrobot_version": _version(),
        "model": model,
        "set_point": {"x_eq": x_eq.tolist(), "u_eq": u_eq},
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


def export_from_config(cfg, *, dt: float = 1e-3, method: str = "zoh",
                       limits: dict[str, float] | None = None) -> dict[str, Any]:
    """The artifact of an ROA-style config (robot preset, 4-state controller).

    ``plant.fidelity = "pneumatic"`` exports pneumatic mode (valve commands), anything else
    torque mode.
    """
    from jaxacrobot.roa.experiment import build_controller

    p = cfg.model.build()
    controller = build_controller(cfg, p)
    mode = "pneumatic" if cfg.plant.fidelity == "pneumatic" else "torque"
    info = {"preset": cfg.model.preset, "name": cfg.name,
            "setpoint_q1_deg": cfg.setpoint.q1_deg, "fidelity": cfg.plant.fidelity}
    return export_artifact(p, controller, dt=dt, method=method, limits=limits, mode=mode,
                           model_info={k: v for k, v in info.items() if v is not None})


def _params_from_document(model: dict, actuator: dict | None):
    """AcrobotParams of a result document's ``model`` (and ``actuator``) group."""
    from jaxacrobot.model.params import AcrobotParams
    from jaxacrobot.model.pneumatic import PneumaticActuator
    from jaxacrobot.model.robot import robot_actuator

    if not isinstance(model, dict):
        raise ValueError("model: the result has no model parameters")
    fields = {k: v for k, v in model.items() if k != "preset"}
    if actuator is not None:
        act = PneumaticActuator(**actuator)
    else:  # tune results carry the preset's actuator implicitly
        act = robot_actuator() if model.get("preset") == "robot" else None
    try:
        return AcrobotParams(**fields, actuator=act)
    except TypeError as err:
        raise ValueError(f"model: not AcrobotParams fields ({err})") from None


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
    from jaxacrobot.control.controllers import LinearController, StateFeedback
    from jaxacrobot.model.equilibria import equilibrium

    if not isinstance(doc, dict):
        raise ValueError("source: expected a JSON object")
    if doc.get("format") == "jaxacrobot.hinf_controller":
        p = _params_from_document(doc.get("model"), doc.get("actuator"))
        listed = [sp["q1_deg"] for sp in doc.get("set_points", [])]
        if set_point_deg is None:
            if len(listed) != 1:
                raise ValueError(f"--set-point: the synth result lists set points {listed} deg; choose one")
            set_point_deg = listed[0]
        lo, hi = doc["uncertainty"]["q1_range_deg"]
        if not lo <= set_point_deg <= hi:
            raise ValueError(f"--set-point: {set_point_deg:g} deg is outside the design range [{lo:g}, {hi:g}] deg")
        K = doc["reduced"] if reduced else doc["controller"]
        if K is None:
            raise ValueError("--reduced: the synth result has no reduced controller")
        x4, tau = equilibrium(p, math.radians(set_point_deg))
        controller = LinearController(np.array(K["Ak"]), np.array(K["Bk"]), np.array(K["Ck"]), np.array(K["Dk"]),
                                      x4, tau)
        info = {"source": "synth", "name": doc.get("name", ""), "setpoint_q1_deg": set_point_deg,
                "order": int(K["order"]), "gamma": doc.get("gamma")}
    elif isinstance(doc.get("controller"), dict) and "model" in doc and "count_after" in doc:
        if reduced:
            raise ValueError("--reduced: applies to synth results only")
        p = _params_from_document(doc["model"], doc.get("actuator"))
        c = doc["controller"]
        x_eq, u_eq = np.array(c["x_eq"], dtype=float), float(c["u_eq"])
        if c.get("kind") == "state_feedback":
            controller = StateFeedback(np.array(c["K"], dtype=float), x_eq, u_eq)
        elif c.get("kind") == "linear":
            controller = LinearController(np.array(c["A"]), np.array(c["B"]), np.array(c["C"]), np.array(c["D"]),
                                          x_eq, u_eq)
        else:
            raise ValueError(f"controller.kind: expected state_feedback or linear, got {c.get('kind')!r}")
        info = {"source": "tune", "name": doc.get("name", "")}
    else:
        raise ValueError("source: not a jaxacrobot synth controller.json or tune result.json")
    if mode is None:
        mode = "pneumatic" if p.actuator is not None else "torque"
    return export_artifact(p, controller, dt=dt, method=method, limits=limits, mode=mode,
                           model_info={k: v for k, v in info.items() if v is not None})
