"""Basin volumes in the full state space: randomized quasi-Monte Carlo with a confidence interval.

The paper's maps are one slice of the region of attraction: initial velocities zero. The volume
is the fraction of a box of initial states (offsets of ``q1``, ``q2`` and of the velocities from
the set point; on the robot's plants the extra states' offsets too, else held at the set point;
controller states start at rest) whose runs meet the paper's criteria.

Estimator (:func:`rqmc_fraction`): ``R`` independent scrambled Sobol' sequences
(``scipy.stats.qmc.Sobol``, seeds spawned from one ``numpy.random.SeedSequence``) of ``n``
points each. Every replicate's fraction is an unbiased estimate of the volume fraction, and the
replicates are independent, so the estimate is their mean and the 95 % interval is Student's
``t`` interval of the ``R`` replicate fractions (clipped to [0, 1]); scrambled nets converge
faster than plain Monte Carlo for the same samples, which the interval's width shows
(``history``). Samples stream through the sweep in rounds of at most ``batch`` initial
conditions (the next ``batch / R`` points of every replicate; one compiled program, the last
round padded), so memory stays bounded whatever the number of samples. A
:class:`SampleStore` keeps every sample's outcome on disk as the rounds run (``.npy`` files
written through memory maps), so a 1e7-sample run's per-sample results need no memory either.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria, sweep
from jaxacrobot.spec import FieldError

__all__ = ["VolumeBox", "VolumeResult", "Estimate", "rqmc_fraction", "t_interval", "volume", "box_bounds",
           "velocity_slices", "CertifiedSet", "certified_set", "SampleSet", "sample_box", "round_size", "SampleStore",
           "proven_section", "CertifiedUnion", "certified_union"]

#: the box's fields and the plant state each offsets, with the factor from the field's unit to the state's
_AXES = (("q1_deg", 0, math.pi / 180.0), ("q2_deg", 1, math.pi / 180.0), ("q1dot_rad_s", 2, 1.0),
         ("q2dot_rad_s", 3, 1.0))
#: the robot plants' extra states (state name, field, unit factor): offsets held at 0 unless given
_EXTRA = (("tau2", "tau2_Nm", 1.0), ("P1", "P1_Pa", 1.0), ("P2", "P2_Pa", 1.0))


def _pair(value, owner: str, name: str, optional: bool = False):
    if value is None and optional:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise FieldError(owner, name, f"expected [lo, hi], got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
        raise FieldError(owner, name, f"expected finite lo < hi, got {value!r}")
    return (lo, hi)


@dataclasses.dataclass(frozen=True)
class VolumeBox:
    """A box of initial states, offsets from the set point (the ``[volume]`` table's box).

    Attributes:
        q1_deg, q2_deg: ``[lo, hi]`` offsets of the joint angles (deg).
        q1dot_rad_s, q2dot_rad_s: ``[lo, hi]`` initial velocities (rad/s).
        tau2_Nm: the torque-lag plant's joint-2 torque offset (N m); None: at the set point.
        P1_Pa, P2_Pa: the pneumatic plant's chamber pressure offsets (Pa); None: at the set point.
    """

    q1_deg: tuple[float, float] = (-30.0, 30.0)
    q2_deg: tuple[float, float] = (-30.0, 30.0)
    q1dot_rad_s: tuple[float, float] = (-1.0, 1.0)
    q2dot_rad_s: tuple[float, float] = (-1.0, 1.0)
    tau2_Nm: tuple[float, float] | None = None
    P1_Pa: tuple[float, float] | None = None
    P2_Pa: tuple[float, float] | None = None

    def __post_init__(self):
        for name, _, _ in _AXES:
            object.__setattr__(self, name, _pair(getattr(self, name), "VolumeBox", name))
        for _, name, _ in _EXTRA:
            object.__setattr__(self, name, _pair(getattr(self, name), "VolumeBox", name, optional=True))


def box_bounds(box: VolumeBox, state_names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(index, lo, hi)``: the plant states the box varies and their offset bounds in state units.

    Raises:
        ValueError: the box names a state the plant lacks (e.g. ``tau2_Nm`` on the 4-state plant).
    """
    axes = _box_axes(box, state_names)
    return (np.asarray([i for _, i, _, _ in axes]), np.asarray([a * f for _, _, f, (a, _) in axes]),
            np.asarray([b * f for _, _, f, (_, b) in axes]))


def _box_axes(box: VolumeBox, state_names) -> list[tuple[str, int, float, tuple[float, float]]]:
    """``[(field, state index, unit factor, (lo, hi) in the field's unit)]`` of the states the box varies."""
    axes = [(name, i, f, getattr(box, name)) for name, i, f in _AXES]
    for state, name, f in _EXTRA:
        v = getattr(box, name)
        if v is None:
            continue
        if state not in state_names:
            raise ValueError(f"{name}: the {len(state_names)}-state plant has no {state} state "
                             f"(its states: {', '.join(state_names)})")
        axes.append((name, list(state_names).index(state), f, v))
    return axes


def t_interval(fractions) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the replicates' mean and Student's 95 % interval, clipped to [0, 1]."""
    from scipy import stats

    f = np.asarray(fractions, dtype=float)
    m = float(f.mean())
    if f.size < 2:
        return m, 0.0, 1.0
    half = float(stats.t.ppf(0.975, f.size - 1) * f.std(ddof=1) / math.sqrt(f.size))
    return m, max(0.0, m - half), min(1.0, m + half)


class Estimate(NamedTuple):
    """A volume fraction from replicated scrambled Sobol' samples.

    Attributes:
        fraction: the mean of the replicates' fractions.
        ci95: ``(lo, hi)`` Student's 95 % interval of the replicates.
        replicate_fractions: (R,) each replicate's fraction.
        samples: the samples drawn (``R * n``).
        hits: samples that met the criteria.
        history: ``[samples so far, fraction, lo, hi]`` after every round.
    """

    fraction: float
    ci95: tuple[float, float]
    replicate_fractions: np.ndarray
    samples: int
    hits: int
    history: list


def _check_counts(samples, replicates, batch):
    for name, v, lo in (("samples", samples, 2), ("replicates", replicates, 2), ("batch", batch, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"{name}: expected an integer >= {lo}, got {v!r}")
    if samples % replicates:
        raise ValueError(f"samples: expected a multiple of replicates ({replicates}), got {samples}")


def round_size(samples: int, replicates: int, batch: int) -> int:
    """Points per round of :func:`rqmc_fraction`: the next ``batch / replicates`` points of every
    replicate (at least one each, at most all of them); the last round may be shorter."""
    return replicates * max(1, min(samples // replicates, batch // replicates))


def _draw(gen, n: int) -> np.ndarray:
    """The next ``n`` points of a scrambled Sobol' sequence. A count that is not a power of 2
    keeps the net's randomization and only loses its balance, so scipy's warning is dropped."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return gen.random(n)


def rqmc_fraction(indicator: Callable[[np.ndarray], np.ndarray], lo, hi, *, samples: int, replicates: int = 16,
                  seed: int = 0, batch: int = 65536,
                  progress: Callable[[int, int], None] | None = None) -> Estimate:
    """The fraction of the box ``[lo, hi]`` where ``indicator`` holds, by randomized QMC.

    Args:
        indicator: ``points (M, d) -> (M,) bool``, called once per round.
        lo, hi: (d,) the box.
        samples: points in all (a multiple of ``replicates``).
        replicates: independent scrambled Sobol' sequences (>= 2).
        seed: seeds every replicate (``SeedSequence(seed).spawn``).
        batch: at most this many points per call of ``indicator`` (at least one per replicate).
        progress: ``progress(done, samples)`` after every round.
    """
    from scipy.stats import qmc

    _check_counts(samples, replicates, batch)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    d = lo.shape[0]
    per = samples // replicates
    block = round_size(samples, replicates, batch) // replicates
    gens = [qmc.Sobol(d, scramble=True, seed=np.random.default_rng(s))
            for s in np.random.SeedSequence(int(seed)).spawn(replicates)]
    hits = np.zeros(replicates, dtype=np.int64)
    done, history = 0, []
    while done < per:
        n = min(block, per - done)
        u = np.concatenate([_draw(g, n) for g in gens])
        pts = lo + u * (hi - lo)
        ok = np.asarray(indicator(pts), dtype=bool).reshape(replicates, n)
        hits += ok.sum(axis=1)
        done += n
        m, a, b = t_interval(hits / done)
        history.append([done * replicates, m, a, b])
        if progress is not None:
            progress(done * replicates, samples)
    m, a, b = t_interval(hits / per)
    return Estimate(m, (a, b), hits / per, samples, int(hits.sum()), history)


class VolumeResult(NamedTuple):
    """:func:`volume`'s outcome: the :class:`Estimate` and what the sweeps cost.

    Attributes:
        estimate: the fraction, its interval and history.
        certified_early: runs retired early by the certificate.
        sweep_s: wall-clock time of the sweeps (s).
        rounds: sweeps run.
    """

    estimate: Estimate
    certified_early: int
    sweep_s: float
    rounds: int


def volume(plant, controller, x_eq, box: VolumeBox, *, samples: int, dt: float, criteria: Criteria = Criteria(),
           replicates: int = 16, seed: int = 0, certificate=None, devices: int | None = None,
           q1_star: float | None = None, batch: int = 65536,
           progress: Callable[[int, int], None] | None = None, store: "SampleStore | None" = None) -> VolumeResult:
    """The volume fraction of ``box`` around ``x_eq`` in the basin (see the module docstring).

    Args:
        plant, controller: the closed loop (as for :func:`~jaxacrobot.roa.sweep.sweep`).
        x_eq: (n,) the plant's set point; the box's offsets are added to it.
        box: the box of offsets.
        samples, replicates, seed, batch, progress: as for :func:`rqmc_fraction`.
        dt, criteria, certificate, devices, q1_star: as for the sweep.
        store: a :class:`SampleStore` of ``samples`` and ``replicates`` that receives every
            round's offsets and outcomes.

    Raises:
        ValueError: a bad count, a store of another size, or a box state the plant lacks
            (naming the field).
    """
    if not isinstance(box, VolumeBox):
        raise ValueError(f"box: expected a VolumeBox, got {type(box).__name__}")
    x_eq = np.asarray(x_eq, dtype=float)
    idx, lo, hi = box_bounds(box, plant.state_names)
    _check_counts(samples, replicates, batch)
    width = round_size(samples, replicates, batch)
    spent = {"sweep_s": 0.0, "certified": 0, "rounds": 0}
    if store is not None and (store.replicates, store.per_replicate, store.dims) != (replicates,
                                                                                    samples // replicates, len(idx)):
        raise ValueError(f"store: holds {store.replicates} x {store.per_replicate} samples of {store.dims} states, "
                         f"expected {replicates} x {samples // replicates} of {len(idx)}")

    def indicator(pts):
        # every round one program's width: a short last round is padded with the set point
        padded = np.concatenate([pts, np.zeros((width - pts.shape[0], pts.shape[1]))])
        x0 = SampleSet(padded, idx).initial_states(x_eq)
        res = sweep(plant, controller, x0, dt=dt, criteria=criteria, certificate=certificate, devices=devices,
                    q1_star=q1_star)
        spent["sweep_s"] += res.elapsed_s
        spent["certified"] += int(res.certified[:pts.shape[0]].sum())
        spent["rounds"] += 1
        m = pts.shape[0]
        if store is not None:
            store.write(pts, res.converged[:m], res.diverged[:m], res.decided_s[:m])
        return res.converged[:m]

    est = rqmc_fraction(indicator, lo, hi, samples=samples, replicates=replicates, seed=seed, batch=batch,
                        progress=progress)
    return VolumeResult(est, spent["certified"], spent["sweep_s"], spent["rounds"])


class SampleStore:
    """Every sample's offsets and outcome, written to ``.npy`` files as the rounds run.

    Files in ``folder`` (each opened as a memory map, so nothing is held in memory): ``offsets.npy``
    (R, n, d) float64 (the box's states, in the box's units: deg for angles, rad/s, N m, Pa),
    ``converged.npy`` and ``diverged.npy`` (R, n) bool, ``decided_s.npy`` (R, n) float64 (when the
    run's outcome was decided, s); row ``[r, i]`` is sample ``i`` of replicate ``r``'s scrambled
    Sobol' sequence, so ``converged[r].mean()`` is replicate ``r``'s fraction. Rounds arrive as
    :func:`rqmc_fraction` draws them (the next block of every replicate, replicate-major).

    Args:
        folder: where the files go (created; must not hold them yet).
        box: the sampled box; ``state_names`` the plant's states (as for :func:`box_bounds`).
        replicates, per_replicate: R and n.

    Raises:
        ValueError: a count < 1, a file already in ``folder``, or a box state the plant lacks.
    """

    FILES = ("offsets.npy", "converged.npy", "diverged.npy", "decided_s.npy")

    def __init__(self, folder, box: VolumeBox, state_names, replicates: int, per_replicate: int):
        if not (replicates >= 1 and per_replicate >= 1):
            raise ValueError(f"per_replicate: expected counts >= 1, got {replicates} x {per_replicate}")
        axes = _box_axes(box, state_names)
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        if any((self.folder / f).exists() for f in self.FILES):
            raise ValueError(f"folder: {self.folder} already holds sample files")
        self.replicates, self.per_replicate = int(replicates), int(per_replicate)
        self.states = [name for name, _, _, _ in axes]
        self.dims = len(self.states)
        self.factors = np.asarray([f for _, _, f, _ in axes])
        R, n = self.replicates, self.per_replicate
        mm = np.lib.format.open_memmap
        self._arrays = {
            "offsets": mm(self.folder / "offsets.npy", mode="w+", dtype=np.float64, shape=(R, n, self.dims)),
            "converged": mm(self.folder / "converged.npy", mode="w+", dtype=np.bool_, shape=(R, n)),
            "diverged": mm(self.folder / "diverged.npy", mode="w+", dtype=np.bool_, shape=(R, n)),
            "decided_s": mm(self.folder / "decided_s.npy", mode="w+", dtype=np.float64, shape=(R, n)),
        }
        self.written = 0  # samples of every replicate so far

    def write(self, offsets, converged, diverged, decided_s) -> None:
        """One round: (R k, d) offsets (plant units) and (R k,) outcomes, replicate-major."""
        R = self.replicates
        k = offsets.shape[0] // R
        if offsets.shape[0] != R * k or self.written + k > self.per_replicate:
            raise ValueError(f"offsets: a round of {offsets.shape[0]} samples does not fit the store's "
                             f"{R} x {self.per_replicate} (written {self.written} per replicate)")
        sl = slice(self.written, self.written + k)
        a = self._arrays
        a["offsets"][:, sl] = (np.asarray(offsets, dtype=float) / self.factors).reshape(R, k, self.dims)
        a["converged"][:, sl] = np.asarray(converged, dtype=bool).reshape(R, k)
        a["diverged"][:, sl] = np.asarray(diverged, dtype=bool).reshape(R, k)
        a["decided_s"][:, sl] = np.asarray(decided_s, dtype=float).reshape(R, k)
        self.written += k

    def close(self) -> dict:
        """Flush and close the files; returns their description (for ``volume.json``)."""
        for arr in self._arrays.values():
            arr.flush()
        self._arrays = {}
        return {"files": list(self.FILES), "shape": [self.replicates, self.per_replicate],
                "states": self.states, "written_per_replicate": self.written}


def velocity_slices(x_eq, q1_deg, q2_deg, points: int, velocities) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial conditions of (q1, q2) slices at fixed velocities: ``(x0, q1_offsets, q2_offsets)``.

    Slice ``(i, j)`` holds ``q1dot = velocities[i]``, ``q2dot = velocities[j]`` on a
    ``points x points`` grid of ``[lo, hi]`` offsets (deg); ``x0`` is (V, V, points * points, n),
    each slice row-major in ``[q1 offset, q2 offset]`` as :func:`~jaxacrobot.roa.grid.make_grid`
    builds it (the slice at zero velocities is the map's grid).
    """
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise ValueError(f"points: expected an integer >= 2, got {points!r}")
    ranges = [(float(lo), float(hi), (float(hi) - float(lo)) / (points - 1)) for lo, hi in (q1_deg, q2_deg)]
    out, grid = [], None
    for v1 in velocities:
        row = []
        for v2 in velocities:
            grid = make_grid(x_eq, GridSpec(*ranges, q1dot_rad_s=float(v1), q2dot_rad_s=float(v2)))
            row.append(grid.x0)
        out.append(row)
    return np.asarray(out), grid.q1_offsets_deg, grid.q2_offsets_deg


class CertifiedSet(NamedTuple):
    """The proven part of the basin inside a box: the certificate's set ``E_c`` restricted to the
    box's states (the others at the box's start values, controller states at rest).

    In the box's coordinates ``y`` (offsets of the varied states, state units) it is the
    ellipsoid ``(y - center)^T S (y - center) <= level``.

    Attributes:
        fraction: its volume over the box's.
        exact: True when the ellipsoid lies inside the box (``fraction`` is then its volume in
            closed form) or misses it; False: estimated from ``samples`` scrambled Sobol' points
            of the part of the box inside the ellipsoid's bounding box.
        ci95: the interval of a sampled fraction (``(fraction, fraction)`` when exact).
        center: (k,) the ellipsoid's center.
        S: (k, k) its shape matrix.
        level: its level (the certificate's proven level less what the fixed states and the
            equilibrium's offset take); <= 0: the box's slice misses the set.
        index: (k,) the plant states the box varies.
    """

    fraction: float
    exact: bool
    ci95: tuple[float, float]
    center: np.ndarray
    S: np.ndarray
    level: float
    index: np.ndarray


def proven_section(certificate, x_fixed, index) -> tuple[np.ndarray, np.ndarray, float]:
    """``(center, S, level)``: the certificate's proven set where the plant states ``index`` vary.

    The other plant states hold ``x_fixed``'s values and the controller states rest at zero; in
    the offsets ``y`` of the varied states from ``x_fixed`` (state units) the section is the
    ellipsoid ``(y - center)^T S (y - center) <= level`` (empty when ``level <= 0``).
    """
    x_fixed = np.asarray(x_fixed, dtype=float)
    idx = np.asarray(index, dtype=int)
    P = np.asarray(certificate.P, dtype=float)
    n = P.shape[0]
    xi0 = np.zeros(n)
    xi0[:x_fixed.shape[0]] = x_fixed
    d0 = xi0 - np.asarray(certificate.xi_eq, dtype=float)  # xi - xi_eq at zero offsets: d = d0 + E y
    E = np.zeros((n, len(idx)))
    E[idx, np.arange(len(idx))] = 1.0
    S = E.T @ P @ E
    center = -np.linalg.solve(S, E.T @ P @ d0)
    c = float(certificate.proven_level) - float(d0 @ P @ d0) + float(center @ S @ center)
    return center, S, c


def certified_set(certificate, x_eq, box: VolumeBox, state_names, *, samples: int = 1 << 20,
                  seed: int = 0) -> CertifiedSet | None:
    """The certificate's proven set ``{(xi - xi_eq)^T P (xi - xi_eq) <= proven_level}`` in ``box``.

    Every state of that set lies in the basin by the paper's criteria: the set is proven
    invariant under the sweep's floating-point step and inside the tolerance band
    (docs/certificate.md), so a run that starts there ends there. Returns None without a
    certificate.
    """
    if certificate is None:
        return None
    idx, lo, hi = box_bounds(box, state_names)
    center, S, c = proven_section(certificate, x_eq, idx)
    k = len(idx)
    box_volume = float(np.prod(hi - lo))
    if c <= 0:
        return CertifiedSet(0.0, True, (0.0, 0.0), center, S, c, idx)
    half = np.sqrt(c * np.diag(np.linalg.inv(S)))
    if np.all(center - half >= lo) and np.all(center + half <= hi):
        ball = math.pi ** (k / 2) / math.gamma(k / 2 + 1)
        vol = ball * c ** (k / 2) / math.sqrt(float(np.linalg.det(S)))
        f = vol / box_volume
        return CertifiedSet(f, True, (f, f), center, S, c, idx)
    cut = _cut_box(center, S, c, lo, hi)
    if cut is None:
        return CertifiedSet(0.0, True, (0.0, 0.0), center, S, c, idx)
    a, b = cut
    share = float(np.prod(b - a)) / box_volume
    inside = lambda y: np.einsum("ij,jk,ik->i", y - center, S, y - center) <= c
    est = rqmc_fraction(inside, a, b, samples=samples // 16 * 16, replicates=16, seed=seed)
    return CertifiedSet(share * est.fraction, False, (share * est.ci95[0], share * est.ci95[1]), center, S, c, idx)


def _cut_box(center, S, c: float, lo, hi):
    """``(a, b)``: the box ``[lo, hi]`` cut to the bounding box of ``(y - center)^T S (y - center)
    <= c``, where sampling can find the ellipsoid; None when they do not meet (or ``c <= 0``)."""
    if c <= 0:
        return None
    half = np.sqrt(c * np.diag(np.linalg.inv(S)))
    a, b = np.maximum(lo, center - half), np.minimum(hi, center + half)
    return None if np.any(a >= b) else (a, b)


class CertifiedUnion(NamedTuple):
    """The union of several proven sets inside a box (:func:`certified_union`).

    Every state of each set is in the basin, so every state of the union is: with the sets
    ``E_i = {V_i <= c_i}`` the union is the sublevel set ``{W <= 1}`` of the piecewise-quadratic
    ``W = min_i V_i / c_i``, and no run from it leaves it (a run stays in the ``E_i`` it starts
    in: docs/certificate.md, "A union of proven sets").

    Attributes:
        fraction: the union's volume over the box's.
        exact: True only for a single set with an exact share.
        ci95: the interval (randomized QMC replicates of the sum of the sets' shares).
        shares: each set's share of the box less what the sets before it hold, in the order given.
    """

    fraction: float
    exact: bool
    ci95: tuple[float, float]
    shares: tuple


def certified_union(certificates, x_eq, box: VolumeBox, state_names, *, samples: int = 1 << 20,
                    seed: int = 0, replicates: int = 16) -> CertifiedUnion | None:
    """The union of the certificates' proven sets (each as :func:`certified_set` has it) in ``box``.

    The union's share is the sum over the sets ``E_i`` of the share of ``E_i`` outside
    ``E_1 .. E_{i-1}``, each estimated by randomized QMC (``samples`` points per set, in the part
    of the box inside its ellipsoid's bounding box; replicates from ``seed + i``); the interval is
    Student's over the replicates of that sum (the sets' replicates are independent). A single
    set is :func:`certified_set`'s. None entries (no certificate) are skipped; None when none is
    left.

    Raises:
        ValueError: ``samples`` not a multiple of ``replicates``.
    """
    certificates = [c for c in certificates if c is not None]
    if not certificates:
        return None
    if len(certificates) == 1:
        one = certified_set(certificates[0], x_eq, box, state_names, samples=samples, seed=seed)
        return CertifiedUnion(one.fraction, one.exact, one.ci95, (one.fraction,))
    idx, lo, hi = box_bounds(box, state_names)
    box_volume = float(np.prod(hi - lo))
    sections = [proven_section(c, x_eq, idx) for c in certificates]  # (center, S, level) of each set

    def inside(section, y):
        center, S, c = section
        r = y - center
        return np.einsum("bi,ij,bj->b", r, S, r) <= c

    reps, shares = np.zeros(replicates), []
    for i, sec in enumerate(sections):
        cut = _cut_box(*sec, lo, hi)
        if cut is None:
            shares.append(0.0)
            continue
        a, b = cut

        def fresh(y, sec=sec, before=tuple(o for o in sections[:i] if o[2] > 0)):
            keep = inside(sec, y)
            for o in before:
                keep &= ~inside(o, y)
            return keep

        est = rqmc_fraction(fresh, a, b, samples=samples // replicates * replicates, replicates=replicates,
                            seed=seed + i)
        w = float(np.prod(b - a)) / box_volume
        reps += w * np.asarray(est.replicate_fractions)
        shares.append(w * est.fraction)
    m, lo_ci, hi_ci = t_interval(reps)
    return CertifiedUnion(float(np.sum(shares)), False, (lo_ci, hi_ci), tuple(shares))


class SampleSet:
    """A fixed set of initial-state offsets, used where a grid is (e.g. a tuning goal's training set).

    Attributes:
        offsets: (M, k) offsets of the states ``index`` from a set point (state units), read-only.
        index: (k,) the plant states they offset; the others start at the set point's values.
    """

    def __init__(self, offsets, index):
        off = np.array(offsets, dtype=np.float64)
        idx = np.array(index, dtype=int)
        if off.ndim != 2 or off.shape[0] == 0 or off.shape[1] != idx.shape[0]:
            raise ValueError(f"offsets: expected a non-empty (M, {idx.shape[0]}) array, got shape {off.shape}")
        if not np.all(np.isfinite(off)):
            raise ValueError("offsets: must be finite")
        off.setflags(write=False)
        idx.setflags(write=False)
        self.offsets, self.index = off, idx

    @property
    def shape(self) -> tuple[int, int]:
        """``(M, 1)``: a column of samples (as a grid's ``(n1, n2)``)."""
        return (self.offsets.shape[0], 1)

    def initial_states(self, x_eq) -> np.ndarray:
        """(M, n) the samples' initial states around the set point ``x_eq``."""
        x0 = np.tile(np.asarray(x_eq, dtype=float), (self.offsets.shape[0], 1))
        x0[:, self.index] += self.offsets
        return x0

    def __eq__(self, other):
        return (isinstance(other, SampleSet) and np.array_equal(self.index, other.index)
                and np.array_equal(self.offsets, other.offsets))

    def __hash__(self):
        return hash((self.offsets.tobytes(), self.index.tobytes()))

    def __repr__(self):
        return f"SampleSet({self.offsets.shape[0]} samples of states {self.index.tolist()})"


def sample_box(box: VolumeBox, state_names, samples: int, seed: int) -> SampleSet:
    """The first ``samples`` points of one scrambled Sobol' sequence (``seed``) in ``box``."""
    from scipy.stats import qmc

    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples: expected an integer >= 1, got {samples!r}")
    idx, lo, hi = box_bounds(box, state_names)
    gen = qmc.Sobol(len(idx), scramble=True, seed=np.random.default_rng(np.random.SeedSequence(int(seed))))
    return SampleSet(lo + _draw(gen, samples) * (hi - lo), idx)
