"""Figures: 3D view and horizontal/vertical projections (like the paper's Figs 6, 12).

matplotlib with the non-interactive Agg backend; positions are plotted in mm, or in µm when
the whole figure spans less than 1 mm (the micro swimmer).
"""

from __future__ import annotations

import numpy as np

from .scale import display_unit

__all__ = ["plot_trajectories"]


def plot_trajectories(path_png, trajectories_m, reference_m=None, title="", labels=None, max_lines=32,
                      point_label=None):
    """Save a 3-panel figure: 3D, top (x–y) and side (x–z) views.

    ``trajectories_m``: array (T, 3, N) or a list of (T, 3) arrays (metres).
    ``reference_m``: optional (K, 3) reference path drawn dashed in black.
    ``point_label``: which body point the trajectories are (legend); the starts are marked.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(trajectories_m, np.ndarray) and trajectories_m.ndim == 3:
        lines = [trajectories_m[:, :, i] for i in range(trajectories_m.shape[2])]
    else:
        lines = [np.asarray(t) for t in trajectories_m]
    lines = lines[:max_lines]
    pts = [ln for ln in lines] + ([np.asarray(reference_m)] if reference_m is not None else [])
    span = max((float(np.max(np.nanmax(p, axis=0) - np.nanmin(p, axis=0))) for p in pts if np.isfinite(p).any()),
               default=1.0)
    k, unit = display_unit(span)
    fig = plt.figure(figsize=(13, 4.5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    axt = fig.add_subplot(1, 3, 2)
    axs = fig.add_subplot(1, 3, 3)
    for i, tr in enumerate(lines):
        mm = tr * k
        lab = labels[i] if labels is not None and i < len(labels) else None
        if lab is None and point_label is not None and i == 0:
            lab = f"swimmer: {point_label}"
        ax3.plot(mm[:, 0], mm[:, 1], mm[:, 2], lw=0.8, label=lab)
        axt.plot(mm[:, 0], mm[:, 1], lw=0.8, label=lab)
        axs.plot(mm[:, 0], mm[:, 2], lw=0.8, label=lab)
        start = "start" if i == 0 else None
        ax3.scatter([mm[0, 0]], [mm[0, 1]], [mm[0, 2]], marker="o", s=14, color="tab:green", label=start)
        axt.plot(mm[0, 0], mm[0, 1], "o", ms=4, color="tab:green", label=start)
        axs.plot(mm[0, 0], mm[0, 2], "o", ms=4, color="tab:green", label=start)
    if reference_m is not None:
        r = np.asarray(reference_m) * k
        ax3.plot(r[:, 0], r[:, 1], r[:, 2], "k--", lw=1.2, label="reference")
        axt.plot(r[:, 0], r[:, 1], "k--", lw=1.2, label="reference")
        axs.plot(r[:, 0], r[:, 2], "k--", lw=1.2, label="reference")
    ax3.set_xlabel(f"x ({unit})"); ax3.set_ylabel(f"y ({unit})"); ax3.set_zlabel(f"z ({unit})")  # noqa: E702
    axt.set_xlabel(f"x ({unit})"); axt.set_ylabel(f"y ({unit})"); axt.set_title("horizontal plane (top camera)")  # noqa: E702
    axs.set_xlabel(f"x ({unit})"); axs.set_ylabel(f"z ({unit})"); axs.set_title("vertical plane (side camera)")  # noqa: E702
    for a in (axt, axs):
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
    if labels is not None or reference_m is not None or point_label is not None:
        axt.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path_png, dpi=120)
    plt.close(fig)
    return path_png
