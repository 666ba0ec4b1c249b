"""The published tables, rendered from the committed result files, and their index.

Each table of README.md and docs/*.md that quotes counts sits between two markers::

    <!-- results: NAME -->
    | ... the table ... |
    <!-- /results -->

and is rendered here from ``experiments/results/``: :func:`write_all` (``make results``)
rewrites them and ``experiments/results/index.json``; tests/test_results.py checks that the
committed text equals what the committed results render to. A count with fragile cells
(docs/results.md) is printed with its range, ``267 [265–269]``.

Every count a table prints is looked up through :class:`Lookup`, which records an index
entry ``{"table", "label", "command", "count", "total", "result"}``.
"""

from __future__ import annotations

import json
import re
import statistics
import tomllib
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
INDEX = RESULTS / "index.json"
SET_POINTS = (30, 45, 60)


class Lookup:
    """Reads result files (relative to ``experiments/results``) and records what is quoted."""

    def __init__(self, root: Path = ROOT):
        self.results = root / "experiments" / "results"
        self.entries: list[dict] = []
        self.table = ""
        self._docs: dict[str, dict] = {}

    def doc(self, rel: str) -> dict:
        if rel not in self._docs:
            self._docs[rel] = json.loads((self.results / rel).read_text())
        return self._docs[rel]

    def _add(self, label, command, count, total, rel):
        self.entries.append({"table": self.table, "label": label, "command": command, "count": count,
                             "total": total, "result": f"experiments/results/{rel}"})

    def roa(self, config: str) -> str:
        """The count of ``roa/CONFIG/roa.json`` as printed: ``count`` or ``count [lo–hi]``."""
        rel = f"roa/{config}/roa.json"
        d = self.doc(rel)
        self._add(config, f"jaxacrobot roa experiments/configs/{config}.toml", d["count"], d["total"], rel)
        return _with_range(d["count"], d.get("fragile_count"), d.get("count_range"))

    def roa_count(self, config: str) -> int:
        return self.doc(f"roa/{config}/roa.json")["count"]

    def roa_total(self, config: str) -> int:
        return self.doc(f"roa/{config}/roa.json")["total"]

    def synth(self, case: str) -> str:
        """A map of ``hinf_robot/summary.json`` by its case label, as printed."""
        rel = "hinf_robot/summary.json"
        row = self.synth_row(case)
        self._add(case, "jaxacrobot synth experiments/configs/hinf_robot.toml", row["count"], row["total"], rel)
        return _with_range(row["count"], row.get("fragile"), row.get("count_range"))

    def synth_row(self, case: str) -> dict:
        rows = {r["case"]: r for r in self.doc("hinf_robot/summary.json")["maps"]}
        return rows[case]

    def volume(self, config: str) -> dict:
        """``volume/CONFIG/volume.json`` (its hits recorded as the count of its samples)."""
        rel = f"volume/{config}/volume.json"
        d = self.doc(rel)
        self._add(config, f"jaxacrobot volume experiments/configs/{config}.toml", d["hits"], d["samples"], rel)
        return d

    def tune(self, name: str, design: str, grid: str) -> str:
        """A design's exact count in ``NAME/result.json`` on a verification grid: ``count / total``
        (with the fragile cells' range, ``count [lo–hi] / total``, where the result has one)."""
        rel = f"{name}/result.json"
        d = self.doc(rel)
        e = _design(d, design)
        count, total = e["count"][grid], d["total"][grid]
        self._add(f"{name}: {design}, {grid}", f"jaxacrobot tune experiments/configs/{name}.toml", count, total, rel)
        fragile, rng = (e.get("fragile_count") or {}).get(grid), (e.get("count_range") or {}).get(grid)
        return f"{_with_range(count, fragile, rng)} / {total}"


def _design(doc: dict, design: str) -> dict:
    if design.startswith("baseline:"):
        return doc["baselines"][design.split(":", 1)[1]]
    return doc[design]


def _with_range(count, fragile, rng) -> str:
    return str(count) if not fragile else f"{count} [{rng[0]}–{rng[1]}]"


def _compare(a: int, b: int) -> str:
    return "<" if a < b else (">" if a > b else "=")


# ---------------------------------------------------------------------------- the tables


def paper_maps(r: Lookup) -> str:
    sp, xk = r.roa_count("fig2_spong_lqr"), r.roa_count("fig2_xin_kaneda")
    w58, w1116 = r.roa_count("fig3_wheel_r0.625"), r.roa_count("fig3_wheel_r0.6875")
    w34, t34 = r.roa_count("wheel_r0.75_lqr"), r.roa_total("wheel_r0.75_lqr")
    tot = r.roa_total("fig2_spong_lqr")
    yes = lambda ok: "yes" if ok else "**no**"
    rows = [
        "| config | model | K | converged | paper says | agrees? |",
        "| --- | --- | --- | --- | --- | --- |",
        f"| `fig2_spong_lqr` | Spong | Spong's `[-242.52, -96.33, -104.59, -49.05]` | {r.roa('fig2_spong_lqr')} / {tot} "
        "| Fig. 2 top | — |",
        f"| `fig2_xin_kaneda` | Spong | Xin–Kaneda `[-253.3632, -106.7316, -110.0362, -52.7513]` | "
        f"{r.roa('fig2_xin_kaneda')} / {tot} | \"larger than that of the original compensator\" | "
        f"{yes(xk > sp)}: {xk} {_compare(xk, sp)} {sp} |",
        f"| `fig3_wheel_r0.625` | wheeled, r = 5/8 m | `[196.9, 147.8, 119.4, 70.4]` | {r.roa('fig3_wheel_r0.625')} / "
        f"{tot} | Fig. 3 top | larger than Spong's ({w58} {_compare(w58, sp)} {sp}): {yes(w58 > sp)} |",
        f"| `fig3_wheel_r0.6875` | wheeled, r = 11/16 m | `[189.7, 154.4, 120.9, 73.9]` | "
        f"{r.roa('fig3_wheel_r0.6875')} / {tot} | Fig. 3 bottom, larger than r = 5/8 | "
        f"{yes(w1116 > w58)} ({w1116} {_compare(w1116, w58)} {w58}) |",
        f"| `wheel_r0.75_lqr` | wheeled, r = 3/4 m | LQR, Q = I, R = 1: `[21.94, 20.52, 11.27, 7.74]` | "
        f"{r.roa('wheel_r0.75_lqr')} / {t34} ({100 * w34 / t34:.1f} %) | \"fills the entire set\" | "
        + ("yes |" if w34 == t34 else f"**no**: {t34 - w34} cells fail |"),
    ]
    return "\n".join(rows)


def robot_lqr(r: Lookup) -> str:
    cols = [("lqr4", "ideal"), ("lqr4", "lag"), ("lqr5", "lag"), ("lqr4", "pneumatic"), ("lqr5", "pneumatic")]
    rows = ["| set point q1 | 4-state LQR, ideal torque | 4-state LQR, lag plant | 5-state LQR, lag plant | "
            "4-state LQR, pneumatic plant | 5-state LQR, pneumatic plant |",
            "| --- | --- | --- | --- | --- | --- |"]
    for q in SET_POINTS:
        rows.append(f"| {q}° | " + " | ".join(r.roa(f"robot_q{q}_{c}_{f}") for c, f in cols) + " |")
    return "\n".join(rows)


_CTRLS = ("hinf", "hinf_r8", "lqr4", "lqr5")


def _triple(r: Lookup, fid: str, ctrl: str, suffix: str = "") -> str:
    return " / ".join(r.synth(f"q{q}_{fid}_{ctrl}{suffix}") for q in SET_POINTS)


def hinf_readme(r: Lookup) -> str:
    rows = ["| plant | q1* | H∞ (19 states) | H∞ (8 states) | LQR 4-state | LQR 5-state |",
            "| --- | --- | --- | --- | --- | --- |"]
    qs = " / ".join(f"{q}°" for q in SET_POINTS)
    for label, fid, suffix in (("lag", "lag", ""), ("pneumatic", "pneumatic", ""),
                               ("lag, mass ×1.2, inertia ×1.2", "lag", "_m1.2_i1.2"),
                               ("lag, mass ×0.8, inertia ×0.8", "lag", "_m0.8_i0.8")):
        rows.append(f"| {label} | {qs} | " + " | ".join(_triple(r, fid, c, suffix) for c in _CTRLS) + " |")
    rows.append(f"| same two, measured at the rest point | {qs} | " + " | ".join(
        _triple(r, "lag", c, "_m1.2_i1.2_rest") + "; " + _triple(r, "lag", c, "_m0.8_i0.8_rest") for c in _CTRLS)
        + " |")
    return "\n".join(rows)


def hinf_docs(r: Lookup) -> str:
    rows = ["| plant | mass, inertia | criterion | q1* | H∞ (19) | H∞ (8) | LQR 4-state | LQR 5-state |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for fid in ("lag", "pneumatic"):
        for q in SET_POINTS:
            rows.append(f"| {fid} | nominal | set point | {q}° | "
                        + " | ".join(r.synth(f"q{q}_{fid}_{c}") for c in _CTRLS) + " |")
    qs = " / ".join(f"{q}°" for q in SET_POINTS)
    errors = ((1.2, 1.2), (0.8, 0.8), (1.2, 0.8), (0.8, 1.2))
    for ref, tag in (("set point", ""), ("rest", "_rest")):
        for m, j in errors:
            suffix = f"_m{m:g}_i{j:g}{tag}"
            rows.append(f"| lag | ×{m:g}, ×{j:g} | {ref} | {qs} | "
                        + " | ".join(_triple(r, "lag", c, suffix) for c in _CTRLS) + " |")
    return "\n".join(rows)


def tune_readme(r: Lookup) -> str:
    g10, g5 = "10deg", "5deg"

    def both(name, design):
        a, b = r.tune(name, design, g10), r.tune(name, design, g5)
        return f"{a.split(' / ')[0]} / {b.split(' / ')[0]}"

    cw = r.doc("codesign_wheel/result.json")
    rv = lambda design: _design(cw, design)["values"]["model.r"]
    rows = [
        "| experiment | start | tuned (gradient) | random search | baselines |",
        "| --- | --- | --- | --- | --- |",
        f"| `tune_lqr_spong`, \\|K\\| ≤ 300.8 | {both('tune_lqr_spong', 'start')} | {both('tune_lqr_spong', 'tuned')} "
        f"| {both('tune_lqr_spong', 'random_search')} | Spong {both('tune_lqr_spong', 'baseline:spong1995')}, "
        f"Xin–Kaneda {both('tune_lqr_spong', 'baseline:xin_kaneda')} |",
        f"| `tune_lqr_wheel`, r = 5/8 m, \\|K\\| ≤ 285.4 | {both('tune_lqr_wheel', 'start')} | "
        f"{both('tune_lqr_wheel', 'tuned')} | {both('tune_lqr_wheel', 'random_search')} | paper's K "
        f"{both('tune_lqr_wheel', 'baseline:paper_r0.625')} |",
        f"| `codesign_wheel`, \\|K\\| ≤ 285.4 | r = {rv('start'):.2f}: {both('codesign_wheel', 'start')} | "
        f"r = {rv('tuned'):.3f}: {both('codesign_wheel', 'tuned')} | r = {rv('random_search'):.3f}: "
        f"{both('codesign_wheel', 'random_search')} | smallest r reaching 95 % with the tuned weights: "
        f"{rv('bisected'):.3f} m |",
        f"| `tune_hinf_cutoffs`, robot at 45°, torque-lag plant, fc1 / fc2 / fh | default cutoffs "
        f"{both('tune_hinf_cutoffs', 'start')} | {both('tune_hinf_cutoffs', 'tuned')} | "
        f"{both('tune_hinf_cutoffs', 'random_search')} | robot LQR 4-state "
        f"{both('tune_hinf_cutoffs', 'baseline:lqr4')}, 5-state {both('tune_hinf_cutoffs', 'baseline:lqr5')} |",
    ]
    return "\n".join(rows)


def _k(e: dict) -> str:
    return "[" + ", ".join(f"{v:.2f}".rstrip("0").rstrip(".") for v in e["controller"]["K"]) + "]"


def _r(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".")


def _minus(v: float, digits: int) -> str:
    return f"{v:.{digits}f}".replace("-", "−")


def _counts(r: Lookup, name: str, design: str, bold: bool = False) -> str:
    c = [r.tune(name, design, g).split(" / ")[0] for g in ("10deg", "5deg")]
    return " | ".join(f"**{x}**" if bold else x for x in c)


def _lqr_tune(name: str, baselines: dict[str, str]):
    def table(r: Lookup) -> str:
        d = r.doc(f"{name}/result.json")
        rows = ["| design | K | \\|K\\| | 10° | 5° |", "| --- | --- | --- | --- | --- |"]
        for design, label, bold in (("start", "start, Q = I, R = 1", False),
                                    ("tuned", f"**tuned** (iteration {d['tuned']['iteration']})", True),
                                    ("random_search", "random search", False),
                                    *((f"baseline:{b}", lab, False) for b, lab in baselines.items())):
            e = _design(d, design)
            rows.append(f"| {label} | {_k(e)} | {e['gain_norm']:.1f} | {_counts(r, name, design, bold)} |")
        return "\n".join(rows)

    return table


def tune_codesign(r: Lookup) -> str:
    name = "codesign_wheel"
    d = r.doc(f"{name}/result.json")
    cov = d["comparison"]["minimized"]
    rows = ["| design | r (m) | K | \\|K\\| | 10° | 5° | covers 95 % |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for design, label, bold in (("start", "start, Q = I, R = 1", False),
                                ("tuned", f"tuned, gradient (iteration {d['tuned']['iteration']})", False),
                                ("bisected", "**bisected** (tuned Q, R; exact bisection of r)", True),
                                ("random_search", "random search", False),
                                ("baseline:paper_r0.625", "paper, r = 5/8 m", False),
                                ("baseline:paper_r0.6875", "paper, r = 11/16 m", False),
                                ("baseline:lqr_QI_R1_r0.75", "Q = I, R = 1 at r = 3/4 m", False)):
        e = _design(d, design)
        rv = _r(e["values"]["model.r"])
        covers = "yes" if cov[design]["covers"]["10deg"] else "no"
        rows.append(f"| {label} | {f'**{rv}**' if bold else rv} | {_k(e)} | {e['gain_norm']:.1f} | "
                    f"{_counts(r, name, design, bold)} | {covers} |")
    return "\n".join(rows)


def tune_hinf(r: Lookup) -> str:
    name = "tune_hinf_cutoffs"
    d = r.doc(f"{name}/result.json")
    keys = ("controller.weights.fc1", "controller.weights.fc2", "controller.weights.fh")
    rows = ["| design | fc1, fc2, fh (Hz) | γ_opt | largest real pole (1/s) | 10° | 5° |",
            "| --- | --- | --- | --- | --- | --- |"]
    t, rs = d["tuned"], d["random_search"]
    for design, label, bold, fmt in (
            ("start", "start = default cutoffs", False, "g"),
            ("tuned", f"**tuned** (iteration {t['iteration']}, surrogate {t['surrogate_hard_count']})", True, ".3f"),
            ("random_search", f"random search (draw {rs['sample']}, surrogate {rs['surrogate_hard_count']})", False,
             ".3f"),
            ("baseline:lqr4", "robot LQR, 4 states (ideal-torque design)", False, None),
            ("baseline:lqr5", "robot LQR, 5 states (lag design, paper's Q, R)", False, None)):
        e = _design(d, design)
        cut = "—" if fmt is None else ", ".join(format(e["values"][k], fmt) for k in keys)
        gam = "—" if fmt is None else f"{e['synthesis']['gamma_opt']:.3f}"
        rows.append(f"| {label} | {cut} | {gam} | {_minus(e['closed_loop']['max_real_eig'], 2)} | "
                    f"{_counts(r, name, design, bold)} |")
    return "\n".join(rows)


_FIDELITY_ROWS = {"spong_K": "Spong's K", "spong_QI_R1": "Spong, Q = I, R = 1 (the start)",
                  "xin_kaneda_K": "Xin–Kaneda's K", "wheel_r0.625_K": "wheel r = 5/8, paper's K",
                  "wheel_r0.6875_K": "wheel r = 11/16, paper's K", "wheel_r0.75_QI_R1": "wheel r = 3/4, Q = I, R = 1"}


def surrogate_fidelity(r: Lookup) -> str:
    rel = "surrogate_fidelity/result.json"
    d = r.doc(rel)
    command = "python experiments/surrogate_fidelity.py"
    keys = [f"dt{dt:g}_{h:g}s" for dt, h in d["settings"]]
    rows = ["| design (10° grid) | exact | " + " | ".join(f"dt {dt:g}, {h:g} s" for dt, h in d["settings"]) + " |",
            "| --- | --- | " + "--- | " * len(keys)]
    rows[1] = rows[1].rstrip()
    for name, label in _FIDELITY_ROWS.items():
        e = d["designs"][name]
        r._add(f"{name}: exact", command, e["exact"], d["total"], rel)
        for k in keys:
            r._add(f"{name}: surrogate {k}", command, e["surrogate"][k], d["total"], rel)
        rows.append(f"| {label} | {e['exact']} | " + " | ".join(str(e["surrogate"][k]) for k in keys) + " |")
    return "\n".join(rows)


TUNER_METHODS = ("recommended", "recommended_no_gradient", "gradient", "random", "cmaes", "nelder_mead")


def _grid_totals(doc: dict) -> dict[str, int]:
    """Points of each verification grid of a tuning config (its TOML table), times its set points."""
    verify = doc.get("verify", {})
    span = float(verify.get("span_deg", 180.0))
    q2 = float(verify.get("q2_span_deg", span))
    sets = len(doc.get("goal", {}).get("set_points_deg") or [None])
    return {f"{s:g}deg": (round(2 * span / s) + 1) * (round(2 * q2 / s) + 1) * sets
            for s in verify.get("grids_deg", [10.0, 5.0])}


def tuners(r: Lookup) -> str:
    """The tuner benchmark (experiments/benchmarks/tuners.py): per problem and grid, each method's
    median exact count over its seeds, with the range."""
    rel = "tuners/summary.json"
    d = r.doc(rel)
    rows = ["| problem (variables) | grid | " + " | ".join(f"`{m}`" for m in TUNER_METHODS) + " |",
            "| --- | --- |" + " --- |" * len(TUNER_METHODS)]
    for name, prob in d["problems"].items():
        config = tomllib.loads((ROOT / prob["config"]).read_text())
        certified = config.get("goal", {}).get("kind") == "certified"
        totals = {} if certified else _grid_totals(config)
        command = f"python experiments/benchmarks/tuners.py --problem {name}"
        if certified:  # the proven set's share of the box (a fraction, no grid)
            cells = []
            for m in TUNER_METHODS:
                vals = [v for v in prob["methods"].get(m, {}).get("certified_share", []) if v is not None]
                if not vals:
                    cells.append("—")
                    continue
                med = statistics.median(vals)
                r._add(f"{name} {m} certified share median of {len(vals)}", command, med, 1.0, rel)
                cell = f"{med:.3e}" if len(vals) == 1 else f"{med:.3e} [{min(vals):.3e}–{max(vals):.3e}]"
                cells.append(f"**{cell}**" if m == prob.get("recommended") else cell)
            rows.append(f"| `{name}` ({prob['dims']}) | certified share of the box | " + " | ".join(cells) + " |")
        for grid in sorted(totals, key=lambda g: -float(g.removesuffix("deg"))):
            cells = []
            for m in TUNER_METHODS:
                counts = [c for c in prob["methods"].get(m, {}).get(f"count_{grid}", []) if c is not None]
                if not counts:
                    cells.append("—")
                    continue
                med = statistics.median(counts)
                r._add(f"{name} {m} {grid} median of {len(counts)}", command, med, totals[grid], rel)
                cell = f"{med:g}" if len(counts) == 1 else f"{med:g} [{min(counts)}–{max(counts)}]"
                cells.append(f"**{cell}**" if m == prob.get("recommended") else cell)
            rows.append(f"| `{name}` ({prob['dims']}) | {grid.removesuffix('deg')}° / {totals[grid]} | "
                        + " | ".join(cells) + " |")
        goal = config.get("goal", {})
        if goal.get("kind") == "minimize":  # the minimized variable of each reported design
            var, cells = goal["variable"], []
            for m in TUNER_METHODS:
                vals = [v[var] for v in prob["methods"].get(m, {}).get("values", []) if v is not None]
                cell = "—" if not vals else (f"{statistics.median(vals):.3f}" if len(vals) == 1 else
                                             f"{statistics.median(vals):.3f} [{min(vals):.3f}–{max(vals):.3f}]")
                cells.append(f"**{cell}**" if m == prob.get("recommended") and vals else cell)
            rows.append(f"| `{name}` ({prob['dims']}) | `{var}` (smaller wins) | " + " | ".join(cells) + " |")
    return "\n".join(rows)


#: name -> (file, renderer)
def _span(pair, unit: str) -> str:
    lo, hi = pair
    return f"±{hi:g} {unit}" if lo == -hi else f"[{lo:g}, {hi:g}] {unit}"


def volumes(r: Lookup) -> str:
    """Basin volume fractions of the volume configs (jaxacrobot volume), with their intervals."""
    rows = ["| config | loop | box (offsets from the set point) | samples | volume fraction [95 % interval] "
            "| proven inner set | zero-velocity slice |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for cfg in sorted(p.stem for p in (ROOT / "experiments" / "configs").glob("volume_*.toml")):
        d = r.volume(cfg)
        b = d["box"]
        box = ", ".join([f"q1 {_span(b['q1_deg'], 'deg')}", f"q2 {_span(b['q2_deg'], 'deg')}",
                         f"q1dot {_span(b['q1dot_rad_s'], 'rad/s')}", f"q2dot {_span(b['q2dot_rad_s'], 'rad/s')}"]
                        + [f"{k} {_span(b[f], unit)}" for f, k, unit in (("tau2_Nm", "tau2", "N m"), ("P1_Pa", "P1", "Pa"),
                                                                           ("P2_Pa", "P2", "Pa")) if f in b])
        if d["model"].get("actuator") is not None:
            loop = f"robot at {d['set_point_deg'][0]:.0f} deg, {d['plant']['fidelity']} plant, {d['design']['kind']}"
        else:
            loop = "Spong, Spong's LQR" if d["model"].get("r", 0.0) == 0 else f"wheeled r = {d['model']['r']:g} m"
        lo, hi = d["ci95"]
        sl = d.get("slices")
        zero = "—"
        if sl is not None and 0.0 in sl["velocities_rad_s"]:
            i = sl["velocities_rad_s"].index(0.0)
            n = len(sl["q1_offsets_deg"]) * len(sl["q2_offsets_deg"])
            zero = f"{sl['counts'][i][i]} / {n}"
        c = d.get("certified")
        proven = "—" if c is None else (f"{c['fraction']:.2e}" + ("" if c["exact"] else
                                        f" [{c['ci95'][0]:.2e}, {c['ci95'][1]:.2e}]"))
        rows.append(f"| `{cfg}` | {loop} | {box} | {d['samples']} | {d['fraction']:.4f} [{lo:.4f}, {hi:.4f}] "
                    f"| {proven} | {zero} |")
    return "\n".join(rows)


TABLES: dict[str, tuple[str, Callable[[Lookup], str]]] = {
    "paper_maps": ("README.md", paper_maps),
    "robot_lqr": ("README.md", robot_lqr),
    "hinf_maps": ("README.md", hinf_readme),
    "hinf_maps_all": ("docs/hinf.md", hinf_docs),
    "tune": ("README.md", tune_readme),
    "tune_lqr_spong": ("docs/tune.md", _lqr_tune("tune_lqr_spong", {"spong1995": "Spong 1995",
                                                                     "xin_kaneda": "Xin–Kaneda"})),
    "tune_lqr_wheel": ("docs/tune.md", _lqr_tune("tune_lqr_wheel", {"paper_r0.625": "paper, r = 5/8 m"})),
    "codesign_wheel": ("docs/tune.md", tune_codesign),
    "tune_hinf_cutoffs": ("docs/tune.md", tune_hinf),
    "surrogate_fidelity": ("docs/tune.md", surrogate_fidelity),
    "tuners": ("README.md", tuners),
    "volumes": ("README.md", volumes),
}

_BLOCK = re.compile(r"(<!-- results: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(\n<!-- /results -->)", re.S)


def render(root: Path = ROOT) -> tuple[dict[str, str], list[dict]]:
    """Every table rendered from the result files under ``root``, and the index entries."""
    r = Lookup(root)
    out = {}
    for name, (_, fn) in TABLES.items():
        r.table = f"{TABLES[name][0]}#{name}"
        out[name] = fn(r)
    return out, r.entries


def blocks(text: str) -> dict[str, str]:
    """The tables between markers in a document, by name."""
    return {m["name"]: m["body"] for m in _BLOCK.finditer(text)}


def write_all(root: Path = ROOT) -> list[str]:
    """Rewrite every table and the index; returns the names of the tables that changed."""
    tables, entries = render(root)
    changed = []
    for file in sorted({f for f, _ in TABLES.values()}):
        path = root / file
        text = path.read_text()
        new = _BLOCK.sub(lambda m: (m.group(1) + tables[m["name"]] + m.group(4)) if m["name"] in tables
                         else m.group(0), text)
        missing = [n for n, (f, _) in TABLES.items() if f == file and n not in blocks(text)]
        if missing:
            raise ValueError(f"{file}: no <!-- results: NAME --> marker for {', '.join(missing)}")
        if new != text:
            changed += [n for n, b in blocks(new).items() if blocks(text).get(n) != b]
            path.write_text(new)
    (root / "experiments" / "results" / "index.json").write_text(json.dumps(entries, indent=1) + "\n")
    return changed
