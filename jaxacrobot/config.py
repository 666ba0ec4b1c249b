"""Experiment configs: TOML -> frozen dataclasses, and back.

Unknown keys, wrong types, a gain of the wrong length and non-positive steps or
horizons are errors (:class:`ConfigError`, a ``ValueError``) whose message
starts with the offending key, e.g. ``controller.K: expected 4 numbers, got 3``.

Schema of an ROA experiment (every section but ``[model]`` and
``[controller]`` is optional)::

    name = "fig3_wheel_r0.625"        # optional label
    [model]            # preset = "spong" | "wheeled" | "robot"; any AcrobotParams field may
    preset = "wheeled" # follow; the robot also takes kp (force-loop rate, 1/s)
    r = 0.625
    [setpoint]         # link-1 set point (deg); default upright (90) for spong/wheeled,
    q1_deg = 90.0      # required for the robot (its balance point from model.equilibrium)
    [plant]            # fidelity = "ideal" (4 states) | "lag" (5) | "pneumatic" (6); robot only
    fidelity = "ideal" # for lag/pneumatic
    mass_scale = 1.0   # model error: the simulated plant's m1, m2 are this times the design
    inertia_scale = 1.0  # model's (I1, I2 likewise); controllers are designed on the model
    [controller]       # kind = "state_feedback" (K = [...]) or "lqr" (Q = [diag...] or [[...]], R = ...)
                       # or "robot_lqr" (states = 4 | 5; Q, R optional: the paper's for 5 states)
                       # or "hinf" (robot only; every key optional, defaults of HinfSpec):
                       #   q1_range_deg = [30, 60], points = 7 (uncertainty model), margin = 0.01,
                       #   order = 0 (0 = full, else balanced truncation to this order),
                       #   fc1, fc2, fh, fn (weight cutoffs, Hz), g1, g2, gh, gn (gains),
                       #   order1, order2, order_h, order_n (filter orders)
    kind = "state_feedback"
    K = [196.9, 147.8, 119.4, 70.4]
    [grid]             # [start, stop, step] in degrees, offsets from the set point, stop inclusive
    q1_deg = [-180, 180, 10]
    q2_deg = [-180, 180, 10]
    [criteria]
    horizon_s = 20.0
    tolerance_deg = 5.0
    limit_deg = 720.0
    reference = "set_point"  # or "rest": measure against where the closed loop rests (with a
                             # model error the set point is no equilibrium; see run_roa)
    [sim]
    dt = 0.0005        # RK4 step (s)
    devices = 0        # 0 = all devices
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "ModelConfig", "ControllerConfig", "HinfSpec", "SetpointConfig", "PlantConfig", "GridConfig",
           "CriteriaConfig",
           "SimConfig", "RoaConfig", "load_roa_config", "parse_roa_config", "to_toml", "DEFAULT_DT"]

# Chosen so that every paper map equals, cell for cell, the map at a quarter of
# the step (tests/test_roa.py proves it; README "Step size").
DEFAULT_DT = 0.0005


class ConfigError(ValueError):
    """A bad experiment config; the message starts with the offending key."""


_PRESETS = ("spong", "wheeled", "robot")
_FIDELITIES = ("ideal", "lag", "pneumatic")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    preset: str
    overrides: tuple[tuple[str, float], ...] = ()

    def build(self):
        from jaxacrobot import model

        kw = dict(self.overrides)
        try:
            if self.preset == "spong":
                return model.spong(**kw)
            if self.preset == "robot":
                return model.robot(**kw)
            if "r" not in kw:
                raise ConfigError("model.r: the wheeled preset needs a radius r (m)")
            r = kw.pop("r")
            return model.wheeled(r, **kw)
        except ConfigError:
            raise
        except ValueError as err:  # AcrobotParams.<field>: ...
            msg = str(err).replace("AcrobotParams.", "model.")
            raise ConfigError(msg) from None


@dataclasses.dataclass(frozen=True)
class HinfSpec:
    """The H-infinity design of ``[controller] kind = "hinf"`` (docs/hinf.md).

    One controller for the whole set-point range: the uncertainty model spans the
    linearizations at ``points`` equally spaced set points in ``q1_range_deg``; the
    weights are :class:`jaxacrobot.control.weights.Weights` (cutoffs in Hz); the
    controller is synthesized at ``(1 + margin) gamma_opt`` and, when ``order > 0``,
    reduced to that order by balanced truncation.
    """

    q1_range_deg: tuple[float, float] = (30.0, 60.0)
    points: int = 7
    margin: float = 0.01
    order: int = 0  # 0: the full controller
    fc1: float = 1.0
    fc2: float = 1.0
    fh: float = 2.0
    fn: float = 10.0
    g1: float = 1.0
    g2: float = 1.0
    gh: float = 1.0
    gn: float = 1.0
    order1: int = 2
    order2: int = 2
    order_h: int = 3
    order_n: int = 2

    def weights(self):
        from jaxacrobot.control.weights import Weights

        return Weights(**{f: getattr(self, f) for f in _WEIGHT_FIELDS})


_WEIGHT_FIELDS = ("fc1", "fc2", "fh", "fn", "g1", "g2", "gh", "gn", "order1", "order2", "order_h", "order_n")


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    kind: str
    K: tuple[float, ...] | None = None
    Q: tuple[tuple[float, ...], ...] | None = None
    R: float | None = None
    states: int = 4
    hinf: HinfSpec | None = None


@dataclasses.dataclass(frozen=True)
class SetpointConfig:
    q1_deg: float | None = None  # None: upright (spong/wheeled)


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    fidelity: str = "ideal"
    mass_scale: float = 1.0
    inertia_scale: float = 1.0

    def perturb(self, p):
        """The simulated plant: ``p`` with m1, m2 and I1, I2 scaled (model error)."""
        if self.mass_scale == 1.0 and self.inertia_scale == 1.0:
            return p
        return dataclasses.replace(p, m1=p.m1 * self.mass_scale, m2=p.m2 * self.mass_scale,
                                   I1=p.I1 * self.inertia_scale, I2=p.I2 * self.inertia_scale)


@dataclasses.dataclass(frozen=True)
class GridConfig:
    q1_deg: tuple[float, float, float] = (-180.0, 180.0, 10.0)
    q2_deg: tuple[float, float, float] = (-180.0, 180.0, 10.0)


@dataclasses.dataclass(frozen=True)
class CriteriaConfig:
    horizon_s: float = 20.0
    tolerance_deg: float = 5.0
    limit_deg: float = 720.0
    reference: str = "set_point"  # or "rest": the closed loop's rest point (model errors)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    dt: float = DEFAULT_DT
    devices: int = 0


@dataclasses.dataclass(frozen=True)
class RoaConfig:
    model: ModelConfig
    controller: ControllerConfig
    setpoint: SetpointConfig = SetpointConfig()
    plant: PlantConfig = PlantConfig()
    grid: GridConfig = GridConfig()
    criteria: CriteriaConfig = CriteriaConfig()
    sim: SimConfig = SimConfig()
    name: str = ""


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{key}: must be finite, got {v!r}")
    return float(v)


def _positive(key: str, v: Any) -> float:
    x = _number(key, v)
    if x <= 0:
        raise ConfigError(f"{key}: must be > 0, got {v!r}")
    return x


def _numbers(key: str, v: Any, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(v, list):
        raise ConfigError(f"{key}: expected a list of numbers, got {v!r}")
    if n is not None and len(v) != n:
        raise ConfigError(f"{key}: expected {n} numbers, got {len(v)}")
    return tuple(_number(f"{key}[{i}]", x) for i, x in enumerate(v))


def _table(key: str, v: Any) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(f"{key}: expected a table [{key}], got {v!r}")
    return v


def _check_keys(section: str, table: dict, allowed) -> None:
    for k in table:
        if k not in allowed:
            raise ConfigError(f"{section}.{k}: unknown key (allowed: {', '.join(sorted(allowed))})" if section
                              else f"{k}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _parse_model(t: dict) -> ModelConfig:
    from jaxacrobot.model.params import AcrobotParams

    fields = [f.name for f in dataclasses.fields(AcrobotParams) if f.name != "actuator"]
    preset = t.get("preset")
    if preset not in _PRESETS:
        raise ConfigError(f"model.preset: expected one of {', '.join(_PRESETS)}, got {preset!r}")
    _check_keys("model", t, ["preset", *fields, *(["kp"] if preset == "robot" else [])])
    overrides = tuple((k, _number(f"model.{k}", v)) for k, v in t.items() if k != "preset")
    cfg = ModelConfig(preset, overrides)
    cfg.build()  # validates values, naming the field
    return cfg


def _parse_controller(t: dict, n: int = 4) -> ControllerConfig:
    kind = t.get("kind")
    if kind == "robot_lqr":
        _check_keys("controller", t, ["kind", "states", "Q", "R"])
        states = t.get("states", 4)
        if states not in (4, 5) or isinstance(states, bool):
            raise ConfigError(f"controller.states: expected 4 or 5, got {states!r}")
        Q = tuple(_numbers("controller.Q", t["Q"], states)) if "Q" in t else None
        R = _positive("controller.R", t["R"]) if "R" in t else None
        return ControllerConfig(kind, Q=(Q,) if Q else None, R=R, states=states)
    if kind == "hinf":
        return ControllerConfig(kind, hinf=_parse_hinf(t))
    if kind == "state_feedback":
        _check_keys("controller", t, ["kind", "K"])
        if "K" not in t:
            raise ConfigError("controller.K: required for kind = \"state_feedback\"")
        return ControllerConfig(kind, K=_numbers("controller.K", t["K"], n))
    if kind == "lqr":
        _check_keys("controller", t, ["kind", "Q", "R"])
        Q = t.get("Q", [1.0] * n)
        if isinstance(Q, list) and Q and all(isinstance(row, list) for row in Q):
            if len(Q) != n:
                raise ConfigError(f"controller.Q: expected {n} rows, got {len(Q)}")
            rows = tuple(_numbers(f"controller.Q[{i}]", row, n) for i, row in enumerate(Q))
        else:
            diag = _numbers("controller.Q", Q, n)
            rows = tuple(tuple(d if i == j else 0.0 for j in range(n)) for i, d in enumerate(diag))
        R = _positive("controller.R", t.get("R", 1.0))
        return ControllerConfig(kind, Q=rows, R=R)
    raise ConfigError(f"controller.kind: expected \"state_feedback\", \"lqr\", \"robot_lqr\" or \"hinf\", "
                      f"got {kind!r}")


def _integer(key: str, v: Any, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{key}: expected an integer >= {lo}, got {v!r}")
    return v


def parse_uncertainty_range(section: str, t: dict) -> dict:
    """``q1_range_deg = [low, high]`` (0 < low < high < 90) and ``points`` (>= 2) of an H-inf
    design table, those present; errors name ``section.key``."""
    kw: dict[str, Any] = {}
    if "q1_range_deg" in t:
        lo, hi = _numbers(f"{section}.q1_range_deg", t["q1_range_deg"], 2)
        if not 0.0 < lo < hi < 90.0:
            raise ConfigError(f"{section}.q1_range_deg: expected 0 < low < high < 90, got {[lo, hi]}")
        kw["q1_range_deg"] = (lo, hi)
    if "points" in t:
        kw["points"] = _integer(f"{section}.points", t["points"], 2)
    return kw


def _parse_hinf(t: dict) -> HinfSpec:
    names = [f.name for f in dataclasses.fields(HinfSpec)]
    _check_keys("controller", t, ["kind", *names])
    kw: dict[str, Any] = {}
    kw.update(parse_uncertainty_range("controller", t))
    if "margin" in t:
        kw["margin"] = _number("controller.margin", t["margin"])
        if kw["margin"] < 0:
            raise ConfigError(f"controller.margin: must be >= 0, got {t['margin']!r}")
    for k in ("order", "order1", "order2", "order_h", "order_n"):
        if k in t:
            kw[k] = _integer(f"controller.{k}", t[k], 0)
    for k in ("fc1", "fc2", "fh", "fn", "g1", "g2", "gh", "gn"):
        if k in t:
            kw[k] = _positive(f"controller.{k}", t[k])
    spec = HinfSpec(**kw)
    full = 4 + spec.order1 + spec.order2 + spec.order_h + 4 * spec.order_n
    if spec.order >= full:
        raise ConfigError(f"controller.order: must be below the full order {full} (0 = full), got {spec.order}")
    return spec


def _parse_grid(t: dict) -> GridConfig:
    from jaxacrobot.roa.grid import offsets_deg

    _check_keys("grid", t, ["q1_deg", "q2_deg"])
    out = {}
    for k in ("q1_deg", "q2_deg"):
        v = _numbers(f"grid.{k}", t.get(k, [-180, 180, 10]), 3)
        try:
            offsets_deg(v, f"grid.{k}")
        except ValueError as err:
            raise ConfigError(str(err)) from None
        out[k] = v
    return GridConfig(**out)


def _parse_criteria(t: dict) -> CriteriaConfig:
    names = [f.name for f in dataclasses.fields(CriteriaConfig)]
    _check_keys("criteria", t, names)
    ref = t.get("reference", "set_point")
    if ref not in ("set_point", "rest"):
        raise ConfigError(f"criteria.reference: expected \"set_point\" or \"rest\", got {ref!r}")
    c = CriteriaConfig(**{k: _positive(f"criteria.{k}", v) for k, v in t.items() if k != "reference"},
                       reference=ref)
    if c.limit_deg <= c.tolerance_deg:
        raise ConfigError("criteria.limit_deg: must exceed criteria.tolerance_deg")
    return c


def _parse_sim(t: dict, horizon_s: float) -> SimConfig:
    _check_keys("sim", t, ["dt", "devices"])
    dt = _positive("sim.dt", t.get("dt", DEFAULT_DT))
    steps = round(horizon_s / dt)
    if abs(steps * dt - horizon_s) > 1e-9 * horizon_s:
        raise ConfigError(f"sim.dt: the horizon {horizon_s:g} s is not a whole number of {dt:g} s steps")
    devices = t.get("devices", 0)
    if isinstance(devices, bool) or not isinstance(devices, int) or devices < 0:
        raise ConfigError(f"sim.devices: expected an integer >= 0 (0 = all), got {devices!r}")
    return SimConfig(dt, devices)


def parse_roa_config(doc: dict) -> RoaConfig:
    """Validate a parsed TOML document into an :class:`RoaConfig`."""
    _check_keys("", doc, ["name", "model", "setpoint", "plant", "controller", "grid", "criteria", "sim"])
    for required in ("model", "controller"):
        if required not in doc:
            raise ConfigError(f"{required}: missing section [{required}]")
    name = doc.get("name", "")
    if not isinstance(name, str):
        raise ConfigError(f"name: expected a string, got {name!r}")
    criteria = _parse_criteria(_table("criteria", doc.get("criteria", {})))
    model = _parse_model(_table("model", doc["model"]))
    sp = _table("setpoint", doc.get("setpoint", {}))
    _check_keys("setpoint", sp, ["q1_deg"])
    q1 = _number("setpoint.q1_deg", sp["q1_deg"]) if "q1_deg" in sp else None
    if model.preset == "robot" and q1 is None:
        raise ConfigError("setpoint.q1_deg: required for the robot preset (e.g. 30, 45, 60)")
    if model.preset != "robot" and q1 not in (None, 90.0):
        raise ConfigError("setpoint.q1_deg: spong and wheeled balance upright only (90)")
    pl = _table("plant", doc.get("plant", {}))
    _check_keys("plant", pl, ["fidelity", "mass_scale", "inertia_scale"])
    scales = {k: _positive(f"plant.{k}", pl[k]) for k in ("mass_scale", "inertia_scale") if k in pl}
    fidelity = pl.get("fidelity", "ideal")
    if fidelity not in _FIDELITIES:
        raise ConfigError(f"plant.fidelity: expected one of {', '.join(_FIDELITIES)}, got {fidelity!r}")
    if fidelity != "ideal" and model.preset != "robot":
        raise ConfigError(f"plant.fidelity: {fidelity!r} needs the robot preset (its actuator)")
    ctrl = _table("controller", doc["controller"])
    controller = _parse_controller(ctrl)
    if controller.kind in ("robot_lqr", "hinf") and model.preset != "robot":
        raise ConfigError(f"controller.kind: {controller.kind} needs the robot preset")
    if controller.kind not in ("robot_lqr", "hinf") and model.preset == "robot":
        raise ConfigError("controller.kind: the robot preset takes kind = \"robot_lqr\" or \"hinf\"")
    if controller.states == 5 and fidelity == "ideal":
        raise ConfigError("controller.states: a 5-state design measures tau2, which the ideal-torque plant "
                          "lacks (use the lag or pneumatic plant)")
    return RoaConfig(
        model=model,
        controller=controller,
        setpoint=SetpointConfig(q1),
        plant=PlantConfig(fidelity, **scales),
        grid=_parse_grid(_table("grid", doc.get("grid", {}))),
        criteria=criteria,
        sim=_parse_sim(_table("sim", doc.get("sim", {})), criteria.horizon_s),
        name=name,
    )


def read_toml(path) -> dict:
    """Read a TOML file; unreadable files and bad TOML raise :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML ({err})") from None


def load_roa_config(path) -> RoaConfig:
    """Read and validate an ROA config file.

    Raises:
        ConfigError: unreadable file, bad TOML, or a bad key/value (named).
    """
    return parse_roa_config(read_toml(path))


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(cfg: RoaConfig) -> str:
    """The resolved config (every default written out) as TOML text."""
    model = {"preset": cfg.model.preset, **dict(cfg.model.overrides)}
    ctrl = {"kind": cfg.controller.kind}
    if cfg.controller.kind == "state_feedback":
        ctrl["K"] = list(cfg.controller.K)
    elif cfg.controller.kind == "lqr":
        ctrl["Q"] = [list(r) for r in cfg.controller.Q]
        ctrl["R"] = cfg.controller.R
    elif cfg.controller.kind == "hinf":
        ctrl.update({k: list(v) if isinstance(v, tuple) else v
                     for k, v in dataclasses.asdict(cfg.controller.hinf).items()})
    else:
        ctrl["states"] = cfg.controller.states
        if cfg.controller.Q:
            ctrl["Q"] = list(cfg.controller.Q[0])
        if cfg.controller.R is not None:
            ctrl["R"] = cfg.controller.R
    sections = {
        "model": model,
        **({"setpoint": {"q1_deg": cfg.setpoint.q1_deg}} if cfg.setpoint.q1_deg is not None else {}),
        "plant": dataclasses.asdict(cfg.plant),
        "controller": ctrl,
        "grid": dataclasses.asdict(cfg.grid),
        "criteria": dataclasses.asdict(cfg.criteria),
        "sim": dataclasses.asdict(cfg.sim),
    }
    lines = [f"name = {_toml_value(cfg.name)}"]
    for sec, table in sections.items():
        lines.append(f"\n[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"
