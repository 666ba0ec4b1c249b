"""One tuning experiment from a config: tune, random search, exact recount, outputs.

:func:`main` is what ``jaxacrobot tune CONFIG --out DIR`` calls. The config is validated
completely before anything runs or is written; the outputs (``result.json``,
``history.csv``, ``random_search.csv``, ``history.png``, ROA maps, the resolved
``config.toml``) appear all at once (written to a temporary folder, then renamed).
While a run is in progress its checkpoints live in a hidden folder beside the output,
``.<out>.partial-<config hash>``; running the same config again resumes from it, and it
is removed when the run completes.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.config import ConfigError
from jaxacrobot.control.controllers import LinearController, StateFeedback, closed_loop
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.robot import plant_state, robot_lqr
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria
from jaxacrobot.tune.config import TuneConfig, config_key, load_tune_config, tune_to_toml
from jaxacrobot.tune.objective import Goal, Problem
from jaxacrobot.tune.optimize import optimize, temperature_at
from jaxacrobot.tune.parametrize import HinfCutoffs, LQRParametrization, RadiusBounds
from jaxacrobot.tune.plant import plants
from jaxacrobot.tune.search import random_search
from jaxacrobot.tune.verify import exact_count, full_grid

__all__ = ["main", "run_tune", "build_problem"]

_Q_INDEX = {"q1": 0, "q2": 1, "q1dot": 2, "q2dot": 3}


def plant_set_point(cfg: TuneConfig, p) -> np.ndarray:
    """The simulated plant's set point: the upright (rigid) or the robot's balance point at
    ``design.set_point_deg`` with its holding torque as ``tau2`` (lag)."""
    if cfg.constraint.fidelity == "lag":
        x4, tau = equilibrium(p, math.radians(cfg.design.set_point_deg))
        return np.asarray(plant_state(p, "lag", x4, tau))
    return np.asarray(upright(p)[0])


def build_problem(cfg: TuneConfig) -> Problem:
    """The config's :class:`~jaxacrobot.tune.objective.Problem` (parametrization, training grid)."""
    p = cfg.model.build()
    d = cfg.design
    if d.kind == "hinf":
        par = HinfCutoffs(base=p, q1_deg=d.set_point_deg, start=(d.fc1, d.fc2, d.fh, d.fn), tune=d.tune,
                          q1_range_deg=d.q1_range_deg, points=d.points, margin=d.margin,
                          gamma_range=d.gamma_range, rtol=d.rtol, log_spread=d.log_spread)
        grid = make_grid(plant_set_point(cfg, p), GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg))
        return Problem(par, cfg.constraint, Goal(cfg.goal.kind, cfg.goal.coverage), grid.x0, cfg.surrogate,
                       penalty=cfg.penalty, devices=cfg.devices)
    par = LQRParametrization(
        base=p, q_diag=d.Q, R=d.R,
        tune_q=tuple(_Q_INDEX[n] for n in d.tune if n in _Q_INDEX),
        tune_R="R" in d.tune,
        radius=None if d.r_bounds is None else RadiusBounds(*d.r_bounds),
        log_spread=d.log_spread,
    )
    x_eq, _ = upright(p)
    grid = make_grid(np.asarray(x_eq), GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg))
    return Problem(par, cfg.constraint, Goal(cfg.goal.kind, cfg.goal.coverage), grid.x0, cfg.surrogate,
                   penalty=cfg.penalty, devices=cfg.devices)


def _concrete(base, r: float):
    return dataclasses.replace(base, r=float(r))


def _state_feedback(p, K) -> StateFeedback:
    x_eq, u_eq = upright(p)
    return StateFeedback(jnp.asarray(np.asarray(K, dtype=float)), x_eq, u_eq)


def _lqr_gain(p, Q, R) -> np.ndarray:
    x_eq, u_eq = upright(p)
    A, B = linearize(p, x_eq, u_eq)
    return np.asarray(lqr(A, B, jnp.diag(jnp.asarray(Q, dtype=float)), jnp.asarray([[float(R)]])).K[0])


_ALL_CUTOFFS = ("fc1", "fc2", "fh", "fn")
_HINF_BUILDERS: dict = {}


def _hinf_builder(par: HinfCutoffs):
    """Jitted ``log cutoffs (4,) -> (Design, gamma_opt, gamma)`` at hinfsyn's default bisection
    (``1e-6 .. 1e6``, rtol 1e-7): the synthesis every reported and recounted controller gets,
    the one :func:`jaxacrobot.synth.design_hinf` runs. One compile for all of a run's designs."""
    full = dataclasses.replace(par, tune=_ALL_CUTOFFS, gamma_range=(1e-6, 1e6), rtol=1e-7)
    if full not in _HINF_BUILDERS:
        def build(logc):
            theta = {f"log_{n}": logc[i] for i, n in enumerate(_ALL_CUTOFFS)}
            res, _ = full.synthesize(theta)
            return full.build(theta), res.gamma_opt, res.gamma

        _HINF_BUILDERS[full] = jax.jit(build)
    return _HINF_BUILDERS[full]


def _hinf_design(par: HinfCutoffs, cutoffs: dict) -> dict:
    design, gopt, gamma = _hinf_builder(par)(jnp.log(jnp.asarray([float(cutoffs[n]) for n in _ALL_CUTOFFS])))
    c = design.controller
    ctrl = LinearController(*(np.asarray(m) for m in (c.A, c.B, c.C, c.D)), np.asarray(c.x_eq), float(c.u_eq))
    info = {"cutoffs_hz": {n: float(cutoffs[n]) for n in _ALL_CUTOFFS}, "gamma_opt": float(gopt),
            "gamma": float(gamma), "hinf_ok": bool(design.ok), "order": int(ctrl.state_size),
            "synthesis": "hinfsyn defaults (gamma in 1e-6..1e6, rtol 1e-7), margin "
                         f"{par.margin:g}, uncertainty {list(par.q1_range_deg)} deg, {par.points} points"}
    return {"acrobot": par.base, "controller": ctrl, "info": info}


def _design_of_theta(problem: Problem, theta: dict) -> dict:
    par = problem.parametrization
    if isinstance(par, HinfCutoffs):
        return _hinf_design(par, {n: float(v) for n, v in par.cutoffs(theta).items()})
    info = par.describe(theta)
    p = _concrete(par.base, info["r"])
    return {"acrobot": p, "K": np.asarray(info["K"]), "controller": _state_feedback(p, info["K"]), "info": info}


def closed_loop_poles(cfg: TuneConfig, p, controller) -> dict:
    """Eigenvalues of the linearized closed loop (simulated plant + controller) at the set point.

    ``max_abs_eig_x_dt`` is the fastest pole's ``|lambda| dt`` at the surrogate's step: RK4 is
    stable on the negative real axis up to 2.79 and on the imaginary axis up to 2.83.
    """
    x_eq = plant_set_point(cfg, p)
    hard = plants(cfg.constraint.fidelity)[1]
    from jaxacrobot.tune.plant import PlantParams

    pp = PlantParams(p, jnp.asarray(math.inf), jnp.asarray(8.0))
    F = closed_loop(lambda x, u: hard(pp, x, u), controller, x_eq.shape[0])
    xi = jnp.concatenate([jnp.asarray(x_eq), jnp.zeros(controller.state_size, dtype=jnp.float64)])
    eig = np.linalg.eigvals(np.asarray(jax.jacfwd(F)(xi)))
    return {"max_real_eig": float(np.max(eig.real)), "max_abs_eig": float(np.max(np.abs(eig))),
            "max_abs_eig_x_dt": float(np.max(np.abs(eig)) * cfg.surrogate.dt), "surrogate_dt": cfg.surrogate.dt,
            "stable": bool(np.max(eig.real) < 0)}


def _controller_doc(controller) -> dict:
    x_eq = [float(v) for v in np.asarray(controller.x_eq)]
    if isinstance(controller, LinearController):
        return {"kind": "linear", **{k: np.asarray(getattr(controller, k)).tolist() for k in ("A", "B", "C", "D")},
                "x_eq": x_eq, "u_eq": float(controller.u_eq), "order": int(controller.state_size),
                "convention": "u = u_eq + C z + D (x[:4] - x_eq), z' = A z + B (x[:4] - x_eq)"}
    return {"kind": "state_feedback", "K": [float(v) for v in np.asarray(controller.K).ravel()],
            "x_eq": x_eq, "u_eq": float(controller.u_eq)}


def _design_entry(cfg: TuneConfig, p, controller, extra: dict) -> dict:
    gmax = cfg.constraint.gain_norm_max
    if isinstance(controller, LinearController):
        norm = float(np.linalg.norm(np.asarray(controller.D), 2))
        feasible = bool(extra.get("design", {}).get("hinf_ok", True))
    else:
        norm = float(np.linalg.norm(np.asarray(controller.K)))
        feasible = bool(gmax is None or norm <= gmax)
    entry = {
        **extra,
        "model": {"preset": cfg.model.preset, **p.to_dict()},
        "controller": _controller_doc(controller),
        "gain_norm": norm,
        "feasible": feasible,
    }
    if cfg.constraint.fidelity == "lag":
        entry["closed_loop"] = closed_loop_poles(cfg, p, controller)
    return entry


class _Bar:
    """One-line progress on stderr, only when stderr is a terminal."""

    def __init__(self, label: str, enabled: bool | None = None):
        self.label = label
        self.tty = sys.stderr.isatty() if enabled is None else enabled
        self.shown = False

    def __call__(self, done: int, total: int, text: str = "") -> None:
        if not self.tty:
            return
        frac = done / max(total, 1)
        bar = "#" * int(25 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<25s}] {done}/{total} {text}\033[K")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.tty and self.shown:
            sys.stderr.write("\n")
            self.shown = False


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


def _count(cache: _Cache, cfg: TuneConfig, key: str, p, controller, grid: GridSpec) -> dict:
    hit = cache.get(key)
    if hit is not None:
        return hit
    if not hasattr(controller, "output"):  # a gain K
        controller = _state_feedback(p, controller)
    crit = Criteria(cfg.criteria.horizon_s, cfg.criteria.tolerance_deg, cfg.criteria.limit_deg)
    res = exact_count(p, controller, cfg.constraint.torque_limit_Nm, grid, crit, cfg.verify.dt,
                      devices=cfg.devices or None, fidelity=cfg.constraint.fidelity, x_eq=plant_set_point(cfg, p))
    out = {"count": res["count"], "total": res["total"], "certified_early": res["certified_early"],
           "sweep_s": res["sweep_s"], "converged": res["converged"].astype(int).tolist(),
           "q1_offsets_deg": res["q1_offsets_deg"].tolist(), "q2_offsets_deg": res["q2_offsets_deg"].tolist()}
    cache.put(key, out)
    return out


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


def _write_all_or_nothing(out: Path, files: dict) -> None:
    """Write ``{name: bytes | callable(path)}`` to a temporary folder, then rename it to ``out``."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        for name, content in files.items():
            if callable(content):
                content(tmp / name)
            else:
                (tmp / name).write_bytes(content)
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _bisect_radius(cfg, problem, cache, weights, bar) -> dict:
    """The exact test ``ok(r)`` of the bisection: with the tuned Q, R held, the LQR gain at ``r``
    meets the gain bound and its exact training-grid count reaches the coverage."""
    par = problem.parametrization
    lo, hi = par.radius
    q, R = weights
    gmax = cfg.constraint.gain_norm_max
    train = GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg)
    total = int(np.asarray(problem.x0s).shape[0])
    need = cfg.goal.coverage * total
    trials = []  # every r tried, in order

    def ok(r):
        p = _concrete(par.base, r)
        K = _lqr_gain(p, q, R)
        norm = float(np.linalg.norm(K))
        if gmax is not None and norm > gmax:
            trials.append({"r": r, "gain_norm": norm, "feasible": False, "count": None})
            return False
        c = _count(cache, cfg, f"bisect@{r!r}", p, K, train)["count"]
        trials.append({"r": r, "gain_norm": norm, "feasible": True, "count": c})
        bar(len(trials), cfg.goal.bisect_steps + 2, f"r = {r:.4f} m: {c}/{total}")
        return c >= need

    return {"ok": ok, "trials": trials, "lo": lo, "hi": hi}


def run_tune(cfg: TuneConfig, out_dir, *, resume: bool = True, progress: bool | None = None,
             max_new_iterations: int | None = None) -> dict | None:
    """Run a validated config; write its outputs to ``out_dir``; return ``result.json``'s document.

    Args:
        cfg: the config.
        out_dir: output folder (replaced as a whole when the run completes).
        resume: continue from this config's checkpoints if present (else start afresh).
        progress: progress bars on stderr (default: when stderr is a terminal).
        max_new_iterations: stop after this many new gradient iterations, leaving the
            checkpoint (returns None); for tests and time-boxed sessions.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    key = config_key(cfg)
    work = out.parent / f".{out.name}.partial-{key[:12]}"
    if not resume and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    problem = build_problem(cfg)
    par = problem.parametrization
    cache = _Cache(work / "exact.json")
    total = int(np.asarray(problem.x0s).shape[0])
    train = GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg)
    label = cfg.name or "tune"

    def exact_theta(theta):
        d = _design_of_theta(problem, theta)
        return _count(cache, cfg, f"history@{json.dumps({k: float(v) for k, v in sorted(theta.items())})}",
                      d["acrobot"], d["controller"], train)["count"]

    # 1. the gradient run
    bar = _Bar(f"{label}: gradient", progress)
    t0 = time.perf_counter()
    res = optimize(problem, cfg.optimizer, workdir=work, key=key,
                   exact=exact_theta if cfg.optimizer.exact_every else None,
                   progress=lambda k, n, row: bar(k, n, f"hard {row['hard_count']}/{total} "
                                                        f"|K| {row['gain_norm']:.1f} r {row['r']:.4f}"),
                   max_new_iterations=max_new_iterations)
    bar.close()
    if not res.finished:
        return None
    tuning_s = time.perf_counter() - t0
    rows = res.rows
    tuned_idx = res.best if res.best is not None else len(rows) - 1

    # 2. random search with the same number of simulations
    rs_path = work / "random_search.json"
    t0 = time.perf_counter()
    if rs_path.is_file() and json.loads(rs_path.read_text()).get("key") == key:
        rs_doc = json.loads(rs_path.read_text())
    else:
        bar = _Bar(f"{label}: random search", progress)
        sr = random_search(problem, cfg.simulations, seed=cfg.seed,
                           temperature=temperature_at(cfg.optimizer, cfg.optimizer.iterations),
                           progress=lambda k, n, row: bar(k, n, f"hard {row['hard_count']}/{total}"))
        bar.close()
        rs_doc = {"key": key, "rows": sr.rows, "best": sr.best, "draws": sr.draws,
                  "elapsed_s": round(time.perf_counter() - t0, 3)}
        rs_path.write_text(json.dumps(rs_doc))
    search_s = rs_doc["elapsed_s"]

    # 3. the designs, all under the same constraint
    from jaxacrobot.tune.optimize import theta_of_row

    designs, ctrls = {}, {}
    start = _design_of_theta(problem, par.init())
    designs["start"] = _design_entry(cfg, start["acrobot"], start["controller"], {"design": start["info"]})
    ctrls["start"] = (start["acrobot"], start["controller"])
    tuned = _design_of_theta(problem, theta_of_row(rows[tuned_idx]))
    designs["tuned"] = _design_entry(cfg, tuned["acrobot"], tuned["controller"],
                                     {"design": tuned["info"], "iteration": rows[tuned_idx]["iteration"],
                                      "surrogate_hard_count": rows[tuned_idx]["hard_count"]})
    ctrls["tuned"] = (tuned["acrobot"], tuned["controller"])
    if rs_doc["best"] is not None:
        rb = rs_doc["rows"][rs_doc["best"]]
        rsd = _design_of_theta(problem, theta_of_row(rb))
        designs["random_search"] = _design_entry(cfg, rsd["acrobot"], rsd["controller"],
                                                 {"design": rsd["info"], "sample": rb["iteration"],
                                                  "surrogate_hard_count": rb["hard_count"]})
        ctrls["random_search"] = (rsd["acrobot"], rsd["controller"])
    for b in cfg.baselines:
        if b.robot_lqr is not None:
            p = par.base
            lq = robot_lqr(p, math.radians(cfg.design.set_point_deg), "lag" if b.robot_lqr == 5 else "ideal")
            c = StateFeedback(np.asarray(lq.K), np.asarray(lq.x_eq), float(lq.u_eq))
            extra = {"given": f"robot_lqr, {b.robot_lqr} states (the paper's weights)", "lqr_ok": bool(lq.ok)}
        elif b.cutoffs is not None:
            hd = _hinf_design(par, dict(zip(_ALL_CUTOFFS, b.cutoffs)))
            p, c, extra = hd["acrobot"], hd["controller"], {"given": "cutoffs", "design": hd["info"]}
        else:
            p = par.base if b.r is None else _concrete(par.base, b.r)
            K = np.asarray(b.K) if b.K is not None else _lqr_gain(p, b.Q, b.R)
            extra = {"given": "K"} if b.K is not None else {"given": "lqr", "Q_diag": list(b.Q), "R": b.R}
            c = _state_feedback(p, K)
        designs[f"baseline:{b.name}"] = _design_entry(cfg, p, c, extra)
        ctrls[f"baseline:{b.name}"] = (p, c)

    # 4. exact recount on every verification grid
    t0 = time.perf_counter()
    maps = {}
    n_jobs = len(designs) * len(cfg.verify.grids_deg)
    bar = _Bar(f"{label}: exact recount", progress)
    done = 0
    for step in cfg.verify.grids_deg:
        gname = _grid_name(step)
        for name, d in designs.items():
            p, ctrl = ctrls[name]
            c = _count(cache, cfg, f"{name}@{gname}", p, ctrl, full_grid(step, cfg.verify.span_deg))
            d.setdefault("count", {})[gname] = c["count"]
            d.setdefault("certified_early", {})[gname] = c["certified_early"]
            d.setdefault("sweep_s", {})[gname] = c["sweep_s"]
            maps[(name, gname)] = c
            done += 1
            bar(done, n_jobs, f"{name} on {gname}: {c['count']}/{c['total']}")
    bar.close()

    # 5. co-design: exact bisection of r with the tuned weights
    codesign = None
    if cfg.goal.kind == "min_radius" and cfg.goal.bisect_steps > 0:
        bar = _Bar(f"{label}: bisection on r", progress)
        q, R = tuple(tuned["info"]["Q_diag"]), tuned["info"]["R"]
        bis = _bisect_radius(cfg, problem, cache, (q, R), bar)
        ok, (lo, hi) = bis["ok"], par.radius
        r_t = float(tuned["info"]["r"])
        found = None
        if ok(r_t):
            hi_r, lo_r = r_t, lo
        elif ok(hi - 1e-9 * (hi - lo)):
            hi_r, lo_r = hi - 1e-9 * (hi - lo), r_t
        else:
            hi_r = lo_r = None
        if hi_r is not None:
            for _ in range(cfg.goal.bisect_steps):
                mid = 0.5 * (lo_r + hi_r)
                if ok(mid):
                    hi_r = mid
                else:
                    lo_r = mid
            found = hi_r
        bar.close()
        codesign = {"weights": {"Q_diag": list(q), "R": R}, "trials": bis["trials"], "r_min_verified": found,
                    "r_largest_failing": lo_r if found is not None else None,
                    "coverage_target": cfg.goal.coverage, "grid": _grid_name(train.q1_deg[2])}
        if found is not None:
            p = _concrete(par.base, found)
            K = _lqr_gain(p, q, R)
            d = _design_entry(cfg, p, K, {"design": {"Q_diag": list(q), "R": R, "r": found}})
            for step in cfg.verify.grids_deg:
                gname = _grid_name(step)
                c = _count(cache, cfg, f"bisected@{gname}", p, K, full_grid(step, cfg.verify.span_deg))
                d.setdefault("count", {})[gname] = c["count"]
                d.setdefault("certified_early", {})[gname] = c["certified_early"]
                d.setdefault("sweep_s", {})[gname] = c["sweep_s"]
                maps[("bisected", gname)] = c
            designs["bisected"] = d
    verify_s = time.perf_counter() - t0

    doc = _result_doc(cfg, problem, designs, rows, rs_doc, codesign,
                      {"tuning_s": round(tuning_s, 1), "random_search_s": round(search_s, 1),
                       "verify_s": round(verify_s, 1), "total_s": round(time.perf_counter() - t_start, 1),
                       "devices": len(jax.devices()) if not cfg.devices else cfg.devices,
                       "backend": jax.default_backend()})

    # 6. outputs, all at once
    from jaxacrobot.roa.figures import plot_map
    from jaxacrobot.tune.figures import plot_history

    reported = "bisected" if "bisected" in designs else "tuned"
    gfirst = _grid_name(cfg.verify.grids_deg[0])
    files = {
        "result.json": (json.dumps(doc, indent=1) + "\n").encode(),
        "history.csv": _csv(rows),
        "random_search.csv": _csv(rs_doc["rows"]),
        "config.toml": tune_to_toml(cfg).encode(),
        "history.png": lambda path: plot_history(
            rows, rs_doc["rows"], total, path, title=f"{label}: surrogate and exact counts", goal=cfg.goal.kind,
            gain_norm_max=cfg.constraint.gain_norm_max,
            coverage=cfg.goal.coverage if cfg.goal.kind == "min_radius" else None),
    }
    for name in ("start", reported):
        m = maps[(name, gfirst)]
        d = designs[name]
        x_eq = d["controller"]["x_eq"]
        map_doc = {"q1_offsets_deg": m["q1_offsets_deg"], "q2_offsets_deg": m["q2_offsets_deg"],
                   "converged": m["converged"], "count": m["count"], "total": m["total"],
                   "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
                   "controller": d["controller"], "model": d["model"]}
        files[f"roa_{name}_{gfirst}.png"] = (lambda md: (lambda path: plot_map(md, path)))(map_doc)
    _write_all_or_nothing(out, files)
    shutil.rmtree(work, ignore_errors=True)
    return doc


def _result_doc(cfg, problem, designs, rows, rs_doc, codesign, timing) -> dict:
    reported = "bisected" if "bisected" in designs else "tuned"
    top = designs[reported]
    grids = [_grid_name(s) for s in cfg.verify.grids_deg]
    span = cfg.verify.span_deg
    baselines = {k.split(":", 1)[1]: v for k, v in designs.items() if k.startswith("baseline:")}
    rs = designs.get("random_search")
    comparison = comparison_table(designs, reported, grids, cfg.goal.kind, cfg.goal.coverage,
                                  {g: maps_total(st, span) for g, st in zip(grids, cfg.verify.grids_deg)})
    n_grad = sum(1 for r in rows)
    return {
        "name": cfg.name,
        "goal": {"kind": cfg.goal.kind,
                 **({"coverage": cfg.goal.coverage} if cfg.goal.kind == "min_radius" else {})},
        "reported_design": reported,
        "model": top["model"],
        "controller": top["controller"],
        "design": top.get("design"),
        "gain_norm": top["gain_norm"],
        "feasible": top["feasible"],
        "constraint": cfg.constraint.to_dict(),
        "grid": {"training": dataclasses.asdict(cfg.grid),
                 "verify": {_grid_name(s): {"q1_deg": [-span, span, s], "q2_deg": [-span, span, s]}
                            for s in cfg.verify.grids_deg},
                 "offsets_from": ("the set point" if cfg.constraint.fidelity == "lag" else "upright"),
                 **({"set_point_deg": cfg.design.set_point_deg} if cfg.design.kind == "hinf" else {})},
        "criteria": {**dataclasses.asdict(cfg.criteria), "dt": cfg.verify.dt, "integrator": "rk4",
                     "certificate": "jaxacrobot.roa.certify (early retirement; map identical to full horizon)",
                     "zero_initial_velocities": True},
        "surrogate": {**cfg.surrogate._asdict(), "margin": "log(level^2) - log(V(x_T) + 1e-12 level^2), "
                      "V = dq1^2 + dq2^2 + w^2 (dq1dot^2 + dq2dot^2) (rad, s)",
                      "soft_count": "sum sigmoid(margin / temperature)" if cfg.surrogate.score == "final"
                      else "sum of time-averaged sigmoid(margin(x_t) / temperature)",
                      "hard_count": "#(margin > 0)", "integrator": "rk4",
                      "plant": (("torque-lag, " if cfg.constraint.fidelity == "lag" else "")
                                + ("smooth saturation" if cfg.constraint.torque_limit_Nm is not None
                                   else "no torque limit"))},
        "optimizer": {**dataclasses.asdict(cfg.optimizer), "penalty": cfg.penalty, "method": "adam"},
        "count_before": designs["start"]["count"],
        "count_after": top["count"],
        "total": {g: maps_total(s, span) for g, s in zip(grids, cfg.verify.grids_deg)},
        "start": designs["start"],
        "tuned": designs["tuned"],
        "baselines": baselines,
        "random_search": None if rs is None else {**rs, "simulations": len(rs_doc["rows"]),
                                                  "draws": rs_doc["draws"], "seed": cfg.seed},
        "gradient_simulations": n_grad,
        "codesign": codesign,
        "bisected": designs.get("bisected"),
        "comparison": comparison,
        "history_summary": {"iterations": cfg.optimizer.iterations,
                            "selected_iteration": designs["tuned"].get("iteration"),
                            "nonfinite_gradients": sum(1 for r in rows if r.get("grad_finite") is False),
                            "exact_counts": [[r["iteration"], r["exact_count"]] for r in rows
                                             if r.get("exact_count", "") != ""]},
        "timing_s": timing,
    }


def comparison_table(designs: dict, reported: str, grids: list, goal: str, coverage: float, totals: dict) -> dict:
    """Exact counts side by side, and whether the reported design beats each other design.

    ``designs`` maps ``start``, ``tuned``, ``random_search``, ``baseline:<name>`` (and
    ``bisected``) to entries with ``count`` ``{grid: n}``, ``model`` and ``feasible``. For
    ``min_radius`` the radii are compared too: a design qualifies on a grid when it is
    feasible and covers ``coverage`` of it.
    """
    top = designs[reported]
    others = {k: v for k, v in designs.items() if k != reported and v is not None}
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
    if goal == "min_radius":
        rad = {}
        for k, v in {reported: top, **others}.items():
            rad[k] = {"r": v["model"]["r"], "feasible": v["feasible"],
                      "covers": {g: bool(v["count"][g] >= coverage * totals[g]) for g in grids}}
        g0 = grids[0]
        ok = lambda k: rad[k]["feasible"] and rad[k]["covers"][g0]
        if rs is not None and ok("random_search") and ok("tuned"):
            rad["gradient_r_minus_random_search_r"] = rad["tuned"]["r"] - rad["random_search"]["r"]
        rad["note"] = ("radius of the gradient run (tuned) and of the random search, both chosen on the "
                       "surrogate; 'bisected' refines the tuned weights' radius with exact sweeps, a step the "
                       "random search did not get")
        out["radius"] = rad
    return out


def maps_total(step: float, span: float = 180.0) -> int:
    n = int(round(2.0 * span / step)) + 1
    return n * n


def main(config_path, out_dir, *, resume: bool = True) -> dict:
    """Run the tuning experiment of ``config_path`` into ``out_dir``; returns ``result.json``'s document.

    Raises:
        ConfigError: a bad config (the message starts with the key), before anything is written.
    """
    cfg = load_tune_config(config_path)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} exists and is not a directory")
    return run_tune(cfg, out, resume=resume)
