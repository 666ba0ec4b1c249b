"""One tuning experiment: ``jaxacrobot tune CONFIG --out DIR``.

:class:`TuneSpec` is the experiment as domain objects; :func:`run_tune` runs the gradient
loop, the random search with the same number of simulations, the exact recount of every
design (start, tuned, random search, baselines) on the verification grids, the optional exact
bisection of a minimized variable, and writes the outputs all at once (``result.json``,
``history.csv``, ``random_search.csv``, ``history.png``, ROA maps, the resolved
``config.toml``). While a run is in progress its checkpoints live in a hidden folder beside
the output, ``.<out>.partial-<config hash>``; running the same config again resumes from it,
and it is removed when the run completes. Config schema (docs/tune.md)::

    name = "tune_lqr_wheel"
    [model]                      # the start's model, as in ROA configs
    preset = "wheeled"
    r = 0.625
    [setpoint]                   # the robot's set point (deg); Spong/wheeled: upright
    [plant]
    fidelity = "ideal"           # the simulated plant: "ideal" (4 states) or "lag" (the robot, 5)
    [controller]                 # the start's design, as in ROA configs (lqr, state_feedback, hinf,
    kind = "lqr"                 # output_feedback: its matrices, or init = "observer", resolved here)
    Q = [1.0, 1.0, 1.0, 1.0]
    R = 1.0
    [[variable]]                 # any number: any numeric field of the model or the controller
    path = "controller.R"        # e.g. model.r, controller.Q[0], controller.weights.fh; a list or
                                 # matrix (controller.A) stands for each of its entries
    scale = "log"                # "log", "linear" or "bounded" (with lo, hi)
    spread = 2.0                 # random search: half-width of the box around the start (theta units)
                                 # (+ relative_spread |start| for a linear variable)
    [constraint]                 # torque_limit_Nm, force_limit (in the plant), gain_norm_max (||K||_2),
    gain_norm_max = 285.4        # robust_mass_inertia (with robust_decay, robust_scale); force_limit =
                                 # "actuator": supply x piston areas through J(q2) (the robot)
    [validation]                 # candidate checks (default: on when the robot's model is tuned)
    q2_margin_deg = 0.0          # the working range covers the grids' q2 span + this
    [goal]
    kind = "count"               # or "minimize" with variable = "model.r", coverage, bisect_steps;
                                 # or "volume": the full-state basin of the [volume] box;
                                 # or "certified": the box's share in the proven invariant set
    [volume]                     # goals "volume" and "certified" only: the box (as in volume configs),
    training_samples = 1024      # the fixed training sample (its first points of one scrambled Sobol'
    samples = 16384              # sequence, seed) and the recount's estimate (samples, replicates,
    q1dot_rad_s = [-2.0, 2.0]    # seed + 1: fresh points); tune --method only
    [surrogate]                  # dt, horizon_s, chunk, level_deg, velocity_weight_s, speed_limit, score
    [synthesis]                  # H-infinity designs in the loop: gamma_range, rtol (or a fixed gamma)
    [optimizer]                  # iterations, learning_rate, schedule, temperature, clip_norm, ...
    [random_search]
    seed = 0
    [grid]                       # the training grid (offsets from the set point)
    [verify]
    grids_deg = [10.0, 5.0]      # full +-span_deg grids of the exact recount
    span_deg = 180.0
    q2_span_deg = 30.0           # optional: q2 over +-q2_span_deg instead (a cylinder's reach)
    [criteria]                   # as in ROA configs (reference = "set_point")
    [sim]                        # dt of the exact sweeps (default the maps' 0.0005 s), devices
    [[baseline]]                 # any number, measured under the same constraint
    name = "paper_r0.625"
    controller = { kind = "state_feedback", K = [196.9, 147.8, 119.4, 70.4] }
    set = { "model.r" = 0.625 }  # fields of the start changed for this baseline (optional)
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.control.controllers import LinearController, closed_loop, to_dict
from jaxacrobot.control.designs import Design, Hinf, OutputFeedback, ScheduledGains
from jaxacrobot.control.robust import corner_scales, robust_abscissae
from jaxacrobot.control.weights import Weights
from jaxacrobot.distributed import is_writer, process_count, process_index
from jaxacrobot.drivers import figures
from jaxacrobot.drivers.output import Progress, json_bytes, write_outputs
from jaxacrobot.drivers.roa import model_document
from jaxacrobot.drivers.volume import VolumeOptions, check_box_states
from jaxacrobot.model.equilibria import SetPoint, equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import PlantSpec, make_plant
from jaxacrobot.model.presets import PRESETS
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.grid import GridSpec, offsets_deg
from jaxacrobot.roa.sweep import Criteria, SimOptions
from jaxacrobot.roa.volume import sample_box, volume
from jaxacrobot.tune.certified import certified_scores, surrogate_fn
from jaxacrobot.spec import ConfigError, FieldError, dump, get_path, load_toml, replace_paths, to_toml
from jaxacrobot.tune.objective import Constraint, Goal, HinfSynthesisOptions, Problem, realize
from jaxacrobot.tune.optimize import OptimizerSpec, optimize, temperature_at, theta_of_row
from jaxacrobot.tune.search import random_search
from jaxacrobot.tune.surrogate import SurrogateSpec
from jaxacrobot.tune.validation import Validation
from jaxacrobot.tune.tuners import ExactSetting, run_method
from jaxacrobot.tune.variables import Candidate, Parametrization, Variable
from jaxacrobot.tune.verify import exact_count, full_grid

#: ``result.json``'s ``format`` and ``version`` (2: the 0.2 config and controller forms)
RESULT_FORMAT, RESULT_VERSION = "jaxacrobot.tune_result", 2

__all__ = ["TuneSpec", "Baseline", "VerifyOptions", "RandomSearchOptions", "build_problem", "run_tune", "main",
           "config_key", "exact_setting", "run_method_tune"]


@dataclasses.dataclass(frozen=True)
class Baseline:
    """A design measured next to the tuned one, under the same constraint.

    Attributes:
        name: its label.
        controller: its controller design.
        set: fields of the start changed for it, by path (``{"model.r": 0.625}``).
    """

    name: str
    controller: Design
    set: dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class VerifyOptions:
    """The exact recount's grids: full ``+-span_deg`` grids at each step of ``grids_deg``, q2
    over ``+-q2_span_deg`` instead when given (a cylinder that cannot reach every q2)."""

    grids_deg: tuple[float, ...] = (10.0, 5.0)
    span_deg: float = 180.0
    q2_span_deg: float | None = None

    def __post_init__(self):
        if not self.grids_deg:
            raise FieldError("VerifyOptions", "grids_deg", "expected a non-empty list of steps (deg)")
        if not 0 < self.span_deg <= 180.0:
            raise FieldError("VerifyOptions", "span_deg", f"must be in (0, 180], got {self.span_deg!r}")
        if self.q2_span_deg is not None and not 0 < self.q2_span_deg <= 180.0:
            raise FieldError("VerifyOptions", "q2_span_deg", f"must be in (0, 180], got {self.q2_span_deg!r}")
        for i, s in enumerate(self.grids_deg):
            try:
                offsets_deg((-self.span_deg, self.span_deg, s), "step")
                offsets_deg((-self.q2_span, self.q2_span, s), "step")
            except ValueError as err:
                raise FieldError("VerifyOptions", f"grids_deg[{i}]", str(err).split(": ", 1)[1]) from None
        if len(set(self.grids_deg)) != len(self.grids_deg):
            raise FieldError("VerifyOptions", "grids_deg", "steps must be distinct")

    @property
    def q2_span(self) -> float:
        """The q2 half-span of the grids (deg)."""
        return self.span_deg if self.q2_span_deg is None else self.q2_span_deg

    def grid(self, step: float) -> GridSpec:
        """The verification grid at ``step`` (deg)."""
        return full_grid(step, self.span_deg, self.q2_span_deg)


@dataclasses.dataclass(frozen=True)
class RandomSearchOptions:
    """The random search's seed (it simulates as many candidates as the gradient run)."""

    seed: int = 0


@dataclasses.dataclass(frozen=True)
class TuneVolume(VolumeOptions):
    """The ``[volume]`` table of a tuning config with ``goal.kind = "volume"``: the box and the
    recount's estimate (:class:`~jaxacrobot.drivers.volume.VolumeOptions`), and the training sample.

    Attributes:
        training_samples: the fixed training set: the first points of one scrambled Sobol'
            sequence of the box (seeded by ``seed``); the surrogate simulates them and the tuners
            count them exactly, as the count goal does its grid. The recount estimates the
            reported design's volume from ``samples`` fresh points (seeds from ``seed + 1``).
    """

    training_samples: int = 1024
    slice_points: int = 0

    def __post_init__(self):
        super().__post_init__()
        v = self.training_samples
        if isinstance(v, bool) or not isinstance(v, int) or v < 16:
            raise FieldError("TuneVolume", "training_samples", f"expected an integer >= 16, got {v!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TuneSpec:
    """A tuning experiment (see the module docstring for the TOML form).

    Attributes:
        model: the start's model.
        controller: the start's controller design.
        variable: the tuned fields.
        constraint: the actuator constraint every design is measured under.
        validation: the candidate checks (:mod:`jaxacrobot.tune.validation`).
        setpoint: the set point (the robot's; upright otherwise).
        plant: the simulated plant (fidelity ``"ideal"`` or ``"lag"``, no model error).
        goal: what to optimize.
        surrogate: the differentiable surrogate's settings.
        synthesis: how the loop synthesizes H-infinity designs.
        optimizer: the gradient loop.
        random_search: the baseline search.
        grid: the training grid.
        verify: the exact recount's grids.
        criteria: the paper's criteria.
        sim: the exact sweeps' step and devices.
        baseline: designs measured next to the tuned one.
        name: a label.
        volume: ``goal.kind = "volume"``: the box, its training sample and the recount.
    """

    model: AcrobotParams = dataclasses.field(metadata={"presets": PRESETS})
    controller: Design
    variable: tuple[Variable, ...]
    constraint: Constraint = Constraint()
    setpoint: SetPoint = SetPoint()
    plant: PlantSpec = PlantSpec()
    goal: Goal = Goal()
    surrogate: SurrogateSpec = SurrogateSpec()
    synthesis: HinfSynthesisOptions = HinfSynthesisOptions()
    optimizer: OptimizerSpec = OptimizerSpec()
    random_search: RandomSearchOptions = RandomSearchOptions()
    grid: GridSpec = GridSpec()
    verify: VerifyOptions = VerifyOptions()
    criteria: Criteria = Criteria()
    sim: SimOptions = SimOptions()
    baseline: tuple[Baseline, ...] = ()
    name: str = ""
    validation: Validation = Validation()
    volume: TuneVolume | None = None

    def __post_init__(self):
        robot = self.model.actuator is not None
        boxed = self.goal.kind in ("volume", "certified")
        if boxed != (self.volume is not None):
            kind = self.goal.kind if boxed else "volume"
            raise FieldError("", "volume" if boxed else "goal.kind",
                             f"goal.kind = \"{kind}\" and a [volume] table go together")
        if self.volume is not None:
            check_box_states(self.volume.box, make_plant(self.model, self.plant.fidelity).state_names)
        if robot and self.setpoint.q1_deg is None:
            raise FieldError("", "setpoint.q1_deg", "required for the robot (e.g. 45)")
        if robot and not 0.0 < self.setpoint.q1_deg < 90.0:
            raise FieldError("", "setpoint.q1_deg", f"expected a set point in (0, 90) deg, got {self.setpoint.q1_deg!r}")
        if not robot and self.setpoint.q1_deg not in (None, 90.0):
            raise FieldError("", "setpoint.q1_deg", "Spong's and the wheeled Acrobot balance upright only (90)")
        if self.plant.fidelity not in ("ideal", "lag"):
            raise FieldError("", "plant.fidelity", f"tuning simulates \"ideal\" or \"lag\", got {self.plant.fidelity!r}")
        if self.plant.fidelity == "lag" and not robot:
            raise FieldError("", "plant.fidelity", "\"lag\" is the robot's plant (its actuator)")
        if (self.plant.mass_scale, self.plant.inertia_scale) != (1.0, 1.0):
            raise FieldError("", "plant.mass_scale", "a tuning run designs and simulates one model (no model error)")
        if isinstance(self.controller, Hinf) and self.plant.fidelity != "lag":
            raise FieldError("", "plant.fidelity", "an H-infinity design is tuned on the robot's torque-lag plant; "
                             "set fidelity = \"lag\"")
        if isinstance(self.controller, Hinf) and self.constraint.gain_norm_max is not None:
            raise FieldError("", "constraint.gain_norm_max", "bounds a state-feedback gain; an H-infinity "
                             "design's gains follow from its weights")
        if (self.constraint.torque_limit_Nm is None and self.constraint.gain_norm_max is None
                and self.constraint.force_limit is None and not self.constraint.robust
                and self.plant.fidelity == "ideal"):
            raise FieldError("", "constraint", "give torque_limit_Nm, force_limit, gain_norm_max and/or "
                             "robust_mass_inertia (with unlimited torque, larger gains always enlarge the basin)")
        if self.constraint.force_limit is not None and not robot:
            raise FieldError("", "constraint.force_limit", "limits a cylinder's force: needs a model with an actuator "
                             "(the robot)")
        if isinstance(self.controller, OutputFeedback) and self.controller.init == "observer":
            # the observer-based start, computed from the model at the set point: the resolved
            # config holds its matrices (the tuned fields)
            try:
                resolved = self.controller.resolve(self.model, self.q1)
            except ValueError as err:
                raise FieldError("", "controller.observer", str(err).split(": ", 1)[-1]) from None
            object.__setattr__(self, "controller", resolved)
        if isinstance(self.controller, ScheduledGains):
            if not robot:
                raise FieldError("", "controller.kind", "a gain schedule is placed at set points of the robot")
            if self.controller.init == "lqr":  # likewise: the LQR gains at the knots
                try:
                    resolved = self.controller.resolve(self.model)
                except ValueError as err:
                    msg = str(err).split(": ", 1)[-1]
                    raise FieldError("", "controller.q1_deg", msg) from None
                object.__setattr__(self, "controller", resolved)
        if self.goal.set_points_deg is not None:
            if not robot:
                raise FieldError("", "goal.set_points_deg", "sums basins at set points of the robot (a model with an "
                                 "actuator)")
            for i, q in enumerate(self.goal.set_points_deg):
                try:
                    equilibrium(self.model, math.radians(float(q)))
                except ValueError as err:
                    raise FieldError("", f"goal.set_points_deg[{i}]", str(err).split(": ", 1)[-1]) from None
        if self.criteria.reference != "set_point":
            raise FieldError("", "criteria.reference", "tuning counts against the set point (\"set_point\")")
        try:
            par = self.parametrization()
        except FieldError as err:
            raise FieldError("", err.path, err.message) from None
        if self.goal.kind == "minimize":
            if self.goal.variable not in par.names or par.variables[par.index(self.goal.variable)].scale != "bounded":
                raise FieldError("", "goal.variable", f"{self.goal.variable!r} must be one of the [[variable]] paths, "
                                 "with scale = \"bounded\"")
        names = [b.name for b in self.baseline]
        for i, b in enumerate(self.baseline):
            if names.index(b.name) != i:
                raise FieldError("", f"baseline[{i}].name", f"{b.name!r} given twice")
            try:
                self.baseline_candidate(b)
            except ValueError as err:
                raise FieldError("", f"baseline[{i}].set", str(err)) from None

    @property
    def q1(self) -> float | None:
        return self.setpoint.q1 if self.model.actuator is not None else None

    @property
    def set_points(self) -> tuple[float | None, ...]:
        """The set points (rad) whose basins the goal sums: ``goal.set_points_deg``, else ``(q1,)``."""
        if self.goal.set_points_deg is None:
            return (self.q1,)
        return tuple(math.radians(float(q)) for q in self.goal.set_points_deg)

    def candidate(self) -> Candidate:
        return Candidate(model=self.model, controller=self.controller)

    def parametrization(self) -> Parametrization:
        return Parametrization(self.candidate(), self.variable)

    def baseline_candidate(self, b: Baseline) -> Candidate:
        c = Candidate(model=self.model, controller=b.controller)
        for path in b.set:
            if not path.startswith("model."):
                raise ValueError(f"{path}: a baseline sets fields of the model (its controller is given whole)")
        return replace_paths(c, [(path, float(value)) for path, value in b.set.items()])

    @property
    def simulations(self) -> int:
        """Grid simulations of the gradient run, and so of the random search."""
        return self.optimizer.iterations + 1


def config_key(spec: TuneSpec) -> str:
    """A hash of the resolved config: checkpoints resume only the run they belong to."""
    return hashlib.sha256(to_toml(dump(spec)).encode()).hexdigest()


def _set_point(spec: TuneSpec, p: AcrobotParams, q1: float | None = None) -> np.ndarray:
    """The simulated plant's set point for the model ``p`` (at ``q1``, default the config's)."""
    return np.asarray(make_plant(p, spec.plant.fidelity).set_point(spec.q1 if q1 is None else q1)[0])


def training_set(spec: TuneSpec):
    """The initial states the surrogate trains on and the tuners count: the ``[grid]``
    (:class:`~jaxacrobot.roa.grid.GridSpec`), or under ``goal.kind = "volume"`` the fixed sample
    of the box (:class:`~jaxacrobot.roa.volume.SampleSet`)."""
    if spec.volume is None:
        return spec.grid
    names = make_plant(spec.model, spec.plant.fidelity).state_names
    return sample_box(spec.volume.box, names, spec.volume.training_samples, spec.volume.seed)


def build_problem(spec: TuneSpec, synthesis: HinfSynthesisOptions | None = None) -> Problem:
    """The experiment's :class:`~jaxacrobot.tune.objective.Problem` (training grid, surrogate)."""
    x0s = training_set(spec).initial_states(_set_point(spec, spec.model))
    sur = spec.surrogate
    sur = dataclasses.replace(sur, limit_deg=spec.criteria.limit_deg)
    # the q2 offsets every counted grid spans: the working range of a validated candidate covers them
    q2 = spec.verify.q2_span
    q2_lo, q2_hi = spec.grid.q2_deg[:2] if spec.volume is None else spec.volume.q2_deg
    q2_span = (math.radians(min(q2_lo, -q2)), math.radians(max(q2_hi, q2)))
    return Problem(spec.parametrization(), spec.constraint, spec.goal, x0s, sur, q1=spec.q1,
                   fidelity=spec.plant.fidelity, synthesis=synthesis or spec.synthesis,
                   penalty=spec.optimizer.penalty, devices=spec.sim.devices, validation=spec.validation,
                   q2_span=q2_span, box=spec.volume.box if spec.goal.kind == "certified" else None)


# --------------------------------------------------------------------------- designs


class _Designs:
    """Concrete designs of the run's candidates: the plant model and the controller.

    H-infinity designs are re-synthesized at hinfsyn's default bisection (gamma in 1e-6 ..
    1e6, rtol 1e-7) for reporting and recounting, with every weight cutoff a log-scale
    variable, in one compiled program per design (shared by every cutoff setting).
    """

    _CUTOFFS = ("fc1", "fc2", "fh", "fn")

    def __init__(self, spec: TuneSpec, problem: Problem):
        self.spec, self.problem = spec, problem
        self._builders: dict = {}

    def _hinf_builder(self, c: Candidate):
        shape = (id(c.model), dataclasses.replace(c.controller, weights=Weights()))
        if shape not in self._builders:
            full = Parametrization(c, tuple(Variable(f"controller.weights.{n}") for n in self._CUTOFFS))
            report = dataclasses.replace(self.problem, parametrization=full, synthesis=HinfSynthesisOptions())

            def build(logc):
                r = realize(report, full.candidate_at(tuple(logc[i] for i in range(len(self._CUTOFFS)))))
                return r.controller, r.ok, r.info

            self._builders[shape] = (c.model, jax.jit(build))
        return self._builders[shape][1]

    def of_candidate(self, c: Candidate) -> dict:
        """``{"model", "controller", "ok", "synthesis"}`` of a concrete candidate."""
        if isinstance(c.controller, Hinf):
            w = c.controller.weights
            ctrl, ok, info = self._hinf_builder(c)(jnp.log(jnp.asarray([float(getattr(w, n)) for n in self._CUTOFFS])))
            # the set point evaluated as every other driver evaluates it (the grid's centre
            # included); inside the compiled builder it can differ in the last bit
            x4, tau = equilibrium(c.model, self.problem.q1)
            ctrl = LinearController(*(np.asarray(m) for m in (ctrl.A, ctrl.B, ctrl.C, ctrl.D)), np.asarray(x4),
                                    float(tau))
            return {"model": c.model, "controller": ctrl, "ok": bool(ok),
                    "synthesis": {"gamma": float(info["gamma"]), "gamma_opt": float(info["gamma_opt"]),
                                  "bisection": "hinfsyn defaults (gamma in 1e-6..1e6, rtol 1e-7)"}}
        r = realize(self.problem, c)
        return {"model": c.model, "controller": r.controller, "ok": bool(r.ok), "synthesis": None}

    def of_theta(self, theta) -> dict:
        par = self.problem.parametrization
        values = [float(v) for v in par.values(theta)]
        c = replace_paths(par.candidate, list(zip(par.names, values)))
        d = self.of_candidate(c)
        d["values"] = dict(zip(par.names, values))
        return d


def closed_loop_poles(spec: TuneSpec, p, controller, q1: float | None = None) -> dict:
    """Eigenvalues of the linearized closed loop (simulated plant + controller) at the set point
    (``q1``, default the config's).

    ``max_abs_eig_x_dt`` is the fastest pole's ``|lambda| dt`` at the surrogate's step: RK4 is
    stable on the negative real axis up to 2.79 and on the imaginary axis up to 2.83.
    """
    x_eq = _set_point(spec, p, q1)
    F = closed_loop(make_plant(p, spec.plant.fidelity), controller)
    xi = jnp.concatenate([jnp.asarray(x_eq), jnp.zeros(controller.state_size, dtype=jnp.float64)])
    eig = np.linalg.eigvals(np.asarray(jax.jacfwd(F)(xi)))
    return {"max_real_eig": float(np.max(eig.real)), "max_abs_eig": float(np.max(np.abs(eig))),
            "max_abs_eig_x_dt": float(np.max(np.abs(eig)) * spec.surrogate.dt), "surrogate_dt": spec.surrogate.dt,
            "stable": bool(np.max(eig.real) < 0)}


def _entry(spec: TuneSpec, d: dict, extra: dict, q1: float | None = None) -> dict:
    norm = float(np.linalg.norm(np.ravel(np.asarray(d["controller"].direct_gain()))))
    entry = {
        **extra,
        "values": d.get("values"),
        "model": model_document(d["model"]),
        "controller": to_dict(d["controller"]),
        "synthesis": d.get("synthesis"),
        "gain_norm": norm,
    }
    c = spec.constraint
    g = math.nan
    if c.robust:
        q = spec.q1 if q1 is None else q1
        alpha = np.asarray(robust_abscissae(d["controller"], d["model"], q, spec.plant.fidelity,
                                            c.robust_mass_inertia))
        g = (float(np.max(alpha)) + c.robust_decay) / c.robust_scale
        entry["robust"] = {"models": [list(m) for m in corner_scales(c.robust_mass_inertia)],
                           "max_real_eig": alpha.tolist(), "g": g}
    entry["feasible"] = bool(c.admits(bool(d["ok"]), norm, g))
    if spec.plant.fidelity == "lag":
        entry["closed_loop"] = closed_loop_poles(spec, d["model"], d["controller"], q1)
    return entry


# --------------------------------------------------------------------------- exact counts


class _Cache:
    """Exact counts already computed by this run (JSON in the work folder), so a resume skips them."""

    def __init__(self, path: Path | None):
        self.path = path
        self.data = json.loads(path.read_text()) if path is not None and path.is_file() else {}

    def get(self, key):
        return self.data.get(key)

    def put(self, key, value):
        self.data[key] = value
        if self.path is not None:
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps(self.data))
            os.replace(tmp, self.path)


def _count(cache: _Cache, spec: TuneSpec, key: str, d: dict, grid: GridSpec, q1: float | None = None) -> dict:
    hit = cache.get(key)
    if hit is not None:
        return hit
    p = d["model"]
    plant = spec.constraint.plant(make_plant(p, spec.plant.fidelity), smooth=False)
    res = exact_count(plant, d["controller"], _set_point(spec, p, q1), grid, spec.criteria, spec.sim.dt,
                      devices=spec.sim.devices or None, early_retirement=spec.sim.early_retirement,
                      fragility_rad=spec.sim.fragility_rad)
    out = {"count": res["count"], "total": res["total"], "fragile_count": res["fragile_count"],
           "count_range": res["count_range"], "certified_early": res["certified_early"],
           "sweep_s": res["sweep_s"], "converged": res["converged"].astype(int).tolist(),
           "q1_offsets_deg": res["q1_offsets_deg"].tolist(), "q2_offsets_deg": res["q2_offsets_deg"].tolist()}
    cache.put(key, out)
    return out


def _record(entry: dict, grid: str, c: dict) -> None:
    """A design entry's per-grid fields from its exact count ``c`` (:func:`_count`)."""
    for key in ("count", "count_range", "fragile_count", "certified_early", "sweep_s"):
        entry.setdefault(key, {})[grid] = c.get(key)


def _csv(rows: list) -> bytes:
    if not rows:
        return b""
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in cols})
    return buf.getvalue().encode()


def _grid_name(step: float) -> str:
    return f"{step:g}deg"


def maps_total(step: float, span: float = 180.0, q2_span: float | None = None) -> int:
    n = int(round(2.0 * span / step)) + 1
    n2 = n if q2_span is None else int(round(2.0 * q2_span / step)) + 1
    return n * n2


def _bisect(spec: TuneSpec, problem: Problem, designs: _Designs, cache: _Cache, tuned: dict, bar) -> dict:
    """Exact bisection of the minimized variable with the other variables held at the tuned
    values: the smallest value whose design meets the gain bound and whose exact
    training-grid count reaches the coverage."""
    par = problem.parametrization
    goal = spec.goal
    var = par.variables[par.index(goal.variable)]
    gmax = spec.constraint.gain_norm_max
    total = int(np.asarray(problem.x0s).shape[0])
    need = goal.coverage * total
    trials = []

    def design_at(v: float) -> dict:
        c = replace_paths(par.candidate, [(w.path, float(v) if w.path == goal.variable else tuned["values"][w.path])
                                          for w in par.variables])
        d = designs.of_candidate(c)
        d["values"] = {**tuned["values"], goal.variable: float(v)}
        return d

    def ok(v: float) -> bool:
        d = design_at(v)
        norm = float(np.linalg.norm(np.ravel(np.asarray(d["controller"].direct_gain()))))
        if not d["ok"] or (gmax is not None and norm > gmax):
            trials.append({"value": v, "gain_norm": norm, "feasible": False, "count": None})
            return False
        c = _count(cache, spec, f"bisect@{v!r}", d, spec.grid)["count"]
        trials.append({"value": v, "gain_norm": norm, "feasible": True, "count": c})
        bar(len(trials), goal.bisect_steps + 2, f"{goal.variable} = {v:.4f}: {c}/{total}")
        return c >= need

    lo, hi = var.lo, var.hi
    v_t = float(tuned["values"][goal.variable])
    found = lo_v = None
    if ok(v_t):
        hi_v, lo_v = v_t, lo
    elif ok(hi - 1e-9 * (hi - lo)):
        hi_v, lo_v = hi - 1e-9 * (hi - lo), v_t
    else:
        hi_v = None
    if hi_v is not None:
        for _ in range(goal.bisect_steps):
            mid = 0.5 * (lo_v + hi_v)
            if ok(mid):
                hi_v = mid
            else:
                lo_v = mid
        found = hi_v
    return {"variable": goal.variable, "held": {k: v for k, v in tuned["values"].items() if k != goal.variable},
            "trials": trials, "min_verified": found, "largest_failing": lo_v if found is not None else None,
            "coverage_target": goal.coverage, "grid": _grid_name(spec.grid.q1_deg[2]),
            "design": None if found is None else design_at(found)}


# --------------------------------------------------------------------------- the run


def run_tune(spec: TuneSpec, out_dir, *, resume: bool = True, progress: bool | None = None,
             max_new_iterations: int | None = None, provenance: dict | None = None) -> dict | None:
    """Run a tuning experiment; write its outputs to ``out_dir``; return ``result.json``'s document.

    Args:
        spec: the experiment.
        out_dir: output folder (its files are replaced when the run completes).
        resume: continue from this config's checkpoints if present (else start afresh).
        progress: progress bars on stderr (default: when stderr is a terminal).
        max_new_iterations: stop after this many new gradient iterations, leaving the
            checkpoint (returns None); for tests and time-boxed sessions.
        provenance: the result's ``"provenance"`` entry (:func:`jaxacrobot.drivers.provenance.record`).
    """
    if spec.goal.kind in ("volume", "certified"):
        raise ConfigError("goal.kind: the full tuning run (gradient loop, random search, baselines, maps) counts "
                          f"grids; tune a {spec.goal.kind} goal with --method NAME --budget-s S")
    if spec.goal.set_points_deg is not None:
        raise ConfigError("goal.set_points_deg: the full tuning run (gradient loop, random search, baselines, maps) "
                          "counts one set point; run a problem of several with --method NAME --budget-s S")
    t_start = time.perf_counter()
    out = Path(out_dir)
    key = config_key(spec)
    work = out.parent / f".{out.name}.partial-{key[:12]}"
    if process_count() > 1:
        # every process must run the same computations in the same order (their sweeps exchange
        # results), so none resumes from checkpoints another may not see; process 0 keeps its
        # work folder where a single process does, the others a private one they remove
        resume = False
        if not is_writer():
            work = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-{key[:12]}-p{process_index()}-"))
    if not resume and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    problem = build_problem(spec)
    par = problem.parametrization
    designs = _Designs(spec, problem)
    cache = _Cache(work / "exact.json")
    total = int(np.asarray(problem.x0s).shape[0])
    label = spec.name or "tune"
    bar_of = lambda what: Progress(f"{label}: {what}", enabled=progress)

    def exact_theta(theta):
        d = designs.of_theta(theta)
        return _count(cache, spec, f"history@{json.dumps([float(v) for v in theta])}", d, spec.grid)["count"]

    # 1. the gradient run
    bar = bar_of("gradient")
    res = optimize(problem, spec.optimizer, workdir=work, key=key,
                   exact=exact_theta if spec.optimizer.exact_every else None,
                   progress=lambda k, n, row: bar(k, n, f"hard {row['hard_count']}/{total} |K| {row['gain_norm']:.1f}"),
                   max_new_iterations=max_new_iterations)
    bar.close()
    if not res.finished:
        return None
    rows = res.rows
    # the rows carry each iteration's time, so a resumed run reports the whole gradient run
    tuning_s = sum(float(r.get("elapsed_s", 0.0)) for r in rows)
    tuned_idx = res.best if res.best is not None else len(rows) - 1

    # 2. random search with the same number of simulations
    rs_path = work / "random_search.json"
    t0 = time.perf_counter()
    if rs_path.is_file() and json.loads(rs_path.read_text()).get("key") == key:
        rs_doc = json.loads(rs_path.read_text())
    else:
        bar = bar_of("random search")
        sr = random_search(problem, spec.simulations, seed=spec.random_search.seed,
                           temperature=temperature_at(spec.optimizer, spec.optimizer.iterations),
                           progress=lambda k, n, row: bar(k, n, f"hard {row['hard_count']}/{total}"))
        bar.close()
        rs_doc = {"key": key, "rows": sr.rows, "best": sr.best, "draws": sr.draws,
                  "elapsed_s": round(time.perf_counter() - t0, 3)}
        rs_path.write_text(json.dumps(rs_doc))
    search_s = rs_doc["elapsed_s"]

    # 3. the designs, all under the same constraint
    entries, concrete = {}, {}
    concrete["start"] = designs.of_theta(par.init())
    entries["start"] = _entry(spec, concrete["start"], {})
    concrete["tuned"] = designs.of_theta(theta_of_row(problem, rows[tuned_idx]))
    entries["tuned"] = _entry(spec, concrete["tuned"], {"iteration": rows[tuned_idx]["iteration"],
                                                        "surrogate_hard_count": rows[tuned_idx]["hard_count"]})
    if rs_doc["best"] is not None:
        rb = rs_doc["rows"][rs_doc["best"]]
        concrete["random_search"] = designs.of_theta(theta_of_row(problem, rb))
        entries["random_search"] = _entry(spec, concrete["random_search"],
                                          {"sample": rb["iteration"], "surrogate_hard_count": rb["hard_count"]})
    for b in spec.baseline:
        c = spec.baseline_candidate(b)
        d = designs.of_candidate(c)
        d["values"] = {n: float(get_path(c, n)) for n in par.names if _has_path(c, n)}
        concrete[f"baseline:{b.name}"] = d
        entries[f"baseline:{b.name}"] = _entry(spec, d, {"design": dump(b.controller), "set": dict(b.set)})

    # 4. exact recount on every verification grid
    t0 = time.perf_counter()
    maps = {}
    n_jobs = len(entries) * len(spec.verify.grids_deg)
    bar = bar_of("exact recount")
    done = 0
    for step in spec.verify.grids_deg:
        gname = _grid_name(step)
        for name, e in entries.items():
            c = _count(cache, spec, f"{name}@{gname}", concrete[name], spec.verify.grid(step))
            _record(e, gname, c)
            maps[(name, gname)] = c
            done += 1
            bar(done, n_jobs, f"{name} on {gname}: {c['count']}/{c['total']}")
    bar.close()

    # 5. co-design: exact bisection of the minimized variable with the others held
    bisection = None
    if spec.goal.kind == "minimize" and spec.goal.bisect_steps > 0:
        bar = bar_of(f"bisection on {spec.goal.variable}")
        bisection = _bisect(spec, problem, designs, cache, concrete["tuned"], bar)
        bar.close()
        d = bisection.pop("design")
        if d is not None:
            e = _entry(spec, d, {})
            for step in spec.verify.grids_deg:
                gname = _grid_name(step)
                c = _count(cache, spec, f"bisected@{gname}", d, spec.verify.grid(step))
                _record(e, gname, c)
                maps[("bisected", gname)] = c
            entries["bisected"] = e
    verify_s = time.perf_counter() - t0

    doc = _result_doc(spec, entries, rows, rs_doc, bisection,
                      {"tuning_s": round(tuning_s, 1), "random_search_s": round(search_s, 1),
                       "verify_s": round(verify_s, 1), "total_s": round(time.perf_counter() - t_start, 1),
                       "devices": len(jax.devices()) if not spec.sim.devices else spec.sim.devices,
                       "backend": jax.default_backend()})

    # 6. outputs, all at once
    if provenance is not None:
        doc["provenance"] = provenance
    reported = doc["reported_design"]
    gfirst = _grid_name(spec.verify.grids_deg[0])
    files = {
        "result.json": json_bytes(doc),
        "history.csv": _csv(rows),
        "random_search.csv": _csv(rs_doc["rows"]),
        "config.toml": to_toml(dump(spec)).encode(),
        "history.png": lambda path: figures.plot_history(
            rows, rs_doc["rows"], total, path, title=f"{label}: surrogate and exact counts",
            minimized=spec.goal.variable, gain_norm_max=spec.constraint.gain_norm_max,
            coverage=spec.goal.coverage if spec.goal.kind == "minimize" else None),
    }
    for name in ("start", reported):
        m = maps[(name, gfirst)]
        e = entries[name]
        x_eq = e["controller"]["x_eq"]
        map_doc = {"q1_offsets_deg": m["q1_offsets_deg"], "q2_offsets_deg": m["q2_offsets_deg"],
                   "converged": m["converged"], "count": m["count"], "total": m["total"],
                   "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
                   "controller": e["controller"], "model": e["model"]}
        files[f"roa_{name}_{gfirst}.png"] = (lambda md: (lambda path: figures.plot_map(md, path)))(map_doc)
    write_outputs(out, files)
    shutil.rmtree(work, ignore_errors=True)
    return doc


def _has_path(c, path: str) -> bool:
    try:
        get_path(c, path)
        return True
    except ValueError:
        return False


def _result_doc(spec: TuneSpec, entries, rows, rs_doc, bisection, timing) -> dict:
    reported = "bisected" if "bisected" in entries else "tuned"
    top = entries[reported]
    grids = [_grid_name(s) for s in spec.verify.grids_deg]
    span, q2_span = spec.verify.span_deg, spec.verify.q2_span
    baselines = {k.split(":", 1)[1]: v for k, v in entries.items() if k.startswith("baseline:")}
    rs = entries.get("random_search")
    totals = {g: maps_total(st, span, q2_span) for g, st in zip(grids, spec.verify.grids_deg)}
    return {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "name": spec.name,
        "goal": dump(spec.goal),
        "variables": [dump(v) for v in spec.variable],
        "reported_design": reported,
        "values": top["values"],
        "model": top["model"],
        "controller": top["controller"],
        "gain_norm": top["gain_norm"],
        "feasible": top["feasible"],
        "constraint": dump(spec.constraint),
        "plant": dump(spec.plant),
        "grid": {"training": dump(spec.grid),
                 "verify": {_grid_name(s): {"q1_deg": [-span, span, s], "q2_deg": [-q2_span, q2_span, s]}
                            for s in spec.verify.grids_deg},
                 "offsets_from": "the set point" if spec.q1 is not None else "upright",
                 **({"set_point_deg": spec.setpoint.q1_deg} if spec.q1 is not None else {})},
        "criteria": {**dump(spec.criteria), "dt": spec.sim.dt, "integrator": "rk4",
                     "early_retirement": spec.sim.early_retirement, "zero_initial_velocities": True},
        "surrogate": {**dump(spec.surrogate), "margin": "log(level^2) - log(V(x_T) + 1e-12 level^2), "
                      "V = dq1^2 + dq2^2 + w^2 (dq1dot^2 + dq2dot^2) (rad, s)",
                      "soft_count": "sum sigmoid(margin / temperature)" if spec.surrogate.score == "final"
                      else "sum of time-averaged sigmoid(margin(x_t) / temperature)",
                      "hard_count": "#(margin > 0)", "integrator": "rk4",
                      "plant": (("torque-lag, " if spec.plant.fidelity == "lag" else "")
                                + ("smooth saturation" if spec.constraint.torque_limit_Nm is not None
                                   else "no torque limit")
                                + (", smooth force limit" if spec.constraint.force_limit is not None else ""))},
        "optimizer": {**dump(spec.optimizer), "method": "adam"},
        "count_before": entries["start"]["count"],
        "count_after": top["count"],
        "total": totals,
        "start": entries["start"],
        "tuned": entries["tuned"],
        "baselines": baselines,
        "random_search": None if rs is None else {**rs, "simulations": len(rs_doc["rows"]),
                                                  "draws": rs_doc["draws"], "seed": spec.random_search.seed},
        "gradient_simulations": len(rows),
        "bisection": bisection,
        "bisected": entries.get("bisected"),
        "comparison": comparison_table(entries, reported, grids, spec.goal, totals),
        "history_summary": {"iterations": spec.optimizer.iterations,
                            "selected_iteration": entries["tuned"].get("iteration"),
                            "nonfinite_gradients": sum(1 for r in rows if r.get("grad_finite") is False),
                            "exact_counts": [[r["iteration"], r["exact_count"]] for r in rows
                                             if r.get("exact_count", "") != ""]},
        "timing_s": timing,
    }


def comparison_table(entries: dict, reported: str, grids: list, goal: Goal, totals: dict) -> dict:
    """Exact counts side by side, and whether the reported design beats each other design.

    ``entries`` maps ``start``, ``tuned``, ``random_search``, ``baseline:<name>`` (and
    ``bisected``) to design entries with ``count`` ``{grid: n}``, ``values`` and ``feasible``.
    For ``minimize`` the minimized variable is compared too: a design qualifies on a grid when
    it is feasible and covers ``coverage`` of it.
    """
    top = entries[reported]
    others = {k: v for k, v in entries.items() if k != reported and v is not None}
    base = {k: v for k, v in others.items() if k.startswith("baseline:")}
    rs = others.get("random_search")
    out = {}
    for g in grids:
        after = top["count"][g]
        out[g] = {
            reported: after,
            **{k: v["count"][g] for k, v in others.items()},
            "reported_beats_all_baselines": bool(base) and all(after > b["count"][g] for b in base.values()),
            "reported_beats_random_search": rs is not None and after > rs["count"][g],
        }
    if goal.kind == "minimize":
        var = goal.variable
        cmp = {}
        for k, v in {reported: top, **others}.items():
            cmp[k] = {var: (v.get("values") or {}).get(var), "feasible": v["feasible"],
                      "covers": {g: bool(v["count"][g] >= goal.coverage * totals[g]) for g in grids}}
        g0 = grids[0]
        ok = lambda k: cmp[k]["feasible"] and cmp[k]["covers"][g0]
        if rs is not None and ok("random_search") and ok("tuned"):
            cmp["gradient_minus_random_search"] = cmp["tuned"][var] - cmp["random_search"][var]
        cmp["note"] = (f"{var} of the gradient run (tuned) and of the random search, both chosen on the "
                       "surrogate; 'bisected' refines the tuned design's value with exact sweeps, a step the "
                       "random search did not get")
        out["minimized"] = cmp
    return out


# --------------------------------------------------------------------------- one method, one budget


def exact_setting(spec: TuneSpec) -> ExactSetting:
    """How the tuners count exactly: the training grid, the criteria, the sweep's step and devices."""
    return ExactSetting(training_set(spec), spec.criteria, spec.sim.dt, spec.sim.early_retirement,
                        spec.sim.devices or None)


def run_method_tune(spec: TuneSpec, method: str, budget_s: float, seed: int) -> tuple[dict, dict]:
    """One budgeted run of a tuner (:func:`jaxacrobot.tune.tuners.run_method`), then the exact
    recount of the design it reports on every verification grid (after the budget, not part of it).

    Returns:
        ``(document, files)``: ``result.json``'s document (``format`` and ``version`` of a tune
        result, so ``jaxacrobot export`` reads it) and the files to write (``result.json``,
        ``trace.csv``, ``config.toml``).
    """
    problem = build_problem(spec)
    res = run_method(problem, method, budget_s=budget_s, seed=seed, exact=exact_setting(spec),
                     optimizer=spec.optimizer)
    t0 = time.perf_counter()
    entry = None
    counts = {}
    by_set_point = None
    if res.theta is not None:
        d = _Designs(spec, problem).of_theta(res.theta)
        entry = _entry(spec, d, {})
        cache = _Cache(None)
        if spec.volume is None and spec.goal.set_points_deg is None:  # a volume: estimated below
            for step in spec.verify.grids_deg:
                gname = _grid_name(step)
                counts[gname] = _count(cache, spec, gname, d, spec.verify.grid(step))["count"]
        elif spec.goal.set_points_deg is not None:  # placed at every set point, counted there, summed
            by_set_point = []
            for q_deg, part in zip(spec.goal.set_points_deg, problem.parts):
                dq = _Designs(spec, part).of_theta(res.theta)
                eq = _entry(spec, dq, {}, part.q1)
                row = {"q1_deg": q_deg, "feasible": eq["feasible"], "gain_norm": eq["gain_norm"],
                       "controller": eq["controller"], "count": {}}
                if "closed_loop" in eq:
                    row["closed_loop"] = eq["closed_loop"]
                for step in spec.verify.grids_deg:
                    gname = _grid_name(step)
                    row["count"][gname] = _count(cache, spec, f"{gname}@{q_deg}", dq, spec.verify.grid(step),
                                                 part.q1)["count"]
                by_set_point.append(row)
            counts = {_grid_name(st): sum(r["count"][_grid_name(st)] for r in by_set_point)
                      for st in spec.verify.grids_deg}
            entry["feasible"] = entry["feasible"] and all(r["feasible"] for r in by_set_point)
        entry["count"] = counts
    volumes = certified = None
    if spec.goal.kind == "certified":  # the start's and the reported design's proven sets
        certified = {"start": _certified_entry(spec, problem, problem.parametrization.init())}
        if res.theta is not None:
            certified["reported"] = _certified_entry(spec, problem, res.theta)
    elif spec.volume is not None:  # the start's and the reported design's volume, from fresh samples
        start = _Designs(spec, problem).of_theta(problem.parametrization.init())
        volumes = {"start": _volume_estimate(spec, start)}
        if res.theta is not None:
            volumes["reported"] = _volume_estimate(spec, d)
    span, q2_span = spec.verify.span_deg, spec.verify.q2_span
    doc = {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "name": spec.name,
        "method": {"name": method, "seed": seed, "budget_s": res.budget_s, "chosen_by": res.chosen_by,
                   "selection_score": res.score, "wall_s": res.wall_s, "compile_s": res.compile_s,
                   "simulations": res.simulations, **res.counts, "info": res.info},
        "variables": [dump(v) for v in spec.variable],
        "found": entry is not None,
        "values": None if entry is None else entry["values"],
        "model": None if entry is None else entry["model"],
        "controller": None if entry is None else entry["controller"],
        "gain_norm": None if entry is None else entry["gain_norm"],
        "feasible": None if entry is None else entry["feasible"],
        **({"robust": None if entry is None else entry["robust"]} if spec.constraint.robust else {}),
        "count": counts,
        "total": {} if spec.volume is not None else
        {_grid_name(st): maps_total(st, span, q2_span) * len(spec.set_points) for st in spec.verify.grids_deg},
        **({"volume": volumes, "training_samples": spec.volume.training_samples} if volumes is not None else {}),
        **({"certified": certified} if certified is not None else {}),
        **({"set_points": by_set_point} if spec.goal.set_points_deg is not None else {}),
        "constraint": dump(spec.constraint),
        "goal": dump(spec.goal),
        "criteria": {**dump(spec.criteria), "dt": spec.sim.dt, "integrator": "rk4"},
        "timing_s": {"method_s": res.wall_s, "recount_s": round(time.perf_counter() - t0, 1),
                     "devices": len(jax.devices()) if not spec.sim.devices else spec.sim.devices,
                     "backend": jax.default_backend()},
    }
    trace = "elapsed_s,best_score\n" + "".join(f"{t},{b}\n" for t, b in res.trace)
    files = {"result.json": json_bytes(doc), "trace.csv": trace.encode(), "config.toml": to_toml(dump(spec)).encode()}
    return doc, files


def _certified_entry(spec: TuneSpec, problem: Problem, theta) -> dict:
    """A design's proven set in the ``[volume]`` box (:func:`jaxacrobot.tune.certified.certified_scores`,
    the tuners' own score) and its share's smooth upper bound (the band ellipsoid's)."""
    th = np.asarray(theta, dtype=np.float64)[None]
    sc = certified_scores(problem, th, spec.sim.dt, spec.criteria.tolerance_deg, seed=spec.volume.seed)
    log_share, _, _ = surrogate_fn(problem, spec.sim.dt, spec.criteria.tolerance_deg).value(th[0])
    return {"fraction": None if not sc.feasible[0] else float(sc.fraction[0]), "exact": bool(sc.exact[0]),
            "proven_level": None if not np.isfinite(sc.level[0]) else float(sc.level[0]),
            "feasible": bool(sc.feasible[0]), "band_bound": float(np.exp(log_share)),
            "what": "the share of the [volume] box inside the design's proven invariant set (docs/certificate.md); "
                    "band_bound: the ellipsoid at the tolerance band's level, an upper bound the proof may not reach"}


def _volume_estimate(spec: TuneSpec, d: dict) -> dict:
    """A design's basin volume in the ``[volume]`` box from fresh samples (seeds from ``seed + 1``)."""
    v = spec.volume
    p = d["model"]
    plant = spec.constraint.plant(make_plant(p, spec.plant.fidelity), smooth=False)
    x_eq = _set_point(spec, p)
    cert = None
    if spec.sim.early_retirement:
        cert = certify(plant, d["controller"], x_eq, dt=spec.sim.dt, tolerance_deg=spec.criteria.tolerance_deg)
    res = volume(plant, d["controller"], x_eq, v.box, samples=v.samples, dt=spec.sim.dt, criteria=spec.criteria,
                 replicates=v.replicates, seed=v.seed + 1, certificate=cert, devices=spec.sim.devices or None,
                 batch=v.batch)
    e = res.estimate
    return {"fraction": e.fraction, "ci95": list(e.ci95), "samples": e.samples, "replicates": v.replicates,
            "seed": v.seed + 1, "sweep_s": round(res.sweep_s, 3)}


def main(config_path, out_dir, *, resume: bool = True, overrides: tuple[str, ...] = ()) -> dict:
    """Run the tuning experiment of ``config_path`` into ``out_dir``; returns ``result.json``'s document.

    Raises:
        ConfigError: a bad config (the message starts with the key), before anything is written.
    """
    spec = load_toml(TuneSpec, config_path, overrides)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} exists and is not a directory")
    return run_tune(spec, out, resume=resume)
