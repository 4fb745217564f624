"""Figures (matplotlib, Agg, PNG written atomically).

Reproduces the figure types of Štivec et al.: aspect membership along the image sequence
(Fig. 3a), the visual aspects coloured on the true path (Fig. 3b, 14a) and the
hierarchy of topological maps, the top-level layout of aspects with each aspect's
bottom-level layout (Fig. 7, 10c, 14b).  Later stages add their own figures here.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hierloc._util import HierlocError, atomic_file  # noqa: E402

__all__ = ["save_figure", "plot_membership", "plot_hierarchy", "plot_aspects_on_path",
           "plot_map"]


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a figure as PNG atomically and close it."""
    path = Path(path)
    try:
        with atomic_file(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _colours(n: int):
    cmap = plt.get_cmap("tab20" if n > 10 else "tab10")
    return [cmap(i % cmap.N) for i in range(max(n, 1))]


def plot_membership(hmap, path):
    """Fig. 3a: the aspect of every training frame along the sequence; transitional
    frames (no aspect) as grey bars at the bottom."""
    aof = hmap.aspect_of_frame
    n = aof.size
    fig, ax = plt.subplots(figsize=(10, 3.2))
    col = _colours(hmap.n_aspects)
    x = np.arange(n)
    trans = aof < 0
    ax.bar(x[trans], np.full(trans.sum(), hmap.n_aspects + 0.5), bottom=-0.75, width=1.0,
           color="0.88", label="transitional field", zorder=0)
    ax.scatter(x[~trans], aof[~trans] + 1, c=[col[a] for a in aof[~trans]], s=6, zorder=2)
    ax.set_xlabel("training frame (capture order)")
    ax.set_ylabel("visual aspect (0 = transitional)")
    ax.set_xlim(-1, n)
    ax.set_ylim(-0.5, hmap.n_aspects + 1)
    ax.set_title(f"Aspect membership: {hmap.n_aspects} aspects, "
                 f"{int(trans.sum())} transitional frames of {n}")
    ax.legend(loc="upper left", fontsize=8)
    return save_figure(fig, path)


def plot_hierarchy(hmap, path, max_panels: int = 24):
    """Fig. 7 / 14b: the top-level layout (Level 1) beside the bottom-level layout of
    every aspect (Level 0); merged node pairs in red."""
    A = hmap.n_aspects
    col = _colours(A)
    shown = list(range(min(A, max_panels)))
    ncol = int(np.ceil(np.sqrt(max(len(shown), 1))))
    nrow = int(np.ceil(len(shown) / ncol)) if shown else 1
    fig = plt.figure(figsize=(14, 7))
    outer = fig.add_gridspec(1, 2, width_ratios=[1, 1], wspace=0.08)
    ax = fig.add_subplot(outer[0])
    top = hmap.top_positions
    for a, b in hmap.top_edges:
        ax.plot(*top[[a, b]].T, "-", color="0.6", lw=1.5, zorder=1)
    for a in range(A):
        ax.annotate(str(a), top[a], fontsize=8, ha="center", va="center", zorder=5,
                    bbox={"boxstyle": "circle,pad=0.25", "fc": col[a], "ec": "k",
                          "alpha": 0.85})
    ax.set_aspect("equal")
    ax.margins(0.12)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"Level 1: {A} visual aspects, {len(hmap.top_edges)} edges")
    inner = outer[1].subgridspec(nrow, ncol, wspace=0.05, hspace=0.25)
    for k, a in enumerate(shown):
        sub = fig.add_subplot(inner[k // ncol, k % ncol])
        bl = hmap.bottom[a]
        q = bl.positions
        for u, v in bl.edges:
            sub.plot(*q[[u, v]].T, "-", color=col[a], lw=0.8)
        if q.shape[0]:
            sub.scatter(*q.T, s=4, color=col[a], zorder=3)
        for u, v in np.asarray(bl.merged).reshape(-1, 2):
            sub.plot(*q[[u, v]].T, "-", color="red", lw=1.5, zorder=4)
        sub.set_aspect("equal", adjustable="datalim")
        sub.set_xticks([])
        sub.set_yticks([])
        sub.set_title(f"{a}: {q.shape[0]} frames", fontsize=7, pad=2)
    more = f" (first {len(shown)} of {A})" if len(shown) < A else ""
    fig.suptitle(f"Hierarchy of topological maps. Right: Level 0 layouts{more}; "
                 f"{len(hmap.merged_frames())} merged node pairs in red", fontsize=11)
    return save_figure(fig, path)


def plot_aspects_on_path(hmap, truth_xy, path):
    """Fig. 3b / 14a: the true path with every frame coloured by its aspect."""
    fig, ax = plt.subplots(figsize=(7, 7))
    col = _colours(hmap.n_aspects)
    aof = hmap.aspect_of_frame
    ax.plot(*truth_xy.T, "-", color="0.8", lw=0.8, zorder=0)
    trans = aof < 0
    ax.scatter(*truth_xy[trans].T, s=8, color="0.6", marker="x", label="transitional",
               zorder=1)
    for a in range(hmap.n_aspects):
        sel = aof == a
        if sel.any():
            ax.scatter(*truth_xy[sel].T, s=10, color=col[a], zorder=2)
            ax.annotate(str(a), truth_xy[sel].mean(axis=0), fontsize=7, zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Visual aspects on the true path (ground truth for display only)")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def plot_map(hmap, out_dir, truth_xy=None) -> list[Path]:
    """All map figures into ``out_dir``; returns the paths written.

    The figures are drawn into a temporary folder beside ``out_dir`` and moved in only when
    all of them are done, so a failure leaves nothing half-written (other files already in
    ``out_dir`` are kept)."""
    import shutil
    import tempfile

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise HierlocError(f"{out}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        drawn = [plot_membership(hmap, tmp / "membership.png"),
                 plot_hierarchy(hmap, tmp / "hierarchy.png")]
        if truth_xy is not None:
            drawn.append(plot_aspects_on_path(hmap, np.asarray(truth_xy)[:, :2],
                                              tmp / "aspects_on_path.png"))
        out.mkdir(exist_ok=True)
        paths = []
        for p in drawn:
            Path(p).replace(out / Path(p).name)
            paths.append(out / Path(p).name)
        return paths
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
