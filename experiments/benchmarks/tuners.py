"""Tuners at equal cost: which method gives the bigger basin in the same wall-clock time?

Every method of :mod:`jaxacrobot.tune.tuners` (``recommended``, ``gradient``, ``random``,
``cmaes``, ``nelder_mead`` and the ablation ``recommended_no_gradient``) runs on one problem
with the same budget (default 120 s), one after another in this process, each from a cold
start (every compiled program dropped first, so each pays its own compilations, which count
against its budget and are reported as ``compile_s``). Stochastic methods run once per seed;
the gradient loop is deterministic and runs once. Each run reports its number of closed-loop
simulations of the training grid, and the design it chose without looking at the recount;
that design is then recounted exactly (paper criteria, default step, the problem's
constraint) on every verification grid of the config (10 and 5 degrees), outside the budget;
for a ``goal.kind = "certified"`` problem its proven share of the box is recorded instead
(``certified_share``, and the proofs each run paid for, ``certificates``).

Output: one JSON line (also recorded as ``experiments/results/benchmarks/tuners_<problem>.json``)
and ``experiments/results/tuners/summary.json``::

    {"budget_s": 120, "problems": {NAME: {"dims": d, "recommended": "recommended",
     "methods": {METHOD: {"seeds": [...], "count_10deg": [...], "count_5deg": [...],
                          "wall_s": [...], "simulations": [...], ...}}}}}

A run of one problem merges into the file (the same budget only). ``--table`` prints the
summary's medians and ranges as a markdown table instead of running. Run from the repository
root, one problem per invocation:

    python experiments/benchmarks/tuners.py --problem tune_lqr_spong [--budget-s 120] [--seeds 0,1,2]
"""

import argparse
import json
import os
import platform
import statistics
import sys
from pathlib import Path

from _record import record

from jaxacrobot import xla

ROOT = Path(__file__).resolve().parents[2]
SUMMARY = ROOT / "experiments" / "results" / "tuners" / "summary.json"
METHODS = ("recommended", "gradient", "random", "cmaes", "nelder_mead", "recommended_no_gradient")


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise SystemExit(f"--seeds: expected comma-separated integers >= 0, got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise SystemExit(f"--seeds: expected distinct integers >= 0, got {text!r}")
    return seeds


def _methods(text: str) -> list[str]:
    names = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in names if m not in METHODS]
    if bad or not names:
        raise SystemExit(f"--methods: expected names among {', '.join(METHODS)}, got {text!r}")
    return names


def merge_summary(path: Path, budget_s: float, name: str, entry: dict) -> dict:
    """``path``'s summary with ``entry`` as problem ``name`` (written atomically).

    Raises:
        SystemExit: the file holds another budget.
    """
    doc = {"budget_s": budget_s, "problems": {}}
    if path.is_file():
        doc = json.loads(path.read_text())
        if doc.get("budget_s") != budget_s:
            raise SystemExit(f"--summary: {path} holds budget_s {doc.get('budget_s')}, this run's is {budget_s:g} "
                             "(one budget per file)")
    doc.setdefault("problems", {})[name] = entry
    doc["problems"] = dict(sorted(doc["problems"].items()))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, path)
    return doc


def table(doc: dict) -> str:
    """Markdown: per problem and method, the median and range of each recounted grid."""
    lines = [f"Budget {doc['budget_s']:g} s per run. Median [min, max] over seeds.", ""]
    for name, prob in doc["problems"].items():
        grids = sorted({k[len("count_"):] for m in prob["methods"].values() for k in m if k.startswith("count_")},
                       key=lambda g: -float(g.removesuffix("deg")))
        # a certified goal's score: the box's share in the proven set, and what it paid (proofs)
        share = any("certified_share" in m for m in prob["methods"].values())
        cols = [f"count_{g}" for g in grids] + (["certified_share"] if share else [])
        paid = "certificates" if share else "simulations"
        lines += [f"**{name}** ({prob['dims']} variables)", "",
                  "| method | seeds | " + " | ".join(grids + (["certified share"] if share else []))
                  + f" | {paid} | wall (s) |",
                  "| --- | --- |" + " --- |" * (len(cols) + 2)]
        for method, m in prob["methods"].items():
            def cell(values):
                vals = [v for v in values if v is not None]
                if not vals:
                    return "none"
                return f"{statistics.median(vals):g} [{min(vals):g}, {max(vals):g}]"
            label = f"**{method}**" if method == prob.get("recommended") else method
            lines.append(f"| {label} | {len(m['seeds'])} | " + " | ".join(cell(m[c]) for c in cols)
                         + f" | {cell(m[paid])} | {cell(m['wall_s'])} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="tune_lqr_spong", help="a config of experiments/configs (its stem)")
    ap.add_argument("--config", default=None, help="a tuning config file instead of --problem")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    ap.add_argument("--budget-s", type=float, default=120.0, help="wall-clock budget of every run (s)")
    ap.add_argument("--seeds", default="0,1,2", help="seeds of the stochastic methods (comma-separated)")
    ap.add_argument("--methods", default=",".join(METHODS), help="methods to run (comma-separated)")
    ap.add_argument("--summary", default=str(SUMMARY), help="summary file to merge into")
    ap.add_argument("--table", action="store_true", help="print the summary as a markdown table and exit")
    args = ap.parse_args()
    summary = Path(args.summary)
    if args.table:
        print(table(json.loads(summary.read_text())))
        return
    if not (args.budget_s > 0 and args.budget_s < float("inf")):
        raise SystemExit(f"--budget-s: must be a finite number > 0, got {args.budget_s}")
    seeds, methods = _seeds(args.seeds), _methods(args.methods)
    config = Path(args.config) if args.config else ROOT / "experiments" / "configs" / f"{args.problem}.toml"
    if not config.is_file():
        raise SystemExit(f"--problem: no config {config}")
    # as `jaxacrobot tune`: one host device per core, without the sweep's compiler options
    xla.configure(host_devices=xla.cpu_cores(), options=False)
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)  # every run compiles, as a fresh process does
    from jaxacrobot.drivers.tune import TuneSpec, run_method_tune
    from jaxacrobot.spec import load_toml
    from jaxacrobot.tune.tuners import STOCHASTIC, cold_start

    spec = load_toml(TuneSpec, config, tuple(args.set))
    name = spec.name or config.stem
    grids = [] if spec.goal.kind == "certified" else [f"{s:g}deg" for s in spec.verify.grids_deg]
    entries = {}
    for method in methods:
        e = {"seeds": [], **{f"count_{g}": [] for g in grids}, "wall_s": [], "compile_s": [], "simulations": [],
             "gradient_evaluations": [], "candidates": [], "infeasible": [], "chosen_by": None,
             "selection_score": [], "values": [], "feasible": [], "gain_norm": []}
        for seed in (seeds if method in STOCHASTIC else seeds[:1]):
            cold_start()
            doc, _ = run_method_tune(spec, method, args.budget_s, seed)
            m = doc["method"]
            e["seeds"].append(seed)
            for g in grids:
                e[f"count_{g}"].append(doc["count"].get(g))
            for k in ("wall_s", "compile_s", "simulations", "gradient_evaluations", "candidates", "infeasible"):
                e[k].append(m[k])
            e["selection_score"].append(m["selection_score"])
            e["chosen_by"] = m["chosen_by"]
            e["values"].append(doc["values"])
            e["feasible"].append(doc["feasible"])  # under the problem's constraint, recomputed with the recount
            e["gain_norm"].append(doc["gain_norm"])
            if "certified" in doc:  # goal.kind = "certified": the reported design's proven share of the box
                rep = doc["certified"].get("reported")
                e.setdefault("certified_share", []).append(None if rep is None else rep["fraction"])
                e.setdefault("certificates", []).append(m["certificates"])
                e["start_certified_share"] = doc["certified"]["start"]["fraction"]
            found = doc["count"] if "certified" not in doc else e["certified_share"][-1]
            print(f"{name} {method} seed {seed}: {found} ({m['wall_s']:.1f} s, "
                  f"{m['simulations']} simulations)", file=sys.stderr, flush=True)
        entries[method] = e
    entry = {"dims": len(spec.parametrization().variables), "recommended": "recommended", "config": str(config.relative_to(ROOT))
             if config.is_relative_to(ROOT) else str(config), "overrides": list(args.set), "methods": entries}
    merge_summary(summary, args.budget_s, name, entry)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    record(f"tuners_{name}", {
        "benchmark": "tuners", "problem": name, "budget_s": args.budget_s, **entry,
        "devices": len(jax.devices()), "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_average_1min": None if load is None else round(load, 2),
        "cpu": platform.processor() or platform.machine(), "python": platform.python_version(),
    })


if __name__ == "__main__":
    main()
