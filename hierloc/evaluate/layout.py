"""Hierarchical against flat topological layout: the stages on a time axis (Štivec et al. Sec. 2.3,
Fig. 9).

Runs the stages of map building of :func:`hierloc.build.build_map` on one dataset split and
times each: visual compass (Appendix A), multiple eigenspaces and transitional fields (Sec.
2.1-2.2), then the force-model layout both ways:

* hierarchical: the top-level layout of aspects, loop candidates, then one bottom-level layout
  per aspect, mapped over the evaluation executor (the divide-and-conquer of Sec. 2.3: "the
  distribution of the computational load to a number of smaller subtasks");
* flat: one layout of all frames with the same force model (its appearance for loop
  candidates from a 10-dimensional global eigenspace, as the build's ``--flat``), run until it
  is stable or hits the time limit, and then reported as capped (the paper: the flat layout
  "did not converge to a stable solution in time proportional to 100 times the time needed for
  a hierarchical solution").

Default time limit: 100 x the hierarchical layout time, kept within [10, 300] s.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.evaluate.common import jsonable
from hierloc.evaluate.executor import Executor, LocalExecutor

__all__ = ["LayoutParams", "run_layout", "plot_layout_timing", "write_layout_figure"]


@dataclass(frozen=True)
class LayoutParams:
    """time_limit : cap of the flat layout, seconds (None: 100 x hierarchical, in [10, 300]).
    seed : seed of every stage (default 0).  split : dataset split laid out (``train``)."""

    time_limit: float | None = None
    seed: int = 0
    split: str = "train"

    def __post_init__(self):
        if self.time_limit is not None and not (np.isfinite(self.time_limit)
                                                and self.time_limit > 0):
            raise HierlocError(f"--time-limit: expected seconds > 0, got {self.time_limit!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise HierlocError(f"--seed: expected a non-negative integer, got {self.seed!r}")
        if self.split not in ("train", "test"):
            raise HierlocError(f"--split: expected train or test, got {self.split!r}")


def run_layout(dataset, params: LayoutParams | None = None, executor: Executor | None = None,
               progress=None) -> dict:
    """Time the stages (module docstring); returns the report document."""
    from hierloc.build import BuildParams, motion_headings
    from hierloc.compass import align_sequence
    from hierloc.data import read_dataset
    from hierloc.subspace import fit_eigenspace
    from hierloc.topology import flat_layout, hierarchical_layout

    params = LayoutParams() if params is None else params
    say = progress or (lambda s: None)
    ex = executor if executor is not None else LocalExecutor(1)
    bp = BuildParams()
    ds = read_dataset(dataset, split=params.split)
    if len(ds) < 10:
        raise HierlocError(f"{dataset}: {len(ds)} frames are too few to lay out (need >= 10)")
    rng = as_generator(params.seed)
    r_compass, r_aspects, r_layout, _ = rng.spawn(4)
    from hierloc.aspects import build_aspects

    n = len(ds)
    say(f"layout timing: {n} frames of {ds.name}; compass ...")
    t0 = time.perf_counter()
    comp = align_sequence(ds.images, bp.compass, r_compass)
    t_compass = time.perf_counter() - t0
    say("aspects ...")
    t0 = time.perf_counter()
    asp = build_aspects(comp.aligned, bp.aspects, r_aspects)
    t_aspects = time.perf_counter() - t0
    if asp.n_aspects == 0:
        raise HierlocError("no visual aspect emerged from the images")
    motion = motion_headings(comp.headings, ds.odometry)
    aof = asp.aspect_of_frame
    appearance = {a: np.asarray(asp.eigenspaces[a].coeffs).T for a in range(asp.n_aspects)}
    r_hier, r_flat = r_layout.spawn(2)
    say(f"hierarchical layout of {asp.n_aspects} aspects on {ex.describe()} ...")
    t0 = time.perf_counter()
    hl = hierarchical_layout(aof, motion, appearance, bp.force, r_hier, executor=ex,
                             loop=bp.loop, max_gap=bp.max_gap)
    t_hier = time.perf_counter() - t0
    limit = params.time_limit
    if limit is None:
        limit = float(np.clip(100.0 * t_hier, 10.0, 300.0))
    say(f"flat layout of {n} frames (time limit {limit:.0f} s) ...")
    t0 = time.perf_counter()
    X = comp.aligned.reshape(n, -1)
    glob_app = fit_eigenspace(X, dim=min(10, n - 1)).coeffs.T
    t_app = time.perf_counter() - t0
    t0 = time.perf_counter()
    fl = flat_layout(motion, glob_app, replace(bp.force, max_iter=10**9), r_flat,
                     time_limit=limit, loop=bp.loop)
    t_flat = time.perf_counter() - t0
    bottoms = {int(a): float(b.seconds) for a, b in hl.bottom.items()}
    t_top = float(hl.timings["top"])
    t_loops = float(hl.timings["loop_candidates"])
    pre = t_compass + t_aspects
    stages = [
        {"layout": "hierarchical", "stage": "compass", "start": 0.0, "seconds": t_compass},
        {"layout": "hierarchical", "stage": "aspects", "start": t_compass,
         "seconds": t_aspects},
        {"layout": "hierarchical", "stage": "top-level layout", "start": pre,
         "seconds": t_top},
        {"layout": "hierarchical", "stage": "loop candidates", "start": pre + t_top,
         "seconds": t_loops},
        {"layout": "hierarchical", "stage": "bottom-level layouts (wall)",
         "start": pre + t_top + t_loops, "seconds": float(hl.timings["bottom_wall"]),
         "note": f"{len(bottoms)} aspects on {ex.describe()}, sum "
                 f"{sum(bottoms.values()):.2f} s"},
        {"layout": "flat", "stage": "compass", "start": 0.0, "seconds": t_compass,
         "note": "shared with the hierarchical build"},
        {"layout": "flat", "stage": "global appearance", "start": t_compass,
         "seconds": t_app},
        {"layout": "flat", "stage": "flat layout", "start": t_compass + t_app,
         "seconds": t_flat,
         "note": (f"capped at {limit:.0f} s, not stable" if fl.capped else fl.stopped)
                 + f" after {fl.n_iter} iterations"},
    ]
    summary = {
        "hierarchical_layout_seconds": t_hier,
        "hierarchical_total_seconds": pre + t_hier,
        "bottom_seconds": bottoms,
        "bottom_converged": int(sum(b.converged for b in hl.bottom.values())),
        "top_converged": bool(hl.top.converged),
        "flat_layout_seconds": t_flat, "flat_total_seconds": t_compass + t_app + t_flat,
        "flat_capped": bool(fl.capped), "flat_stopped": fl.stopped,
        "flat_iterations": int(fl.n_iter), "time_limit": float(limit),
        "ratio": t_flat / max(t_hier, 1e-9), "ratio_is_lower_bound": bool(fl.capped),
    }
    return jsonable({"kind": "layout", "reproduces": "Štivec et al. Fig. 9",
                     "dataset": str(dataset),
                     "params": asdict(params), "n_frames": n, "n_aspects": int(asp.n_aspects),
                     "executor": ex.describe(), "stages": stages, "summary": summary})


def plot_layout_timing(rep: dict):
    """Fig. 9: the stages of both layouts as bars on one time axis; the bottom-level layouts
    as parallel lanes (their own durations), a capped flat layout hatched with an arrow."""
    import matplotlib.pyplot as plt

    colours = {"compass": "tab:blue", "aspects": "tab:orange", "top-level layout": "tab:green",
               "loop candidates": "tab:olive", "bottom-level layouts (wall)": "tab:red",
               "global appearance": "tab:purple", "flat layout": "tab:gray"}
    bottoms = rep["summary"]["bottom_seconds"]
    lanes = len(bottoms)
    fig, ax = plt.subplots(figsize=(10, 2.2 + 0.12 * lanes))
    y_flat, y_hier = 0.0, 1.5
    for st in rep["stages"]:
        y = y_hier if st["layout"] == "hierarchical" else y_flat
        capped = st["stage"] == "flat layout" and rep["summary"]["flat_capped"]
        ax.barh(y, st["seconds"], left=st["start"], height=0.8,
                color=colours.get(st["stage"], "0.5"), edgecolor="k", lw=0.5,
                hatch="//" if capped else None,
                label=st["stage"] if st["layout"] == "hierarchical" or st["stage"] != "compass"
                else None)
        if capped:
            end = st["start"] + st["seconds"]
            ax.annotate("capped: not stable", (end, y), xytext=(end * 0.75, y + 0.55),
                        arrowprops={"arrowstyle": "->"}, fontsize=8)
    bw = [s for s in rep["stages"] if s["stage"] == "bottom-level layouts (wall)"][0]
    for k, (_a, sec) in enumerate(sorted(bottoms.items(), key=lambda kv: int(kv[0]))):
        ax.barh(y_hier + 0.6 + 0.12 * (k + 1), sec, left=bw["start"], height=0.1,
                color="salmon", edgecolor="none")
    ax.set_yticks([y_flat, y_hier])
    ax.set_yticklabels(["flat", "hierarchical"])
    ax.set_xlabel("time (s)")
    s = rep["summary"]
    ax.set_title(f"Fig. 9: map building stages, {rep['n_frames']} frames, {rep['n_aspects']} "
                 f"aspects: layout {s['hierarchical_layout_seconds']:.1f} s hierarchical vs "
                 f"{'>= ' if s['flat_capped'] else ''}{s['flat_layout_seconds']:.1f} s flat",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    ax.set_ylim(-0.7, y_hier + 0.9 + 0.12 * (lanes + 1))
    return fig


def write_layout_figure(rep: dict, out_dir) -> Path:
    from hierloc.plots import save_figure

    path = save_figure(plot_layout_timing(rep), Path(out_dir) / "fig9_layout_timing.png")
    rep["figures"] = {path.name: path.name}
    return path
