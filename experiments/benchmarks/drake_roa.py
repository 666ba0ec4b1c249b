"""Proven inner estimates of Spong's basin: jaxacrobot's certificate against Drake's SOS region of attraction.

The loop: Spong's Acrobot with Spong's LQR (fig2_spong_lqr), the box of
experiments/configs/volume_spong.toml. Two inner estimates of the basin, each a sublevel set of
a quadratic Lyapunov function in the offsets ``z = x - x_eq`` (rad, rad/s):

* ``jaxacrobot``: the early-retirement certificate's set ``E_c`` (:func:`jaxacrobot.roa.certify`),
  proven invariant under the sweep's floating-point RK4 step of the true trigonometric dynamics
  and inside the 5-degree tolerance band (docs/certificate.md);
* ``jaxacrobot_layers``: the larger sublevel set of the same ``V`` that
  :func:`jaxacrobot.roa.prove_basin` proves inside the basin by layers of decrease beyond
  ``E_c`` (the same step, the paper's criteria and horizon; ``proof.kind = "layers"``);
* ``drake``: ``pydrake.systems.analysis.RegionOfAttraction`` (sum-of-squares, its default
  options: the linearization's quadratic Lyapunov candidate and the largest level that SOS
  proves ``Vdot < 0`` on), on the closed loop's third-order Taylor polynomial about the upright
  (Drake needs polynomial dynamics): Spong's equations written here again in Drake's symbolic
  algebra, apart from jaxacrobot.model. Its set is proven for the polynomial, not for the true
  dynamics nor for a discrete step.

Both sets' volume fractions of the box are exact (closed form: an ellipsoid inside the box) or
sampled in their bounding boxes. Drake (``pip install drake``, a large wheel) need not share the
package's environment: ``--drake-python`` names an interpreter that has it (default: this one),
which runs this file with ``--drake-side`` and returns Drake's matrix. Prints one JSON line
(experiments/results/benchmarks/drake_roa.json). Run from the repository root:

    python experiments/benchmarks/drake_roa.py [--drake-python /path/to/venv-with-drake/bin/python]
"""

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPONG_K = [-242.52, -96.33, -104.59, -49.05]


def drake_side() -> dict:
    """Drake's region of attraction of the Taylor polynomial: ``{"S": V's matrix, ...}``."""
    import numpy as np
    from pydrake.symbolic import Polynomial, TaylorExpand, Variable, cos, sin
    from pydrake.systems.analysis import RegionOfAttraction, RegionOfAttractionOptions
    from pydrake.systems.primitives import SymbolicVectorSystem

    m1 = m2 = 1.0
    l1, lc1, lc2, I1, I2, g = 1.0, 0.5, 1.0, 0.083, 0.33, 9.8  # Spong (1995)
    z = [Variable(f"z{i}") for i in range(4)]
    w1, w2 = z[2], z[3]
    tau = -sum(k * zi for k, zi in zip(SPONG_K, z))
    c2, s2 = cos(z[1]), sin(z[1])
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    d12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    d22 = m2 * lc2**2 + I2
    h1 = -m2 * l1 * lc2 * s2 * w2**2 - 2 * m2 * l1 * lc2 * s2 * w2 * w1
    h2 = m2 * l1 * lc2 * s2 * w1**2
    # q1 = pi/2 + z0: cos(q1) = -sin(z0), cos(q1 + q2) = -sin(z0 + z1)
    phi2 = -m2 * lc2 * g * sin(z[0] + z[1])
    phi1 = -(m1 * lc1 + m2 * l1) * g * sin(z[0]) + phi2
    r1, r2 = -h1 - phi1, tau - h2 - phi2
    det = d11 * d22 - d12 * d12
    f = [w1, w2, (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det]
    at0 = {zi: 0.0 for zi in z}
    t0 = time.perf_counter()
    f3 = [TaylorExpand(fi, at0, 3) for fi in f]
    taylor_s = time.perf_counter() - t0
    system = SymbolicVectorSystem(state=z, dynamics=f3)
    context = system.CreateDefaultContext()
    context.SetContinuousState(np.zeros(4))
    t0 = time.perf_counter()
    V = RegionOfAttraction(system, context, RegionOfAttractionOptions())
    solve_s = time.perf_counter() - t0
    xs = sorted(V.GetVariables(), key=lambda v: v.get_name())  # the system's state x(0) .. x(3), our z
    if len(xs) != 4:
        raise RuntimeError(f"Drake's V has variables {xs}")
    poly = Polynomial(V, xs)
    S = np.zeros((4, 4))
    for mono, coef in poly.monomial_to_coefficient_map().items():
        powers = [mono.degree(v) for v in xs]
        idx = [i for i, p in enumerate(powers) for _ in range(p)]
        c = float(coef.Evaluate())
        if len(idx) != 2:
            if abs(c) > 1e-12:
                raise RuntimeError(f"Drake's V has a term of degree {len(idx)}: {mono}")
            continue
        i, j = idx
        S[i, j] += c if i == j else c / 2
        S[j, i] = S[i, j] if i != j else S[i, j]
    from importlib.metadata import version

    return {"S": S.tolist(), "level": 1.0, "solve_s": round(solve_s, 3), "taylor_s": round(taylor_s, 3), "taylor_order": 3,
            "drake": version("drake")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drake-side", action="store_true", help="(internal) print Drake's result as JSON")
    ap.add_argument("--drake-python", default=sys.executable, help="an interpreter with pydrake")
    args = ap.parse_args()
    if args.drake_side:
        print(json.dumps(drake_side()))
        return
    run = subprocess.run([args.drake_python, __file__, "--drake-side"], capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"--drake-python: the Drake side failed:\n{run.stderr[-2000:]}")
    drake = json.loads(run.stdout.strip().splitlines()[-1])

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _record import record

    from jaxacrobot import xla

    xla.configure(host_devices=xla.cpu_cores())
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from jaxacrobot.drivers.roa import layers_document, proven_layers, reference, setup
    from jaxacrobot.drivers.volume import VolumeSpec
    from jaxacrobot.roa import sweep
    from jaxacrobot.roa.certificate import Certificate
    from jaxacrobot.roa.volume import box_bounds, certified_set
    from jaxacrobot.spec import load_toml

    spec = load_toml(VolumeSpec, ROOT / "experiments" / "configs" / "volume_spong.toml")
    s = setup(spec)
    t0 = time.perf_counter()
    ref = reference(spec, s)
    ours_s = time.perf_counter() - t0
    box = spec.volume.box
    ours = certified_set(ref.certificate, s.x_eq, box, s.plant.state_names)
    layers = proven_layers(spec, s, ref, spec.proof.max_ratio)
    ours_layers = certified_set(layers, s.x_eq, box, s.plant.state_names)
    S = np.asarray(drake["S"])
    as_cert = Certificate(P=S, level=1.0, xi_eq=np.asarray(s.x_eq), samples=0, proven_level=1.0)
    theirs = certified_set(as_cert, s.x_eq, box, s.plant.state_names)
    # Drake's set under the true dynamics: sampled points of it, swept (full horizon, the paper's criteria)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((512, 4))
    u *= (rng.uniform(size=(512, 1)) ** 0.25) / np.linalg.norm(u, axis=1, keepdims=True)
    L = np.linalg.cholesky(S)
    y = np.linalg.solve(L.T, u.T).T
    conv = sweep(s.plant, s.controller, np.asarray(s.x_eq) + y, dt=spec.sim.dt, criteria=spec.criteria).converged
    # and the layered set's: 512 points inside and on its boundary, full horizon, no certificate
    u = rng.standard_normal((512, 4))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[256:] *= rng.uniform(size=(256, 1)) ** 0.25
    yl = np.linalg.solve(np.linalg.cholesky(layers.P).T, u.T).T * math.sqrt(layers.level) * (1 - 1e-9)
    conv_l = sweep(s.plant, s.controller, np.asarray(layers.xi_eq)[None] + yl, dt=spec.sim.dt,
                   criteria=spec.criteria).converged
    _, lo, hi = box_bounds(box, s.plant.state_names)
    q1_extent = lambda Sm, c: math.degrees(math.sqrt(c * np.linalg.inv(Sm)[0, 0]))
    ratio = theirs.fraction / ours.fraction if ours.fraction > 0 else None
    best = max((("drake", theirs.fraction), ("jaxacrobot", ours.fraction), ("jaxacrobot_layers", ours_layers.fraction)),
               key=lambda kv: kv[1])[0]
    record("drake_roa", {
        "benchmark": "drake_roa",
        "loop": "Spong's Acrobot, Spong's LQR (fig2_spong_lqr)",
        "box": {k: list(v) for k, v in zip(("q1_deg", "q2_deg", "q1dot_rad_s", "q2dot_rad_s"),
                                           (box.q1_deg, box.q2_deg, box.q1dot_rad_s, box.q2dot_rad_s))},
        "jaxacrobot": {"fraction": ours.fraction, "exact": ours.exact, "ci95": list(ours.ci95),
                       "q1_extent_deg": round(q1_extent(ours.S, ours.level), 3), "certify_s": round(ours_s, 2),
                       "proven_for": "the sweep's float64 RK4 step of the trigonometric dynamics"},
        "drake": {"fraction": theirs.fraction, "exact": theirs.exact, "ci95": list(theirs.ci95),
                  "q1_extent_deg": round(q1_extent(S, 1.0), 3), "solve_s": drake["solve_s"],
                  "version": drake["drake"], "taylor_order": drake["taylor_order"],
                  "proven_for": "the closed loop's third-order Taylor polynomial (continuous time)",
                  "interior_samples_converged": [int(conv.sum()), int(conv.size)]},
        "jaxacrobot_layers": {"fraction": ours_layers.fraction, "exact": ours_layers.exact,
                              "ci95": list(ours_layers.ci95),
                              "q1_extent_deg": round(q1_extent(ours_layers.S, ours_layers.level), 3),
                              **{k: v for k, v in layers_document(layers).items() if k not in ("levels", "decrease")},
                              "proven_for": "the sweep's float64 RK4 step of the trigonometric dynamics, "
                                            "the paper's criteria at the 20 s horizon",
                              "samples_converged": [int(conv_l.sum()), int(conv_l.size)]},
        "larger": "drake" if theirs.fraction > ours.fraction else "jaxacrobot",
        "largest": best,
        "drake_over_jaxacrobot": None if ratio is None else round(ratio, 2),
        "layers_over_drake": round(ours_layers.fraction / theirs.fraction, 3) if theirs.fraction > 0 else None,
        "box_volume_units": float(np.prod(hi - lo)),
    })


if __name__ == "__main__":
    main()
