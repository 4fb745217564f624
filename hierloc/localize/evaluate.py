"""Scoring localization against ground truth (Štivec et al. Sect. 3.2, Fig. 15-16; kidnapping).

Štivec et al. Sect. 3.2 measures (Fig. 15) the probability of determining the correct visual aspect,
with the ground truth "determined from the odometry", and (Fig. 16) the localization error in
metres.  Here, with a simulator's exact poses:

* the true aspect of a test frame is the aspect of the nearest non-transitional training frame
  by true position (``map.truth``);
* the position error is the true distance between the test frame and the matched training
  frame;
* the heading error compares the reported heading with the map heading of the nearest training
  frame plus the true heading difference between the two (so the map's own compass reference,
  which starts at the first training frame, cancels).  It needs ``theta`` in both the test
  poses and the map's truth: with a position-only ground truth (``x, y``, DATASET.md) the
  summaries say ``heading_measured: False`` and carry no heading figure
  (:func:`hierloc.data.dataset.has_heading`);
* how sharp that ground truth is: the *aspect margin* of a test pose is how much farther the
  nearest training frame of any other aspect lies than the nearest training frame
  (:func:`aspect_margins`).  Aspects may overlap in space (two passes of one place learned as
  two aspects, and the ragged boundary between consecutive aspects); a pose with a margin of a
  few centimetres has a true aspect no appearance method can be expected to pin down, so
  :func:`score` also reports the share of such poses and the correct aspect rate without them;
* kidnapping (Štivec et al. Sect. 3.2 and Jogan et al. Sect. 4): a teleport is recovered at the
  first
  frame from which ``run`` frames in a row are right (right aspect and matched frame within
  ``radius`` m); frames away from teleports are those outside ``[t, t + window)`` of every
  teleport t;
* re-identification (:func:`reidentify`): every training panorama, turned by a random whole
  number of columns and localized alone, must come back as its own training frame at its own
  map heading plus the turn.  It needs no ground truth: the map itself is the reference.

Ground truth is used only here, never by the localizer.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from hierloc._util import HierlocError
from hierloc.angles import wrap_angle
from hierloc.data.dataset import has_heading
from hierloc.localize.params import METHODS

__all__ = ["true_aspects", "aspect_margins", "position_errors", "heading_errors", "score",
           "kidnap_report", "estimates_arrays", "reidentify", "turned_heading",
           "heading_measurable"]


def _truth(hmap) -> np.ndarray:
    if hmap.truth is None:
        raise HierlocError("the map has no ground truth (truth) of its training frames; "
                           "evaluation needs a dataset with ground truth x, y (theta "
                           "optional)")
    return np.asarray(hmap.truth, dtype=np.float64)


def _poses(poses, n: int | None = None) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2:
        raise HierlocError(f"test poses: expected (n, 3) x, y, theta or (n, 2) x, y, got "
                           f"shape {p.shape}")
    if n is not None and p.shape[0] < n:
        raise HierlocError(f"test poses: {p.shape[0]} poses for {n} estimates")
    return p


def estimates_arrays(estimates) -> dict[str, np.ndarray]:
    """Columns of a list of :class:`~hierloc.localize.Estimate`."""
    return {
        "aspect": np.array([e.aspect for e in estimates], dtype=np.int64),
        "matched_frame": np.array([e.matched_frame for e in estimates], dtype=np.int64),
        "heading": np.array([e.heading for e in estimates], dtype=np.float64),
        "confidence": np.array([e.confidence for e in estimates], dtype=np.float64),
        "kidnapped": np.array([e.kidnapped for e in estimates], dtype=bool),
    }


def _nearest_training(hmap, poses, nontransitional: bool) -> np.ndarray:
    truth = _truth(hmap)
    cand = np.flatnonzero(hmap.aspect_of_frame >= 0) if nontransitional else \
        np.arange(truth.shape[0])
    _, j = cKDTree(truth[cand, :2]).query(np.asarray(poses)[:, :2])
    return cand[np.asarray(j, dtype=np.int64)]


def true_aspects(hmap, poses) -> np.ndarray:
    """(n,) true aspect of every test pose: that of the nearest non-transitional training
    frame by true position."""
    p = _poses(poses)
    return np.asarray(hmap.aspect_of_frame)[_nearest_training(hmap, p, True)].astype(np.int64)


def aspect_distances(hmap, poses) -> np.ndarray:
    """(n, A) true distance (m) from every pose to the nearest non-transitional training frame
    of every aspect (inf for an aspect without frames)."""
    p = _poses(poses)
    truth = _truth(hmap)
    aof = np.asarray(hmap.aspect_of_frame, dtype=np.int64)
    A = int(aof.max()) + 1 if aof.size and aof.max() >= 0 else 0
    if A == 0:
        raise HierlocError("the map has no non-transitional training frame")
    out = np.full((p.shape[0], A), np.inf)
    for a in range(A):
        idx = np.flatnonzero(aof == a)
        if idx.size:
            out[:, a] = cKDTree(truth[idx, :2]).query(p[:, :2])[0]
    return out


def aspect_margins(hmap, poses) -> np.ndarray:
    """(n,) aspect margin (m) of every test pose: the distance to the nearest training frame
    of another aspect than the true one, minus the distance to the nearest training frame
    (non-transitional frames; inf with a single aspect).  Small: the true aspect is decided by
    centimetres."""
    return _margins(aspect_distances(hmap, poses))


def _margins(dist: np.ndarray) -> np.ndarray:
    if dist.shape[1] < 2:
        return np.full(dist.shape[0], np.inf)
    two = np.partition(dist, 1, axis=1)
    return two[:, 1] - two[:, 0]


def position_errors(hmap, estimates, poses) -> np.ndarray:
    """(n,) true distance (m) between every test frame and its matched training frame."""
    ea = estimates_arrays(estimates)
    p = _poses(poses, len(estimates))
    truth = _truth(hmap)
    pos_of_row = {int(r): i for i, r in enumerate(hmap.frames)}
    try:
        k = np.array([pos_of_row[int(f)] for f in ea["matched_frame"]], dtype=np.int64)
    except KeyError as exc:
        raise HierlocError(f"matched frame {exc} is not a training frame of the map") from None
    if k.size == 0:
        return np.zeros(0)
    return np.hypot(*(truth[k, :2] - p[: k.size, :2]).T)


def heading_errors(hmap, estimates, poses) -> np.ndarray:
    """(n,) absolute heading error (rad) against the nearest training frame's map heading plus
    the true heading difference (module docstring)."""
    ea = estimates_arrays(estimates)
    p = _poses(poses, len(estimates))[: len(estimates)]
    if not has_heading(p):
        raise HierlocError("test poses: heading errors need theta (the ground truth is "
                           "position only)")
    truth = _truth(hmap)
    if not has_heading(truth):
        raise HierlocError("the map's ground truth has no theta (built from a position-only "
                           "dataset): heading errors need it")
    j = _nearest_training(hmap, p, False)
    expect = np.asarray(hmap.headings)[j] + (p[:, 2] - truth[j, 2])
    d = wrap_angle(ea["heading"] - expect)
    return np.abs(d)


def heading_measurable(hmap, poses) -> bool:
    """Heading errors can be measured: the test ``poses`` and the map's truth both have a
    finite ``theta`` (:func:`hierloc.data.dataset.has_heading`)."""
    return has_heading(poses) and has_heading(getattr(hmap, "truth", None))


def score(hmap, estimates, test_poses, radius: float = 0.5, ambiguity: float = 0.1) -> dict:
    """Summary of one run: correct aspect rate, position errors (m), heading error (deg).

    Keys: n, correct_aspect_rate, median_position_error, mean_position_error,
    p90_position_error, within_radius_rate (matched frame within ``radius`` m),
    correct_rate (right aspect and within radius), heading_measured (the test poses and the
    map's truth have theta, :func:`heading_measurable`) and, only then,
    median_heading_error_deg and heading_within_10deg_rate; n_kidnap_flags; and, with
    ``ambiguity`` (m):
    ambiguous_rate (share of poses whose :func:`aspect_margins` is below it),
    correct_aspect_rate_clear (the correct aspect rate over the other poses; NaN if none),
    wrong_within_ambiguity (share of the wrong-aspect frames whose reported aspect has a
    training frame less than ``ambiguity`` farther from the true position than the nearest
    training frame; NaN without wrong frames).
    """
    n = len(estimates)
    if n == 0:
        raise HierlocError("score: no estimates")
    if not (np.isfinite(ambiguity) and ambiguity >= 0):
        raise HierlocError(f"score: ambiguity must be a distance >= 0 m, got {ambiguity!r}")
    p = _poses(test_poses, n)[:n]
    ea = estimates_arrays(estimates)
    truth_a = true_aspects(hmap, p)
    ok_a = ea["aspect"] == truth_a
    pe = position_errors(hmap, estimates, p)
    dist = aspect_distances(hmap, p)
    clear = _margins(dist) >= ambiguity
    nearest = dist.min(axis=1)
    rep = ea["aspect"]
    valid = (rep >= 0) & (rep < dist.shape[1])
    d_rep = np.where(valid, dist[np.arange(n), np.clip(rep, 0, dist.shape[1] - 1)], np.inf)
    wrong = ~ok_a
    out = {
        "n": int(n),
        "correct_aspect_rate": float(ok_a.mean()),
        "ambiguous_rate": float((~clear).mean()),
        "correct_aspect_rate_clear": float(ok_a[clear].mean()) if clear.any() else float("nan"),
        "wrong_within_ambiguity": float((d_rep[wrong] - nearest[wrong] < ambiguity).mean())
        if wrong.any() else float("nan"),
        "median_position_error": float(np.median(pe)),
        "mean_position_error": float(pe.mean()),
        "p90_position_error": float(np.quantile(pe, 0.9)),
        "within_radius_rate": float((pe <= radius).mean()),
        "correct_rate": float((ok_a & (pe <= radius)).mean()),
        "n_kidnap_flags": int(ea["kidnapped"].sum()),
    }
    out["heading_measured"] = heading_measurable(hmap, p)
    if out["heading_measured"]:
        he = np.rad2deg(heading_errors(hmap, estimates, p))
        out["median_heading_error_deg"] = float(np.median(he))
        out["heading_within_10deg_rate"] = float((he <= 10.0).mean())
    return out


def kidnap_report(hmap, estimates, test_poses, kidnapped, window: int = 10, run: int = 3,
                  radius: float = 0.5) -> dict:
    """Recovery from teleports (module docstring).

    ``kidnapped`` (n,) bool: True at the first frame after each teleport.  Returns
    n_teleports, recovery_frames (frames from the teleport to the start of the first run of
    ``run`` right frames; None if never), all_recovered (every one within ``window``),
    correct_rate_away (right aspect and within radius, frames away from teleports),
    correct_aspect_rate_away, flags (frames flagged), flags_away (flags outside the windows).
    """
    n = len(estimates)
    p = _poses(test_poses, n)[:n]
    kid = np.asarray(kidnapped, dtype=bool)[:n]
    ea = estimates_arrays(estimates)
    ok_a = ea["aspect"] == true_aspects(hmap, p)
    ok = ok_a & (position_errors(hmap, estimates, p) <= radius)
    teleports = np.flatnonzero(kid)
    near = np.zeros(n, dtype=bool)
    rec = []
    for t in teleports:
        near[t: t + window] = True
        found = None
        for s in range(t, n - run + 1):
            if ok[s: s + run].all():
                found = int(s - t)
                break
        rec.append(found)
    away = ~near
    flags = np.flatnonzero(ea["kidnapped"])
    return {
        "n_teleports": int(teleports.size),
        "recovery_frames": rec,
        "all_recovered": bool(all(r is not None and r < window for r in rec)),
        "correct_rate_away": float(ok[away].mean()) if away.any() else float("nan"),
        "correct_aspect_rate_away": float(ok_a[away].mean()) if away.any() else float("nan"),
        "flags": [int(f) for f in flags],
        "flags_away": [int(f) for f in flags if not near[f]],
    }


def turned_heading(heading, k, width: int):
    """The map heading (rad, wrapped to ``[-pi, pi)``) of a panorama of map heading
    ``heading`` turned to ``np.roll(image, k, axis=1)``: ``heading - 2 pi k / W``.

    DATASET.md: turning the robot by ``+a`` shifts the content by ``-a W / (2 pi)`` columns, so
    rolling the columns by ``k`` is the turn ``a = -2 pi k / W``; the query is aligned by the
    training frame's rotation minus ``k`` (:func:`hierloc.compass.heading_from_shift`), and its
    heading is the training frame's plus the turn."""
    a = -2.0 * np.pi * np.asarray(k, dtype=np.float64) / int(width)
    return wrap_angle(np.asarray(heading, dtype=np.float64) + a)


def reidentify(hmap, images, methods=METHODS, rng=0, params=None) -> dict:
    """Re-identification of the map's own training panoramas by every method.

    ``images`` (n, H, W): the training panoramas the map was built from, in the map's working
    size and training order (row i is the map's training frame ``hmap.frames[i]``, as they
    were read, not compass-aligned).  Every image is rolled by ``k_i`` columns, ``k_i`` drawn
    uniformly from ``0..W-1`` by the seeded generator ``rng`` (the same turns for every
    method), and localized alone by a fresh :class:`~hierloc.localize.Localizer` per method
    (``reset()`` before every query, no odometry; the localizers' random streams are children
    of ``rng``).  A query is re-identified when its ``matched_frame`` is ``hmap.frames[i]``
    and its heading lies within one column (``2 pi / W``) of :func:`turned_heading` of the
    frame's map heading ``hmap.headings[i]``.

    Returns ``{method: {"n", "same_frame", "heading_within_column", "both",
    "heading_error_deg_median"}}`` (shares in [0, 1], the median absolute heading error in
    degrees).  It is the most basic place-recognition test: a map that cannot find its own
    training views cannot find anything near them.
    """
    from hierloc._util import as_generator, one_blas_thread
    from hierloc.localize.estimate import check_method
    from hierloc.localize.localizer import Localizer
    from hierloc.localize.params import LocalizeParams

    methods = (methods,) if isinstance(methods, str) else tuple(methods)
    if not methods:
        raise HierlocError("reidentify: no localization method given")
    for meth in methods:
        check_method(meth)
    if params is not None and not isinstance(params, LocalizeParams):
        raise HierlocError(f"reidentify: params must be LocalizeParams, got "
                           f"{type(params).__name__}")
    imgs = np.asarray(images)
    shape = tuple(int(v) for v in hmap.image_shape)
    n = int(np.asarray(hmap.frames).size)
    if imgs.ndim != 3 or tuple(imgs.shape[1:]) != shape:
        raise HierlocError(f"reidentify: expected the training panoramas (n, {shape[0]}, "
                           f"{shape[1]}) of the map, got shape {imgs.shape}")
    if imgs.shape[0] != n:
        raise HierlocError(f"reidentify: {imgs.shape[0]} images for the map's {n} training "
                           "frames")
    w = shape[1]
    gen = as_generator(rng)
    turns = gen.integers(0, w, size=n)
    children = gen.spawn(len(methods))
    frames = np.asarray(hmap.frames, dtype=np.int64)
    expect = turned_heading(np.asarray(hmap.headings, dtype=np.float64), turns, w)
    out = {}
    for meth, child in zip(methods, children, strict=True):
        loc = Localizer(hmap, method=meth, rng=child, params=params)
        got_f = np.empty(n, dtype=np.int64)
        got_h = np.empty(n)
        with one_blas_thread():
            for i in range(n):
                loc.reset()
                est = loc.step(np.roll(imgs[i], int(turns[i]), axis=1))
                got_f[i], got_h[i] = est.matched_frame, est.heading
        err = np.abs(wrap_angle(got_h - expect))
        same = got_f == frames
        head = err <= 2 * np.pi / w * (1 + 1e-9)
        out[meth] = {"n": n, "same_frame": float(same.mean()),
                     "heading_within_column": float(head.mean()),
                     "both": float((same & head).mean()),
                     "heading_error_deg_median": float(np.rad2deg(np.median(err)))}
    return out
