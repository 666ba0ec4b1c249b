"""Figures (matplotlib, Agg): ROA maps, time responses, tuning histories, Bode plots.

Every function takes the JSON-ready documents or results a driver produced and writes a PNG
(``path``); matplotlib is imported on first use, so drivers that draw nothing never load it.
A command that will draw calls :func:`prefetch` first: the import then runs in a thread while
the sweep computes (XLA releases the GIL), instead of after it.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from jaxacrobot.control.designs import HinfSynthesis
from jaxacrobot.control.hinf import frequency_response, lower_lft

__all__ = ["plot_map", "plot_response", "plot_responses", "plot_history", "plot_counts", "bode_weights",
           "bode_closed_loop", "closed_loop_curves", "plot_volume_slices", "plot_volume_history", "prefetch"]


def prefetch() -> None:
    """Import matplotlib (Agg) in a daemon thread; the first figure waits for it if needed."""
    threading.Thread(target=_pyplot, name="jaxacrobot-matplotlib", daemon=True).start()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_map(doc: dict, path=None, ax=None):
    """Hollow diamonds on converged cells, red crosses on fragile cells, a solid diamond at the set point,
    the certificate's proven set in the map's plane (red outline; ``certificate.section``) and,
    with ``proof.kind = "layers"``, the set proven beyond it (orange, dashed; ``certificate.layers``).

    Args:
        doc: an ``roa.json`` document (see :func:`jaxacrobot.drivers.roa.run_roa`).
        path: where to save the figure (PNG), or None.
        ax: an existing matplotlib axes, or None for a new figure.

    Returns:
        The matplotlib figure.
    """
    plt = _pyplot()

    d1 = np.asarray(doc["q1_offsets_deg"])
    d2 = np.asarray(doc["q2_offsets_deg"])
    conv = np.asarray(doc["converged"], dtype=bool)
    q1s, q2s = doc["set_point_deg"]
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.6, 5.2))
    i, j = np.nonzero(conv)
    size = 30 if max(len(d1), len(d2)) <= 40 else 6
    ax.scatter(q1s + d1[i], q2s + d2[j], marker="D", s=size, facecolors="none", edgecolors="k", linewidths=0.8,
               label=f"converged ({doc['count']}/{doc['total']})")
    fragile = doc.get("fragile")
    if fragile is not None and np.any(fragile):
        fi, fj = np.nonzero(np.asarray(fragile, dtype=bool))
        lo, hi = doc["count_range"]
        ax.scatter(q1s + d1[fi], q2s + d2[fj], marker="x", s=size, c="tab:red", linewidths=0.9,
                   label=f"fragile ({len(fi)}: count {lo}-{hi})")
    ax.scatter([q1s], [q2s], marker="D", s=size * 1.6, c="k", label="set point")
    cert = doc.get("certificate") or {}
    layers = cert.get("layers") or {}
    ratio = (layers.get("proven_level") or 0.0) / (cert.get("proven_level") or math.inf)
    outlines = ((cert.get("section"), "tab:red", "-", "proven set (certificate)"),
                (layers.get("section"), "tab:orange", "--", f"proven set (layers, {ratio:.3g} x its level)"))
    for sec, color, style, what in outlines:
        if sec is not None and sec["level"] > 0:
            # (y - center)^T S (y - center) = level, y the angle offsets (rad): L^T-scaled unit circle
            t = np.linspace(0.0, 2.0 * np.pi, 241)
            L = np.linalg.cholesky(np.asarray(sec["S"]))
            y = np.asarray(sec["center_rad"])[:, None] + math.sqrt(sec["level"]) * np.linalg.solve(
                L.T, np.stack([np.cos(t), np.sin(t)]))
            ax.plot(q1s + np.degrees(y[0]), q2s + np.degrees(y[1]), style, color=color, lw=1.0, label=what, zorder=3)
    ax.set_xlim(q1s + d1[0] - 10, q1s + d1[-1] + 10)
    ax.set_ylim(q2s + d2[0] - 10, q2s + d2[-1] + 10)
    ax.set_xlabel("q1 (deg)")
    ax.set_ylabel("q2 (deg)")
    c = doc["controller"]
    if c["kind"] == "state_feedback":
        law = "K = [" + "  ".join(f"{k:.4g}" for k in c["K"]) + "]"
    else:
        gamma = (doc.get("synthesis") or {}).get("gamma")
        law = f"{len(c['A'])}-state linear controller" + (f", gamma = {gamma:.4g}" if gamma is not None else "")
    r = doc["model"].get("r", 0.0)
    if doc["model"].get("actuator") is not None:
        fid = doc.get("plant", {}).get("fidelity", "ideal")
        where = f"robot at q1* = {q1s:.0f} deg, {fid} plant"
    elif r == 0:
        where = "Spong's Acrobot"
    else:
        where = f"wheeled Acrobot, r = {r:g} m"
    if doc.get("plant", {}).get("mass_scale", 1.0) != 1.0 or doc.get("plant", {}).get("inertia_scale", 1.0) != 1.0:
        where += f" (mass x{doc['plant']['mass_scale']:g}, inertia x{doc['plant']['inertia_scale']:g})"
    ax.set_title(f"Region of attraction, {where}\n{law}", fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    fig = fig or ax.figure
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig


def plot_response(doc: dict, path=None):
    """q1, q2 and the joint torque against time, one panel each (paper Fig. 9)."""
    plt = _pyplot()

    fig, axes = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    t = doc["t"]
    axes[0].plot(t, doc["q1_deg"], "k")
    axes[0].axhline(doc["set_point_deg"][0], color="0.6", lw=0.8, ls="--")
    axes[0].set_ylabel("q1 (deg)")
    axes[1].plot(t, doc["q2_deg"], "k")
    axes[1].axhline(doc["set_point_deg"][1], color="0.6", lw=0.8, ls="--")
    axes[1].set_ylabel("q2 (deg)")
    axes[2].plot(t, doc["tau2_Nm"], "k", label="tau2 acting")
    if doc["fidelity"] != "ideal":
        axes[2].plot(t, doc["tau_cmd_Nm"], color="0.5", lw=0.8, label="command")
        axes[2].legend(fontsize=7)
    axes[2].set_ylabel("tau2 (N m)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(f"{doc['name'] or 'response'}: push q1dot = {doc['push_q1dot_rad_s']:g} rad/s "
                 f"({doc['fidelity']} plant)", fontsize=9)
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig


def plot_history(rows: list, search_rows: list, total: int, path, *, title: str = "", minimized: str | None = None,
                 gain_norm_max: float | None = None, coverage: float | None = None):
    """Counts (soft, hard, exact) and the gain norm or the minimized variable against the iteration.

    Args:
        rows: the gradient run's history rows.
        search_rows: the random search's rows (its best-so-far is drawn against the
            simulation index, which is the same axis: one simulation per iteration).
        total: size of the training grid.
        path: PNG file to write.
        title: figure title.
        minimized: the minimized variable's path (the lower panel shows it), or None for a
            count goal (the lower panel shows the gain norm).
        gain_norm_max: the gain bound, drawn when given.
        coverage: the coverage target of a minimization, drawn when given.
    """
    plt = _pyplot()

    it = np.array([r["iteration"] for r in rows])
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7.0, 6.4), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(it, [r["soft_count"] for r in rows], "-", lw=1.2, label="surrogate, soft (at the iteration's temperature)")
    ax.plot(it, [r["hard_count"] for r in rows], "-", lw=1.2, label="surrogate, hard (margin > 0)")
    ex = [(r["iteration"], r["exact_count"]) for r in rows if r.get("exact_count", "") != ""]
    if ex:
        e = np.array(ex, dtype=float)
        ax.plot(e[:, 0], e[:, 1], "ks", ms=5, label="exact count (ROA sweep)")
    if search_rows:
        hc = np.array([r["hard_count"] for r in search_rows], dtype=float)
        if minimized is None:
            ax.plot(np.arange(len(hc)), np.maximum.accumulate(hc), ":", color="gray",
                    label="random search, best so far (hard)")
        else:
            ax.plot(np.arange(len(hc)), hc, ".", color="gray", ms=3, label="random search samples (hard)")
    if coverage is not None:
        ax.axhline(coverage * total, color="r", lw=0.8, ls="--", label=f"coverage target ({coverage:g})")
    ax.set_ylabel(f"initial conditions at rest (of {total})")
    ax.legend(fontsize=7, loc="best")
    ax.grid(True, lw=0.3, alpha=0.5)
    if title:
        ax.set_title(title, fontsize=9)
    if minimized is not None:
        bx.plot(it, [r[f"value_{minimized}"] for r in rows], "-", lw=1.2)
        bx.set_ylabel(minimized)
    else:
        bx.plot(it, [r["gain_norm"] for r in rows], "-", lw=1.2, label="||K||_2")
        if gain_norm_max is not None:
            bx.axhline(gain_norm_max, color="r", lw=0.8, ls="--", label="bound")
        bx.set_ylabel("gain norm")
        bx.legend(fontsize=7)
    bx.set_xlabel("iteration (= grid simulations)")
    bx.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bode_weights(design: HinfSynthesis, path) -> None:
    plt = _pyplot()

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
    re, im = frequency_response(tuple(np.asarray(m) for m in sys), w)
    G = np.asarray(re) + 1j * np.asarray(im)
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def closed_loop_curves(design: HinfSynthesis, f_hz) -> dict:
    """Largest singular value of ``Fl(P, K)`` (all channels and xi -> zeta) vs frequency."""
    out = {}
    w = 2 * np.pi * np.asarray(f_hz)
    for label, K in (("full", design.full), ("reduced", design.reduced)):
        if K is None:
            continue
        A, B, C, D = (np.asarray(m) for m in lower_lft(design.plant, K, 4, 1))
        out[f"{label}_all"] = _sigma((A, B, C, D), w)
        out[f"{label}_robust"] = _sigma((A, B[:, :2], C[:2], D[:2, :2]), w)
    return out


def bode_closed_loop(design: HinfSynthesis, path) -> None:
    plt = _pyplot()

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


def plot_counts(rows: list[dict], path) -> None:
    plt = _pyplot()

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


def plot_responses(docs: list[tuple[str, dict]], path) -> None:
    plt = _pyplot()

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


def plot_volume_slices(doc: dict, path) -> None:
    """The (q1, q2) slices of a ``volume.json`` at fixed velocities: one panel per (q1dot, q2dot)."""
    plt = _pyplot()
    sl = doc["slices"]
    v = sl["velocities_rad_s"]
    d1, d2 = np.asarray(sl["q1_offsets_deg"]), np.asarray(sl["q2_offsets_deg"])
    conv = np.asarray(sl["converged"], dtype=bool)
    q1s, q2s = doc["set_point_deg"]
    cert = doc.get("certified")
    n = len(v)
    fig, axes = plt.subplots(n, n, figsize=(2.6 * n, 2.5 * n), sharex=True, sharey=True, squeeze=False)
    for i in range(n):
        for j in range(n):
            ax = axes[i][j]
            ax.pcolormesh(q1s + d1, q2s + d2, conv[i, j].T.astype(float), cmap="Greys", vmin=0, vmax=1.6,
                          shading="nearest")
            ax.plot([q1s], [q2s], "kD", ms=3)
            for piece in ([] if cert is None else cert.get("pieces") or [cert]):  # a union: each set
                if piece["level"] > 0:
                    _certified_outline(ax, piece, q1s, q2s, d1, d2, (v[i], v[j]))
            ax.set_title(f"q1dot {v[i]:g}, q2dot {v[j]:g} rad/s: {int(conv[i, j].sum())}/{conv[i, j].size}",
                         fontsize=7)
            if i == n - 1:
                ax.set_xlabel("q1 (deg)", fontsize=8)
            if j == 0:
                ax.set_ylabel("q2 (deg)", fontsize=8)
            ax.tick_params(labelsize=7)
    lo, hi = doc["ci95"]
    if cert is not None:
        what = "the proven sets' sections (a union" if cert.get("pieces") else "the proven set's section ("
        fig.text(0.5, 0.005, f"red: {what}certified fraction of the box {cert['fraction']:.2e})",
                 ha="center", fontsize=8, color="tab:red")
    fig.suptitle(f"{doc['name'] or 'basin'}: converged cells (grey) of (q1, q2) slices at fixed velocities\n"
                 f"volume fraction of the box {doc['fraction']:.4f} [{lo:.4f}, {hi:.4f}] (95 %)", fontsize=9)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _certified_outline(ax, cert: dict, q1s: float, q2s: float, d1, d2, velocities) -> None:
    """The proven set's section at fixed velocities (other varied states at their set point)."""
    S, center, c = np.asarray(cert["S"]), np.asarray(cert["center"]), cert["level"]
    states = cert["states"]
    a = np.radians(np.linspace(d1[0], d1[-1], 241))
    b = np.radians(np.linspace(d2[0], d2[-1], 241))
    A, B = np.meshgrid(a, b, indexing="ij")
    y = np.zeros(A.shape + (len(states),))
    y[..., states.index("q1")], y[..., states.index("q2")] = A, B
    y[..., states.index("q1dot")], y[..., states.index("q2dot")] = velocities
    r = y - center
    V = np.einsum("...i,ij,...j->...", r, S, r)
    if V.min() <= c:
        ax.contour(q1s + np.degrees(A), q2s + np.degrees(B), V, levels=[c], colors="tab:red", linewidths=0.9)


def plot_volume_history(doc: dict, path) -> None:
    """A ``volume.json``'s estimate and 95 % interval against the number of samples."""
    plt = _pyplot()
    h = np.asarray(doc["history"], dtype=float)
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    ax.fill_between(h[:, 0], h[:, 2], h[:, 3], color="tab:blue", alpha=0.25, label="95 % interval")
    ax.plot(h[:, 0], h[:, 1], "o-", ms=3, color="tab:blue", label="estimate")
    ax.set_xscale("log")
    ax.set_xlabel("samples")
    ax.set_ylabel("volume fraction of the box")
    ax.set_title(f"{doc['name'] or 'basin'}: {doc['replicates']} scrambled Sobol' replicates", fontsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
