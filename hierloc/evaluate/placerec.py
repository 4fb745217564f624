"""Standard place-recognition metrics: recall@N, precision-recall and its area, recall at
100% precision, for localization and for loop-closure candidates.

Štivec et al. (Sect. 3.2) score localization by the correct aspect and the metric error of the
matched training frame; the place-recognition literature scores the same kind of system by
retrieval and by the confidence it puts on its answers.  These functions give both views of
hierloc's results:

* **recall@N** at a distance threshold ``d``: a query counts when at least one of its ``N``
  best-ranked candidates lies within ``d`` metres of its true position.  The recall is taken
  over the queries that *have* a candidate within ``d`` (a query whose true place is not in
  the database cannot be recognized); the others are counted apart
  (``n_without_positive``), as is customary.  ``N`` beyond the length of a candidate list
  counts the whole list.
* **precision-recall** over a confidence score: every answer with score ``>= t`` is accepted;
  precision ``P(t)`` = correct accepted / accepted, recall ``R(t)`` = correct accepted / all
  correct answers; one point per distinct score, highest first (tied scores enter together).
* **average precision** (the area under that curve), the step-wise sum
  ``AP = sum_k (R_k - R_{k-1}) P_k`` over the distinct thresholds in decreasing order,
  ``R_0 = 0``: the definition of scikit-learn's ``average_precision_score`` (no interpolation).
* **recall at 100% precision**: the largest ``R(t)`` with ``P(t) = 1`` (0 when the most
  confident answers already include a wrong one).  Both are undefined (None) without a
  correct answer.

For localization (:func:`localization_metrics`) the candidates of a query are training frames:
the localizer's matched frame first, then the other training frames by the distance of their
global-eigenspace coefficients to those of the query turned to the localizer's heading
(:func:`appearance_ranking`: the map's appearance match, Štivec et al. Sect. 3.2, that needs
nothing the localizer does not report); the confidence is the localizer's per-frame
``Estimate.confidence`` (``filter``: posterior of the reported aspect, the maximum of the
posterior; ``hierarchy``: the calibrated aspect likelihood normalized over aspects;
``global*``: ``1 - d1 / d2``), an answer correct when its matched frame lies within ``d`` of the
true position.  For loop closures (:func:`loop_metrics`) the candidates are the map's closures
(:func:`hierloc.loops.closure_candidates`) scored by appearance likeness, a closure correct
when its two frames are at most ``d`` apart.
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError

__all__ = ["DEFAULT_NS", "recall_at_n", "precision_recall_curve", "average_precision",
           "recall_at_full_precision", "pr_summary", "appearance_ranking",
           "ranked_correct", "localization_metrics", "closure_scores", "true_revisits",
           "loop_metrics", "pr_step", "plot_pr_curves"]

#: the ranks reported by recall@N
DEFAULT_NS = (1, 5, 10)


# ---------------------------------------------------------------------------- generic metrics


def _ns(ns) -> tuple[int, ...]:
    try:
        out = tuple(int(n) for n in ns)
    except (TypeError, ValueError):
        raise HierlocError(f"recall@N: expected positive integers N, got {ns!r}") from None
    if not out or any(n < 1 for n in out) or len(set(out)) != len(out):
        raise HierlocError(f"recall@N: expected distinct positive integers N, got {ns!r}")
    return out


def recall_at_n(correct_ranked, has_positive=None, ns=DEFAULT_NS) -> dict:
    """recall@N of ranked candidate lists (module docstring).

    ``correct_ranked`` (Q, K) bool: candidate ``k`` (in rank order, best first) of query ``q``
    lies within the threshold (pad a short list with False).  ``has_positive`` (Q,) bool: the
    query has some candidate in the database within the threshold (default: one of its listed
    candidates does).  Returns ``{"n_queries", "n_with_positive", "n_without_positive",
    "recall@N" for every N}``, each recall over the queries with a positive (None if there is
    none).
    """
    c = np.asarray(correct_ranked)
    if c.ndim != 2 or (c.size and c.dtype != bool):
        raise HierlocError(f"recall@N: correct_ranked must be a (queries, candidates) bool "
                           f"array, got shape {c.shape} dtype {c.dtype}")
    pos = c.any(axis=1) if has_positive is None else np.asarray(has_positive)
    if pos.shape != (c.shape[0],) or (pos.size and pos.dtype != bool):
        raise HierlocError(f"recall@N: has_positive must be ({c.shape[0]},) bool, got shape "
                           f"{pos.shape} dtype {pos.dtype}")
    if np.any(c.any(axis=1) & ~pos):
        raise HierlocError("recall@N: a query has a correct candidate but no positive")
    out = {"n_queries": int(c.shape[0]), "n_with_positive": int(pos.sum()),
           "n_without_positive": int((~pos).sum())}
    # first rank (0-based) of a correct candidate; none: beyond every N
    never = np.iinfo(np.int64).max
    first = np.where(c.any(axis=1), np.argmax(c, axis=1), never) if c.shape[1] else \
        np.full(c.shape[0], never, dtype=np.int64)
    for n in _ns(ns):
        out[f"recall@{n}"] = float((first[pos] < n).mean()) if pos.any() else None
    return out


def _scored(correct, score) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(correct)
    s = np.asarray(score, dtype=np.float64)
    if y.ndim != 1 or s.shape != y.shape:
        raise HierlocError(f"precision-recall: correct and score must be 1-D of one length, "
                           f"got shapes {y.shape} and {s.shape}")
    if y.size and y.dtype != bool:
        raise HierlocError(f"precision-recall: correct must be bool, got dtype {y.dtype}")
    if not np.all(np.isfinite(s)):
        raise HierlocError("precision-recall: the scores must be finite (found NaN or inf)")
    return y.astype(bool), s


def precision_recall_curve(correct, score) -> dict:
    """The precision-recall curve (module docstring) of answers ``correct`` (n,) bool with
    confidence ``score`` (n,): ``{"threshold", "precision", "recall"}``, one value per
    distinct score in decreasing order (``recall`` NaN throughout without a correct answer).
    The same points as scikit-learn's ``precision_recall_curve`` read backwards, without its
    final (recall 0, precision 1) point."""
    y, s = _scored(correct, score)
    order = np.argsort(-s, kind="stable")
    y, s = y[order], s[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), y.size - 1] if y.size else \
        np.zeros(0, dtype=np.int64)
    tp = np.cumsum(y)[last].astype(np.float64)
    accepted = (last + 1).astype(np.float64)
    total = float(y.sum())
    recall = tp / total if total > 0 else np.full(tp.shape, np.nan)
    return {"threshold": s[last], "precision": tp / np.maximum(accepted, 1.0),
            "recall": recall}


def average_precision(correct, score) -> float | None:
    """``AP = sum_k (R_k - R_{k-1}) P_k`` (scikit-learn's ``average_precision_score``); None
    without a correct answer."""
    c = precision_recall_curve(correct, score)
    if c["recall"].size == 0 or not np.isfinite(c["recall"]).all():
        return None
    return float(np.sum(np.diff(np.r_[0.0, c["recall"]]) * c["precision"]))


def recall_at_full_precision(correct, score) -> float | None:
    """The largest recall at which precision is 1 (0 when the most confident answers include a
    wrong one); None without a correct answer."""
    c = precision_recall_curve(correct, score)
    if c["recall"].size == 0 or not np.isfinite(c["recall"]).all():
        return None
    ok = c["precision"] >= 1.0
    return float(c["recall"][ok].max()) if ok.any() else 0.0


def pr_summary(correct, score, curve: bool = True) -> dict:
    """``{"n", "n_correct", "average_precision", "recall_at_100_precision"}`` and, with
    ``curve``, ``"curve": {"threshold", "precision", "recall"}`` as lists (NaN as None, so
    that the document is strict JSON)."""
    y, s = _scored(correct, score)
    out = {"n": int(y.size), "n_correct": int(y.sum()),
           "average_precision": average_precision(y, s),
           "recall_at_100_precision": recall_at_full_precision(y, s)}
    if curve:
        out["curve"] = {k: [float(x) if np.isfinite(x) else None for x in v]
                        for k, v in precision_recall_curve(y, s).items()}
    return out


def pr_step(curve: dict) -> tuple[np.ndarray, np.ndarray]:
    """The step function whose area is the average precision: recall ``[0, R_1, ..., R_K]``
    and precision ``[P_1, P_1, ..., P_K]`` over the points where the recall grows (a point
    that only adds wrong answers adds no area), to draw with ``drawstyle="steps-pre"``."""
    r = np.asarray([np.nan if v is None else v for v in curve["recall"]], dtype=np.float64)
    p = np.asarray([np.nan if v is None else v for v in curve["precision"]], dtype=np.float64)
    keep = np.diff(np.r_[0.0, r]) > 0
    if not keep.any():
        return np.zeros(0), np.zeros(0)
    r, p = r[keep], p[keep]
    return np.r_[0.0, r], np.r_[p[0], p]


# ---------------------------------------------------------------------------- localization


def appearance_ranking(hmap, images, headings, matched_frames, k: int = 10) -> np.ndarray:
    """(Q, min(k, n)) positions into ``hmap.frames`` of every query's best-ranked training
    frames: its matched frame first (``matched_frames``, rows of frames.csv as the localizer
    reports them), then the other training frames in increasing distance
    ``||g_j - V^T (y - mean)||`` of their global-eigenspace coefficients ``g_j``
    (``hmap.global_coeffs``) to the plain projection of the query ``y`` turned to the
    localizer's ``headings`` (radians, map frame; ``np.roll`` by
    :func:`hierloc.compass.shift_from_heading` columns).  The map's global eigenspace of all
    training views is the appearance match every method shares (Štivec et al. Sect. 3.2), so
    ranks 2..k mean the same for all of them.
    """
    from hierloc.compass import shift_from_heading

    imgs = np.asarray(images)
    shape = tuple(int(v) for v in hmap.image_shape)
    if imgs.ndim != 3 or tuple(imgs.shape[1:]) != shape:
        raise HierlocError(f"appearance_ranking: expected query panoramas (Q, {shape[0]}, "
                           f"{shape[1]}), got shape {imgs.shape}")
    q = imgs.shape[0]
    h = np.asarray(headings, dtype=np.float64).reshape(-1)
    rows = np.asarray(matched_frames, dtype=np.int64).reshape(-1)
    if h.shape != (q,) or rows.shape != (q,):
        raise HierlocError(f"appearance_ranking: {q} queries need {q} headings and matched "
                           f"frames, got {h.size} and {rows.size}")
    if not np.all(np.isfinite(h)):
        raise HierlocError("appearance_ranking: the headings must be finite")
    pos_of = {int(r): i for i, r in enumerate(np.asarray(hmap.frames))}
    try:
        first = np.array([pos_of[int(r)] for r in rows], dtype=np.int64)
    except KeyError as exc:
        raise HierlocError(f"appearance_ranking: matched frame {exc} is not a training frame "
                           "of the map") from None
    if isinstance(k, bool) or int(k) < 1:
        raise HierlocError(f"appearance_ranking: k must be >= 1, got {k!r}")
    n = int(np.asarray(hmap.frames).size)
    k = min(int(k), n)
    w = shape[1]
    shifts = np.round(shift_from_heading(h, w)).astype(np.int64) % w
    # roll every query by its own shift: column j of the turned view is column (j - s) mod W
    cols = (np.arange(w)[None, :] - shifts[:, None]) % w                       # (Q, W)
    turned = np.take_along_axis(imgs.astype(np.float32), cols[:, None, :], axis=2)
    mean = np.asarray(hmap.global_mean, dtype=np.float32)
    basis = np.asarray(hmap.global_basis, dtype=np.float32)
    c = ((turned.reshape(q, -1) - mean[None]) @ basis).astype(np.float64)      # (Q, P)
    g = np.asarray(hmap.global_coeffs, dtype=np.float64)                       # (n, P)
    d2 = (np.einsum("ij,ij->i", g, g)[None, :] - 2.0 * c @ g.T
          + np.einsum("ij,ij->i", c, c)[:, None])
    d2[np.arange(q), first] = -np.inf                                          # matched first
    if k < n:
        part = np.argpartition(d2, k - 1, axis=1)[:, :k]
    else:
        part = np.broadcast_to(np.arange(n), (q, n)).copy()
    order = np.argsort(np.take_along_axis(d2, part, axis=1), axis=1, kind="stable")
    return np.take_along_axis(part, order, axis=1)


def ranked_correct(candidate_xy, ranking, query_xy, threshold: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(correct_ranked (Q, K), has_positive (Q,))``: candidate ``ranking[q, j]`` (a row of
    ``candidate_xy`` (n, 2), -1 for none) lies within ``threshold`` m of ``query_xy[q]``; some
    row of ``candidate_xy`` does."""
    from scipy.spatial import cKDTree

    if not (np.isfinite(threshold) and threshold > 0):
        raise HierlocError(f"place recognition: the threshold must be > 0 m, got {threshold!r}")
    cand = np.asarray(candidate_xy, dtype=np.float64)[:, :2]
    qxy = np.asarray(query_xy, dtype=np.float64)[:, :2]
    rk = np.asarray(ranking, dtype=np.int64)
    if rk.ndim != 2 or rk.shape[0] != qxy.shape[0]:
        raise HierlocError(f"place recognition: ranking of shape {rk.shape} for "
                           f"{qxy.shape[0]} queries")
    valid = rk >= 0
    d = np.linalg.norm(cand[np.maximum(rk, 0)] - qxy[:, None, :], axis=2)
    nearest = cKDTree(cand).query(qxy)[0] if cand.shape[0] else np.full(qxy.shape[0], np.inf)
    return valid & (d <= threshold), nearest <= threshold


def localization_metrics(hmap, ranking, confidence, query_xy, threshold: float = 0.5,
                         ns=DEFAULT_NS, curve: bool = True) -> dict:
    """recall@N, precision-recall, AP and recall at 100% precision of one localization run
    (module docstring).

    ``ranking`` (Q, K): positions into ``hmap.frames`` per query, best first, column 0 the
    matched frame (:func:`appearance_ranking`); ``confidence`` (Q,) the localizer's;
    ``query_xy`` (Q, 2) true positions; ``hmap.truth`` gives the training frames' positions.
    Returns the keys of :func:`recall_at_n` and of :func:`pr_summary` (correct: the matched
    frame within ``threshold``) and ``threshold_m``.
    """
    if getattr(hmap, "truth", None) is None:
        raise HierlocError("place recognition needs the map's ground truth (a map built from "
                           "a dataset with x, y)")
    corr, pos = ranked_correct(hmap.truth, ranking, query_xy, threshold)
    out = {"threshold_m": float(threshold)}
    out.update(recall_at_n(corr, pos, ns))
    out.update(pr_summary(corr[:, 0] if corr.shape[1] else np.zeros(corr.shape[0], bool),
                          confidence, curve=curve))
    return out


# ---------------------------------------------------------------------------- loop closures


def closure_scores(hmap, pairs) -> np.ndarray:
    """(k,) appearance likeness of closure candidates ``pairs`` (k, 2) (positions into
    ``hmap.frames``): ``-||g_a - g_b||``, minus the distance of the two frames' coefficients in
    the map's global eigenspace, the measure :func:`hierloc.loops.closure_candidates` proposes
    revisits by (higher: more alike)."""
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = np.asarray(hmap.global_coeffs, dtype=np.float64)
    if p.size and (p.min() < 0 or p.max() >= g.shape[0]):
        raise HierlocError(f"closure pairs name frames outside the map's {g.shape[0]}")
    return -np.linalg.norm(g[p[:, 0]] - g[p[:, 1]], axis=1)


def true_revisits(truth_xy, threshold: float = 0.5, min_travel: float = 2.0) -> np.ndarray:
    """(n,) bool: frame ``b`` of a run (true positions ``truth_xy`` (n, 2) in capture order)
    revisits a place, i.e. some earlier frame ``a`` lies within ``threshold`` m of it after at
    least ``min_travel`` m of true path from ``a`` to ``b`` (default four times the 0.5 m
    threshold, so that the frames just before ``b`` are not a revisit)."""
    xy = np.asarray(truth_xy, dtype=np.float64)[:, :2]
    if not (np.isfinite(min_travel) and min_travel >= 0):
        raise HierlocError(f"min_travel must be >= 0 m, got {min_travel!r}")
    from scipy.spatial import cKDTree

    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    out = np.zeros(xy.shape[0], dtype=bool)
    if xy.shape[0] < 2:
        return out
    pairs = cKDTree(xy).query_pairs(float(threshold), output_type="ndarray")   # (m, 2), i < j
    if pairs.size:
        keep = s[pairs[:, 1]] - s[pairs[:, 0]] >= min_travel
        out[pairs[keep, 1]] = True
    return out


def loop_metrics(pairs, scores, truth_xy, threshold: float = 0.5, min_travel: float = 2.0,
                 ns=DEFAULT_NS, curve: bool = True) -> dict:
    """Place-recognition figures of the map's loop-closure candidates (module docstring).

    ``pairs`` (k, 2): positions into the run's frames (capture order, ``truth_xy`` (n, 2));
    ``scores`` (k,): higher for a likelier closure (:func:`closure_scores`).  A closure is
    correct when its frames are at most ``threshold`` m apart.  Precision-recall, AP and
    recall at 100% precision over the closures (``pr_summary`` keys); recall@N: every frame
    is a query whose candidates are the closures it ends (its earlier partner; the later frame
    of a pair is the revisit), best score first, and the queries with a positive are the true
    revisits (:func:`true_revisits`) plus any frame a correct closure ends.
    """
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    sc = np.asarray(scores, dtype=np.float64).reshape(-1)
    xy = np.asarray(truth_xy, dtype=np.float64)[:, :2]
    if sc.shape != (p.shape[0],):
        raise HierlocError(f"loop metrics: {p.shape[0]} closures need as many scores, got "
                           f"{sc.size}")
    if p.size and (p.min() < 0 or p.max() >= xy.shape[0]):
        raise HierlocError(f"loop metrics: closures name frames outside the {xy.shape[0]} "
                           "frames")
    if not (np.isfinite(threshold) and threshold > 0):
        raise HierlocError(f"loop metrics: the threshold must be > 0 m, got {threshold!r}")
    n = xy.shape[0]
    ok = np.linalg.norm(xy[p[:, 0]] - xy[p[:, 1]], axis=1) <= threshold
    later = p.max(axis=1) if p.size else np.zeros(0, dtype=np.int64)
    count = np.bincount(later, minlength=n) if p.size else np.zeros(n, dtype=np.int64)
    K = max(1, int(count.max()) if count.size else 1)
    corr = np.zeros((n, K), dtype=bool)
    order = np.lexsort((-sc, later))                   # by query, then best score first
    rank = np.zeros(p.shape[0], dtype=np.int64)
    if p.size:
        start = np.r_[0, np.cumsum(count)][later[order]]
        rank[order] = np.arange(p.shape[0]) - start
        corr[later, rank] = ok
    pos = true_revisits(xy, threshold, min_travel) | corr.any(axis=1)
    out = {"threshold_m": float(threshold), "min_travel_m": float(min_travel),
           "n_closures": int(p.shape[0])}
    out.update(recall_at_n(corr, pos, ns))
    out.update(pr_summary(ok, sc, curve=curve))
    return out


# ---------------------------------------------------------------------------- figure


def plot_pr_curves(panels: dict, title: str):
    """One axes per panel ``{panel title: {label: pr_summary dict}}``, precision against
    recall, the step function whose area is the AP (:func:`pr_step`), AP in the legend.
    Returns the (unsaved) figure."""
    import matplotlib.pyplot as plt

    keys = list(panels)
    ncol = min(3, max(1, len(keys)))
    nrow = int(np.ceil(max(1, len(keys)) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 3.4 * nrow), squeeze=False)
    for i, key in enumerate(keys):
        ax = axes[i // ncol][i % ncol]
        for label, s in panels[key].items():
            if s.get("average_precision") is None:
                continue
            x, y = pr_step(s["curve"])
            ax.plot(x, y, drawstyle="steps-pre", lw=1.1,
                    label=f"{label} (AP {s['average_precision']:.2f})")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.05)
        ax.set_xlabel("recall", fontsize=8)
        ax.set_ylabel("precision", fontsize=8)
        ax.set_title(key, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=7, loc="lower left")
    for i in range(len(keys), nrow * ncol):
        axes[i // ncol][i % ncol].axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
