"""Benchmark: jaxacrobot's pure-JAX H-infinity synthesis vs python-control's ``hinfsyn``.

The plant is the paper's (Sec. V): the robot preset linearized at 30..60 deg, the
midpoint/half-range uncertainty model and the default weights (19 states, 8 exogenous
inputs, 1 control, 5 performance outputs, 4 measurements).

Measured in one run, on the same plants:

* one synthesis: ``jax.jit`` of ``hinfsyn`` (gamma bisection + central controller at
  (1 + 1e-4) gamma_opt, the default margin), cold (first call, compile included) and warm (median), against
  ``control.hinfsyn`` (SLICOT SB10AD via slycot, median);
* a batch of cutoff settings (a 4 x 4 x 4 x 4 grid of fc1, fc2, fh, fn = 256 plants): one
  jitted program from the cutoffs (plant construction included) that vmaps the synthesis
  in chunks of 32 (``lax.map(..., batch_size=32)``), cold and warm, against a Python loop
  of ``control.hinfsyn`` over the same, prebuilt plants. Chunks by default: a single vmap
  over ~100 or more of these plants used to hang XLA's CPU runtime (jaxlib 0.10.2's batched
  LAPACK kernels deadlock two at a time on a 2-thread pool; docs/hinf.md, "Large vmaps on
  CPU"); since the synthesis orders its factorizations, ``--chunk 0`` (one unchunked vmap)
  ran 256 plants;

and reports the largest relative difference between the two gamma_opt estimates; where they
differ by more than 1e-3 it computes each closed loop's H-infinity norm independently
(``hinf_norm``) to show which level is achieved (SB10AD has returned levels its own
controller does not achieve). Prints
one JSON line. Run from the repository root: ``python experiments/benchmarks/hinf.py``
(``--settings-per-axis 2`` for a quick 16-plant run). It also runs the plant suite of
tests/hinf_suite.py against SB10AD (``"suite"``: per plant the gamma difference, the
closed-loop norm difference, the warm time per synthesis next to SB10AD's, the binding
condition, and the failure count; ``--no-suite`` skips it).
"""

import os

# Small-matrix LAPACK calls are fastest single-threaded, and OpenBLAS's own thread pool
# fights XLA's for the cores; one BLAS thread for both sides. Must precede numpy's import.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _record import record  # noqa: E402


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings-per-axis", type=int, default=4, help="grid points per cutoff (4 -> 256)")
    ap.add_argument("--repeats", type=int, default=5, help="warm repetitions of the single synthesis")
    ap.add_argument("--chunk", type=int, default=32, help="vmap chunk size (0: one vmap over all)")
    ap.add_argument("--no-suite", dest="suite", action="store_false", help="skip the plant suite")
    args = ap.parse_args()

    jax.config.update("jax_enable_x64", True)
    import control

    from jaxacrobot import model
    from jaxacrobot.control.hinf import hinf_norm, hinfsyn
    from jaxacrobot.control.uncertain import generalized_plant, uncertain_linearization
    from jaxacrobot.control.weights import Weights

    unc = uncertain_linearization(model.robot(), math.radians(30.0), math.radians(60.0), 7)
    P = generalized_plant(unc, Weights())
    Pn = tuple(np.asarray(M) for M in P)
    G = control.ss(*Pn)

    # --- one synthesis -------------------------------------------------------------
    syn = jax.jit(lambda A, B, C, D: hinfsyn((A, B, C, D), 4, 1, check=False))
    t = time.perf_counter()
    res = jax.block_until_ready(syn(*P))
    jax_cold = time.perf_counter() - t
    jax_warm = _median_time(lambda: jax.block_until_ready(syn(*P)), args.repeats)
    slycot_out = {}

    def run_slycot():
        slycot_out["gam"] = control.hinfsyn(G, 4, 1)[2]

    slycot_single = _median_time(run_slycot, max(1, min(args.repeats, 3)))
    gam_single = slycot_out["gam"]

    # --- a batch of cutoff settings ---------------------------------------------------
    k = args.settings_per_axis
    axes = (
        np.geomspace(0.5, 2.0, k),  # fc1 (Hz)
        np.geomspace(0.5, 2.0, k),  # fc2 (Hz)
        np.geomspace(2.5, 10.0, k),  # fh (Hz)
        np.geomspace(5.0, 20.0, k),  # fn (Hz)
    )
    grid = np.array(list(itertools.product(*axes)))  # (k^4, 4)

    def one(c):
        r = hinfsyn(generalized_plant(unc, Weights(fc1=c[0], fc2=c[1], fh=c[2], fn=c[3])), 4, 1, check=False)
        return r.gamma_opt, r.ok

    if args.chunk and args.chunk < len(grid):
        batch = jax.jit(lambda g: jax.lax.map(one, g, batch_size=args.chunk))
    else:
        batch = jax.jit(jax.vmap(one))
    gj = jnp.asarray(grid)
    t = time.perf_counter()
    g_jax, ok = jax.block_until_ready(batch(gj))
    vmap_cold = time.perf_counter() - t
    vmap_warm = _median_time(lambda: jax.block_until_ready(batch(gj)), 3)

    plants = [
        tuple(np.asarray(M) for M in generalized_plant(unc, Weights(*map(float, c)))) for c in grid
    ]
    t = time.perf_counter()
    ref = [control.hinfsyn(control.ss(*pl), 4, 1) for pl in plants]
    loop_time = time.perf_counter() - t
    g_ref = np.array([r[2] for r in ref])

    g_jax = np.asarray(g_jax)
    rel = np.abs(g_jax / g_ref - 1)
    # Where the two disagree, an independent norm (Bruinsma-Steinbuch) of each closed loop
    # says which gamma is achieved: SB10AD has returned levels its own controller misses.
    from jaxacrobot.control.hinf import lower_lft

    disagree = []
    for i in np.nonzero(rel > 1e-3)[0]:
        Kj = hinfsyn(plants[i], 4, 1, check=False)
        nj = hinf_norm(tuple(np.asarray(m) for m in lower_lft(plants[i], Kj.controller, 4, 1)))[0]
        CL = ref[i][1]
        ns = hinf_norm((CL.A, CL.B, CL.C, CL.D))[0]
        disagree.append({"fc1_fc2_fh_fn": [round(float(v), 4) for v in grid[i]],
                         "gamma_jax": float(g_jax[i]), "gamma_slycot": float(g_ref[i]),
                         "closed_loop_norm_jax": float(nj), "closed_loop_norm_slycot": float(ns)})
    # a disagreement is SB10AD's when its own controller's closed loop exceeds its gamma
    slycot_wrong = [d for d in disagree if d["closed_loop_norm_slycot"] > 1.01 * d["gamma_slycot"]]
    agree = np.ones(len(grid), bool)
    for d in slycot_wrong:
        agree[[i for i in range(len(grid)) if np.allclose(grid[i], d["fc1_fc2_fh_fn"], rtol=1e-3)]] = False
    # --- the plant suite (tests/hinf_suite.py) against SB10AD ------------------------
    suite = _suite(args.repeats, hinfsyn, hinf_norm, control) if args.suite else None

    out = {
        "benchmark": "hinf",
        "plant": "robot() linearized at 30..60 deg, default weights (19 states)",
        "backend": jax.default_backend(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "loadavg_1min": round(os.getloadavg()[0], 2),
        "single": {
            "jax_jit_cold_s": round(jax_cold, 4),
            "jax_jit_warm_median_s": round(jax_warm, 5),
            "control_hinfsyn_median_s": round(slycot_single, 4),
            "speedup_warm": round(slycot_single / jax_warm, 2),
            "gamma_opt_jax": float(res.gamma_opt),
            "gamma_slycot": float(gam_single),
            "gamma_rel_diff": float(abs(float(res.gamma_opt) / gam_single - 1)),
            "ok": bool(res.ok),
        },
        "batch": {
            "settings": int(len(grid)),
            "vmap_chunk": int(args.chunk) if args.chunk and args.chunk < len(grid) else int(len(grid)),
            "jax_jit_vmap_cold_s": round(vmap_cold, 3),
            "jax_jit_vmap_warm_median_s": round(vmap_warm, 4),
            "control_hinfsyn_loop_s": round(loop_time, 3),
            "speedup_warm": round(loop_time / vmap_warm, 2),
            "max_gamma_rel_diff": float(np.max(rel)),
            "max_gamma_rel_diff_where_slycot_achieves_its_gamma": float(np.max(rel[agree])),
            "disagreements": disagree,
            "slycot_gamma_not_achieved": len(slycot_wrong),
            "all_ok": bool(np.all(np.asarray(ok))),
            "gamma_range": [float(np.min(g_jax)), float(np.max(g_jax))],
        },
    }
    if suite is not None:
        out["suite"] = suite
    record("hinf", out)


def _suite(repeats, hinfsyn, hinf_norm, control):
    """Per suite plant: gamma_opt and the closed-loop norm (independently measured) next to
    SB10AD's, the time per synthesis (jitted, warm median) next to SB10AD's, and the failures
    (no controller, or a closed-loop norm above the returned gamma or more than 0.1 % above
    SB10AD's; SB10AD's gamma is the reference where its own loop is unstable)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    from hinf_suite import SUITE

    from jaxacrobot.control.hinf import BINDING

    rows, failures = {}, 0
    for name, make in SUITE.items():
        G, nmeas, ncon = make()
        P = tuple(np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
        box = {}

        def sb():
            box["sb"] = control.hinfsyn(G, nmeas, ncon)

        t_sb = _median_time(sb, repeats)
        _, cl_sb, gam_sb, _ = box["sb"]
        norm_sb = hinf_norm(cl_sb)[0]
        ref = norm_sb if math.isfinite(norm_sb) else gam_sb
        syn = jax.jit(lambda A, B, C, D, nm=nmeas, nc=ncon: hinfsyn((A, B, C, D), nm, nc, check=False))
        row = {"n": int(G.nstates), "gamma_sb10ad": float(gam_sb), "sb10ad_closed_loop_stable": math.isfinite(norm_sb)}
        try:
            r = jax.block_until_ready(syn(*P))
            t_jax = _median_time(lambda: jax.block_until_ready(syn(*P)), repeats)
            norm = hinf_norm(r.closed_loop)[0] if bool(r.ok) else math.inf
            fail = not (bool(r.ok) and norm <= float(r.gamma) * (1 + 1e-8) and norm <= 1.001 * ref + 1e-12)
            row.update(gamma_opt=float(r.gamma_opt), binding=BINDING[int(r.binding)],
                       gamma_rel_diff=float(float(r.gamma_opt) / gam_sb - 1),
                       closed_loop_norm_rel_diff=float(norm / ref - 1) if ref > 1e-9 else float(norm - ref),
                       jax_warm_s=round(t_jax, 5), sb10ad_s=round(t_sb, 5), failed=fail)
        except Exception as e:  # a failure is counted, not fatal
            fail = True
            row.update(error=str(e)[:200], failed=True, sb10ad_s=round(t_sb, 5))
        failures += int(fail)
        rows[name] = row
    # gamma_opt on the gamma_min floor (1e-6: the optimum is 0, as on python-control's test
    # plant) has no meaningful relative difference to SB10AD's ~1e-8
    off_floor = [r for r in rows.values() if r.get("binding") != "gamma_min"]
    return {"plants": rows, "failures": failures, "count": len(rows),
            "max_abs_gamma_rel_diff_off_floor": max(abs(r.get("gamma_rel_diff", math.inf)) for r in off_floor),
            "max_closed_loop_norm_rel_diff": max(r.get("closed_loop_norm_rel_diff", math.inf) for r in rows.values()),
            "on_gamma_min_floor": [k for k, r in rows.items() if r.get("binding") == "gamma_min"]}


if __name__ == "__main__":
    main()
