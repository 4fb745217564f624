"""Layout quality and the Fig. 9 timing of the topological layouts (Štivec et al. Sect. 2.3).

Quality (:func:`layout_quality`, :func:`run_layout_quality`): how much a map's layouts look
like the path.  Every layout is fitted to the true positions by the best similarity
(rotation or reflection, uniform scale, translation) and its residual divided by the true
points' spread (:func:`relative_residual`: 0 the same shape, about 1 no resemblance); the
top level against the centroids of the aspects' members, every bottom level against its
members; per aspect also the connected pieces, whether its annealing converged and how
right its merges are against the true revisits.  Ground truth is read here and nowhere in
the build.

Timing (:func:`run_layout`, Fig. 9): the stages of map building of
:func:`hierloc.build.build_map` on one dataset split, each timed: visual compass (Appendix
A), multiple eigenspaces and transitional fields (Sect. 2.1-2.2), the global eigenspace
(the appearance of the loop-closure candidates), then the force-model layout both ways:

* hierarchical: the top-level layout of aspects, loop candidates, then one bottom-level
  layout per aspect, mapped over the evaluation executor (the divide-and-conquer of Sect.
  2.3: "the distribution of the computational load to a number of smaller subtasks");
* flat: one layout of all frames with the same force model and the same loop closures
  (every aspect's cross-pass candidates, in frame indices).

Both layouts stop by one rule, the build's annealing (stable when the largest step stays
below ``tol`` for ``patience`` iterations, else at ``max_iter`` per merging round), and the
flat one also at a wall-clock cap (``time_limit``, default 100 x the hierarchical layout
time within [10, 300] s: the paper's flat layout "did not converge to a stable solution in
time proportional to 100 times the time needed for a hierarchical solution"; a given
``time_limit`` caps every hierarchical layout too).  The report gives the ratio of the flat layout's
time to the hierarchical one's on the wall clock (the bottom levels in parallel) and on one
core (their sum), each a lower bound when the flat layout was stopped before it was stable.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.evaluate.common import jsonable
from hierloc.evaluate.executor import Executor, LocalExecutor

__all__ = ["LayoutParams", "run_layout", "plot_layout_timing", "write_layout_figure",
           "TRUE_REVISIT_M", "CROSS_PASS_M", "relative_residual", "training_truth",
           "align_onto", "count_pieces", "pass_labels", "layout_quality", "run_layout_quality",
           "plot_layouts", "quality_sections", "write_quality_figures"]


@dataclass(frozen=True)
class LayoutParams:
    """time_limit : wall-clock cap of every layout of the timing, seconds (None: no cap on
    the hierarchical layouts, 100 x their time within [10, 300] on the flat one).
    seed : seed of every stage (default 0).
    split : dataset split laid out (``train``)."""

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
    from hierloc.aspects import build_aspects
    from hierloc.build import BuildParams, _align, motion_headings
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
    n = len(ds)
    say(f"layout timing: {n} frames of {ds.name}; compass ...")
    t0 = time.perf_counter()
    comp = _align(ds.images, bp.compass, r_compass, ds.odometry)
    t_compass = time.perf_counter() - t0
    say("aspects ...")
    t0 = time.perf_counter()
    asp = build_aspects(comp.aligned, bp.aspects, r_aspects)
    t_aspects = time.perf_counter() - t0
    if asp.n_aspects == 0:
        raise HierlocError("no visual aspect emerged from the images")
    t0 = time.perf_counter()
    X = comp.aligned.reshape(n, -1)
    dim = int(min(max(1, int(asp.dims.sum()), bp.min_global_dim), n - 1))
    appearance = np.asarray(fit_eigenspace(X, dim=dim).coeffs, np.float64).T
    t_app = time.perf_counter() - t0
    motion = motion_headings(comp.headings, ds.odometry)
    aof = asp.aspect_of_frame
    r_hier, r_flat = r_layout.spawn(2)
    force = bp.force
    if params.time_limit is not None:
        force = replace(force, anneal=replace(force.anneal, time_limit=float(params.time_limit)))
    say(f"hierarchical layout of {asp.n_aspects} aspects on {ex.describe()} ...")
    t0 = time.perf_counter()
    hl = hierarchical_layout(aof, motion, appearance, force, r_hier, executor=ex,
                             loop=bp.loop, max_gap=bp.max_gap)
    t_hier = time.perf_counter() - t0
    limit = params.time_limit
    if limit is None:
        limit = float(np.clip(100.0 * t_hier, 10.0, 300.0))
    say(f"flat layout of {n} frames (time limit {limit:.0f} s) ...")
    t0 = time.perf_counter()
    fl = flat_layout(motion, appearance, force, r_flat, time_limit=limit, loop=bp.loop,
                     aspect_of_frame=aof, max_gap=bp.max_gap)
    t_flat = time.perf_counter() - t0
    bottoms = {int(a): float(b.seconds) for a, b in hl.bottom.items()}
    t_top = float(hl.timings["top"])
    t_loops = float(hl.timings["loop_candidates"])
    t_cpu = t_top + t_loops + float(sum(bottoms.values()))
    pre = t_compass + t_aspects + t_app
    hier_conv = int(sum(b.converged for b in hl.bottom.values())) + int(hl.top.converged)
    stages = [
        {"layout": "hierarchical", "stage": "compass", "start": 0.0, "seconds": t_compass},
        {"layout": "hierarchical", "stage": "aspects", "start": t_compass,
         "seconds": t_aspects},
        {"layout": "hierarchical", "stage": "global appearance",
         "start": t_compass + t_aspects, "seconds": t_app},
        {"layout": "hierarchical", "stage": "top-level layout", "start": pre,
         "seconds": t_top},
        {"layout": "hierarchical", "stage": "loop candidates", "start": pre + t_top,
         "seconds": t_loops},
        {"layout": "hierarchical", "stage": "bottom-level layouts (wall)",
         "start": pre + t_top + t_loops, "seconds": float(hl.timings["bottom_wall"]),
         "note": f"{len(bottoms)} aspects on {ex.describe()}, sum "
                 f"{sum(bottoms.values()):.2f} s; {hier_conv} of {len(bottoms) + 1} layouts "
                 "stable"},
        {"layout": "flat", "stage": "compass", "start": 0.0, "seconds": t_compass,
         "note": "shared with the hierarchical build"},
        {"layout": "flat", "stage": "aspects", "start": t_compass, "seconds": t_aspects,
         "note": "shared: the loop candidates are the aspects' cross-pass pairs"},
        {"layout": "flat", "stage": "global appearance", "start": t_compass + t_aspects,
         "seconds": t_app, "note": "shared"},
        {"layout": "flat", "stage": "flat layout", "start": pre, "seconds": t_flat,
         "note": (f"capped at {limit:.0f} s, not stable" if fl.capped else fl.stopped)
                 + f" after {fl.n_iter} iterations"},
    ]
    an = force.anneal
    summary = {
        "hierarchical_layout_seconds": t_hier,
        "hierarchical_cpu_seconds": t_cpu,
        "hierarchical_total_seconds": pre + t_hier,
        "bottom_seconds": bottoms,
        "bottom_converged": int(sum(b.converged for b in hl.bottom.values())),
        "top_converged": bool(hl.top.converged),
        "hierarchical_iterations_max": int(max([hl.top.n_iter] + [
            b.n_iter for b in hl.bottom.values()])),
        "flat_layout_seconds": t_flat, "flat_total_seconds": pre + t_flat,
        "flat_capped": bool(fl.capped), "flat_stopped": fl.stopped,
        "flat_converged": bool(fl.converged),
        "flat_iterations": int(fl.n_iter), "time_limit": float(limit),
        "stopping_rule": {"tol": float(an.tol), "patience": int(an.patience),
                          "max_iter": int(an.max_iter), "merge_rounds": int(
                              force.merge.rounds), "time_limit": float(limit)},
        "ratio": t_flat / max(t_hier, 1e-9), "ratio_cpu": t_flat / max(t_cpu, 1e-9),
        "ratio_is_lower_bound": not bool(fl.converged),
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
    unstable = not rep["summary"].get("flat_converged", not rep["summary"]["flat_capped"])
    for st in rep["stages"]:
        y = y_hier if st["layout"] == "hierarchical" else y_flat
        capped = st["stage"] == "flat layout" and unstable
        ax.barh(y, st["seconds"], left=st["start"], height=0.8,
                color=colours.get(st["stage"], "0.5"), edgecolor="k", lw=0.5,
                hatch="//" if capped else None,
                label=st["stage"] if st["layout"] == "hierarchical" or st["stage"] ==
                "flat layout" else None)
        if capped:
            end = st["start"] + st["seconds"]
            why = "capped" if rep["summary"]["flat_capped"] else "max_iter"
            ax.annotate(f"{why}: not stable", (end, y), xytext=(end * 0.75, y + 0.55),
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
                 f"{'>= ' if unstable else ''}{s['flat_layout_seconds']:.1f} s flat",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    ax.set_ylim(-0.7, y_hier + 0.9 + 0.12 * (lanes + 1))
    return fig


def write_layout_figure(rep: dict, out_dir) -> Path:
    """Fig. 9 (:func:`plot_layout_timing`) into ``out_dir``; records it in ``rep``."""
    from hierloc.plots import save_figure

    path = save_figure(plot_layout_timing(rep), Path(out_dir) / "fig9_layout_timing.png")
    rep["figures"] = {path.name: path.name}
    return path


# ---------------------------------------------------------------------------- layout quality

TRUE_REVISIT_M = 0.5      # a merged pair is correct when its frames are this close (truth)
CROSS_PASS_M = 0.25       # cross-pass frame pairs this close should be tied by a merge


def relative_residual(layout, truth) -> float:
    """Similarity-aligned relative residual of a layout against the true positions.

    With ``A`` the layout and ``B`` the truth ((n, 2) each, row k the same node), the best
    similarity ``B ~ s Q A + t`` (rotation or reflection ``Q``, uniform scale ``s``,
    translation ``t``; Umeyama 1991 with the reflection allowed, since a layout has no
    handedness of its own) leaves the residual ``r``; the figure is
    ``sqrt(mean |r|^2) / sqrt(mean |B - mean(B)|^2)``, in closed form
    ``sqrt(1 - (sigma_1 + sigma_2)^2 / (var_A var_B))`` with ``sigma`` the singular values
    of the cross-covariance.  0: the layout has the shape of the path; about 1: no
    resemblance (a layout collapsed to one point gives exactly 1).  Needs n >= 3 and a
    truth that is not one point.
    """
    A = np.asarray(layout, dtype=np.float64)
    B = np.asarray(truth, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 2 or B.shape != A.shape:
        raise HierlocError(f"layout and truth must be two (n, 2) arrays of one shape, got "
                           f"{A.shape} and {B.shape}")
    if A.shape[0] < 3:
        raise HierlocError(f"a relative residual needs at least 3 nodes, got {A.shape[0]}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise HierlocError("layout and truth must be finite (found NaN or inf)")
    a = A - A.mean(axis=0)
    b = B - B.mean(axis=0)
    var_a = float(np.mean(np.einsum("ij,ij->i", a, a)))
    var_b = float(np.mean(np.einsum("ij,ij->i", b, b)))
    if var_b <= 1e-24:
        raise HierlocError("the true positions are all at one place; a relative residual is "
                           "not defined")
    if var_a <= 1e-24 * max(1.0, var_b):
        return 1.0
    sv = np.linalg.svd(b.T @ a / A.shape[0], compute_uv=False)
    explained = float(np.sum(sv)) ** 2 / (var_a * var_b)
    return float(np.sqrt(max(0.0, 1.0 - explained)))


def align_onto(layout, truth) -> np.ndarray:
    """The layout mapped onto ``truth`` by the similarity of :func:`relative_residual`
    (reflection allowed), (n, 2); for figures."""
    A = np.asarray(layout, dtype=np.float64)
    B = np.asarray(truth, dtype=np.float64)
    mu_a, mu_b = A.mean(axis=0), B.mean(axis=0)
    a, b = A - mu_a, B - mu_b
    var_a = float(np.mean(np.einsum("ij,ij->i", a, a)))
    if var_a <= 1e-24:
        return np.broadcast_to(mu_b, A.shape).copy()
    U, S, Vt = np.linalg.svd(b.T @ a / A.shape[0])
    Q = U @ Vt
    return float(np.sum(S)) / var_a * a @ Q.T + mu_b


def count_pieces(n: int, *links) -> int:
    """Connected pieces of a graph of ``n`` nodes joined by the (k, 2) node pairs ``links``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n <= 0:
        return 0
    pr = [np.asarray(x, dtype=np.int64).reshape(-1, 2) for x in links]
    pr = np.concatenate(pr) if pr else np.zeros((0, 2), np.int64)
    adj = coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(n, n))
    return int(connected_components(adj, directed=False)[0])


def pass_labels(members, max_gap: int) -> np.ndarray:
    """Pass of every member frame of an aspect: a new pass starts after a gap of more than
    ``max_gap`` frames (the bottom level joins consecutive members at most that far apart)."""
    m = np.asarray(members, dtype=np.int64).reshape(-1)
    if m.size == 0:
        return np.zeros(0, np.int64)
    return np.concatenate([[0], np.cumsum(np.diff(m) > max_gap)]).astype(np.int64)


def _merge_recall(truth, passes, groups, near_m, tie_m):
    """(true cross-pass pairs, recalled ones) of one aspect (see :func:`layout_quality`)."""
    d = np.sqrt(((truth[:, None, :] - truth[None, :, :]) ** 2).sum(-1))
    cross = passes[:, None] != passes[None, :]
    i, j = np.nonzero(np.triu(cross & (d <= near_m), 1))
    if i.size == 0:
        return 0, 0
    # tie[u, v]: u's merge group holds a frame of v's pass within tie_m of v
    same_group = groups[:, None] == groups[None, :]
    tie = np.zeros(d.shape, dtype=bool)
    for p in np.unique(passes):
        in_p = passes == p
        # tie[u, v] for v in pass p: some w of p with group(w) == group(u), |x_w - x_v| <= tie_m
        near = (d[np.ix_(in_p, in_p)] <= tie_m).astype(np.float64)
        tie[:, in_p] = (same_group[:, in_p].astype(np.float64) @ near) > 0
    hit = tie[i, j] | tie[j, i]
    return int(i.size), int(hit.sum())


def layout_quality(hmap, truth_xy, max_gap: int | None = None) -> dict:
    """Quality of a map's layouts against the true positions of its training frames.

    truth_xy: (n, 2) true positions, row k the frame ``hmap.frames[k]``.  For the top level
    the layout of the aspects is compared with the centroids of their members' true
    positions, for the bottom level every aspect's layout with its members' true positions,
    each by :func:`relative_residual`.  Per aspect also the connected pieces of its bottom
    graph (edges, loop-closing springs: :func:`hierloc.topology.bottom_springs`, and merged
    pairs), whether its annealing converged (when
    the map records it), the residual of its largest piece alone, the smallest true
    distance between frames of different pieces (above ``TRUE_REVISIT_M``: the aspect holds
    separate places that no loop closure could join, counted as ``aspects_split_places``),
    and its merges: a merged pair is correct when its frames are at
    most ``TRUE_REVISIT_M`` apart; a cross-pass pair (two members of different passes, at
    most ``CROSS_PASS_M`` apart) is recalled when the merge group of one of its frames holds
    a frame of the other's pass within ``TRUE_REVISIT_M`` of the other frame (the passes are
    tied at that place).  ``max_gap``: the largest frame gap inside one pass (default the
    map's ``max_gap``, else 3).
    """
    from scipy.sparse.csgraph import connected_components as _cc

    from hierloc.topology import bottom_springs

    truth = np.asarray(truth_xy, dtype=np.float64)
    n = int(np.asarray(hmap.frames).size)
    if truth.shape != (n, 2):
        raise HierlocError(f"truth must be ({n}, 2), one position per training frame, got "
                           f"{truth.shape}")
    if not np.all(np.isfinite(truth)):
        raise HierlocError("the ground truth has positions that are not finite")
    if max_gap is None:
        max_gap = int((hmap.params or {}).get("max_gap", 3)) if isinstance(
            hmap.params, dict) else 3
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    info = hmap.info if isinstance(hmap.info, dict) else {}
    conv = info.get("layout_converged") or {}
    bottom_conv = conv.get("bottom") if isinstance(conv, dict) else None
    aspects = []
    tot_merged = tot_correct = tot_pairs = tot_hit = 0
    centroids = np.full((hmap.n_aspects, 2), np.nan)
    for k, (asp, bl) in enumerate(zip(hmap.aspects, hmap.bottom, strict=True)):
        idx = np.array([pos_of[int(f)] for f in asp.members], dtype=np.int64)
        t = truth[idx]
        if idx.size:
            centroids[k] = t.mean(axis=0)
        lay = np.asarray(bl.positions, dtype=np.float64)
        res = None
        if idx.size >= 3 and np.ptp(t, axis=0).max() > 1e-9:
            res = relative_residual(lay, t)
        merged = np.asarray(bl.merged, dtype=np.int64).reshape(-1, 2)
        dm = np.linalg.norm(t[merged[:, 0]] - t[merged[:, 1]], axis=1) if len(merged) else \
            np.zeros(0)
        loops = np.asarray(bottom_springs(hmap, k)[0], dtype=np.int64).reshape(-1, 2)
        dl = np.linalg.norm(t[loops[:, 0]] - t[loops[:, 1]], axis=1) if len(loops) else \
            np.zeros(0)
        passes = pass_labels(asp.members, max_gap)
        groups = _cc(_pairs_matrix(idx.size, merged), directed=False)[1]
        n_pc, piece = _cc(_pairs_matrix(idx.size, np.concatenate(
            [np.asarray(x, np.int64).reshape(-1, 2) for x in (bl.edges, loops, merged)])),
            directed=False)
        main = piece == np.argmax(np.bincount(piece)) if idx.size else np.zeros(0, bool)
        main_res = None
        if main.sum() >= 3 and np.ptp(t[main], axis=0).max() > 1e-9:
            main_res = relative_residual(lay[main], t[main])
        apart = None
        if n_pc > 1:
            dd = np.sqrt(((t[:, None, :] - t[None, :, :]) ** 2).sum(-1))
            apart = float(dd[piece[:, None] != piece[None, :]].min())
        n_pairs, n_hit = _merge_recall(t, passes, groups, CROSS_PASS_M, TRUE_REVISIT_M)
        tot_merged += len(merged)
        tot_correct += int((dm <= TRUE_REVISIT_M).sum())
        tot_pairs += n_pairs
        tot_hit += n_hit
        c = None
        if isinstance(bottom_conv, list) and k < len(bottom_conv):
            c = bool(bottom_conv[k])
        aspects.append({
            "aspect": int(asp.id), "members": int(idx.size), "passes": int(passes.max() + 1)
            if passes.size else 0, "residual": res,
            "pieces": int(n_pc), "main_piece_members": int(main.sum()),
            "main_piece_residual": main_res, "pieces_apart_m": apart,
            "converged": c, "loop_pairs": int(len(loops)),
            "loop_pairs_correct": int((dl <= TRUE_REVISIT_M).sum()),
            "merged": int(len(merged)), "merged_correct": int((dm <= TRUE_REVISIT_M).sum()),
            "cross_pass_pairs": n_pairs, "cross_pass_recalled": n_hit})
    have = ~np.isnan(centroids[:, 0])
    top_res = None
    if have.sum() >= 3 and np.ptp(centroids[have], axis=0).max() > 1e-9:
        top_res = relative_residual(np.asarray(hmap.top_positions)[have], centroids[have])
    scored = [a for a in aspects if a["residual"] is not None]
    r = np.array([a["residual"] for a in scored])
    w = np.array([a["members"] for a in scored], dtype=np.float64)
    mains = [a for a in aspects if a["main_piece_residual"] is not None]
    rm = np.array([a["main_piece_residual"] for a in mains])
    wm = np.array([a["main_piece_members"] for a in mains], dtype=np.float64)
    split = [a for a in aspects if a["pieces"] > 1]
    known = [a["converged"] for a in aspects if a["converged"] is not None]
    top_c = conv.get("top") if isinstance(conv, dict) else info.get("top_converged")
    if top_c is None:
        top_c = info.get("top_converged")
    n_layouts = len(aspects) + 1
    n_conv = None
    if len(known) == len(aspects) and top_c is not None:
        n_conv = int(sum(known)) + int(bool(top_c))
    elif info.get("bottom_converged") is not None and top_c is not None:
        n_conv = int(info["bottom_converged"]) + int(bool(top_c))
    summary = {
        "top_residual": top_res,
        "bottom_residual_median": float(np.median(r)) if r.size else None,
        "bottom_residual_weighted": float(np.average(r, weights=w)) if r.size else None,
        "aspects": len(aspects),
        "aspects_scored": len(scored),
        "main_piece_residual_median": float(np.median(rm)) if rm.size else None,
        "main_piece_residual_weighted": float(np.average(rm, weights=wm)) if rm.size else None,
        "aspects_one_piece": int(sum(a["pieces"] == 1 for a in aspects)),
        "aspects_split_places": int(sum(a["pieces_apart_m"] > TRUE_REVISIT_M
                                        for a in split)),
        "one_piece_rate": (float(np.mean([a["pieces"] == 1 for a in aspects]))
                           if aspects else None),
        "layouts": n_layouts,
        "layouts_converged": n_conv,
        "converged_rate": None if n_conv is None else n_conv / n_layouts,
        "top_converged": None if top_c is None else bool(top_c),
        "merged": tot_merged, "merged_correct": tot_correct,
        "merge_precision": tot_correct / tot_merged if tot_merged else None,
        "cross_pass_pairs": tot_pairs, "cross_pass_recalled": tot_hit,
        "merge_recall": tot_hit / tot_pairs if tot_pairs else None,
        "true_revisit_m": TRUE_REVISIT_M, "cross_pass_m": CROSS_PASS_M, "max_gap": max_gap,
    }
    return {"summary": summary, "aspects": aspects}


def _pairs_matrix(n, pairs):
    from scipy.sparse import coo_matrix

    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(max(n, 1), max(n, 1)))


def plot_layouts(hmap, truth_xy, quality: dict, max_panels: int = 48):
    """Every layout drawn over its ground truth: the top level (aspect nodes aligned onto the
    centroids of their members' true positions) and each aspect's bottom level (aligned onto
    its members' true positions by the similarity of :func:`relative_residual`).  Truth grey,
    layout coloured by pass with its edges, merged pairs red, loop-closing springs green."""
    from hierloc.plots import plt
    from hierloc.topology import bottom_springs

    truth = np.asarray(truth_xy, dtype=np.float64)
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    per = {a["aspect"]: a for a in quality["aspects"]}
    shown = [k for k, asp in enumerate(hmap.aspects) if asp.members.size >= 3][:max_panels]
    panels = 1 + len(shown)
    ncol = int(min(8, np.ceil(np.sqrt(panels))))
    nrow = int(np.ceil(panels / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.6 * ncol, 2.6 * nrow), squeeze=False)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_aspect("equal", adjustable="datalim")
    ax = axes[0, 0]
    cen = np.array([truth[[pos_of[int(f)] for f in a.members]].mean(axis=0)
                    if a.members.size else [np.nan, np.nan] for a in hmap.aspects])
    have = ~np.isnan(cen[:, 0])
    top = np.asarray(hmap.top_positions, dtype=np.float64)
    s = quality["summary"]
    if have.sum() >= 2:
        al = np.full_like(top, np.nan)
        al[have] = align_onto(top[have], cen[have])
        ax.plot(*truth.T, "-", color="0.85", lw=0.6)
        ax.scatter(*cen[have].T, s=14, color="0.5", zorder=2)
        for a, b in np.asarray(hmap.top_edges, dtype=np.int64).reshape(-1, 2):
            ax.plot(*al[[a, b]].T, "-", color="tab:blue", lw=0.8, zorder=3)
        ax.scatter(*al[have].T, s=10, color="tab:blue", zorder=4)
    r = s.get("top_residual")
    ax.set_title(f"top level: residual {'n/a' if r is None else f'{r:.2f}'}", fontsize=7)
    cmap = plt.get_cmap("tab10")
    for p, k in enumerate(shown, start=1):
        ax = axes[p // ncol, p % ncol]
        asp, bl = hmap.aspects[k], hmap.bottom[k]
        idx = np.array([pos_of[int(f)] for f in asp.members])
        t = truth[idx]
        lay = np.asarray(bl.positions, dtype=np.float64)
        al = align_onto(lay, t)
        passes = pass_labels(asp.members, s.get("max_gap", 3))
        ax.scatter(*t.T, s=5, color="0.7", zorder=1)
        for u, v in np.asarray(bottom_springs(hmap, k)[0], dtype=np.int64).reshape(-1, 2):
            ax.plot(*al[[u, v]].T, "-", color="tab:green", lw=0.4, alpha=0.6, zorder=2)
        for u, v in np.asarray(bl.edges, dtype=np.int64).reshape(-1, 2):
            ax.plot(*al[[u, v]].T, "-", color=cmap(int(passes[u]) % 10), lw=0.8, zorder=3)
        ax.scatter(*al.T, s=3, c=[cmap(int(q) % 10) for q in passes], zorder=4)
        for u, v in np.asarray(bl.merged, dtype=np.int64).reshape(-1, 2):
            ax.plot(*al[[u, v]].T, "-", color="red", lw=1.2, zorder=5)
        q = per.get(int(asp.id), {})
        res = q.get("residual")
        conv = q.get("converged")
        ax.set_title(f"aspect {asp.id}: {'n/a' if res is None else f'{res:.2f}'}, "
                     f"{q.get('pieces', '?')} pc" + ("" if conv is None else
                                                   ("" if conv else ", not conv.")),
                     fontsize=7)
    for p in range(panels, nrow * ncol):
        axes[p // ncol, p % ncol].axis("off")
    more = (f" (first {len(shown)} aspects)" if len(shown) < sum(
        a.members.size >= 3 for a in hmap.aspects) else "")
    fig.suptitle("Layouts (colour, aligned by a similarity) over the ground truth (grey)"
                 f"{more}; merged pairs red, loop-closing springs green", fontsize=9)
    fig.tight_layout()
    return fig


def training_truth(hmap, dataset) -> np.ndarray:
    """(n, 2) true positions of the map's training frames from ``dataset`` (a Dataset), row
    k the frame ``hmap.frames[k]``; one :class:`HierlocError` when the dataset has no ground
    truth, lacks a frame of the map or has non-finite positions."""
    if dataset.poses is None:
        raise HierlocError(f"{dataset.root}: layout quality needs ground truth (x, y columns "
                           "in frames.csv); this dataset has none")
    where = {int(r): k for k, r in enumerate(dataset.index)}
    missing = [int(f) for f in hmap.frames if int(f) not in where]
    if missing:
        raise HierlocError(f"{dataset.root}: has no frame {missing[0]} of the model; is it the "
                           "dataset the model was built from?")
    xy = np.asarray(dataset.poses, dtype=np.float64)[[where[int(f)] for f in hmap.frames], :2]
    if not np.all(np.isfinite(xy)):
        raise HierlocError(f"{dataset.root}: the ground truth of some training frames is not "
                           "finite")
    return xy


def run_layout_quality(model, dataset, max_gap: int | None = None):
    """Layout quality of the model file ``model`` against the ground truth of the dataset
    folder ``dataset`` it was built from.  Returns (report document, the map, the (n, 2)
    true positions of its training frames)."""
    from hierloc.data import read_dataset
    from hierloc.hmap import HierarchicalMap

    hmap = model if not isinstance(model, (str, Path)) else HierarchicalMap.load(model)
    ds = read_dataset(dataset, load_images=False)
    truth = training_truth(hmap, ds)
    q = layout_quality(hmap, truth, max_gap)
    rep = {"kind": "layout-quality",
           "reproduces": "Štivec et al. Sect. 2.3, Fig. 10-14: layouts that resemble the path",
           "model": str(model) if isinstance(model, (str, Path)) else None,
           "dataset": str(dataset), "n_frames": int(np.asarray(hmap.frames).size),
           "n_aspects": int(hmap.n_aspects),
           "layout": (hmap.info or {}).get("layout", "hierarchical"),
           "definitions": {
               "residual": "similarity-aligned relative residual: RMS of truth - (s Q layout + "
                           "t) over the RMS spread of the truth, best s, Q (rotation or "
                           "reflection), t; 0 the same shape, about 1 none",
               "top_level": "aspect nodes against the centroids of their members' true "
                            "positions",
               "pieces": "connected components of a bottom graph over its edges, "
                         "loop-closing springs and merged pairs",
               "merge_precision": f"merged pairs at most {TRUE_REVISIT_M} m apart",
               "merge_recall": f"cross-pass member pairs at most {CROSS_PASS_M} m apart whose "
                               "passes a merge ties there (the merge group of one frame holds "
                               f"a frame of the other's pass within {TRUE_REVISIT_M} m of the "
                               "other)"},
           **q}
    return jsonable(rep), hmap, truth


def write_quality_figures(rep: dict, out_dir, hmap, truth) -> list[Path]:
    """``layouts.png`` (:func:`plot_layouts`) and, when the report holds a timing, Fig. 9."""
    from hierloc.plots import save_figure

    paths = [save_figure(plot_layouts(hmap, truth, rep), Path(out_dir) / "layouts.png")]
    rep["figures"] = {p.name: p.name for p in paths}
    if rep.get("timing"):
        t = write_layout_figure(rep["timing"], out_dir)
        rep["figures"][t.name] = t.name
        paths.append(t)
    return paths


def _fmt(v, digits=3):
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def quality_sections(rep: dict) -> list:
    """The report.md / report.html sections of a quality report (and its timing)."""
    from hierloc.evaluate.report import Section

    s = rep["summary"]

    def rate(a, b):
        return f"{a} of {b}" if a is not None else "n/a"

    txt = [f"{rep['n_frames']} training frames, {rep['n_aspects']} aspects "
           f"({rep.get('layout', 'hierarchical')} layout). {rep['definitions']['residual']}.",
           f"Top level: residual {_fmt(s['top_residual'])}. Bottom level: residual "
           f"{_fmt(s['bottom_residual_median'])} for the median aspect, "
           f"{_fmt(s['bottom_residual_weighted'])} weighted by members (largest piece alone: "
           f"{_fmt(s['main_piece_residual_median'])} median, "
           f"{_fmt(s['main_piece_residual_weighted'])} weighted).",
           f"Aspects in one piece: {rate(s['aspects_one_piece'], s['aspects'])}; of the others "
           f"{s['aspects_split_places']} hold places more than {TRUE_REVISIT_M} m apart that "
           f"no loop closure could join. Layouts converged: "
           f"{rate(s['layouts_converged'], s['layouts'])}.",
           f"Merges: {s['merged']}, precision {_fmt(s['merge_precision'])} "
           f"({rep['definitions']['merge_precision']}); recall {_fmt(s['merge_recall'])} of "
           f"{s['cross_pass_pairs']} cross-pass pairs within {CROSS_PASS_M} m."]
    head = ["aspect", "members", "passes", "residual", "largest piece", "pieces", "converged",
            "loop pairs (correct)", "merged (correct)", "cross-pass pairs (tied)"]
    rows = [[a["aspect"], a["members"], a["passes"], _fmt(a["residual"]),
             _fmt(a["main_piece_residual"]), a["pieces"], _fmt(a["converged"]),
             f"{a['loop_pairs']} ({a['loop_pairs_correct']})",
             f"{a['merged']} ({a['merged_correct']})",
             f"{a['cross_pass_pairs']} ({a['cross_pass_recalled']})"] for a in rep["aspects"]]
    out = [Section("Layout quality (Štivec et al. Sect. 2.3)", txt, (head, rows),
                   [("layouts.png", "Every layout aligned onto its ground truth (grey)")])]
    if rep.get("timing"):
        out += timing_sections(rep["timing"])
    return out


def timing_sections(rep: dict) -> list:
    """The report sections of the Fig. 9 timing (:func:`run_layout`)."""
    from hierloc.evaluate.report import Section

    head = ["layout", "stage", "seconds", "note"]
    rows = [[st["layout"], st["stage"], _fmt(st["seconds"], 2), st.get("note", "")]
            for st in rep["stages"]]
    s = rep["summary"]
    low = ">= " if s.get("ratio_is_lower_bound", s["flat_capped"]) else ""
    how = (f"capped at the time limit of {s['time_limit']:.0f} s, not stable"
           if s["flat_capped"] else s["flat_stopped"])
    rule = s.get("stopping_rule", {})
    txt = [f"{rep['n_frames']} frames, {rep['n_aspects']} aspects. Hierarchical layout "
           f"{s['hierarchical_layout_seconds']:.2f} s on the wall clock "
           f"({s.get('hierarchical_cpu_seconds', float('nan')):.2f} s summed over its "
           f"layouts); flat layout {s['flat_layout_seconds']:.2f} s ({how}, "
           f"{s['flat_iterations']} iterations).",
           f"Ratio flat / hierarchical: {low}{s['ratio']:.1f} on the wall clock, "
           f"{low}{s.get('ratio_cpu', float('nan')):.1f} on one core.",
           "One stopping rule for both: stable when the largest step stays below "
           f"{rule.get('tol', 'tol')} mean edge lengths for {rule.get('patience', '?')} "
           f"iterations, else at {rule.get('max_iter', '?')} iterations per merge round; "
           f"the flat layout also at a wall-clock cap of {s['time_limit']:.0f} s."]
    return [Section("Hierarchical against flat layout (Štivec et al. Fig. 9)", txt,
                    (head, rows), [("fig9_layout_timing.png", "Stages of map building on a "
                                                             "time axis (after Štivec et al., "
                                                             "Fig. 9)")])]
