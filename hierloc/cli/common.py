"""Pieces shared by the ``hierloc`` command bodies: model loading and the one-screen summaries.

Used by the command modules of :mod:`hierloc.cli` (``check``, ``build``, ``info``, ``plot``,
``check-loops``, ``build --online``, ``extend``); it imports none of them.
Not a method of the papers: the summaries
report what the map of Štivec et al. (Sect. 2) holds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["learning_line", "load_map", "summarize_dataset", "summarize_map"]


def load_map(path):
    """Load a ``.hmap`` model file (:meth:`hierloc.hmap.HierarchicalMap.load`); imported
    here, so that commands without a model (``check``) do not load the model's modules."""
    from hierloc.hmap import HierarchicalMap

    return HierarchicalMap.load(path)


def summarize_dataset(ds) -> str:
    """A one-screen summary of a dataset (used by ``check`` and the demo)."""
    lines = [f"dataset     {ds.root}  (name: {ds.name}, projection: {ds.projection})"]
    per = "  ".join(f"{k}: {v}" for k, v in ds.splits().items())
    lines.append(f"frames      {len(ds)}  {per}")
    if ds.raw_shape is not None:
        h, w = ds.raw_shape
        lines.append(f"image size  {h}x{w} (HxW) in the files, working panoramas "
                     f"{ds.size[0]}x{ds.size[1]}")
    length = ds.path_length()
    if length is None:
        lines.append("ground truth no")
    elif ds.heading_known:
        lines.append(f"ground truth yes, path length {length:.1f} m")
    else:
        lines.append(f"ground truth: position only (x, y without theta), path length "
                     f"{length:.1f} m; heading figures are not measured")
    lines.append("odometry    " + ("yes" if ds.odometry is not None else "no"))
    kid = ds.kidnapped
    if kid is not None:
        lines.append(f"kidnapped   {int(kid.sum())} teleports marked")
    known = {"image", "t", "x", "y", "theta", "odom_x", "odom_y", "odom_theta", "split",
             "kidnapped"}
    extra = [c for c in ds.header if c not in known]
    if extra:
        lines.append("other cols  " + ", ".join(extra))
    return "\n".join(lines)


def summarize_map(m) -> str:
    """A one-screen summary of a hierarchical map: frames, aspects and their mean eigenspace
    dimension, transitional frames, top-level edges, layout kind and the build's stage times."""
    n = m.frames.size
    trans = int((m.aspect_of_frame < 0).sum())
    dims = [a.dim for a in m.aspects]
    t = m.timings
    stages = ", ".join(f"{k} {t[k]:.1f}s" for k in
                       ("compass", "aspects", "layout", "global eigenspace", "calibration",
                        "total") if k in t)
    return "\n".join([
        f"frames       {n} (dataset {m.info.get('dataset', '?')}, "
        f"split {m.info.get('split', 'train')})",
        f"aspects      {m.n_aspects}, mean eigenspace dimension {np.mean(dims):.2f} "
        f"(total {int(np.sum(dims))})",
        f"transitional {trans} frames ({100.0 * trans / max(n, 1):.1f}%)",
        f"top level    {len(m.top_edges)} edges; merged node pairs {len(m.merged_frames())}",
        f"layout       {m.info.get('layout', 'hierarchical')}",
        f"time         {stages}",
    ])


def learning_line(m, label: str = "learning") -> str:
    """The ``learning`` line of ``hierloc build`` and ``info``: how the model learned its
    training images (Jogan et al. Sect. 3.1) and the share of their pixels replaced;
    ``m`` a map, or the ``info`` dict of one extension (``extend``)."""
    info = m if isinstance(m, dict) else m.info if isinstance(m.info, dict) else {}
    mode = info.get("learning", "plain")
    line = f"{label:<12} {mode}"
    if "learning_replaced" in info:
        line += (f", {100.0 * float(info['learning_replaced']):.1f}% of the training pixels "
                 "replaced by their reconstruction")
        secs = None if isinstance(m, dict) else (m.timings or {}).get("robust learning")
        if secs is not None:
            line += f" ({float(secs):.1f}s)"
    return line
