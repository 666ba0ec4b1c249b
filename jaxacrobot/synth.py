"""H-infinity synthesis for the robot, from a config, and its evaluation against the LQRs.

Two layers:

* :func:`design_hinf` -- the paper's Sec. V pipeline for one model and one
  :class:`~jaxacrobot.config.HinfSpec`: uncertainty model over the set-point range,
  weighted generalized plant, gamma-iteration and central controller, optional balanced
  truncation. Memoized per (model, spec), so sweeps over set points and fidelities share one
  synthesis. :func:`hinf_controller` places the one controller at a set point (its
  equilibrium and holding torque; the controller acts on deviations, ``u = tau_eq + K y``).
* :func:`run_synth` -- the ``jaxacrobot synth CONFIG --out DIR`` experiment: synthesize,
  write ``controller.json``, Bode plots of the weights and of the closed loop, and ROA maps
  of the full and reduced H-infinity controllers next to the 4- and 5-state LQRs (designed at
  each set point) at every set point and fidelity, with model errors, plus Fig. 9-style
  responses. Schema of a synth config: :func:`parse_synth_config`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Any, Callable, NamedTuple

import numpy as np

from jaxacrobot.config import (
    ConfigError,
    HinfSpec,
    RoaConfig,
    _check_keys,
    _integer,
    _number,
    _numbers,
    _positive,
    _table,
    parse_roa_config,
    read_toml,
    to_toml,
)

__all__ = ["HinfDesign", "design_hinf", "hinf_controller", "SynthConfig", "parse_synth_config",
           "load_synth_config", "controller_document", "run_synth", "FORMAT"]

FORMAT = "jaxacrobot.hinf_controller"
FORMAT_VERSION = 1


class HinfDesign(NamedTuple):
    """One H-infinity design (numpy arrays; continuous time).

    Attributes:
        spec: the design options.
        gamma: the level the controller was synthesized at, ``(1 + margin) gamma_opt``.
        gamma_opt: the bisection's optimal level.
        full: ``(Ak, Bk, Ck, Dk)`` of the central controller, ``u = K y``, ``y = dx`` (4).
        reduced: the balanced truncation to ``spec.order`` states, or None (``order = 0``).
        hsv: Hankel singular values of the full controller's stable part (None without
            reduction); ``bound``: the truncation's a-priori error bound.
        plant: ``(A, B, C, D)`` of the generalized plant it was designed on.
        uncertainty: the :class:`~jaxacrobot.control.uncertain.UncertainLinearization`.
        weights: the :class:`~jaxacrobot.control.weights.Weights`.
    """

    spec: HinfSpec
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


_CACHE: dict = {}


def _key(p, spec):
    """Memo key of a design, or None when the parameters are not hashable (traced, arrays)."""
    try:
        hash((p, spec))
    except TypeError:
        return None
    return (p, spec)


def design_hinf(p, spec: HinfSpec = HinfSpec()) -> HinfDesign:
    """Synthesize the H-infinity controller of ``spec`` for the robot model ``p``.

    Raises:
        ValueError: an assumption of the synthesis fails (named), or no level up to the
            bisection's bound is feasible.
    """
    key = _key(p, spec)
    if key is not None and key in _CACHE:
        return _CACHE[key]
    from jaxacrobot.control.hinf import hinfsyn
    from jaxacrobot.control.reduce import reduce
    from jaxacrobot.control.uncertain import generalized_plant, uncertain_linearization

    full_key = _key(p, dataclasses.replace(spec, order=0))
    base = _CACHE.get(full_key) if full_key is not None else None
    if base is None:
        lo, hi = (math.radians(v) for v in spec.q1_range_deg)
        unc = uncertain_linearization(p, lo, hi, spec.points)
        weights = spec.weights()
        P = generalized_plant(unc, weights)
        res = hinfsyn(P, nmeas=4, ncon=1, margin=spec.margin)
        if not bool(res.ok):
            raise ValueError("controller: the H-infinity synthesis found no stabilizing controller "
                             f"for gamma up to 1e6 (weights {weights})")
        base = HinfDesign(dataclasses.replace(spec, order=0), float(res.gamma), float(res.gamma_opt),
                          tuple(np.asarray(m) for m in res.controller), None, None, None, None,
                          tuple(np.asarray(m) for m in P), unc, weights)
        if full_key is not None:
            _CACHE[full_key] = base
    if spec.order == 0:
        return base
    red = reduce(base.full, spec.order)
    design = base._replace(spec=spec, reduced=tuple(np.asarray(m) for m in red.controller),
                           hsv=np.asarray(red.hsv), bound=float(red.bound), n_unstable=int(red.n_unstable))
    if key is not None:
        _CACHE[key] = design
    return design


def hinf_controller(design: HinfDesign, p, q1_deg: float):
    """The design's controller at the set point ``q1_deg``: a ``LinearController``."""
    from jaxacrobot.control.controllers import LinearController
    from jaxacrobot.model.equilibria import equilibrium

    x4, tau = equilibrium(p, math.radians(q1_deg))
    return LinearController(*design.controller, x4, tau)


# ---------------------------------------------------------------------------- configs


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """``[evaluate]`` of a synth config."""

    set_points_deg: tuple[float, ...] = (30.0, 45.0, 60.0)
    fidelities: tuple[str, ...] = ("lag", "pneumatic")
    reduced_order: int = 8
    compare_lqr: tuple[int, ...] = (4, 5)
    model_errors: tuple[tuple[float, float], ...] = ((1.2, 1.2), (0.8, 0.8), (1.2, 0.8), (0.8, 1.2))
    model_error_fidelity: str = "lag"
    model_error_references: tuple[str, ...] = ("set_point", "rest")
    response_set_point_deg: float = 45.0
    push_q1dot: float = 0.5
    response_s: float = 5.0


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """A synth experiment: the design (``base.controller.hinf``) and what to evaluate."""

    base: RoaConfig
    evaluate: Evaluation

    @property
    def name(self) -> str:
        return self.base.name


def parse_synth_config(doc: dict) -> SynthConfig:
    """Validate a synth config: an ROA config with ``[controller] kind = "hinf"`` plus::

        [evaluate]
        set_points_deg = [30, 45, 60]     # maps at each (one controller for all of them)
        fidelities = ["lag", "pneumatic"] # plant fidelities of the nominal maps
        reduced_order = 8                 # balanced truncation evaluated next to the full (0 = none)
        compare_lqr = [4, 5]              # robot LQRs designed at each set point (5-state: not ideal)
        model_errors = [[1.2, 1.2], [0.8, 0.8], [1.2, 0.8], [0.8, 1.2]]  # [mass, inertia] scales
        model_error_fidelity = "lag"
        model_error_references = ["set_point", "rest"]  # criteria.reference of the model-error maps
        response_set_point_deg = 45.0     # Fig. 9-style responses at this set point
        push_q1dot = 0.5                  # rad/s
        response_s = 5.0                  # s

    ``[setpoint]`` is not used (the set points are listed above); ``controller.order`` must
    be 0 (the reduced order is ``evaluate.reduced_order``).
    """
    doc = dict(doc)
    ev = _table("evaluate", doc.pop("evaluate", {}))
    if "setpoint" in doc:
        raise ConfigError("setpoint: a synth config lists its set points in evaluate.set_points_deg")
    names = [f.name for f in dataclasses.fields(Evaluation)]
    _check_keys("evaluate", ev, names)
    kw: dict[str, Any] = {}
    if "set_points_deg" in ev:
        sp = _numbers("evaluate.set_points_deg", ev["set_points_deg"])
        if not sp or not all(0 < v < 90 for v in sp):
            raise ConfigError(f"evaluate.set_points_deg: expected set points in (0, 90) deg, got {list(sp)}")
        kw["set_points_deg"] = sp
    if "fidelities" in ev:
        v = ev["fidelities"]
        if not isinstance(v, list) or not v or any(f not in ("ideal", "lag", "pneumatic") for f in v):
            raise ConfigError(f"evaluate.fidelities: expected a list of \"ideal\", \"lag\", \"pneumatic\", got {v!r}")
        kw["fidelities"] = tuple(v)
    if "reduced_order" in ev:
        kw["reduced_order"] = _integer("evaluate.reduced_order", ev["reduced_order"], 0)
    if "compare_lqr" in ev:
        v = ev["compare_lqr"]
        if not isinstance(v, list) or any(s not in (4, 5) or isinstance(s, bool) for s in v):
            raise ConfigError(f"evaluate.compare_lqr: expected a list of 4 and/or 5, got {v!r}")
        kw["compare_lqr"] = tuple(v)
    if "model_errors" in ev:
        v = ev["model_errors"]
        if not isinstance(v, list):
            raise ConfigError(f"evaluate.model_errors: expected a list of [mass_scale, inertia_scale], got {v!r}")
        pairs = []
        for i, pair in enumerate(v):
            a, b = _numbers(f"evaluate.model_errors[{i}]", pair, 2)
            _positive(f"evaluate.model_errors[{i}][0]", a)
            _positive(f"evaluate.model_errors[{i}][1]", b)
            pairs.append((a, b))
        kw["model_errors"] = tuple(pairs)
    if "model_error_fidelity" in ev:
        v = ev["model_error_fidelity"]
        if v not in ("ideal", "lag", "pneumatic"):
            raise ConfigError(f"evaluate.model_error_fidelity: expected ideal, lag or pneumatic, got {v!r}")
        kw["model_error_fidelity"] = v
    if "model_error_references" in ev:
        v = ev["model_error_references"]
        if not isinstance(v, list) or not v or any(r not in ("set_point", "rest") for r in v):
            raise ConfigError(f"evaluate.model_error_references: expected a list of \"set_point\", \"rest\", "
                              f"got {v!r}")
        kw["model_error_references"] = tuple(v)
    if "response_set_point_deg" in ev:
        v = _number("evaluate.response_set_point_deg", ev["response_set_point_deg"])
        if not 0 < v < 90:
            raise ConfigError(f"evaluate.response_set_point_deg: expected (0, 90) deg, got {v!r}")
        kw["response_set_point_deg"] = v
    if "push_q1dot" in ev:
        kw["push_q1dot"] = _number("evaluate.push_q1dot", ev["push_q1dot"])
    if "response_s" in ev:
        kw["response_s"] = _positive("evaluate.response_s", ev["response_s"])
    evaluation = Evaluation(**kw)
    doc["setpoint"] = {"q1_deg": evaluation.set_points_deg[0]}
    base = parse_roa_config(doc)
    if base.controller.kind != "hinf":
        raise ConfigError(f"controller.kind: a synth config designs kind = \"hinf\", got {base.controller.kind!r}")
    if base.controller.hinf.order != 0:
        raise ConfigError("controller.order: use evaluate.reduced_order in a synth config (controller.order = 0)")
    if base.plant.mass_scale != 1.0 or base.plant.inertia_scale != 1.0:
        raise ConfigError("plant.mass_scale: a synth config lists model errors in evaluate.model_errors")
    return SynthConfig(base, evaluation)


def load_synth_config(path) -> SynthConfig:
    """Read and validate a synth config file (errors name the key)."""
    return parse_synth_config(read_toml(path))


# ---------------------------------------------------------------------------- outputs


def _mat(m) -> list:
    return np.asarray(m, dtype=float).tolist()


def controller_document(design: HinfDesign, p, set_points_deg=()) -> dict:
    """``controller.json``: the continuous-time controller(s), gamma, weights and design plant."""
    from jaxacrobot import __version__
    from jaxacrobot.control.uncertain import PLANT_INPUTS, PLANT_OUTPUTS
    from jaxacrobot.model.equilibria import equilibrium

    unc = design.uncertainty
    A, B, C, D = design.full
    doc = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "jaxacrobot": __version__,
        "convention": "lower LFT, u = K y: y = [q1, q2, q1dot, q2dot] - x_eq (rad, rad/s), "
                      "u = tau2 - tau_eq (N m); xk' = Ak xk + Bk y, u = Ck xk + Dk y",
        "gamma": design.gamma,
        "gamma_opt": design.gamma_opt,
        "margin": design.spec.margin,
        "controller": {"order": int(A.shape[0]), "Ak": _mat(A), "Bk": _mat(B), "Ck": _mat(C), "Dk": _mat(D)},
        "reduced": None,
        "weights": {f.name: getattr(design.weights, f.name) for f in dataclasses.fields(design.weights)},
        "weights_units": {"fc1": "Hz", "fc2": "Hz", "fh": "Hz", "fn": "Hz"},
        "uncertainty": {
            "q1_range_deg": list(design.spec.q1_range_deg),
            "points": design.spec.points,
            "q1_deg": np.degrees(np.asarray(unc.q1)).tolist(),
            "A_mid": _mat(unc.A_mid), "A_half": _mat(unc.A_half),
            "B_mid": _mat(unc.B_mid), "B_half": _mat(unc.B_half),
        },
        "generalized_plant": {
            "inputs": list(PLANT_INPUTS), "outputs": list(PLANT_OUTPUTS), "nmeas": 4, "ncon": 1,
            **{k: _mat(m) for k, m in zip("ABCD", design.plant)},
        },
        "model": p.to_dict(),
        "actuator": None if p.actuator is None else p.actuator.to_dict(),
        "set_points": [],
    }
    if design.reduced is not None:
        Ar, Br, Cr, Dr = design.reduced
        doc["reduced"] = {"order": int(Ar.shape[0]), "Ak": _mat(Ar), "Bk": _mat(Br), "Ck": _mat(Cr), "Dk": _mat(Dr),
                          "hsv": _mat(design.hsv), "error_bound": design.bound,
                          "n_unstable": design.n_unstable}
    for q in set_points_deg:
        x4, tau = equilibrium(p, math.radians(q))
        doc["set_points"].append({"q1_deg": q, "x_eq": _mat(x4), "tau_eq": float(tau)})
    return doc


def _bode_weights(design: HinfDesign, path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from jaxacrobot.control.hinf import frequency_response

    w = design.weights
    f = np.logspace(-2, 3, 400)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for sys, label in ((w.low1(), f"w_low1 (dx1), fc1 = {w.fc1:g} Hz"),
                       (w.low2(), f"w_low2 (dx2), fc2 = {w.fc2:g} Hz"),
                       (w.high(), f"w_h (dtau2), fh = {w.fh:g} Hz"),
                       (w.noise(), f"w_high (noise), fn = {w.fn:g} Hz")):
        re, im = frequency_response(sys, 2 * np.pi * f)
        ax.loglog(f, np.hypot(np.asarray(re), np.asarray(im))[:, 0, 0], label=label)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|W(j 2 pi f)|")
    ax.set_ylim(1e-4, 3)
    ax.set_title("Butterworth weights of the H-infinity design", fontsize=9)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _sigma(sys, w) -> np.ndarray:
    from jaxacrobot.control.hinf import frequency_response

    re, im = frequency_response(tuple(np.asarray(m) for m in sys), w)
    G = np.asarray(re) + 1j * np.asarray(im)
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def closed_loop_curves(design: HinfDesign, f_hz) -> dict:
    """Largest singular value of ``Fl(P, K)`` (all channels and xi -> zeta) vs frequency."""
    from jaxacrobot.control.hinf import lower_lft

    out = {}
    w = 2 * np.pi * np.asarray(f_hz)
    for label, K in (("full", design.full), ("reduced", design.reduced)):
        if K is None:
            continue
        A, B, C, D = (np.asarray(m) for m in lower_lft(design.plant, K, 4, 1))
        out[f"{label}_all"] = _sigma((A, B, C, D), w)
        out[f"{label}_robust"] = _sigma((A, B[:, :2], C[:2], D[:2, :2]), w)
    return out


def _bode_closed_loop(design: HinfDesign, path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    f = np.logspace(-2, 3, 400)
    curves = closed_loop_curves(design, f)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    styles = {"full_all": ("k", "-"), "full_robust": ("k", "--"),
              "reduced_all": ("tab:red", "-"), "reduced_robust": ("tab:red", "--")}
    n_red = None if design.reduced is None else design.reduced[0].shape[0]
    names = {"full_all": f"full ({design.full[0].shape[0]} states): w -> z",
             "full_robust": "full: xi -> zeta (robust stability)",
             "reduced_all": f"reduced ({n_red} states): w -> z",
             "reduced_robust": "reduced: xi -> zeta"}
    for k, s in curves.items():
        ax.loglog(f, s, color=styles[k][0], ls=styles[k][1], label=names[k])
    ax.axhline(design.gamma, color="0.5", lw=0.8, ls=":", label=f"gamma = {design.gamma:.4g}")
    ax.axhline(1.0, color="0.7", lw=0.6)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("largest singular value")
    ax.set_title("Closed loop Fl(P, K) of the generalized plant", fontsize=9)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


# ---------------------------------------------------------------------------- evaluation


def _controllers(cfg: SynthConfig) -> list[tuple[str, Any]]:
    """The evaluated controllers, ``(label, ControllerConfig)``: the H-infinity design, its
    reduction, the robot LQRs."""
    from jaxacrobot.config import ControllerConfig

    ev, ctrl = cfg.evaluate, cfg.base.controller
    ctrls = [("hinf", ctrl)]
    if ev.reduced_order:
        ctrls.append((f"hinf_r{ev.reduced_order}",
                      dataclasses.replace(ctrl, hinf=dataclasses.replace(ctrl.hinf, order=ev.reduced_order))))
    ctrls += [(f"lqr{s}", ControllerConfig("robot_lqr", states=s)) for s in ev.compare_lqr]
    return ctrls


def _case_configs(cfg: SynthConfig) -> list[tuple[dict, RoaConfig]]:
    """Every map of the evaluation: (row labels, ROA config)."""
    from jaxacrobot.config import PlantConfig, SetpointConfig

    ev, base = cfg.evaluate, cfg.base
    ctrls = _controllers(cfg)
    runs = []
    plants = [(fid, 1.0, 1.0, base.criteria.reference) for fid in ev.fidelities]
    plants += [(ev.model_error_fidelity, m, i, ref) for ref in ev.model_error_references for m, i in ev.model_errors]
    for fid, ms, js, ref in plants:
        for q in ev.set_points_deg:
            for cname, cc in ctrls:
                if cc.kind == "robot_lqr" and cc.states == 5 and fid == "ideal":
                    continue  # the 5-state design measures tau2, which the ideal plant lacks
                label = (f"q{q:g}_{fid}_{cname}" + ("" if (ms, js) == (1.0, 1.0) else f"_m{ms:g}_i{js:g}")
                         + ("_rest" if ref == "rest" else ""))
                rc = dataclasses.replace(base, name=f"{base.name or 'synth'}/{label}", controller=cc,
                                         setpoint=SetpointConfig(q), plant=PlantConfig(fid, ms, js),
                                         criteria=dataclasses.replace(base.criteria, reference=ref))
                runs.append(({"case": label, "set_point_deg": q, "fidelity": fid, "controller": cname,
                              "mass_scale": ms, "inertia_scale": js, "reference": ref}, rc))
    return runs


def _plot_counts(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r.get("reference", "set_point") == "set_point"]
    groups = []
    for r in rows:
        g = (r["fidelity"], r["mass_scale"], r["inertia_scale"])
        if g not in groups:
            groups.append(g)
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    sps = sorted({r["set_point_deg"] for r in rows})
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 3.4), sharey=True, squeeze=False)
    width = 0.8 / len(ctrls)
    for ax, g in zip(axes[0], groups):
        for k, c in enumerate(ctrls):
            ys = [next((r["count"] for r in rows if (r["fidelity"], r["mass_scale"], r["inertia_scale"]) == g
                        and r["controller"] == c and r["set_point_deg"] == q), 0) for q in sps]
            ax.bar(np.arange(len(sps)) + (k - (len(ctrls) - 1) / 2) * width, ys, width, label=c)
        ax.set_xticks(np.arange(len(sps)), [f"{q:g}" for q in sps])
        ax.set_xlabel("set point q1* (deg)")
        title = g[0] if g[1:] == (1.0, 1.0) else f"{g[0]}, mass x{g[1]:g}, inertia x{g[2]:g}"
        ax.set_title(title, fontsize=8)
        ax.grid(True, axis="y", lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel(f"converged of {rows[0]['total']}")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _plot_responses(docs: list[tuple[str, dict]], path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(docs), figsize=(3.3 * len(docs), 6), sharex=True, sharey="row", squeeze=False)
    for col, (label, d) in enumerate(docs):
        t = d["t"]
        axes[0][col].plot(t, d["q1_deg"], "k")
        axes[0][col].axhline(d["set_point_deg"][0], color="0.6", lw=0.8, ls="--")
        axes[1][col].plot(t, d["q2_deg"], "k")
        axes[1][col].axhline(d["set_point_deg"][1], color="0.6", lw=0.8, ls="--")
        axes[2][col].plot(t, d["tau2_Nm"], "k")
        axes[0][col].set_title(f"{label} ({d['fidelity']})", fontsize=8)
        axes[2][col].set_xlabel("t (s)")
        for ax in axes[:, col]:
            ax.grid(True, lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel("q1 (deg)")
    axes[1][0].set_ylabel("q2 (deg)")
    axes[2][0].set_ylabel("tau2 (N m)")
    fig.suptitle(f"Push q1dot = {docs[0][1]['push_q1dot_rad_s']:g} rad/s (cf. paper Fig. 9)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def run_synth(cfg: SynthConfig, *, log: Callable[[str], None] | None = None,
              progress_factory: Callable[[str], Any] | None = None) -> tuple[dict, dict]:
    """Run a synth experiment.

    Args:
        cfg: a validated :class:`SynthConfig`.
        log: called with one line per finished step (e.g. ``print``).
        progress_factory: ``progress_factory(label)`` returns a sweep progress callback
            with an optional ``close()``.

    Returns:
        ``(summary, files)``: the ``summary.json`` document and ``{relative path: bytes |
        callable(path)}`` of every output file, for an all-or-nothing write.
    """
    from jaxacrobot.roa import plot_map, run_roa
    from jaxacrobot.roa.response import push_response

    log = log or (lambda s: None)
    t0 = time.perf_counter()
    base, ev = cfg.base, cfg.evaluate
    p = base.model.build()
    spec = base.controller.hinf
    design = design_hinf(p, spec)
    reduced = design_hinf(p, dataclasses.replace(spec, order=ev.reduced_order)) if ev.reduced_order else None
    full_doc_design = design if reduced is None else reduced  # carries both full and reduced
    log(f"synth: gamma_opt {design.gamma_opt:.6g}, gamma {design.gamma:.6g}, "
        f"{design.full[0].shape[0]} states" + (f", reduced to {ev.reduced_order} (bound "
                                               f"{reduced.bound:.3g})" if reduced else ""))
    ctrl_doc = {"name": base.name, **controller_document(full_doc_design, p, ev.set_points_deg)}
    ctrl_doc["model"] = {"preset": base.model.preset, **ctrl_doc["model"]}
    files: dict[str, Any] = {
        "controller.json": (json.dumps(ctrl_doc, indent=1) + "\n").encode(),
        "bode_weights.png": lambda path: _bode_weights(design, path),
        "bode_closed_loop.png": lambda path: _bode_closed_loop(full_doc_design, path),
    }
    rows = []
    for info, rc in _case_configs(cfg):
        bar = progress_factory(info["case"]) if progress_factory else None
        try:
            doc = run_roa(rc, progress=bar)
        finally:
            if bar is not None and hasattr(bar, "close"):
                bar.close()
        eq = doc["closed_loop_equilibrium"]
        rows.append({**info, "count": doc["count"], "total": doc["total"], "sweep_s": doc["sweep_s"],
                     "certified_early": doc["certified_early"],
                     "rest_offset_q1_deg": None if not eq["found"] else round(eq["q1_offset_deg"], 4),
                     "rest_max_real_eig": None if not eq["found"] else round(eq["max_real_eig"], 4)})
        d = f"maps/{info['case']}"
        files[f"{d}/roa.json"] = (json.dumps(doc, indent=1) + "\n").encode()
        files[f"{d}/roa.png"] = (lambda doc_: (lambda path: plot_map(doc_, path)))(doc)
        files[f"{d}/config.toml"] = to_toml(rc).encode()
        log(f"{info['case']}: {doc['count']}/{doc['total']} converged ({doc['sweep_s']:.1f} s)")
    files["counts.png"] = lambda path: _plot_counts(rows, path)
    responses = []
    if ev.response_s > 0:
        from jaxacrobot.config import PlantConfig, SetpointConfig

        for cname, cc in _controllers(cfg):  # on the torque-lag plant, as Fig. 9 compares them
            rc = dataclasses.replace(base, name=cname, controller=cc,
                                     setpoint=SetpointConfig(ev.response_set_point_deg), plant=PlantConfig("lag"))
            responses.append((cname, push_response(rc, push_q1dot=ev.push_q1dot, duration_s=ev.response_s)))
        files["responses.json"] = (json.dumps({k: v for k, v in responses}) + "\n").encode()
        files["responses.png"] = lambda path: _plot_responses(responses, path)
    summary = {
        "name": base.name,
        "gamma_opt": design.gamma_opt,
        "gamma": design.gamma,
        "order": int(design.full[0].shape[0]),
        "reduced_order": ev.reduced_order,
        "reduction_bound": None if reduced is None else reduced.bound,
        "maps": rows,
        "responses": {k: {"stays_up": v["stays_up"]} for k, v in responses},
        "grid": dataclasses.asdict(base.grid),
        "criteria": dataclasses.asdict(base.criteria),
        "sim": dataclasses.asdict(base.sim),
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
    files["summary.json"] = (json.dumps(summary, indent=1) + "\n").encode()
    files["summary.md"] = summary_table(rows).encode()
    return summary, files


def summary_table(rows: list[dict]) -> str:
    """Markdown table: one row per (plant, criterion, set point), one column per controller."""
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))

    def key(r):
        return (r["fidelity"], r["mass_scale"], r["inertia_scale"], r.get("reference", "set_point"),
                r["set_point_deg"])

    keys = list(dict.fromkeys(key(r) for r in rows))
    total = rows[0]["total"] if rows else 0
    lines = ["| plant | mass, inertia | measured against | q1* (deg) | " + " | ".join(ctrls) + " |",
             "|---|---|---|---|" + "---|" * len(ctrls)]
    for k in keys:
        fid, ms, js, ref, q = k
        cells = []
        for c in ctrls:
            r = next((r for r in rows if key(r) == k and r["controller"] == c), None)
            if r is None:
                cells.append("—")
            elif (ms, js) != (1.0, 1.0) and ref == "set_point" and r.get("rest_offset_q1_deg") is not None:
                cells.append(f"{r['count']} ({r['rest_offset_q1_deg']:+.1f}°)")
            else:
                cells.append(str(r["count"]))
        lines.append(f"| {fid} | x{ms:g}, x{js:g} | {ref.replace('_', ' ')} | {q:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + (
        f"\n\nCounts of {total} initial conditions. With a model error the loop rests off the set point "
        "(no integral action; the holding torque is the design model's). Measured against the set "
        "point (the paper's criterion), a map counts only initial conditions that end within the "
        "tolerance of the set point; the offset of link 1 at rest is in brackets. Measured against "
        "the rest point, it counts those that come to rest where the loop balances.\n")
