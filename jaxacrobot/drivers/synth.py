"""The robot's H-infinity synthesis and its evaluation: ``jaxacrobot synth CONFIG --out DIR``.

:func:`run_synth` synthesizes the design of :class:`SynthSpec` once (and its balanced
truncation), writes ``controller.json``, Bode plots of the weights and of the closed loop, and
ROA maps of the full and reduced H-infinity controllers next to the robot's 4- and 5-state
LQRs (designed at each set point) at every set point and fidelity, with model errors, plus
Fig. 9-style responses. Config schema: an ROA config without ``[setpoint]`` and ``[plant]``
(the set points and plants are listed in ``[evaluate]``), with ``[controller] kind = "hinf"``::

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
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Literal

import numpy as np

from jaxacrobot import __version__
from jaxacrobot.control.controllers import to_dict
from jaxacrobot.control.designs import Hinf, HinfSynthesis, design_hinf, hinf_controller, paper_lqr, reduce_design
from jaxacrobot.control.uncertain import PLANT_INPUTS, PLANT_OUTPUTS
from jaxacrobot.drivers import figures
from jaxacrobot.drivers.output import json_bytes
from jaxacrobot.drivers.roa import RoaSpec, model_document, response_document, run_roa
from jaxacrobot.model.equilibria import SetPoint, equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import FIDELITIES, Fidelity, PlantSpec
from jaxacrobot.model.presets import PRESETS
from jaxacrobot.roa.grid import GridSpec
from jaxacrobot.roa.sweep import Criteria, SimOptions
from jaxacrobot.spec import FieldError, dump, to_toml

__all__ = ["Evaluation", "SynthSpec", "controller_document", "run_synth", "summary_table", "FORMAT"]

FORMAT = "jaxacrobot.hinf_controller"
FORMAT_VERSION = 2


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What a synth experiment evaluates (the config's ``[evaluate]`` table)."""

    set_points_deg: tuple[float, ...] = (30.0, 45.0, 60.0)
    fidelities: tuple[Fidelity, ...] = ("lag", "pneumatic")
    reduced_order: int = 8
    compare_lqr: tuple[int, ...] = (4, 5)
    model_errors: tuple[tuple[float, float], ...] = ((1.2, 1.2), (0.8, 0.8), (1.2, 0.8), (0.8, 1.2))
    model_error_fidelity: Fidelity = "lag"
    model_error_references: tuple[Literal["set_point", "rest"], ...] = ("set_point", "rest")
    response_set_point_deg: float = 45.0
    push_q1dot: float = 0.5
    response_s: float = 5.0

    def __post_init__(self):
        owner = "Evaluation"
        if not self.set_points_deg or not all(0 < v < 90 for v in self.set_points_deg):
            raise FieldError(owner, "set_points_deg", f"expected set points in (0, 90) deg, got "
                             f"{list(self.set_points_deg)}")
        if not self.fidelities or any(f not in FIDELITIES for f in self.fidelities):
            raise FieldError(owner, "fidelities", f"expected a list of {', '.join(FIDELITIES)}, got "
                             f"{list(self.fidelities)}")
        if self.reduced_order < 0:
            raise FieldError(owner, "reduced_order", f"expected an integer >= 0, got {self.reduced_order!r}")
        if any(s not in (4, 5) for s in self.compare_lqr):
            raise FieldError(owner, "compare_lqr", f"expected a list of 4 and/or 5, got {list(self.compare_lqr)}")
        for i, (m, j) in enumerate(self.model_errors):
            if not (m > 0 and j > 0):
                raise FieldError(owner, f"model_errors[{i}]", f"scales must be > 0, got {[m, j]}")
        if not self.model_error_references:
            raise FieldError(owner, "model_error_references", "expected a non-empty list")
        if not 0 < self.response_set_point_deg < 90:
            raise FieldError(owner, "response_set_point_deg", f"expected (0, 90) deg, got {self.response_set_point_deg!r}")
        if not self.response_s > 0:
            raise FieldError(owner, "response_s", f"must be > 0, got {self.response_s!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SynthSpec:
    """A synth experiment: the design and what to evaluate (see the module docstring).

    Attributes:
        model: the robot model (config preset ``robot``).
        controller: the H-infinity design (its ``order`` must be 0: the reduced order is
            ``evaluate.reduced_order``).
        evaluate: the set points, plants, model errors and responses to evaluate.
        grid, criteria, sim: as for every map.
        name: a label for outputs.
    """

    model: AcrobotParams = dataclasses.field(metadata={"presets": PRESETS})
    controller: Hinf
    evaluate: Evaluation = Evaluation()
    grid: GridSpec = GridSpec()
    criteria: Criteria = Criteria()
    sim: SimOptions = SimOptions()
    name: str = ""

    def __post_init__(self):
        if self.model.actuator is None:
            raise FieldError("", "model.preset", "a synth config designs for the robot (preset = \"robot\")")
        if self.controller.order != 0:
            raise FieldError("", "controller.order", "use evaluate.reduced_order in a synth config (controller.order = 0)")
        full = 4 + self.controller.weights.order
        if self.evaluate.reduced_order >= full:
            raise FieldError("", "evaluate.reduced_order", f"must be below the full order {full}, got "
                             f"{self.evaluate.reduced_order}")
        lo, hi = self.controller.q1_range_deg
        for q in (*self.evaluate.set_points_deg, self.evaluate.response_set_point_deg):
            if not lo <= q <= hi:
                raise FieldError("", "evaluate.set_points_deg", f"{q:g} deg is outside the design range "
                                 f"controller.q1_range_deg = [{lo:g}, {hi:g}]")


# ---------------------------------------------------------------------------- outputs


def controller_document(design: HinfSynthesis, p: AcrobotParams, set_points_deg=()) -> dict:
    """``controller.json``: the controller(s) (:func:`~jaxacrobot.control.controllers.to_dict`,
    placed at the first set point), the set points, gamma, the weights and the design plant."""
    unc = design.uncertainty
    set_points = list(set_points_deg)
    q_first = set_points[0] if set_points else float(np.mean(design.spec.q1_range_deg))
    doc = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "jaxacrobot": __version__,
        "convention": "lower LFT, u = K y: y = [q1, q2, q1dot, q2dot] - x_eq (rad, rad/s), "
                      "u = tau2 - u_eq (N m); z' = A z + B y, u = u_eq + C z + D y; one controller for "
                      "every set point of the design range, placed by x_eq and u_eq (set_points)",
        "gamma": design.gamma,
        "gamma_opt": design.gamma_opt,
        "design": dump(design.spec),
        "controller": to_dict(hinf_controller(design._replace(reduced=None), p, q_first)),
        "reduced": None,
        "uncertainty": {
            "q1_deg": np.degrees(np.asarray(unc.q1)).tolist(),
            "A_mid": np.asarray(unc.A_mid).tolist(), "A_half": np.asarray(unc.A_half).tolist(),
            "B_mid": np.asarray(unc.B_mid).tolist(), "B_half": np.asarray(unc.B_half).tolist(),
        },
        "generalized_plant": {
            "inputs": list(PLANT_INPUTS), "outputs": list(PLANT_OUTPUTS), "nmeas": 4, "ncon": 1,
            **{k: np.asarray(m).tolist() for k, m in zip("ABCD", design.plant)},
        },
        "model": model_document(p),
        "set_points": [],
    }
    if design.reduced is not None:
        doc["reduced"] = {"controller": to_dict(hinf_controller(design, p, q_first)),
                          "order": int(design.reduced[0].shape[0]), "hsv": np.asarray(design.hsv).tolist(),
                          "error_bound": design.bound, "n_unstable": design.n_unstable}
    for q in set_points:
        x4, tau = equilibrium(p, math.radians(q))
        doc["set_points"].append({"q1_deg": q, "x_eq": np.asarray(x4).tolist(), "u_eq": float(tau)})
    return doc


# ---------------------------------------------------------------------------- evaluation


def _controllers(spec: SynthSpec) -> list[tuple[str, Any]]:
    """The evaluated designs, ``(label, design)``: the H-infinity design, its reduction, the
    robot LQRs."""
    ev, h = spec.evaluate, spec.controller
    out = [("hinf", h)]
    if ev.reduced_order:
        out.append((f"hinf_r{ev.reduced_order}", dataclasses.replace(h, order=ev.reduced_order)))
    out += [(f"lqr{s}", paper_lqr(s)) for s in ev.compare_lqr]
    return out


def case_specs(spec: SynthSpec) -> list[tuple[dict, RoaSpec]]:
    """Every map of the evaluation: ``(row labels, ROA experiment)``."""
    ev = spec.evaluate
    runs = []
    plants = [(fid, 1.0, 1.0, spec.criteria.reference) for fid in ev.fidelities]
    plants += [(ev.model_error_fidelity, m, i, ref) for ref in ev.model_error_references for m, i in ev.model_errors]
    for fid, ms, js, ref in plants:
        for q in ev.set_points_deg:
            for cname, design in _controllers(spec):
                if design.states == 5 and fid == "ideal":
                    continue  # the 5-state design measures tau2, which the ideal plant lacks
                label = (f"q{q:g}_{fid}_{cname}" + ("" if (ms, js) == (1.0, 1.0) else f"_m{ms:g}_i{js:g}")
                         + ("_rest" if ref == "rest" else ""))
                rs = RoaSpec(model=spec.model, controller=design, setpoint=SetPoint(q), plant=PlantSpec(fid, ms, js),
                             grid=spec.grid, criteria=dataclasses.replace(spec.criteria, reference=ref), sim=spec.sim,
                             name=f"{spec.name or 'synth'}/{label}")
                runs.append(({"case": label, "set_point_deg": q, "fidelity": fid, "controller": cname,
                              "mass_scale": ms, "inertia_scale": js, "reference": ref}, rs))
    return runs


def run_synth(spec: SynthSpec, *, log: Callable[[str], None] | None = None,
              progress_factory: Callable[[str], Any] | None = None,
              provenance: dict | None = None) -> tuple[dict, dict]:
    """Run a synth experiment.

    Args:
        spec: the experiment.
        log: called with one line per finished step (e.g. ``print``).
        progress_factory: ``progress_factory(label)`` returns a sweep progress callback with
            a ``close()``.
        provenance: the ``"provenance"`` entry of every JSON result
            (:func:`jaxacrobot.drivers.provenance.record`).

    Returns:
        ``(summary, files)``: the ``summary.json`` document and ``{relative path: bytes |
        callable(path)}`` of every output file, for :func:`~jaxacrobot.drivers.output.write_outputs`.
    """
    log = log or (lambda s: None)
    t0 = time.perf_counter()
    ev, p = spec.evaluate, spec.model
    design = design_hinf(p, spec.controller)
    reduced = reduce_design(design, ev.reduced_order) if ev.reduced_order else None
    syntheses = {"hinf": design}
    if reduced is not None:
        syntheses[f"hinf_r{ev.reduced_order}"] = reduced
    shown = design if reduced is None else reduced  # carries both full and reduced
    log(f"synth: gamma_opt {design.gamma_opt:.6g}, gamma {design.gamma:.6g}, "
        f"{design.full[0].shape[0]} states" + (f", reduced to {ev.reduced_order} (bound "
                                               f"{reduced.bound:.3g})" if reduced else ""))
    ctrl_doc = {"name": spec.name, **controller_document(shown, p, ev.set_points_deg)}
    stamp = {} if provenance is None else {"provenance": provenance}
    ctrl_doc.update(stamp)
    files: dict[str, Any] = {
        "controller.json": json_bytes(ctrl_doc),
        "bode_weights.png": lambda path: figures.bode_weights(design, path),
        "bode_closed_loop.png": lambda path: figures.bode_closed_loop(shown, path),
    }

    def placed(cname, rs):
        """The prebuilt H-infinity controller of a case (one synthesis for every map), or None."""
        if cname not in syntheses:
            return None, None
        d = syntheses[cname]
        return hinf_controller(d, p, rs.setpoint.q1_deg), {"gamma": d.gamma, "gamma_opt": d.gamma_opt}

    rows = []
    for info, rs in case_specs(spec):
        bar = progress_factory(info["case"]) if progress_factory else None
        ctrl, syn = placed(info["controller"], rs)
        try:
            doc = run_roa(rs, progress=bar, controller=ctrl, synthesis=syn)
        finally:
            if bar is not None:
                bar.close()
        eq = doc["closed_loop_equilibrium"]
        rows.append({**info, "count": doc["count"], "total": doc["total"], "fragile": doc["fragile_count"],
                     "count_range": doc["count_range"], "sweep_s": doc["sweep_s"],
                     "certified_early": doc["certified_early"],
                     "rest_offset_q1_deg": None if not eq["found"] else round(eq["q1_offset_deg"], 4),
                     "rest_max_real_eig": None if not eq["found"] else round(eq["max_real_eig"], 4)})
        d = f"maps/{info['case']}"
        doc.update(stamp)
        files[f"{d}/roa.json"] = json_bytes(doc)
        files[f"{d}/roa.png"] = (lambda doc_: (lambda path: figures.plot_map(doc_, path)))(doc)
        files[f"{d}/config.toml"] = to_toml(dump(rs)).encode()
        log(f"{info['case']}: {doc['count']}/{doc['total']} converged ({doc['sweep_s']:.1f} s)")
    files["counts.png"] = lambda path: figures.plot_counts(rows, path)
    responses = []
    if ev.response_s > 0:
        for cname, cdesign in _controllers(spec):  # on the torque-lag plant, as Fig. 9 compares them
            rs = RoaSpec(model=p, controller=cdesign, setpoint=SetPoint(ev.response_set_point_deg),
                         plant=PlantSpec("lag"), grid=spec.grid, criteria=spec.criteria, sim=spec.sim, name=cname)
            ctrl, _ = placed(cname, rs)
            responses.append((cname, response_document(rs, push_q1dot=ev.push_q1dot, duration_s=ev.response_s,
                                                       controller=ctrl)))
        files["responses.json"] = json_bytes({k: v for k, v in responses}, indent=None)
        files["responses.png"] = lambda path: figures.plot_responses(responses, path)
    summary = {
        "name": spec.name,
        "gamma_opt": design.gamma_opt,
        "gamma": design.gamma,
        "order": int(design.full[0].shape[0]),
        "reduced_order": ev.reduced_order,
        "reduction_bound": None if reduced is None else reduced.bound,
        "maps": rows,
        "responses": {k: {"stays_up": v["stays_up"]} for k, v in responses},
        "grid": dump(spec.grid),
        "criteria": dump(spec.criteria),
        "sim": dump(spec.sim),
        "elapsed_s": round(time.perf_counter() - t0, 2),
        **stamp,
    }
    files["summary.json"] = json_bytes(summary)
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
            else:
                cell = str(r["count"])
                if r.get("fragile"):
                    cell += f" [{r['count_range'][0]}–{r['count_range'][1]}]"
                if (ms, js) != (1.0, 1.0) and ref == "set_point" and r.get("rest_offset_q1_deg") is not None:
                    cell += f" ({r['rest_offset_q1_deg']:+.1f}°)"
                cells.append(cell)
        lines.append(f"| {fid} | x{ms:g}, x{js:g} | {ref.replace('_', ' ')} | {q:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + (
        f"\n\nCounts of {total} initial conditions; in square brackets, the range the map's fragile cells "
        "allow (cells whose outcome flips when q1 or q2 starts sim.fragility_rad away). With a model error the loop rests off the set point "
        "(no integral action; the holding torque is the design model's). Measured against the set "
        "point (the paper's criterion), a map counts only initial conditions that end within the "
        "tolerance of the set point; the offset of link 1 at rest is in brackets. Measured against "
        "the rest point, it counts those that come to rest where the loop balances.\n")
