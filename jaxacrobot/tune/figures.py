"""Figures of a tuning run (matplotlib, Agg): the surrogate and the exact count per iteration."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_history"]


def plot_history(rows: list, search_rows: list, total: int, path, *, title: str = "", goal: str = "count",
                 gain_norm_max: float | None = None, coverage: float | None = None):
    """Counts (soft, hard, exact) and the design's gain norm / radius against the iteration.

    Args:
        rows: the gradient run's history rows.
        search_rows: the random search's rows (its best-so-far is drawn against the
            simulation index, which is the same axis: one simulation per iteration).
        total: size of the training grid.
        path: PNG file to write.
        title: figure title.
        goal: ``"count"`` or ``"min_radius"`` (the lower panel shows r for the latter).
        gain_norm_max: the gain bound, drawn when given.
        coverage: the coverage target (min_radius), drawn when given.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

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
        if goal == "count":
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
    if goal == "min_radius":
        bx.plot(it, [r["r"] for r in rows], "-", lw=1.2)
        bx.set_ylabel("wheel radius r (m)")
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
