"""ROA map figures in the paper's style (Figs. 2, 3)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_map"]


def plot_map(doc: dict, path=None, ax=None):
    """Hollow diamonds on converged cells, a solid diamond at the set point.

    Args:
        doc: an ``roa.json`` document (see :func:`jaxacrobot.roa.run_roa`).
        path: where to save the figure (PNG), or None.
        ax: an existing matplotlib axes, or None for a new figure.

    Returns:
        The matplotlib figure.
    """
    import matplotlib

    if ax is None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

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
    ax.scatter([q1s], [q2s], marker="D", s=size * 1.6, c="k", label="set point")
    ax.set_xlim(q1s + d1[0] - 10, q1s + d1[-1] + 10)
    ax.set_ylim(q2s + d2[0] - 10, q2s + d2[-1] + 10)
    ax.set_xlabel("q1 (deg)")
    ax.set_ylabel("q2 (deg)")
    c = doc["controller"]
    if "K" in c:
        law = "K = [" + "  ".join(f"{k:.4g}" for k in c["K"]) + "]"
    else:
        law = f"{c.get('order', '?')}-state linear controller" + (
            f", gamma = {c['gamma']:.4g}" if "gamma" in c else "")
    r = doc["model"].get("r", 0.0)
    if doc["model"].get("preset") == "robot":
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
