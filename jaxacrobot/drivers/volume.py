"""The basin's volume in the full state space: ``jaxacrobot volume CONFIG --out DIR``.

A volume config is an ROA config (:class:`~jaxacrobot.drivers.roa.RoaSpec`: model, controller,
set point, plant, criteria, sim; its ``[grid]`` is not used) plus a ``[volume]`` table::

    [volume]
    samples = 65536            # initial states in all, a multiple of replicates
    replicates = 16            # independent scrambled Sobol' sequences (the interval's)
    seed = 0
    batch = 65536              # at most this many runs per sweep (bounded memory)
    q1_deg = [-30, 30]         # the box: offsets from the set point
    q2_deg = [-30, 30]
    q1dot_rad_s = [-1, 1]      # initial velocities
    q2dot_rad_s = [-1, 1]
    # tau2_Nm = [-1, 1]        # the robot's extra states by name (else at the set point):
    # P1_Pa = [-1e4, 1e4]      # tau2 on the lag plant, P1, P2 on the pneumatic plant
    slice_velocities_rad_s = [-1.0, 0.0, 1.0]   # the figure's (q1, q2) slices at these
    slice_points = 25          # q1dot x q2dot velocities, points per axis (0 = no slices)

The ROA config's ``[proof]`` table (:class:`~jaxacrobot.drivers.roa.ProofOptions`) chooses the
proven set recorded as ``certified``: ``kind = "layers"``, the set proven by layers of decrease
beyond the certificate's; ``"band"`` (the default), the certificate's; ``lyapunov = "shaped"``,
either for a quadratic ``V`` shaped by gradient to cover more of the box
(:func:`shaped_certificate`; the equation's ``V`` when the shaped one's certificate is not
proven, as ``certified.shaping`` says); ``lyapunov = "union"``, the union of the equation's and
the shaped ``V``'s sets (``certified.pieces``, each as above, and the union's share with its
interval, :func:`~jaxacrobot.roa.volume.certified_union`). :func:`run_volume` returns
``volume.json``'s document (:mod:`jaxacrobot.roa.volume` for the estimator and its interval).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import qmc

from jaxacrobot.control.controllers import to_dict
from jaxacrobot.drivers import memo
from jaxacrobot.drivers.roa import (RoaSpec, design_document, layers_document, model_document, proven_layers,
                                    reference, setup)
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.shape import shape_lyapunov
from jaxacrobot.roa.sweep import sweep
from jaxacrobot.roa.volume import (SampleSet, SampleStore, VolumeBox, box_bounds, certified_set, certified_union,
                                   velocity_slices, volume)
from jaxacrobot.sim.integrate import whole_steps
from jaxacrobot.spec import FieldError, dump

__all__ = ["VolumeOptions", "VolumeSpec", "run_volume", "check_box_states"]


@dataclasses.dataclass(frozen=True)
class VolumeOptions(VolumeBox):
    """The ``[volume]`` table: the box (:class:`~jaxacrobot.roa.volume.VolumeBox`) and the sampling.

    Attributes:
        samples: initial states in all (a multiple of ``replicates``).
        replicates: independent scrambled Sobol' sequences (>= 2).
        seed: seeds the replicates.
        batch: at most this many runs per sweep.
        slice_velocities_rad_s: velocities of the figure's slices (each pair ``(q1dot, q2dot)``).
        slice_points: points per axis of each slice (0: no slices).
    """

    samples: int = 65536
    replicates: int = 16
    seed: int = 0
    batch: int = 65536
    slice_velocities_rad_s: tuple[float, ...] = (-1.0, 0.0, 1.0)
    slice_points: int = 25

    def __post_init__(self):
        super().__post_init__()
        for name, lo in (("samples", 2), ("replicates", 2), ("seed", 0), ("batch", 1), ("slice_points", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise FieldError("VolumeOptions", name, f"expected an integer >= {lo}, got {v!r}")
        if self.samples % self.replicates:
            raise FieldError("VolumeOptions", "samples",
                             f"expected a multiple of replicates ({self.replicates}), got {self.samples}")
        if self.slice_points == 1:
            raise FieldError("VolumeOptions", "slice_points", "expected 0 (no slices) or >= 2, got 1")
        try:
            v = tuple(float(x) for x in self.slice_velocities_rad_s)
        except (TypeError, ValueError):
            raise FieldError("VolumeOptions", "slice_velocities_rad_s",
                             f"expected a list of velocities (rad/s), got {self.slice_velocities_rad_s!r}") from None
        if not v or not np.all(np.isfinite(v)):
            raise FieldError("VolumeOptions", "slice_velocities_rad_s", f"expected finite velocities, got {v!r}")
        object.__setattr__(self, "slice_velocities_rad_s", v)

    @property
    def box(self) -> VolumeBox:
        return VolumeBox(**{f.name: getattr(self, f.name) for f in dataclasses.fields(VolumeBox)})


@dataclasses.dataclass(frozen=True)
class VolumeSpec(RoaSpec):
    """A volume experiment: an ROA experiment (its ``[grid]`` unused) and the ``[volume]`` table."""

    volume: VolumeOptions = VolumeOptions()
    _box = True

    def __post_init__(self):
        super().__post_init__()
        check_box_states(self.volume.box, self.plant.build(self.model).state_names)


def check_box_states(box: VolumeBox, state_names) -> None:
    """Raise a :class:`~jaxacrobot.spec.FieldError` naming ``volume.FIELD`` when the ``[volume]``
    box offsets a state the plant lacks (e.g. ``tau2_Nm`` on the 4-state plant)."""
    try:
        box_bounds(box, state_names)
    except ValueError as err:
        field, _, message = str(err).partition(": ")
        raise FieldError("", f"volume.{field}", message) from None


#: box points the shaped V is trained on (scrambled Sobol', the config's seed)
SHAPE_SAMPLES = 1 << 15


def shaped_certificate(spec: VolumeSpec, s, ref):
    """``(ShapedLyapunov or None, Certificate or None)``: ``V`` shaped for the ``[volume]`` box from
    ``ref``'s certificate (:func:`jaxacrobot.roa.shape.shape_lyapunov`, on :data:`SHAPE_SAMPLES`
    points of the box) and its own proven certificate (:func:`jaxacrobot.roa.certify` with
    ``P=``); both kept by :mod:`jaxacrobot.drivers.memo`."""
    cert, crit, dt = ref.certificate, spec.criteria, spec.sim.dt
    idx, lo, hi = box_bounds(spec.volume.box, s.plant.state_names)
    pts = qmc.Sobol(len(idx), seed=spec.volume.seed).random(SHAPE_SAMPLES) * (hi - lo) + lo
    x0 = SampleSet(pts, idx).initial_states(s.x_eq)
    z0 = np.asarray(jax.vmap(s.controller.initial_state)(jnp.asarray(x0))).reshape(len(x0), -1)
    offsets = np.concatenate([x0, z0], axis=1) - np.asarray(cert.xi_eq)[None]

    def compute():
        shaped = shape_lyapunov(s.plant, s.controller, cert, offsets, dt=dt, limit_deg=crit.limit_deg,
                                tolerance_deg=crit.tolerance_deg, horizon_steps=whole_steps(crit.horizon_s, dt),
                                seed=spec.volume.seed)
        if shaped is None:
            return None, None
        own = certify(s.plant, s.controller, s.x_eq, dt=dt, tolerance_deg=crit.tolerance_deg,
                      xi_eq=np.asarray(cert.xi_eq) if ref.use_rest else None, P=shaped.P)
        return shaped, own

    return memo.cached("shaped", (s.plant, s.controller, cert.P, cert.xi_eq, cert.proven_level, dt,
                                  crit.tolerance_deg, crit.limit_deg, offsets, spec.volume.seed), compute)


def shaping_document(shaped, cert) -> dict:
    """``volume.json``'s ``certified.shaping``: what the shaping reached on its sample and whether
    the shaped ``V``'s certificate was proven (else the equation's ``V`` is recorded)."""
    if shaped is None:
        return {"proven": False, "why": "the certificate's own level fails the shaping's validation (its sampled "
                                        "shell does not decrease by share * mu, or the layers' step bound does not fit)"}
    return {"proven": cert is not None, "box_share": shaped.fraction, "start_box_share": shaped.start_fraction,
            "kappa": shaped.kappa, "worst_decrease": shaped.worst_decrease, "iterations": shaped.iterations,
            "chosen": shaped.chosen, "samples": SHAPE_SAMPLES, "P": np.asarray(shaped.P).tolist(),
            **({} if cert is None else {"inner_level": float(cert.proven_level), "mu": float(cert.proof.mu)}),
            "what": "box shares of {V <= 1} on the training sample (the shaped V, and the equation's V at the "
                    "last level of its ladder that passed the validation); only the proofs decide what is certified"}


def _proven_piece(spec: VolumeSpec, s, ref, name: str, base, proof_progress) -> tuple:
    """``(name, proven, document)``: ``base``'s proven set as ``[proof] kind`` asks (its layers, or
    the certificate itself) and its ``volume.json`` entry (``certified``'s fields)."""
    opts = spec.volume
    proven, layers = base, None
    if spec.proof.kind == "layers":
        proven = proven_layers(spec, s, ref, spec.proof.max_ratio, proof_progress, certificate=base)
        layers = None if proven is base else proven  # the certificate: too many states for layers
    cs = certified_set(proven, s.x_eq, opts.box, s.plant.state_names, seed=opts.seed)
    return name, proven, {
        "fraction": cs.fraction, "exact": cs.exact, "ci95": list(cs.ci95), "level": cs.level,
        "proven_level": float(proven.proven_level), "center": cs.center.tolist(), "S": cs.S.tolist(),
        "states": [s.plant.state_names[i] for i in cs.index],
        "proof": "band" if layers is None else "layers",
        "lyapunov": name,
        "layers": None if layers is None else layers_document(layers),
        "what": ("the certificate's proven invariant set inside the tolerance band (docs/certificate.md)"
                 if layers is None else "the sublevel set proven by layers of decrease beyond the certificate's "
                 "(roa.basin, docs/certificate.md)") + ", restricted to the box: every state in it is in the basin"}


def run_volume(spec: VolumeSpec, *, progress=None, samples_dir=None, proof_progress=None) -> dict:
    """Estimate the experiment's basin volume; returns the ``volume.json`` document.

    Args:
        spec: the experiment.
        progress: optional ``progress(done, total)`` over the samples (host side).
        proof_progress: optional ``progress(done, total)`` over the layers of ``proof.kind =
            "layers"``.
        samples_dir: a folder that receives every sample's offsets and outcome as they run
            (:class:`~jaxacrobot.roa.volume.SampleStore`; ``volume.json``'s ``sample_files``).
    """
    t0 = time.perf_counter()
    s = setup(spec)
    ref = reference(spec, s)
    opts = spec.volume
    store = None if samples_dir is None else SampleStore(samples_dir, opts.box, s.plant.state_names, opts.replicates,
                                                         opts.samples // opts.replicates)
    res = volume(s.plant, s.controller, s.x_eq, opts.box, samples=opts.samples, dt=spec.sim.dt,
                 criteria=spec.criteria, replicates=opts.replicates, seed=opts.seed, certificate=ref.certificate,
                 devices=spec.sim.devices or None, q1_star=ref.q1_star, batch=opts.batch, progress=progress,
                 store=store)
    est = res.estimate
    slices = None
    if opts.slice_points:
        v = opts.slice_velocities_rad_s
        x0, d1, d2 = velocity_slices(s.x_eq, opts.q1_deg, opts.q2_deg, opts.slice_points, v)
        out = sweep(s.plant, s.controller, x0.reshape(-1, x0.shape[-1]), dt=spec.sim.dt, criteria=spec.criteria,
                    certificate=ref.certificate, devices=spec.sim.devices or None, q1_star=ref.q1_star)
        conv = out.converged.reshape(len(v), len(v), len(d1), len(d2))
        slices = {"velocities_rad_s": list(v), "q1_offsets_deg": d1.tolist(), "q2_offsets_deg": d2.tolist(),
                  "converged": conv.astype(int).tolist(), "counts": conv.sum(axis=(2, 3)).tolist(),
                  "sweep_s": round(out.elapsed_s, 4)}
    bases, shaping = [("equation", ref.certificate)], None
    if spec.proof.lyapunov in ("shaped", "union") and ref.certificate is not None:
        shaped, cert = shaped_certificate(spec, s, ref)
        shaping = shaping_document(shaped, cert)
        if cert is not None:
            bases = [("shaped", cert)] if spec.proof.lyapunov == "shaped" else bases + [("shaped", cert)]
    pieces = [_proven_piece(spec, s, ref, name, base, proof_progress) for name, base in bases if base is not None]
    certified = None
    if spec.proof.lyapunov == "union" and pieces:
        u = certified_union([p for _, p, _ in pieces], s.x_eq, opts.box, s.plant.state_names, seed=opts.seed)
        docs = [{**doc, "share": share} for (_, _, doc), share in zip(pieces, u.shares)]
        certified = {"fraction": u.fraction, "exact": u.exact, "ci95": list(u.ci95), "lyapunov": "union",
                     "proof": docs[0]["proof"], "shaping": shaping, "states": docs[0]["states"], "pieces": docs,
                     "what": "the union of the pieces' proven sets, restricted to the box: the sublevel set "
                             "min_i V_i / c_i <= 1 (docs/certificate.md, 'A union of proven sets'); every state in "
                             "it is in the basin; share: each piece's part of the box outside the pieces before it"}
    elif pieces:
        certified = {**pieces[0][2], "shaping": shaping}
    return {
        "name": spec.name,
        "fraction": est.fraction,
        "ci95": list(est.ci95),
        "samples": est.samples,
        "replicates": opts.replicates,
        "replicate_fractions": est.replicate_fractions.tolist(),
        "hits": est.hits,
        "seed": opts.seed,
        "box": dump(opts.box),
        "estimator": "randomized QMC: scrambled Sobol' replicates, Student t 95 % interval",
        "history": [[int(h[0]), h[1], h[2], h[3]] for h in est.history],
        "certified_early": res.certified_early,
        "rounds": res.rounds,
        "sweep_s": round(res.sweep_s, 4),
        "elapsed_s": round(time.perf_counter() - t0, 4),
        "slices": slices,
        "sample_files": None if store is None else store.close(),
        "certified": certified,
        "model": model_document(spec.model),
        "plant": {**dump(spec.plant), "states": int(s.x_eq.shape[0]), "x_eq": np.asarray(s.x_eq).tolist()},
        "design": design_document(spec.controller),
        "controller": to_dict(s.controller),
        "synthesis": s.synthesis,
        "criteria": {**dump(spec.criteria), "reference_used": "rest" if ref.use_rest else "set_point"},
        "sim": {**dump(spec.sim), "integrator": "rk4", "dtype": "float64"},
        "set_point_deg": np.degrees(s.x_eq[:2]).tolist(),
    }
