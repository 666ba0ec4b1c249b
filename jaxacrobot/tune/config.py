"""Tuning configs: TOML -> :class:`TuneConfig`, validated before anything runs or is written.

Unknown keys and bad values raise :class:`jaxacrobot.config.ConfigError` whose message
starts with the offending key (``optimizer.iterations: must be ...``). Schema (every
section but ``[model]``, ``[design]`` and ``[constraint]`` is optional)::

    name = "tune_lqr_spong"
    [model]             # as in ROA configs: preset = "spong" | "wheeled", any AcrobotParams field
    preset = "spong"
    [design]            # the parametrization; kind = "lqr" (spong, wheeled) or "hinf" (robot, below)
    kind = "lqr"
    Q = [1.0, 1.0, 1.0, 1.0]   # starting diagonal of Q (q1, q2, q1dot, q2dot)
    R = 1.0                    # starting R
    tune = ["Q", "R"]          # any of "Q" (all four), "q1", "q2", "q1dot", "q2dot", "R", "r"
    r_bounds = [0.4, 0.9]      # required with "r": r = r_min + (r_max - r_min) sigmoid(z); model.r starts
    log_spread = 2.0           # random-search box half-width around the start (natural log of weights)
    [constraint]        # at least one of the two
    torque_limit_Nm = 100.0    # in the plant: smooth saturation (surrogate), hard clip (exact)
    gain_norm_max = 300.0      # ||K||_2 bound (augmented Lagrangian; the reported design is feasible)
    sharpness = 8              # even exponent of the smooth saturation
    fidelity = "rigid"         # the simulated plant: "rigid" (4 states) or "lag" (robot, 5 states;
                               # required with design.kind = "hinf", and a constraint by itself)
    [goal]
    kind = "count"             # or "min_radius" (needs "r" in design.tune)
    coverage = 0.95            # min_radius: fraction of the training grid to cover
    bisect_steps = 6           # min_radius: exact bisection of r with the tuned weights (0 = off)
    [surrogate]
    dt = 0.01
    horizon_s = 10.0
    chunk = 50
    level_deg = 5.0            # default: criteria.tolerance_deg
    velocity_weight_s = 0.25
    speed_limit = 1000.0
    score = "final"            # or "dwell": time-averaged sigmoid (fraction of the horizon at rest)
    [optimizer]
    iterations = 40
    learning_rate = 0.05
    schedule = "cosine"        # cosine | exponential | constant
    final_lr_fraction = 0.1
    temperature = [2.0, 0.5]   # geometric annealing, start -> end
    clip_norm = 1.0
    gradient = "forward"       # forward (jacfwd) | reverse (grad through checkpoints)
    penalty = 20.0             # augmented-Lagrangian mu
    exact_every = 0            # exact count on the training grid every n iterations (0 = never)
    checkpoint_every = 5
    [random_search]
    seed = 0                   # simulations = optimizer.iterations + 1 (the gradient run's)
    [grid]                     # training grid, as in ROA configs (default 10 degrees)
    q1_deg = [-180, 180, 10]
    q2_deg = [-180, 180, 10]
    [verify]
    grids_deg = [10.0, 5.0]    # full +-180 degree grids of the exact recount
    dt = 0.0005                # the sweep's step (default jaxacrobot.config.DEFAULT_DT)
    span_deg = 180.0           # the recount grids cover +-span_deg (the robot's maps: 90)
    [criteria]                 # as in ROA configs
    [sim]
    devices = 0                # 0 = all host devices
    [[baseline]]               # any number; measured under the same constraint
    name = "spong1995"
    K = [-242.52, -96.33, -104.59, -49.05]   # or Q = [...] and R = ... (an LQR design)
    r = 0.6875                 # optional: the baseline's own wheel radius (wheeled preset)

H-infinity cutoffs of the robot (``model.preset = "robot"``, ``constraint.fidelity = "lag"``)::

    [design]
    kind = "hinf"
    set_point_deg = 45.0       # the controller is placed (and every map centred) here
    fc1 = 1.0                  # starting cutoffs (Hz): docs/hinf.md's defaults
    fc2 = 1.0
    fh = 2.0
    fn = 10.0
    tune = ["fc1", "fc2", "fh"]   # any of "fc1", "fc2", "fh", "fn" (log cutoffs)
    q1_range_deg = [30.0, 60.0]   # uncertainty model (as controller.* of an ROA hinf config)
    points = 7
    margin = 0.01
    gamma_range = [0.5, 50.0]  # the tuning loop's bisection on gamma (the reported and recounted
    rtol = 1e-4                # controllers are re-synthesized at hinfsyn's defaults, 1e-6..1e6, 1e-7)
    log_spread = 1.0
    [[baseline]]
    name = "lqr5"
    robot_lqr = 5              # the robot LQR at the set point: 4 (ideal-torque design) or 5 (lag design)
    [[baseline]]
    name = "fh1"
    cutoffs = [1.0, 1.0, 1.0, 10.0]   # an H-infinity design with other cutoffs (fc1, fc2, fh, fn)
"""

from __future__ import annotations

import dataclasses
import hashlib

from jaxacrobot.config import (
    DEFAULT_DT,
    ConfigError,
    CriteriaConfig,
    GridConfig,
    ModelConfig,
    _check_keys,
    _integer,
    _number,
    _numbers,
    _parse_criteria,
    _parse_grid,
    _parse_model,
    _positive,
    parse_uncertainty_range,
    _table,
    _toml_value,
    read_toml,
)
from jaxacrobot.tune.objective import Constraint, Goal
from jaxacrobot.tune.optimize import OptimizerSpec
from jaxacrobot.tune.surrogate import SurrogateSpec

__all__ = ["TuneConfig", "DesignConfig", "GoalConfig", "BaselineConfig", "VerifyConfig", "load_tune_config",
           "parse_tune_config", "tune_to_toml", "config_key"]

_TUNABLE = ("q1", "q2", "q1dot", "q2dot", "R", "r")
_CUTOFFS = ("fc1", "fc2", "fh", "fn")
_LQR_KEYS = ("kind", "Q", "R", "tune", "r_bounds", "log_spread")
_HINF_KEYS = ("kind", "set_point_deg", *_CUTOFFS, "tune", "q1_range_deg", "points", "margin", "gamma_range",
              "rtol", "log_spread")


@dataclasses.dataclass(frozen=True)
class DesignConfig:
    kind: str = "lqr"
    Q: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    R: float = 1.0
    tune: tuple[str, ...] = ("q1", "q2", "q1dot", "q2dot", "R")
    r_bounds: tuple[float, float] | None = None
    log_spread: float = 2.0
    # kind = "hinf" only
    set_point_deg: float = 45.0
    fc1: float = 1.0
    fc2: float = 1.0
    fh: float = 2.0
    fn: float = 10.0
    q1_range_deg: tuple[float, float] = (30.0, 60.0)
    points: int = 7
    margin: float = 0.01
    gamma_range: tuple[float, float] = (0.5, 50.0)
    rtol: float = 1e-4

    def fields(self) -> dict:
        """The fields of this kind (what the TOML of the resolved config holds)."""
        keys = _LQR_KEYS if self.kind == "lqr" else _HINF_KEYS
        d = dataclasses.asdict(self)
        return {k: d[k] for k in keys if d[k] is not None}


@dataclasses.dataclass(frozen=True)
class GoalConfig:
    kind: str = "count"
    coverage: float = 0.95
    bisect_steps: int = 6


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    name: str
    K: tuple[float, ...] | None = None
    Q: tuple[float, ...] | None = None
    R: float | None = None
    r: float | None = None
    robot_lqr: int | None = None
    cutoffs: tuple[float, ...] | None = None


@dataclasses.dataclass(frozen=True)
class VerifyConfig:
    grids_deg: tuple[float, ...] = (10.0, 5.0)
    dt: float = DEFAULT_DT
    span_deg: float = 180.0


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    model: ModelConfig
    design: DesignConfig
    constraint: Constraint
    goal: GoalConfig = GoalConfig()
    surrogate: SurrogateSpec = SurrogateSpec()
    optimizer: OptimizerSpec = OptimizerSpec()
    penalty: float = 20.0
    seed: int = 0
    grid: GridConfig = GridConfig()
    verify: VerifyConfig = VerifyConfig()
    criteria: CriteriaConfig = CriteriaConfig()
    devices: int = 0
    baselines: tuple[BaselineConfig, ...] = ()
    name: str = ""

    @property
    def simulations(self) -> int:
        """Grid simulations of the gradient run, and so of the random search."""
        return self.optimizer.iterations + 1


def _string(key, v, choices=None):
    if not isinstance(v, str) or (choices is not None and v not in choices):
        want = "a string" if choices is None else " or ".join(f'"{c}"' for c in choices)
        raise ConfigError(f"{key}: expected {want}, got {v!r}")
    return v


def _wrap(fn, *args, prefix=""):
    """Run a constructor that raises ValueError("<key>: ..."), re-raised as ConfigError."""
    try:
        return fn(*args)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"{prefix}{err}") from None


def _parse_hinf_design(t: dict, model: ModelConfig) -> DesignConfig:
    if model.preset != "robot":
        raise ConfigError(f"design.kind: \"hinf\" tunes the robot's H-infinity cutoffs and needs "
                          f"model.preset = \"robot\", got {model.preset!r}")
    for k in t:
        if k in _LQR_KEYS and k not in _HINF_KEYS:
            raise ConfigError(f"design.{k}: only with kind = \"lqr\"")
    _check_keys("design", t, list(_HINF_KEYS))
    kw: dict = {"kind": "hinf"}
    sp = _number("design.set_point_deg", t.get("set_point_deg", 45.0))
    if not 0.0 < sp < 90.0:
        raise ConfigError(f"design.set_point_deg: expected a set point in (0, 90) deg, got {sp!r}")
    kw["set_point_deg"] = sp
    for k in _CUTOFFS:
        if k in t:
            kw[k] = _positive(f"design.{k}", t[k])
    raw = t.get("tune", ["fc1", "fc2", "fh"])
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"design.tune: expected a non-empty list of names, got {raw!r}")
    for i, n in enumerate(raw):
        if n not in _CUTOFFS:
            raise ConfigError(f"design.tune[{i}]: unknown {n!r} (allowed with kind = \"hinf\": "
                              f"{', '.join(_CUTOFFS)})")
        if raw.index(n) != i:
            raise ConfigError(f"design.tune[{i}]: {n!r} given twice")
    kw["tune"] = tuple(n for n in _CUTOFFS if n in raw)
    kw.update(parse_uncertainty_range("design", t))
    if "margin" in t:
        kw["margin"] = _positive("design.margin", t["margin"])
    if "gamma_range" in t:
        lo, hi = _numbers("design.gamma_range", t["gamma_range"], 2)
        if not 0.0 < lo < hi:
            raise ConfigError(f"design.gamma_range: expected 0 < gamma_min < gamma_max, got {[lo, hi]}")
        kw["gamma_range"] = (lo, hi)
    if "rtol" in t:
        kw["rtol"] = _positive("design.rtol", t["rtol"])
        if kw["rtol"] >= 0.1:
            raise ConfigError(f"design.rtol: must be < 0.1, got {kw['rtol']!r}")
    kw["log_spread"] = _positive("design.log_spread", t.get("log_spread", 1.0))
    return DesignConfig(**kw)


def _parse_design(t: dict, model: ModelConfig) -> DesignConfig:
    kind = _string("design.kind", t.get("kind", "lqr"), ("lqr", "hinf"))
    if kind == "hinf":
        return _parse_hinf_design(t, model)
    if model.preset == "robot":
        raise ConfigError("design.kind: \"lqr\" tunes the spong and wheeled presets; for model.preset = "
                          "\"robot\" use kind = \"hinf\"")
    for k in t:
        if k in _HINF_KEYS and k not in _LQR_KEYS:
            raise ConfigError(f"design.{k}: only with kind = \"hinf\"")
    _check_keys("design", t, list(_LQR_KEYS))
    Q = _numbers("design.Q", t.get("Q", [1.0] * 4), 4)
    for i, q in enumerate(Q):
        if q <= 0:
            raise ConfigError(f"design.Q[{i}]: must be > 0, got {q!r}")
    R = _positive("design.R", t.get("R", 1.0))
    raw = t.get("tune", ["Q", "R"])
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"design.tune: expected a non-empty list of names, got {raw!r}")
    tune = []
    for i, name in enumerate(raw):
        names = ("q1", "q2", "q1dot", "q2dot") if name == "Q" else (name,)
        for n in names:
            if n not in _TUNABLE:
                raise ConfigError(f"design.tune[{i}]: unknown {name!r} (allowed: Q, {', '.join(_TUNABLE)})")
            if n in tune:
                raise ConfigError(f"design.tune[{i}]: {n!r} given twice")
            tune.append(n)
    r_bounds = None
    if "r" in tune:
        if model.preset != "wheeled":
            raise ConfigError("design.tune: tuning \"r\" needs model.preset = \"wheeled\"")
        if "r_bounds" not in t:
            raise ConfigError("design.r_bounds: required when \"r\" is tuned")
        lo, hi = _numbers("design.r_bounds", t["r_bounds"], 2)
        r0 = dict(model.overrides)["r"]
        if not 0 <= lo < r0 < hi:
            raise ConfigError(f"design.r_bounds: need 0 <= r_min < model.r ({r0:g}) < r_max, got [{lo:g}, {hi:g}]")
        r_bounds = (lo, hi)
    elif "r_bounds" in t:
        raise ConfigError("design.r_bounds: only with \"r\" in design.tune")
    spread = _positive("design.log_spread", t.get("log_spread", 2.0))
    return DesignConfig(kind, Q, R, tuple(tune), r_bounds, spread)


def _parse_constraint(t: dict, design: DesignConfig) -> Constraint:
    _check_keys("constraint", t, ["torque_limit_Nm", "gain_norm_max", "sharpness", "fidelity"])
    kw = {k: _positive(f"constraint.{k}", v) for k, v in t.items() if k != "fidelity"}
    fidelity = _string("constraint.fidelity", t.get("fidelity", "rigid"), ("rigid", "lag"))
    if design.kind == "hinf":
        if fidelity != "lag":
            raise ConfigError("constraint.fidelity: design.kind = \"hinf\" is tuned on the robot's torque-lag "
                              "plant; set fidelity = \"lag\"")
        if "gain_norm_max" in kw:
            raise ConfigError("constraint.gain_norm_max: bounds a state-feedback gain; not with design.kind = "
                              "\"hinf\" (its gains follow from the cutoffs)")
    elif fidelity == "lag":
        raise ConfigError("constraint.fidelity: \"lag\" is the robot's plant; only with design.kind = \"hinf\"")
    if "torque_limit_Nm" not in kw and "gain_norm_max" not in kw and fidelity == "rigid":
        raise ConfigError("constraint: give torque_limit_Nm and/or gain_norm_max (with unlimited torque, larger "
                          "gains always enlarge the basin)")
    return _wrap(lambda: Constraint(**kw, fidelity=fidelity))


def _parse_goal(t: dict, design: DesignConfig) -> GoalConfig:
    _check_keys("goal", t, ["kind", "coverage", "bisect_steps"])
    kind = _string("goal.kind", t.get("kind", "count"), ("count", "min_radius"))
    coverage = _positive("goal.coverage", t.get("coverage", 0.95))
    if coverage > 1:
        raise ConfigError(f"goal.coverage: must be in (0, 1], got {coverage!r}")
    steps = _integer("goal.bisect_steps", t.get("bisect_steps", 6))
    if kind == "min_radius" and design.r_bounds is None:
        raise ConfigError("goal.kind: \"min_radius\" needs \"r\" in design.tune")
    for k in ("coverage", "bisect_steps"):
        if k in t and kind != "min_radius":
            raise ConfigError(f"goal.{k}: only with kind = \"min_radius\"")
    _wrap(lambda: Goal(kind, coverage))
    return GoalConfig(kind, coverage, steps)


def _parse_surrogate(t: dict, criteria: CriteriaConfig) -> SurrogateSpec:
    names = ["dt", "horizon_s", "chunk", "level_deg", "velocity_weight_s", "speed_limit", "score"]
    _check_keys("surrogate", t, names)
    kw = {}
    for k, v in t.items():
        if k == "chunk":
            kw[k] = _integer(f"surrogate.{k}", v, 1)
        elif k == "score":
            kw[k] = _string(f"surrogate.{k}", v, ("final", "dwell"))
        else:
            kw[k] = _positive(f"surrogate.{k}", v)
    kw.setdefault("level_deg", criteria.tolerance_deg)
    spec = SurrogateSpec(**kw, limit_deg=criteria.limit_deg)
    return _wrap(spec.validate)


def _parse_optimizer(t: dict) -> tuple[OptimizerSpec, float]:
    fields = [f.name for f in dataclasses.fields(OptimizerSpec)]
    _check_keys("optimizer", t, [*fields, "penalty"])
    kw = {}
    for k, v in t.items():
        key = f"optimizer.{k}"
        if k in ("iterations", "exact_every", "checkpoint_every"):
            kw[k] = _integer(key, v)
        elif k in ("schedule", "gradient"):
            kw[k] = _string(key, v)
        elif k == "temperature":
            kw[k] = _numbers(key, v, 2)
        elif k != "penalty":
            kw[k] = _number(key, v)
    penalty = _positive("optimizer.penalty", t.get("penalty", 20.0))
    return _wrap(lambda: OptimizerSpec(**kw)), penalty


def _parse_verify(t: dict, criteria: CriteriaConfig) -> VerifyConfig:
    from jaxacrobot.roa.grid import offsets_deg

    _check_keys("verify", t, ["grids_deg", "dt", "span_deg"])
    span = _positive("verify.span_deg", t.get("span_deg", 180.0))
    if span > 180.0:
        raise ConfigError(f"verify.span_deg: must be <= 180, got {span!r}")
    raw = t.get("grids_deg", [10.0, 5.0])
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"verify.grids_deg: expected a non-empty list of steps (deg), got {raw!r}")
    grids = _numbers("verify.grids_deg", raw)
    for i, s in enumerate(grids):
        _positive(f"verify.grids_deg[{i}]", s)
        _wrap(offsets_deg, (-span, span, s), f"verify.grids_deg[{i}]")
    if len(set(grids)) != len(grids):
        raise ConfigError("verify.grids_deg: steps must be distinct")
    dt = _positive("verify.dt", t.get("dt", DEFAULT_DT))
    steps = round(criteria.horizon_s / dt)
    if abs(steps * dt - criteria.horizon_s) > 1e-9 * criteria.horizon_s:
        raise ConfigError(f"verify.dt: the horizon {criteria.horizon_s:g} s is not a whole number of {dt:g} s steps")
    return VerifyConfig(grids, dt, span)


def _parse_baselines(raw, model: ModelConfig, design: DesignConfig) -> tuple[BaselineConfig, ...]:
    if not isinstance(raw, list):
        raise ConfigError(f"baseline: expected an array of tables [[baseline]], got {raw!r}")
    out, seen = [], set()
    for i, t in enumerate(raw):
        key = f"baseline[{i}]"
        t = _table(key, t)
        name = _string(f"{key}.name", t.get("name"))
        if name in seen:
            raise ConfigError(f"{key}.name: {name!r} given twice")
        seen.add(name)
        if design.kind == "hinf":
            _check_keys(key, t, ["name", "robot_lqr", "cutoffs"])
            if ("robot_lqr" in t) == ("cutoffs" in t):
                raise ConfigError(f"{key}: give either robot_lqr (4 or 5) or cutoffs = [fc1, fc2, fh, fn]")
            if "robot_lqr" in t:
                n = t["robot_lqr"]
                if n not in (4, 5) or isinstance(n, bool):
                    raise ConfigError(f"{key}.robot_lqr: expected 4 or 5 (states of the robot LQR), got {n!r}")
                out.append(BaselineConfig(name, robot_lqr=n))
            else:
                c = _numbers(f"{key}.cutoffs", t["cutoffs"], 4)
                for j, v in enumerate(c):
                    _positive(f"{key}.cutoffs[{j}]", v)
                out.append(BaselineConfig(name, cutoffs=c))
            continue
        for k in ("robot_lqr", "cutoffs"):
            if k in t:
                raise ConfigError(f"{key}.{k}: only with design.kind = \"hinf\"")
        _check_keys(key, t, ["name", "K", "Q", "R", "r"])
        if ("K" in t) == ("Q" in t or "R" in t):
            raise ConfigError(f"{key}: give either K or Q and R")
        K = _numbers(f"{key}.K", t["K"], 4) if "K" in t else None
        Q = _numbers(f"{key}.Q", t.get("Q", [1.0] * 4), 4) if K is None else None
        R = _positive(f"{key}.R", t.get("R", 1.0)) if K is None else None
        r = None
        if "r" in t:
            if model.preset != "wheeled":
                raise ConfigError(f"{key}.r: only with model.preset = \"wheeled\"")
            r = _number(f"{key}.r", t["r"])
            try:
                dataclasses.replace(model.build(), r=r)
            except ValueError as err:
                raise ConfigError(f"{key}.r: {str(err).split(': ', 1)[-1]}") from None
        out.append(BaselineConfig(name, K, Q, R, r))
    return tuple(out)


def parse_tune_config(doc: dict) -> TuneConfig:
    """Validate a parsed TOML document into a :class:`TuneConfig`."""
    _check_keys("", doc, ["name", "model", "design", "constraint", "goal", "surrogate", "optimizer",
                          "random_search", "grid", "verify", "criteria", "sim", "baseline"])
    for required in ("model", "design", "constraint"):
        if required not in doc:
            raise ConfigError(f"{required}: missing section [{required}]")
    name = doc.get("name", "")
    if not isinstance(name, str):
        raise ConfigError(f"name: expected a string, got {name!r}")
    model = _parse_model(_table("model", doc["model"]))
    design = _parse_design(_table("design", doc["design"]), model)
    criteria = _parse_criteria(_table("criteria", doc.get("criteria", {})))
    if criteria.reference != "set_point":
        raise ConfigError("criteria.reference: tuning counts against the set point (\"set_point\")")
    opt, penalty = _parse_optimizer(_table("optimizer", doc.get("optimizer", {})))
    rs = _table("random_search", doc.get("random_search", {}))
    _check_keys("random_search", rs, ["seed"])
    sim = _table("sim", doc.get("sim", {}))
    _check_keys("sim", sim, ["devices"])
    return TuneConfig(
        model=model,
        design=design,
        constraint=_parse_constraint(_table("constraint", doc["constraint"]), design),
        goal=_parse_goal(_table("goal", doc.get("goal", {})), design),
        surrogate=_parse_surrogate(_table("surrogate", doc.get("surrogate", {})), criteria),
        optimizer=opt,
        penalty=penalty,
        seed=_integer("random_search.seed", rs.get("seed", 0)),
        grid=_parse_grid(_table("grid", doc.get("grid", {}))),
        verify=_parse_verify(_table("verify", doc.get("verify", {})), criteria),
        criteria=criteria,
        devices=_integer("sim.devices", sim.get("devices", 0)),
        baselines=_parse_baselines(doc.get("baseline", []), model, design),
        name=name,
    )


def load_tune_config(path) -> TuneConfig:
    """Read and validate a tuning config file.

    Raises:
        ConfigError: unreadable file, bad TOML, or a bad key/value (named).
    """
    return parse_tune_config(read_toml(path))


def tune_to_toml(cfg: TuneConfig) -> str:
    """The resolved config (every default written out) as TOML text; it parses back to ``cfg``."""
    c = cfg.constraint
    sections = {
        "model": {"preset": cfg.model.preset, **dict(cfg.model.overrides)},
        "design": cfg.design.fields(),
        "constraint": {k: v for k, v in (("torque_limit_Nm", c.torque_limit_Nm), ("gain_norm_max", c.gain_norm_max),
                                         ("sharpness", c.sharpness),
                                         ("fidelity", None if c.fidelity == "rigid" else c.fidelity))
                       if v is not None},
        "goal": ({"kind": cfg.goal.kind} if cfg.goal.kind == "count"
                 else dataclasses.asdict(cfg.goal)),
        "surrogate": {k: v for k, v in cfg.surrogate._asdict().items() if k != "limit_deg"},
        "optimizer": {**dataclasses.asdict(cfg.optimizer), "penalty": cfg.penalty},
        "random_search": {"seed": cfg.seed},
        "grid": dataclasses.asdict(cfg.grid),
        "verify": {k: v for k, v in dataclasses.asdict(cfg.verify).items()
                   if not (k == "span_deg" and v == 180.0)},
        "criteria": dataclasses.asdict(cfg.criteria),
        "sim": {"devices": cfg.devices},
    }
    lines = [f"name = {_toml_value(cfg.name)}"]
    for sec, table in sections.items():
        lines.append(f"\n[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    for b in cfg.baselines:
        lines.append("\n[[baseline]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in dataclasses.asdict(b).items() if v is not None]
    return "\n".join(lines) + "\n"


def config_key(cfg: TuneConfig) -> str:
    """A hash of the resolved config: checkpoints resume only the run they belong to."""
    return hashlib.sha256(tune_to_toml(cfg).encode()).hexdigest()

