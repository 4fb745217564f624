"""Checking the map's loop closures with a pose graph (Štivec et al. Sec. 2.3, "Loop closing").

The force model merges bottom-level nodes it believes are the same place, and the multiple
eigenspaces put revisits of a place into one aspect (the top-level loop closing).  Both
decide on appearance alone.  This module turns them into closure candidates for the gtsam
pose graph of :mod:`hierloc.posegraph` (odometry + compass headings), adds injected false
closures on request, and reports a verdict per closure, the comparison of the optimized
trajectory with the force-model layout, and, when the dataset has ground truth (positions
suffice: ``theta`` is never read), how well the check separates true closures (ground-truth
distance <= 0.5 m) from false ones and the place-recognition figures of the map's own
closures (:func:`hierloc.evaluate.placerec.loop_metrics`: precision-recall over their
appearance likeness, its average precision, the recall at 100% precision, and recall@1/5/10
of the true revisits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError, as_generator

__all__ = ["LoopReport", "closure_candidates", "check_map_loops", "layout_agreement",
           "plot_layout_comparison",
           "TRUE_CLOSURE_M"]

TRUE_CLOSURE_M = 0.5


def _passes(members: np.ndarray, max_gap: int) -> np.ndarray:
    """Pass label of every member: a new pass starts after a gap of more than max_gap frames."""
    return np.concatenate([[0], np.cumsum(np.diff(members) > max_gap)])


def closure_candidates(hmap, max_gap: int = 3) -> tuple[np.ndarray, list[str]]:
    """Closure candidates as (k, 2) positions into ``hmap.frames`` and their sources.

    ``force-model``: the node pairs the bottom-level force layouts merged.  ``aspect``: for
    every aspect and every pair of its passes (runs of members without a gap of more than
    ``max_gap`` frames), the pair of frames, one from each pass, that look most alike, kept
    only if they are at most as far apart as the median step between consecutive frames (a
    revisit looks like a neighbour).  Likeness is measured in the global eigenspace (its
    dimension is the sum of the aspects', so it tells places apart far better than one
    aspect's two or three coefficients).  Measured on the office / outdoor / campus runs
    (seed 0), the candidates within 0.5 m of each other were 26 of 27, 19 of 19 and 11 of 15
    when compared in the aspect's eigenspace, and 11 of 11, 18 of 18 and 10 of 10 in the
    global one.
    """
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    pairs, sources = [], []
    seen = set()
    for u, v in hmap.merged_frames():
        key = (min(pos_of[int(u)], pos_of[int(v)]), max(pos_of[int(u)], pos_of[int(v)]))
        if key not in seen and key[0] != key[1]:
            seen.add(key)
            pairs.append(key)
            sources.append("force-model")
    g = np.asarray(hmap.global_coeffs, dtype=np.float64)
    step = float(np.median(np.linalg.norm(np.diff(g, axis=0), axis=1))) if len(g) > 1 else 0.0
    for asp in hmap.aspects:
        mem = np.array([pos_of[int(f)] for f in asp.members])
        if mem.size < 2:
            continue
        lab = _passes(mem, max_gap)
        c = g[mem]
        for p in range(lab.max() + 1):
            for q in range(p + 1, lab.max() + 1):
                ip, iq = np.flatnonzero(lab == p), np.flatnonzero(lab == q)
                d = ((c[ip, None, :] - c[None, iq, :]) ** 2).sum(-1)
                i, j = np.unravel_index(int(np.argmin(d)), d.shape)
                key = (int(mem[ip[i]]), int(mem[iq[j]]))
                if np.sqrt(d[i, j]) <= step and key not in seen:
                    seen.add(key)
                    pairs.append(key)
                    sources.append("aspect")
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), sources


def layout_agreement(hmap, optimized_xy: np.ndarray) -> dict:
    """RMSE between the optimized trajectory and each aspect's bottom-level layout after a
    similarity alignment (metres), and its member-weighted mean."""
    from hierloc.posegraph import align_similarity

    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    per, weights = {}, {}
    for asp, bl in zip(hmap.aspects, hmap.bottom, strict=True):
        if asp.members.size < 3:
            continue
        idx = [pos_of[int(f)] for f in asp.members]
        lay = bl.positions
        if np.ptp(lay, axis=0).max() <= 1e-9:
            continue
        per[int(asp.id)] = float(align_similarity(lay, optimized_xy[idx])[3])
        weights[int(asp.id)] = asp.members.size
    if not per:
        return {"mean_rmse_m": None, "per_aspect_rmse_m": {}}
    w = np.array([weights[a] for a in per])
    return {"mean_rmse_m": float(np.average(list(per.values()), weights=w)),
            "per_aspect_rmse_m": per}


def plot_layout_comparison(hmap, report, path):
    """Figure: the optimized trajectory (blue), each aspect's force-model layout aligned onto
    it by a similarity (orange), ground truth if known (grey, aligned), and the closures
    (green accepted, red rejected)."""
    from hierloc.plots import plt, save_figure
    from hierloc.posegraph import align_similarity

    opt = report.check.poses[:, :2]
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    fig, ax = plt.subplots(figsize=(7, 7))
    if report.truth is not None:
        s, R, t, rmse = align_similarity(report.truth, opt)
        tt = s * report.truth @ R.T + t
        ax.plot(*tt.T, "-", color="0.75", lw=3, label=f"ground truth (RMSE {rmse:.2f} m)")
    for k, (asp, bl) in enumerate(zip(hmap.aspects, hmap.bottom, strict=True)):
        idx = [pos_of[int(f)] for f in asp.members]
        if len(idx) < 3 or np.ptp(bl.positions, axis=0).max() <= 1e-9:
            continue
        s, R, t, _ = align_similarity(bl.positions, opt[idx])
        q = s * bl.positions @ R.T + t
        ax.scatter(*q.T, s=4, color="tab:orange", zorder=3,
                   label="force-model layouts, aligned" if k == 0 else None)
    ax.plot(*opt.T, ".-", color="tab:blue", ms=2, lw=0.7, label="pose graph", zorder=2)
    for c in report.document["closures"]:
        a, b = pos_of[c["a"]], pos_of[c["b"]]
        ax.plot(*opt[[a, b]].T, "-", lw=0.9, zorder=4,
                color="tab:green" if c["accepted"] else "tab:red")
    lay = report.document["summary"]["layout"]["mean_rmse_m"]
    ax.set_title("Pose graph vs force-model layouts"
                 + (f" (mean RMSE {lay:.2f} m)" if lay is not None else "")
                 + "\nclosures: green accepted, red rejected", fontsize=10)
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def _place_recognition(hmap, pairs: np.ndarray, truth_xy: np.ndarray) -> dict:
    """Place-recognition figures of the map's closures (not the injected ones): scored by
    :func:`~hierloc.evaluate.placerec.closure_scores` (appearance likeness in the global
    eigenspace), correct within ``TRUE_CLOSURE_M``."""
    from hierloc.evaluate.placerec import closure_scores, loop_metrics

    out = loop_metrics(pairs, closure_scores(hmap, pairs), truth_xy, TRUE_CLOSURE_M)
    out["score"] = "minus the distance of the two frames' global-eigenspace coefficients"
    out["average_precision_definition"] = ("sum_k (R_k - R_{k-1}) P_k over the distinct "
                                           "scores, highest first (scikit-learn's "
                                           "average_precision_score)")
    return out


@dataclass(frozen=True)
class LoopReport:
    """``document``: the JSON of ``hierloc check-loops`` (frame indices are rows of the
    dataset's frames.csv); ``check``: the pose-graph result (optimized poses, in the order
    of the map's frames); ``truth``: (n, 2) true positions of those frames, or None."""

    document: dict
    check: object
    truth: np.ndarray | None


def check_map_loops(hmap, dataset, inject_false: int = 0, seed=0, params=None) -> LoopReport:
    """Check the map's closures (and ``inject_false`` injected false ones) in a pose graph."""
    from hierloc.posegraph import check_closures, initial_poses, inject_false_closures

    rows = np.asarray(hmap.frames, dtype=np.int64)
    if dataset.odometry is None:
        raise HierlocError(f"{dataset.root}: the loop check needs odometry (odom_x, odom_y, "
                           "odom_theta columns)")
    where = {int(r): k for k, r in enumerate(dataset.index)}
    missing = [int(r) for r in rows if int(r) not in where]
    if missing:
        raise HierlocError(f"{dataset.root}: has no frame {missing[0]} of the model; is it the "
                           "dataset the model was built from?")
    sel = np.array([where[int(r)] for r in rows])
    odo = dataset.odometry[sel]
    headings = hmap.headings
    pairs, sources = closure_candidates(hmap)
    rng = as_generator(seed)
    if int(inject_false) < 0:
        raise HierlocError(f"--inject-false must be >= 0, got {inject_false}")
    if inject_false:
        dead = initial_poses(odo, headings)[:, :2]
        fake = inject_false_closures(int(inject_false), dead, rng, min_sep_frames=30,
                                     min_dist=2.0)
        pairs = np.concatenate([pairs, fake], axis=0)
        sources = sources + ["injected"] * len(fake)
    if len(pairs) == 0:
        raise HierlocError("the model has no loop-closure candidates to check")
    res = check_closures(odo, headings, pairs, sources, params)
    closures = []
    for (a, b), v in zip(pairs, res.verdicts, strict=True):
        closures.append({"a": int(rows[a]), "b": int(rows[b]), "source": v["source"],
                         "accepted": bool(v["accepted"]), "chi2": float(v["chi2"]),
                         "weight": float(v["weight"])})
    summary = dict(res.summary)
    summary["layout"] = layout_agreement(hmap, res.poses[:, :2])
    truth = None if dataset.poses is None else dataset.poses[sel, :2]
    if truth is not None:
        dist = np.linalg.norm(truth[pairs[:, 0]] - truth[pairs[:, 1]], axis=1)
        acc = np.array([c["accepted"] for c in closures])
        src = np.array(sources)
        true = (dist <= TRUE_CLOSURE_M) & (src != "injected")
        inj = src == "injected"
        for c, d in zip(closures, dist, strict=True):
            c["true_distance_m"] = float(d)
        summary["ground_truth"] = {
            "true_closure_m": TRUE_CLOSURE_M,
            "candidates": int(len(pairs)),
            "true_candidates": int(true.sum()),
            "true_accepted_rate": float(acc[true].mean()) if true.any() else None,
            "injected": int(inj.sum()),
            "injected_rejected_rate": float((~acc[inj]).mean()) if inj.any() else None,
            "precision": float((dist[acc] <= TRUE_CLOSURE_M).mean()) if acc.any() else None,
            "merged_precision": (float((dist[src == "force-model"] <= TRUE_CLOSURE_M).mean())
                                 if (src == "force-model").any() else None),
        }
        summary["place_recognition"] = _place_recognition(hmap, pairs[~inj], truth)
    return LoopReport({"closures": closures, "summary": summary}, res, truth)
