"""Checking the map's loop closures with a pose graph (Štivec et al. Sec. 2.3, "Loop closing").

The force model merges bottom-level nodes it believes are the same place, and the multiple
eigenspaces put revisits of a place into one aspect (the top-level loop closing).  Both
decide on appearance alone.  This module turns them into closure candidates for the gtsam
pose graph of :mod:`hierloc.posegraph` (odometry + compass headings), adds the candidates
of any other source (:func:`read_closures`: a CSV of frame pairs) and, on request, injected
false closures that look right (:func:`hierloc.posegraph.aliasing_closures`: perceptual
aliasing, the most alike pairs among those truly far apart), and reports a verdict per
closure, the comparison of the optimized trajectory with the force-model layout, and, when
the dataset has ground truth (positions suffice: ``theta`` is never read), how well the
check separates true closures (ground-truth distance <= 0.5 m) from false ones, per source,
and the place-recognition figures of the map's own closures
(:func:`hierloc.evaluate.placerec.loop_metrics`: precision-recall over their appearance
likeness, its average precision, the recall at 100% precision, and recall@1/5/10 of the true
revisits).  :func:`apply_loop_check` feeds the verdicts back into the map: rejected merges
undone, accepted closures added as loop-closing forces, the aspects that changed laid out
again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError

__all__ = ["LoopReport", "closure_candidates", "check_map_loops", "layout_agreement",
           "plot_layout_comparison", "read_closures", "apply_loop_check",
           "TRUE_CLOSURE_M", "FAR_APART_M"]

TRUE_CLOSURE_M = 0.5
FAR_APART_M = 2.0         # an injected false closure joins frames at least this far apart


def read_closures(path, frames) -> np.ndarray:
    """Candidate closures from a CSV file with columns ``a`` and ``b`` (frame indices: rows
    of the dataset's frames.csv; other columns are ignored), e.g. another place-recognition
    system's output.  ``frames``: the model's training frames.  Returns (k, 2) int64 frame
    rows in file order.  Raises HierlocError naming the file and the row for a missing or
    unreadable file, a header without ``a`` and ``b``, a value that is not a frame index, a
    frame that is not a training frame of the model, a pair of one frame, a pair listed twice
    (either order), or a file without rows."""
    import csv
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise HierlocError(f"--closures {path}: file not found")
    known = {int(f) for f in np.asarray(frames).reshape(-1)}
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise HierlocError(f"--closures {path}: cannot read it ({exc})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise HierlocError(f"--closures {path}: empty file (expected a header with columns a,b)")
    head = [h.strip() for h in rows[0]]
    if "a" not in head or "b" not in head:
        raise HierlocError(f"--closures {path}: the header must name columns a and b (frame "
                           f"indices), got {','.join(head)!r}")
    ia, ib = head.index("a"), head.index("b")
    out, seen = [], {}
    for r, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) <= max(ia, ib):
            raise HierlocError(f"--closures {path} line {r}: expected {len(head)} columns, "
                               f"got {len(row)}")
        pair = []
        for col, k in (("a", ia), ("b", ib)):
            v = row[k].strip()
            if not v.lstrip("-").isdigit():
                raise HierlocError(f"--closures {path} line {r}: column {col} must be a frame "
                                   f"index (a row of frames.csv), got {v!r}")
            f = int(v)
            if f not in known:
                raise HierlocError(f"--closures {path} line {r}: frame {f} is not a training "
                                   "frame of the model")
            pair.append(f)
        if pair[0] == pair[1]:
            raise HierlocError(f"--closures {path} line {r}: a closure needs two different "
                               f"frames, got {pair[0]} twice")
        key = (min(pair), max(pair))
        if key in seen:
            raise HierlocError(f"--closures {path} line {r}: closure {pair[0]},{pair[1]} "
                               f"repeats line {seen[key]}")
        seen[key] = r
        out.append(pair)
    if not out:
        raise HierlocError(f"--closures {path}: no closures below the header")
    return np.array(out, dtype=np.int64)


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


def check_map_loops(hmap, dataset, inject_false: int = 0, seed=0, params=None,
                    closures=None) -> LoopReport:
    """Check the map's closures in a pose graph, beside the ``closures`` (k, 2) frame rows
    given by the user (source ``file``) and ``inject_false`` injected false ones (source
    ``injected``: :func:`hierloc.posegraph.aliasing_closures`, the pairs most alike in the
    global eigenspace among those truly at least ``FAR_APART_M`` apart and 30 frames apart;
    needs ground truth)."""
    from hierloc.posegraph import aliasing_closures, check_closures

    rows = np.asarray(hmap.frames, dtype=np.int64)
    if dataset.odometry is None:
        raise HierlocError(f"{dataset.root}: the loop check needs odometry (odom_x, odom_y, "
                           "odom_theta columns)")
    where = {int(r): k for k, r in enumerate(dataset.index)}
    missing = [int(r) for r in rows if int(r) not in where]
    if missing:
        raise HierlocError(f"{dataset.root}: has no frame {missing[0]} of the model; is it the "
                           "dataset the model was built from?")
    if int(inject_false) < 0:
        raise HierlocError(f"--inject-false must be >= 0, got {inject_false}")
    sel = np.array([where[int(r)] for r in rows])
    odo = dataset.odometry[sel]
    headings = hmap.headings
    truth = None if dataset.poses is None else dataset.poses[sel, :2]
    if truth is not None and not np.all(np.isfinite(truth)):
        truth = None
    pairs, sources = closure_candidates(hmap)
    if closures is not None and len(closures):
        pos_of = {int(f): k for k, f in enumerate(rows)}
        user = np.array([[pos_of[int(a)], pos_of[int(b)]] for a, b in closures], np.int64)
        pairs = np.concatenate([pairs.reshape(-1, 2), user], axis=0)
        sources = sources + ["file"] * len(user)
    if inject_false:
        if truth is None:
            raise HierlocError(f"{dataset.root}: --inject-false draws pairs that look alike but "
                               "are truly far apart, which needs ground truth (x, y columns in "
                               "frames.csv); this dataset has none")
        fake = aliasing_closures(int(inject_false), hmap.global_coeffs, truth,
                                 min_dist=FAR_APART_M, min_sep_frames=30)
        pairs = np.concatenate([pairs.reshape(-1, 2), fake], axis=0)
        sources = sources + ["injected"] * len(fake)
    if len(pairs) == 0:
        raise HierlocError("the model has no loop-closure candidates to check")
    res = check_closures(odo, headings, pairs, sources, params)
    closures_doc = []
    for (a, b), v in zip(pairs, res.verdicts, strict=True):
        closures_doc.append({"a": int(rows[a]), "b": int(rows[b]), "source": v["source"],
                             "accepted": bool(v["accepted"]), "chi2": float(v["chi2"]),
                             "weight": float(v["weight"])})
    summary = dict(res.summary)
    summary["layout"] = layout_agreement(hmap, res.poses[:, :2])
    summary["injected_kind"] = ("perceptual aliasing: the pairs most alike in the global "
                                f"eigenspace among those >= {FAR_APART_M} m and 30 frames "
                                "apart" if inject_false else None)
    if truth is not None:
        dist = np.linalg.norm(truth[pairs[:, 0]] - truth[pairs[:, 1]], axis=1)
        acc = np.array([c["accepted"] for c in closures_doc])
        src = np.array(sources)
        true = (dist <= TRUE_CLOSURE_M) & (src != "injected")
        inj = src == "injected"
        for c, d in zip(closures_doc, dist, strict=True):
            c["true_distance_m"] = float(d)

        def rate(mask):
            return float(mask.mean()) if mask.size else None

        per_source = {}
        for name in dict.fromkeys(sources):
            m = src == name
            ok = dist[m] <= TRUE_CLOSURE_M
            per_source[name] = {
                "n": int(m.sum()), "true": int(ok.sum()),
                "true_accepted_rate": rate(acc[m][ok]),
                "false_rejected_rate": rate(~acc[m][~ok]),
                "precision": rate(ok[acc[m]])}
        summary["ground_truth"] = {
            "true_closure_m": TRUE_CLOSURE_M,
            "candidates": int(len(pairs)),
            "true_candidates": int(true.sum()),
            "true_accepted_rate": rate(acc[true]),
            "injected": int(inj.sum()),
            "injected_rejected_rate": rate(~acc[inj]),
            "precision": rate(dist[acc] <= TRUE_CLOSURE_M),
            "merged_precision": rate(dist[src == "force-model"] <= TRUE_CLOSURE_M),
            "by_source": per_source,
        }
        summary["place_recognition"] = _place_recognition(hmap, pairs[~inj], truth)
    return LoopReport({"closures": closures_doc, "summary": summary}, res, truth)


def _stored(cls, d):
    """A parameter dataclass from a model's stored dict (unknown keys dropped, nested
    dataclasses rebuilt); the defaults when it cannot be read."""
    from dataclasses import fields, is_dataclass

    if not isinstance(d, dict):
        return cls()
    kw = {}
    for f in fields(cls):
        if f.name not in d:
            continue
        v = d[f.name]
        default = getattr(cls(), f.name)
        kw[f.name] = _stored(type(default), v) if is_dataclass(default) else v
    try:
        return cls(**kw)
    except (HierlocError, TypeError, ValueError):
        return cls()


def apply_loop_check(hmap, report: LoopReport, seed=0):
    """The map with the verdicts of a loop check applied: rejected merges (closures of source
    ``force-model``) undone and their loop pairs dropped, accepted closures of source ``file``
    added to their aspect's loop pairs (a pair of two aspects cannot be a bottom-level force
    and is listed as skipped), and every aspect that changed laid out again with the force
    parameters the map was built with (its loop-closing springs as the build made them,
    :func:`hierloc.topology.bottom_springs`, less the rejected merges; the added ones with
    zero rest length: they claim one place).  A rejected merge is a rejected claim that two
    frames are one place: its spring goes when the spring claims that (rest length below one
    edge, :func:`hierloc.topology.claims_one_place`); a spring of the same pair with a longer
    rest length (a tie between passes a few steps apart or between the pieces of an aspect)
    claims no place and stays, so that undoing a merge does not also untie what the build
    tied.  Injected closures are never applied. Returns (new map, record); the record is
    also appended to the new map's ``info["loop_checks"]``
    (:meth:`hierloc.hmap.HierarchicalMap.record_loop_check`).
    """
    import copy

    from hierloc.hmap import BottomLevel
    from hierloc.topology import (
        ForceParams,
        bottom_springs,
        claims_one_place,
        layout,
        same_place,
    )

    new = copy.deepcopy(hmap)
    stored = hmap.params if isinstance(hmap.params, dict) else {}
    force = _stored(ForceParams, stored.get("force"))
    aspect_of = {int(f): int(a) for f, a in zip(hmap.frames, hmap.aspect_of_frame,
                                                strict=True)}
    local = [{int(f): k for k, f in enumerate(a.members)} for a in hmap.aspects]
    undo: dict[int, set] = {}
    add: dict[int, list] = {}
    undone, added, skipped = [], [], []
    for c in report.document["closures"]:
        a, b = int(c["a"]), int(c["b"])
        if c["source"] == "force-model" and not c["accepted"]:
            asp = aspect_of[a]
            undo.setdefault(asp, set()).add((min(local[asp][a], local[asp][b]),
                                             max(local[asp][a], local[asp][b])))
            undone.append([a, b])
        elif c["source"] == "file" and c["accepted"]:
            if aspect_of.get(a, -1) < 0 or aspect_of.get(a) != aspect_of.get(b):
                skipped.append([a, b])
                continue
            asp = aspect_of[a]
            add.setdefault(asp, []).append((local[asp][a], local[asp][b]))
            added.append([a, b])
    relaid, converged = [], []
    for asp in sorted(set(undo) | set(add)):
        bl = hmap.bottom[asp]
        n = hmap.aspects[asp].members.size
        lp, ll = bottom_springs(hmap, asp)
        lp = np.sort(np.asarray(lp, np.int64).reshape(-1, 2), axis=1)
        ll = np.zeros(len(lp)) if ll is None else np.asarray(ll, np.float64)
        drop = undo.get(asp, set())
        rejected = np.array([(int(u), int(v)) in drop for u, v in lp], dtype=bool)
        keep = ~(rejected & claims_one_place(ll))
        if len(lp):
            lp, ll = lp[keep], ll[keep]
        extra = np.sort(np.array(add.get(asp, []), np.int64).reshape(-1, 2), axis=1)
        if len(extra):
            have = {tuple(p) for p in lp.tolist()}
            fresh = [p for p in extra.tolist() if tuple(p) not in have]
            if fresh:
                lp = np.concatenate([lp, np.array(fresh, np.int64)])
                ll = np.concatenate([ll, np.zeros(len(fresh))])
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(2, asp)))
        lay = layout(n, bl.edges, bl.headings, lp, force, rng,
                     loop_lengths=ll if np.any(ll > 0) else None)
        new.bottom[asp] = BottomLevel(lay.positions, bl.edges, bl.headings, lay.merged,
                                      same_place(lp, ll))
        relaid.append(int(asp))
        converged.append(bool(lay.converged))
    s = report.document["summary"]
    record = {"checked": int(s["n_closures"]), "accepted": int(s["n_accepted"]),
              "rejected": int(s["n_rejected"]), "by_source": s["by_source"],
              "merges_undone": undone, "closures_added": added,
              "closures_skipped_across_aspects": skipped, "aspects_relaid": relaid,
              "relaid_converged": converged, "seed": int(seed)}
    if isinstance(new.info, dict) and isinstance(new.info.get("layout_converged"), dict):
        bottom = list(new.info["layout_converged"].get("bottom") or [])
        for asp, c in zip(relaid, converged, strict=True):
            if asp < len(bottom):
                bottom[asp] = c
        new.info["layout_converged"]["bottom"] = bottom
    new.record_loop_check(record)
    return new, record
