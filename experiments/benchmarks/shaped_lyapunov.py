"""Proven inner estimates of a basin: the Lyapunov equation's quadratic V, one shaped by gradient, their union.

The loop and box: a volume config (default ``experiments/configs/volume_spong.toml``, Spong's
Acrobot with Spong's LQR). Two sublevel sets proven inside the basin by the same proofs (the
band certificate, :func:`jaxacrobot.roa.certify`, then layers of decrease,
:func:`jaxacrobot.roa.prove_basin`, under the sweep's floating-point RK4 step and the paper's
criteria):

* ``equation``: ``V`` of the early-retirement certificate (the discrete Lyapunov equation);
* ``shaped``: ``V`` shaped by gradient for the box (:func:`jaxacrobot.roa.shape.shape_lyapunov`,
  ``[proof] lyapunov = "shaped"``), certified with ``certify(P=)``;
* ``union``: the union of the two proven sets (``[proof] lyapunov = "union"``,
  :func:`jaxacrobot.roa.volume.certified_union`), the sublevel set of ``min(V_eq / c_eq,
  V_shaped / c_shaped)``: its share of the box with its interval.

For each: the proven set's volume fraction of the box (closed form, or sampled in its bounding
box with an interval), its extent in ``q1``, the proof's levels and costs, and 512 states drawn
inside and on the set's boundary swept to the full horizon without a certificate (all must
converge). Drake's SOS set of the same loop and box, where
``experiments/results/benchmarks/drake_roa.json`` holds it, is quoted from that record (not
rerun: Drake runs in its own environment). Prints one JSON line
(``experiments/results/benchmarks/shaped_lyapunov.json``). Run from the repository root:

    python experiments/benchmarks/shaped_lyapunov.py [--config experiments/configs/volume_spong.toml]
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "experiments" / "configs" / "volume_spong.toml"))
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _record import record

    from jaxacrobot import xla

    xla.configure(host_devices=xla.cpu_cores())
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from jaxacrobot.drivers.roa import layers_document, proven_layers, reference, setup
    from jaxacrobot.drivers.volume import VolumeSpec, shaped_certificate, shaping_document
    from jaxacrobot.roa import sweep
    from jaxacrobot.roa.volume import certified_set, certified_union
    from jaxacrobot.spec import dump, load_toml

    spec = load_toml(VolumeSpec, args.config)
    s = setup(spec)
    t0 = time.perf_counter()
    ref = reference(spec, s)
    t_cert = time.perf_counter() - t0
    box = spec.volume.box
    rng = np.random.default_rng(0)

    def entry(cert, seconds):
        t0 = time.perf_counter()
        layers = proven_layers(spec, s, ref, spec.proof.max_ratio, certificate=cert)
        t_layers = time.perf_counter() - t0
        cs = certified_set(layers, s.x_eq, box, s.plant.state_names)
        u = rng.standard_normal((512, cert.P.shape[0]))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        u[256:] *= rng.uniform(size=(256, 1)) ** (1.0 / u.shape[1])
        y = np.linalg.solve(np.linalg.cholesky(layers.P).T, u.T).T * math.sqrt(layers.proven_level) * (1 - 1e-9)
        n_plant = s.x_eq.shape[0]
        conv = sweep(s.plant, s.controller, (np.asarray(layers.xi_eq)[None] + y)[:, :n_plant], dt=spec.sim.dt,
                     criteria=spec.criteria).converged
        band = certified_set(cert, s.x_eq, box, s.plant.state_names)
        doc = {"fraction": cs.fraction, "exact": cs.exact, "ci95": list(cs.ci95),
               "q1_extent_deg": round(math.degrees(math.sqrt(cs.level * np.linalg.inv(cs.S)[0, 0])), 3),
               "band_fraction": band.fraction, "certify_s": round(seconds, 2), "layers_s": round(t_layers, 2),
               "samples_converged": [int(conv.sum()), int(conv.size)]}
        if layers is not cert:
            doc.update({k: v for k, v in layers_document(layers).items() if k not in ("levels", "decrease")})
        return doc, layers

    equation, eq_layers = entry(ref.certificate, t_cert)
    t0 = time.perf_counter()
    shaped, own = shaped_certificate(spec, s, ref)
    t_shape = time.perf_counter() - t0
    if own is None:
        raise SystemExit("the shaped V's certificate was not proven: " + json.dumps(shaping_document(shaped, own)))
    shaped_doc, sh_layers = entry(own, t_shape)
    shaped_doc = {**shaped_doc, "shaping": {k: v for k, v in shaping_document(shaped, own).items()
                                                     if k not in ("P", "what")}}
    drake = None
    drake_file = ROOT / "experiments" / "results" / "benchmarks" / "drake_roa.json"
    if Path(args.config).resolve() == (ROOT / "experiments" / "configs" / "volume_spong.toml").resolve() \
            and drake_file.is_file():
        rec = json.loads(drake_file.read_text())
        drake = {"fraction": rec["result"]["drake"]["fraction"], "recorded": rec["recorded"]["commit"],
                 "proven_for": rec["result"]["drake"]["proven_for"]}
    t0 = time.perf_counter()
    u = certified_union([eq_layers, sh_layers], s.x_eq, box, s.plant.state_names, seed=spec.volume.seed)
    union = {"fraction": u.fraction, "ci95": list(u.ci95), "shares": list(u.shares),
             "estimate_s": round(time.perf_counter() - t0, 2),
             "over_shaped": round(u.fraction / shaped_doc["fraction"], 3) if shaped_doc["fraction"] else None,
             "over_equation": round(u.fraction / equation["fraction"], 3) if equation["fraction"] else None}
    fr = {"equation": equation["fraction"], "shaped": shaped_doc["fraction"], "union": u.fraction}
    if drake is not None:
        fr["drake"] = drake["fraction"]
    record("shaped_lyapunov", {
        "benchmark": "shaped_lyapunov",
        "config": str(Path(args.config).resolve().relative_to(ROOT)) if Path(args.config).resolve().is_relative_to(
            ROOT) else args.config,
        "box": {k: v for k, v in dump(box).items() if v is not None},
        "equation": equation,
        "shaped": shaped_doc,
        "union": union,
        "drake": drake,
        "shaped_over_equation": round(shaped_doc["fraction"] / equation["fraction"], 3) if equation["fraction"] else None,
        "largest": max(fr, key=fr.get),
    })


if __name__ == "__main__":
    main()
