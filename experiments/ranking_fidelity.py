"""Does a tuning problem's surrogate rank designs as the exact count does? (docs/tune.md)

Draws ``--candidates`` designs uniformly from the config's ``theta`` box
(``Parametrization.bounds()``), keeps the feasible ones (the problem's constraint and candidate
checks, as the tuners' random search does) until there are that many, adds the start, and for
each one compares the exact count of the training grid (``tune.exact_counts``: the paper's
criteria at the config's step, early retirement as configured) with the surrogate's hard count
(the config's ``[surrogate]``: margin > 0 at the end of its horizon, every set point summed).
Reports Spearman's rank correlation (scipy), the largest and the median absolute difference of
the counts, and where the surrogate's best design ranks among the exact counts.

One JSON line on stdout; ``experiments/results/ranking_fidelity/<name>.json`` keeps it with
every design's pair of counts (``--out DIR`` to write elsewhere).

    python experiments/ranking_fidelity.py --problem codesign_robot [--candidates 24] [--seed 11]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from jaxacrobot import xla

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="codesign_robot", help="a config of experiments/configs (its stem)")
    ap.add_argument("--config", default=None, help="a tuning config file instead of --problem")
    ap.add_argument("--candidates", type=int, default=24, help="feasible random designs besides the start")
    ap.add_argument("--seed", type=int, default=11, help="seed of the draws")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "ranking_fidelity"))
    args = ap.parse_args(argv)
    if args.candidates < 2:
        raise SystemExit(f"--candidates: must be at least 2, got {args.candidates}")
    config = Path(args.config) if args.config else ROOT / "experiments" / "configs" / f"{args.problem}.toml"
    if not config.is_file():
        raise SystemExit(f"--problem: no config {config}")
    xla.configure(host_devices=xla.cpu_cores(), options=False)  # as `jaxacrobot tune`
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from scipy.stats import spearmanr

    from jaxacrobot.drivers import provenance
    from jaxacrobot.drivers.tune import TuneSpec, build_problem, exact_setting
    from jaxacrobot.spec import load_toml
    from jaxacrobot.tune.tuners import _surrogate_score_fn, surrogate_scores
    from jaxacrobot.tune.verify import exact_counts, feasible_mask, realize_batch

    provenance.prefetch()
    t0 = time.perf_counter()
    spec = load_toml(TuneSpec, config)
    name = spec.name or config.stem
    problem = build_problem(spec)
    if problem.goal.kind == "certified" or problem.hinf:
        raise SystemExit(f"--problem: {name} is not a count goal on a state-feedback or fixed-order design")
    ex = exact_setting(spec)
    box = np.asarray(problem.parametrization.bounds(), dtype=float)
    rng = np.random.default_rng(args.seed)
    thetas, drawn = [np.asarray(problem.parametrization.init(), dtype=float)], 0
    while len(thetas) < args.candidates + 1:
        th = box[:, 0] + rng.uniform(size=(64, len(box))) * (box[:, 1] - box[:, 0])
        rb = realize_batch(problem, th)
        thetas += list(th[feasible_mask(problem, rb.ok, rb.gain_norm, rb.robust)])
        drawn += 64
        if drawn > 64 * 200:
            raise SystemExit(f"--problem: fewer than {args.candidates} feasible designs in {drawn} draws")
    thetas = np.asarray(thetas[:args.candidates + 1])
    res = exact_counts(problem, thetas, ex.grid, ex.criteria, ex.dt, early_retirement=ex.early_retirement,
                       devices=ex.devices)
    exact = np.asarray(res.count, dtype=int)
    fn = _surrogate_score_fn(problem)
    sur = np.asarray([surrogate_scores(problem, *fn(th))[()] for th in thetas]).astype(int)
    diff = np.abs(exact - sur)
    best = int(np.argmax(sur))
    doc = {"experiment": "ranking_fidelity", "problem": name, "config": str(config.relative_to(ROOT))
           if config.is_relative_to(ROOT) else str(config), "seed": args.seed, "designs": len(thetas),
           "feasible_share_of_draws": round((len(thetas) - 1) / drawn, 4) if drawn else None,
           "training_runs": int(problem.runs),
           "surrogate": {"dt": spec.surrogate.dt, "horizon_s": spec.surrogate.horizon_s},
           "exact": {"dt": ex.dt, "horizon_s": ex.criteria.horizon_s},
           "spearman": round(float(spearmanr(exact, sur).statistic), 4), "max_abs_diff": int(diff.max()),
           "median_abs_diff": float(np.median(diff)),
           "surrogate_best": {"exact": int(exact[best]), "exact_rank": int(np.sum(exact > exact[best])) + 1},
           "exact_best": int(exact.max()), "start": {"exact": int(exact[0]), "surrogate": int(sur[0])},
           "counts": {"exact": exact.tolist(), "surrogate": sur.tolist()},
           "elapsed_s": round(time.perf_counter() - t0, 1),
           "provenance": provenance.record(" ".join(["python experiments/ranking_fidelity.py", *sys.argv[1:]]))}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: v for k, v in doc.items() if k not in ("counts", "provenance")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
