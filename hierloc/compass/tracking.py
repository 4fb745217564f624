"""Tracking the heading through a sequence: a Kalman filter of the compass shift, and the batch
fusion of increments, A.1 measurements and loop closures (not in Štivec et al.; the A.1 step of
Appendix A is kept as it is).

Tracking (``CompassParams.tracking.enabled``, default on)
---------------------------------------------------------
A robot turns by a bounded angle between consecutive frames.  Every image is still scored at
all rotations (FFT) against the incremental eigenspace (A.1) and the rotated image added, but
the argmin is taken only within ``max_turn_deg`` of the heading predicted from the previous
frame, and the result is a measurement of a one-variable Kalman filter on the shift
(:class:`ShiftKalman`), whose prediction adds either the odometry's heading increment
(``odometry_dtheta``) or the compass's own frame-to-frame increment (image ``i`` scored at all
rotations against image ``i-1``, :func:`frame_increment`).  Why: the A.1 argmin alone can jump by
up to half a turn, and its errors are place-dependent (parallax of near objects biases the
whole-image best shift by several degrees, correlated over tens of frames) while consecutive
frames give increments with small error.  The same filter tracks the online mapper's heading
(:mod:`hierloc.online.mapper`) and the localizer's (:class:`hierloc.bayes.HeadingFilter`).

Increments without translational parallax
-----------------------------------------
Between two frames a translation moves near content in azimuth as well as the rotation does;
the whole-image best shift then carries a bias whose sign flips with the direction of travel
(near objects on the other side) and which loop closures cannot see: going out and coming back
over the same stretch, the biases add up to a function of the place alone, so every pass
through a place carries the same heading offset, and on the tune worlds this, not the A.1
step, is what limits the compass without odometry.  A translation ``t`` towards the azimuth
``phi_T`` also makes a point at horizontal distance ``r`` loom, its elevation growing by the factor
``1 + t cos(phi - phi_T) / r``, with the same inverse depth as its azimuthal flow
``t sin(phi - phi_T) / r``; :func:`vertical_scale` measures the looming of every column,
:func:`parallax_flow` turns it into the azimuthal flow, and the increment (and a loop
closure's relative rotation, whose two views are a few tenths of a metre apart) is measured on
the image with that flow taken out (:func:`frame_increment`, :func:`_relative`).

Batch fusion
------------
The forward filter places every image in the eigenspace; the final headings are the robust
least-squares solution (:func:`_solve`) of three kinds of measurement of the whole sequence:

* the increments between consecutive frames (odometry, or image against image; a sharp turn,
  measured over the whole circle, counts as any other increment: its error is a fraction of a
  degree, and a chain broken at every sharp turn leaves each stretch between turns an offset of
  its own, set by the biased A.1 measurements);
* the A.1 measurements against the incremental eigenspace (Procedure 1 for the first M frames);
* loop closures: pairs of frames from different passes at one place, found by
  rotation-invariant signatures (the magnitudes of each row's column spectrum,
  :func:`_loop_pairs`), whose relative rotation is scored over all rotations by FFT.  Two
  views from one place see near objects at nearly the same azimuths, so these pairs carry
  little translational parallax, whichever way the robot was travelling on either pass.

Without loops and with fixed noise this is the Rauch-Tung-Striebel smoother of the forward
filter.  The noise levels come from the sequence itself (:func:`_noise_levels`): the structure
function of the A.1 measurements against the integrated increments gives the increments'
per-frame variance and the A.1 error's variance and correlation length (a correlated A.1 error
is averaged over as many frames as it stays correlated), and the loops' mutual consistency
gives theirs (:func:`_loop_noise`), so that captures of other spacings and image sizes need no
retuning.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import spsolve

from hierloc._util import HierlocError
from hierloc.angles import wrap_angle, wrap_shift
from hierloc.compass.params import CompassParams
from hierloc.compass.score import (
    RotationScorer,
    _choose,
    _finite,
    column_weights,
    refine_shifts,
    windowed_shift,
)

__all__ = [
    "ShiftKalman",
    "frame_increment",
    "odometry_motion",
    "parallax_flow",
    "track",
    "vertical_scale",
]


# ----------------------------------------------------------------------------- the Kalman filter

class ShiftKalman:
    """One-variable Kalman filter of a compass shift ``h`` (columns of a panorama ``width``
    wide): the heading filter of the batch compass, the online mapper and the localizer.

    Per frame, with the heading increment ``d`` (columns: an odometry turn, or the compass's
    frame-to-frame increment) and the measured shift's innovation ``v`` (its difference from
    the prediction, taken on the circle by the caller)::

        predict:  h <- h + d,       P <- P + q
        update:   K = P / (P + r),  h <- h + K v,  P <- (1 - K) P

    ``circular=True`` wraps ``h`` to ``(-W/2, W/2]`` after every step (a filter of the heading
    alone); ``circular=False`` keeps it unwrapped, so that a tracked sequence's shifts form
    one chain of increments for the batch fusion.  A scalar filter on a circle: filterpy's
    ``KalmanFilter`` with ``dim_x = dim_z = 1`` makes the same two steps
    (``tests/test_bayes_heading.py`` checks that) but cannot wrap the innovation.
    ``mean`` is None until :meth:`reset`.
    """

    def __init__(self, width: int, circular: bool = True):
        if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width < 2:
            raise HierlocError(f"ShiftKalman: width must be an integer >= 2, got {width!r}")
        self.width = int(width)
        self.circular = bool(circular)
        self.mean: float | None = None
        self.var = 0.0

    def _on_circle(self, h: float) -> float:
        return wrap_shift(h, self.width) if self.circular else h

    def reset(self, z: float, r: float) -> None:
        """Start at the shift ``z`` with variance ``r``."""
        self.mean = self._on_circle(float(z))
        self.var = float(r)

    def clear(self) -> None:
        """Forget the state."""
        self.mean, self.var = None, 0.0

    def predict(self, d: float, q: float) -> tuple[float, float]:
        """Move by ``d`` columns, add the variance ``q``; returns the prediction ``(h, P)``."""
        if self.mean is None:
            raise HierlocError("ShiftKalman.predict: the filter has not been started")
        self.mean = self._on_circle(self.mean + d)
        self.var = self.var + q
        return self.mean, self.var

    def innovation(self, z: float) -> float:
        """The shift ``z`` minus the state, on the circle: ``wrap_shift(z - h)``."""
        return wrap_shift(float(z) - self.mean, self.width)

    def updated(self, v: float, r: float) -> tuple[float, float]:
        """The state ``(h, P)`` after the innovation ``v`` with measurement variance ``r``
        (gain 0 when ``P + r`` is 0); the filter is not changed."""
        s = self.var + r
        k = self.var / s if s > 0 else 0.0
        return self._on_circle(self.mean + k * v), (1.0 - k) * self.var

    def update(self, v: float, r: float) -> tuple[float, float]:
        """Take the innovation ``v`` (variance ``r``); returns the new state ``(h, P)``."""
        self.mean, self.var = self.updated(v, r)
        return self.mean, self.var


def track(imgs, inc, params: CompassParams, rng, cols, dth, shifts, int_shifts, resid, m):
    """The forward pass of :func:`hierloc.compass.align_sequence` over frames ``m..n-1``.

    Every image is scored at all rotations against the incremental eigenspace ``inc`` of the
    images placed so far (A.1) and added to it at its integer shift.  Without tracking
    (``params.tracking.enabled`` False) it takes the plain argmin.  With tracking, its A.1
    measurement within ``max_turn_deg`` of the prediction is fused by :class:`ShiftKalman`
    (unwrapped) with the prediction from the previous frame plus the increment (odometry
    ``dth``, else :func:`frame_increment`; a sharp turn gets the variance of the whole window).
    ``shifts``, ``int_shifts`` and ``resid`` (first ``m`` set by Procedure 1) are filled in.
    Returns ``x_f`` (forward-filtered shifts), the A.1 measurements ``z`` (NaN where
    rejected), the increments ``d``, whether each increment was inside its window ``d_ok``,
    and the filter's ``q``, ``r`` and the window's half-width (columns).
    """
    n, _, w = imgs.shape
    tp = params.tracking
    col_per_rad = w / (2.0 * np.pi)
    half = tp.max_turn_deg * np.pi / 180.0 * col_per_rad
    q = (tp.step_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
    r_meas = (tp.measurement_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
    x_f = shifts.copy()
    z_meas = np.full(n, np.nan)
    z_meas[:m] = shifts[:m]
    d_meas = np.zeros(n - 1)
    d_ok = np.ones(n - 1, dtype=bool)
    kf = ShiftKalman(w, circular=False)
    if m > 0:
        kf.reset(x_f[m - 1], r_meas)
    for i in range(m, n):
        if not tp.enabled:
            shifts[i], int_shifts[i], resid[i] = _choose(
                imgs[i], inc.mean_, inc.basis_, params, rng, cols[i]
            )
            x_f[i] = shifts[i]
        else:
            q_i = q
            if dth is not None:
                d = float(dth[i - 1]) * col_per_rad
            else:
                d, inside = frame_increment(
                    imgs[i - 1], imgs[i], params, cols[i], half,
                    imgs[i + 1] if i + 1 < n else None, imgs[i - 2] if i >= 2 else None,
                )
                if not inside:  # a sharp turn (or a false match): trust A.1 more
                    q_i = half * half
                    d_ok[i - 1] = False
            d_meas[i - 1] = d
            x_p, _ = kf.predict(d, q_i)
            z, _, resid[i] = _choose(
                imgs[i], inc.mean_, inc.basis_, params, rng, cols[i], (x_p, half)
            )
            if np.isfinite(z):  # else a rejected measurement: the prediction is kept
                z = x_p + wrap_shift(z - x_p, w)
                z_meas[i] = z
                kf.update(z - x_p, r_meas)
            x_f[i] = kf.mean
        int_shifts[i] = int(np.round(x_f[i])) % w
        inc.add(np.roll(imgs[i], int_shifts[i], axis=1).ravel())
    return x_f, z_meas, d_meas, d_ok, q, r_meas, half


# ----------------------------------------------------------------------------- odometry


def odometry_motion(odometry) -> tuple[np.ndarray, np.ndarray]:
    """Heading increments and directions of travel from dead-reckoned poses ``(n, 3)``.

    ``odometry`` rows are ``x, y, theta`` (DATASET.md).  Returns ``dtheta (n-1,)``,
    ``wrap_angle(theta[i+1] - theta[i])``, and ``travel_azimuth (n,)``: the direction of
    motion at frame ``i`` in the robot's frame (radians CCW from forward), from the
    sum of the steps into and out of frame ``i`` (0 where the robot did not move).
    These are the optional ``odometry_dtheta`` and ``travel_azimuth`` of
    :func:`hierloc.compass.align_sequence`.
    """
    od = np.asarray(odometry)
    if od.ndim != 2 or od.shape[1] != 3 or od.shape[0] < 1:
        raise HierlocError(f"odometry: expected poses of shape (n, 3), got shape {od.shape}")
    od = _finite(od, "odometry")
    n = od.shape[0]
    step = np.diff(od[:, :2], axis=0)
    v = np.zeros((n, 2))
    v[:-1] += step
    v[1:] += step
    moving = np.hypot(v[:, 0], v[:, 1]) > 0
    az = np.where(moving, np.arctan2(v[:, 1], v[:, 0]) - od[:, 2], 0.0)
    return wrap_angle(np.diff(od[:, 2])).reshape(n - 1), wrap_angle(az).reshape(n)


# ----------------------------------------------------------------------------- increments and loops


def frame_increment(
    prev, image, params, column, half, following=None, preceding=None, parallax: bool = True
) -> tuple[float, bool]:
    """Shift ``d`` (columns, wrapped) with ``np.roll(image, d) ~ prev``, all rotations by FFT.

    The best shift within ``+-half`` columns is taken when it is a minimum inside that
    window and the best over the whole circle is not below half its residual
    (``(d, True)``); otherwise (a sharp turn, e.g. turning on the spot) the best over the
    whole circle (``(d, False)``).  A sharp turn must persist: when ``following`` (the next
    image) matches ``prev`` without one, or ``image`` matches ``preceding`` (the image before
    ``prev``) without one, one of the two is taken for an outlier (e.g. a half-turned
    reflection) and the window's best is kept.

    ``parallax`` (default True): the sub-column increment is measured again on ``image``
    rolled by the best integer shift and warped by :func:`parallax_flow`, within 3 columns of
    that shift (:func:`_without_parallax`): a translation moves near content in azimuth as well
    as in elevation, and the azimuthal part, left in, biases the increment by an amount whose
    sign flips with the direction of travel and which no loop closure can see (module
    docstring).  False: the best shift refined by a parabola, as for A.1.  The batch compass
    and the online mapper (:mod:`hierloc.online.mapper`) use the default.
    """
    w = image.shape[1]
    weights = column_weights(w, "travel", params.weight_floor,
                             params.tracking.increment_weight_power)
    dist = np.abs(wrap_shift(np.arange(w), w))

    def best(img, ref):
        sc = RotationScorer(ref.ravel(), np.zeros((ref.size, 0)), image.shape, False, weights)
        r = sc._score(img[None], np.array([int(column)]))[0]
        b = int(np.argmin(np.where(dist <= half, r, np.inf)))
        turn = abs(wrap_shift(b, w)) > half - 1.0 or float(np.min(r)) < 0.5 * float(r[b])
        return sc, r, b, turn

    sc, r, b, turn = best(image, prev)
    if turn and abs(wrap_shift(b, w)) <= half - 1.0:
        if following is not None:
            turn = best(following, prev)[3]
        if turn and preceding is not None:
            turn = best(image, preceding)[3]
    if turn:
        b = int(np.argmin(r))
    d = float(wrap_shift(b + refine_shifts(r, b)[0], w))
    if parallax:
        d = _without_parallax(prev, image, sc, int(column), b, d)
    return d, not turn


def _without_parallax(ref, image, scorer, column, b, d) -> float:
    """The shift ``d`` of ``image`` onto ``ref`` measured again with the translational parallax
    taken out: ``image`` rolled by its best integer shift ``b`` is warped by
    :func:`parallax_flow` and scored by ``scorer`` (``ref``'s, weights rolled to ``column``
    of ``image``) within ``+-3`` columns of ``b``; ``d`` itself when the image has fewer than
    4 rows or the best of that window lies on its edge."""
    w = image.shape[1]
    if image.shape[0] < _MIN_ROWS_PARALLAX:
        return d
    rolled = np.roll(image, b, axis=1)
    warped = _column_warp(rolled, parallax_flow(ref, rolled))
    cols = None if scorer._weights is None else np.array([(column + b) % w])
    fine, _, _ = windowed_shift(scorer._score(warped[None], cols)[0], (0.0, _PARALLAX_WINDOW))
    return float(wrap_shift(b + fine, w)) if np.isfinite(fine) else d


#: rows needed to measure a vertical scale (fewer: no parallax correction)
_MIN_ROWS_PARALLAX = 4
#: vertical expansion rates tried per column (a step of 0.01: 1% of the elevation per frame)
_SCALE_GRID = np.linspace(-0.2, 0.2, 41)
#: columns averaged in the vertical scale: W // this (odd)
_SCALE_SMOOTH = 64
#: the scales are clipped to this many times their median magnitude over the columns
_SCALE_CLIP = 3.0
#: columns of the parallax-free refinement window around the uncorrected best shift
_PARALLAX_WINDOW = 3.0
#: smallest |cos(azimuth - direction of travel)| at which the azimuthal flow is predicted
_MIN_COS_PARALLAX = 0.3


def vertical_scale(prev, image) -> np.ndarray:
    """Vertical expansion rate ``v (W,)`` of every column of ``image`` against ``prev``.

    ``image`` (already turned onto ``prev``) is compared with ``prev`` after scaling its rows
    about the middle row, ``y' = y (1 + v)`` (rows evenly spaced in elevation, DATASET.md, with
    the horizon taken to be in the middle, as in a symmetric elevation band such as the
    simulator's and the equirectangular default; small elevations), for ``v`` in -0.2..0.2 by
    steps of 0.01; ``v``
    is the grid value with the least squared difference of the column, averaged over
    ``max(1, W // 64)`` neighbouring columns (odd), and every ``v`` is clipped to 3 times the
    median ``|v|`` of the image pair (the scale of a column whose content moved sideways by
    more than its texture allows is noise, and the clip keeps it from dominating).  A
    translation ``t`` towards the azimuth ``phi_T`` makes a point at horizontal distance ``r``
    and azimuth ``phi`` loom by ``v = t cos(phi - phi_T) / r`` (``tan(beta) = Z / r``).
    """
    a = np.asarray(prev, dtype=np.float64)
    b = np.asarray(image, dtype=np.float64)
    h, w = a.shape
    r0, f, f1, valid, count = _scale_rows(h)
    n_grid = r0.shape[0]
    sse = np.empty((n_grid, w))
    # (1 - f) b[r0] + f b[r0 + 1] - a, masked, a few grid values at a time in two buffers
    # (the same products as on the whole (G, H, W) grid, held in the cache)
    x = np.empty((_SCALE_CHUNK, h, w))
    y = np.empty((_SCALE_CHUNK, h, w))
    for g0 in range(0, n_grid, _SCALE_CHUNK):
        g = slice(g0, min(n_grid, g0 + _SCALE_CHUNK))
        k = g.stop - g0
        xs, ys = x[:k], y[:k]
        np.take(b, r0[g], axis=0, out=xs)
        np.multiply(xs, f1[g], out=xs)
        np.take(b, r0[g] + 1, axis=0, out=ys)
        np.multiply(ys, f[g], out=ys)
        np.add(xs, ys, out=xs)
        np.subtract(xs, a[None], out=xs)
        np.multiply(xs, valid[g], out=xs)
        sse[g] = np.einsum("ghw,ghw->gw", xs, xs)
    sse /= count
    k = max(1, w // _SCALE_SMOOTH) | 1
    if k > 1:
        sse = sum(np.roll(sse, s, axis=1) for s in range(-(k // 2), k // 2 + 1)) / k
    v = _SCALE_GRID[np.argmin(sse, axis=0)]
    lim = _SCALE_CLIP * float(np.median(np.abs(v)))
    return np.clip(v, -lim, lim)


_SCALE_CHUNK = 8          # grid values of vertical_scale interpolated at once
_SCALE_ROWS: dict = {}


def _scale_rows(h: int):
    """:func:`vertical_scale`'s interpolation of ``h`` rows scaled by every grid value:
    ``(r0 (G, H), f, 1 - f (G, H, 1), valid (G, H, 1) as 0 / 1, valid rows per grid value
    (G, 1))``, computed once per image height."""
    out = _SCALE_ROWS.get(h)
    if out is None:
        y = np.arange(h) - 0.5 * (h - 1)
        rows = 0.5 * (h - 1) + y[None, :] * (1.0 + _SCALE_GRID[:, None])  # (G, H)
        valid = (rows >= 0.0) & (rows <= h - 1.0)
        r0 = np.clip(np.floor(rows).astype(int), 0, h - 2)
        f = (rows - r0)[:, :, None]
        out = (r0, f, 1.0 - f, valid[:, :, None].astype(np.float64),
               np.maximum(valid.sum(axis=1), 1)[:, None])
        _SCALE_ROWS[h] = out
    return out


def parallax_flow(prev, image) -> np.ndarray:
    """Azimuthal flow of translational parallax ``f (W,)`` (columns) of ``image`` against
    ``prev`` (``image`` already turned onto ``prev``).

    A translation ``t`` towards ``phi_T`` moves a point at horizontal distance ``r`` by
    ``t sin(phi - phi_T) / r`` in azimuth and makes it loom by ``v = t cos(phi - phi_T) / r``
    (:func:`vertical_scale`): one inverse depth ``t / r = v / cos(phi - phi_T)`` scales both,
    so ``f = sin(phi - phi_T) t / r`` needs no depth.  ``phi_T`` is the direction in which
    ``v`` peaks, from the least-squares fit ``v ~ A cos(phi) + B sin(phi)``; ``t / r`` is
    clipped at 0 (a negative inverse depth is noise) and taken as 0 where
    ``|cos(phi - phi_T)| < 0.3`` (to the side of the motion, where ``v`` tells nothing of the
    depth).  A rotation moves every column alike and makes nothing loom, so
    :func:`frame_increment` measures it on ``image`` with ``f`` taken out.  Not in Štivec et
    al.: a first-order flow model of a translating panoramic camera.
    """
    v = vertical_scale(prev, image)
    w = v.size
    phi = 2.0 * np.pi * np.arange(w) / w
    basis = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, v, rcond=None)
    ca, cb = float(coef[0]), float(coef[1])
    rel = phi - np.arctan2(cb, ca)
    cos = np.cos(rel)
    safe = np.abs(cos) >= _MIN_COS_PARALLAX
    inv_depth = np.maximum(np.where(safe, v / np.where(safe, cos, 1.0), 0.0), 0.0)
    return np.sin(rel) * inv_depth * w / (2.0 * np.pi)


def _column_warp(image, flow) -> np.ndarray:
    """``image`` with column ``j`` read at column ``j + flow[j]`` (linear, circular)."""
    w = image.shape[1]
    x = np.arange(w) + np.asarray(flow, dtype=np.float64)
    x0 = np.floor(x).astype(int)
    f = x - x0
    return image[:, x0 % w] * (1.0 - f) + image[:, (x0 + 1) % w] * f


def _descriptors(imgs: np.ndarray) -> np.ndarray:
    """Rotation-invariant signatures ``(n, H*K)``: the magnitudes of every row's column
    spectrum at frequencies ``1..K`` (``K = max(1, W // 8)``), unit length.

    A rotation only changes the phases of the column spectrum, so two views from one place
    have near signatures whatever their headings (the Fourier signature of panoramas).
    """
    n, h, w = imgs.shape
    k = max(1, w // 8)
    v = np.empty((n, h * k))
    for a in range(0, n, 512):      # in chunks: the full spectra of a long run are ~1 GB
        v[a:a + 512] = np.abs(np.fft.rfft(imgs[a:a + 512], axis=-1)[:, :, 1 : k + 1]
                              ).reshape(-1, h * k)
    return v / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]


def _loop_pairs(imgs: np.ndarray, params: CompassParams) -> tuple[np.ndarray, np.ndarray]:
    """Frame pairs ``(i, j)``, ``j < i``, that revisit one place on different passes.

    Signatures (:func:`_descriptors`) are compared; ``c`` is the median distance of
    consecutive frames, ``f`` that of frames half the run apart, the *gap* twice the
    smallest lag whose median distance exceeds ``min(2 c, (c + f) / 2)`` (frames closer in
    time belong to the same pass, also when the sensor noise hides the motion between
    consecutive frames or, on a sparse capture, consecutive frames are already as unlike
    as any two).  Each frame keeps its
    ``loop_neighbours`` nearest frames more than a gap before it, if nearer than
    ``loop_distance * c``.  The threshold scales with the capture's own spacing.
    """
    n = imgs.shape[0]
    if n < 4:
        return np.zeros(0, int), np.zeros(0, int)
    desc = _descriptors(imgs)
    c = float(np.median(np.linalg.norm(desc[1:] - desc[:-1], axis=1)))
    thr = params.tracking.loop_distance * max(c, 1e-12)
    far = float(np.median(np.linalg.norm(desc[n // 2 :] - desc[: n - n // 2], axis=1)))
    gap_thr = min(2.0 * c, 0.5 * (c + far))
    gap = 0
    for lag in range(1, n // 2):
        if np.median(np.linalg.norm(desc[lag:] - desc[:-lag], axis=1)) > gap_thr:
            gap = 2 * lag
            break
    if gap == 0:  # the whole run looks alike: no place can be told apart from another
        return np.zeros(0, int), np.zeros(0, int)
    sq = np.sum(desc * desc, axis=1)
    ii, jj = [], []
    k = params.tracking.loop_neighbours
    for start in range(gap + 1, n, 256):
        rows = np.arange(start, min(n, start + 256))
        d2 = sq[rows, None] + sq[None, :] - 2.0 * desc[rows] @ desc.T
        d2[np.arange(n)[None, :] > rows[:, None] - gap] = np.inf
        kk = min(k, n)
        best = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
        bd = np.take_along_axis(d2, best, axis=1)
        ok = bd <= thr * thr
        ii.append(np.broadcast_to(rows[:, None], best.shape)[ok])
        jj.append(best[ok])
    return np.concatenate(ii).astype(int), np.concatenate(jj).astype(int)


def _relative(image, other, weights, column) -> tuple[float, float]:
    """Shift ``d`` (columns) with ``np.roll(image, d) ~ other`` over all rotations (FFT), and
    its residual; the sub-column shift is measured with the translational parallax between
    the two places taken out (:func:`_without_parallax`): the two views of a loop closure are
    a few tenths of a metre apart, mostly sideways, and near objects in the travel-weighted
    columns move with that baseline."""
    w = image.shape[1]
    sc = RotationScorer(other.ravel(), np.zeros((other.size, 0)), image.shape, False, weights)
    r = sc._score(image[None], None if weights is None else np.array([int(column)]))[0]
    b = int(np.argmin(r))
    d = float(wrap_shift(b + refine_shifts(r, b)[0], w))
    return _without_parallax(other, image, sc, int(column), b, d), float(r[b])


def _noise_levels(d, z) -> tuple[float, float] | None:
    """Per-frame variances ``(q, r)`` of the increments and of the absolute measurements.

    With ``u = z - cumsum(d)`` the structure function ``V(L) = var(u[i+L] - u[i])`` (robust,
    from the median absolute deviation, lags ``1 .. n/4``) of a random walk of the
    increments plus an AR(1) measurement error (variance ``s2``, lag-one correlation
    ``rho``) is ``V(L) = q L + 2 s2 (1 - rho^L)``; it is fitted by least squares in relative
    error (``rho`` on a grid of correlation times ``1 / (1 - rho)`` from 1 to 1000 frames),
    with ``q`` at most ``V(1) / 3`` (one increment and the two measurements it joins, given
    equal white variances; above that bound ``s2`` and ``rho`` are refitted with ``q`` at
    it).  ``r = s2 (1 + rho) / (1 - rho)`` is the variance of a white measurement with the
    same integrated autocorrelation, so that the fusion averages a correlated error over as
    many frames as it stays correlated.  Why the bound: the image increments drift
    coherently over tens of frames (parallax), which makes ``V`` grow faster than ``L``;
    unbounded, the fit gives all of ``V`` to ``q`` and none to A.1, whose errors against an
    eigenspace built from the sequence itself last for hundreds of frames, and the fusion
    would follow A.1.  Odometry increments, white with a slow drift, fit below the bound.
    Returns None when there are too few measurements.
    """
    n = len(z)
    u = z - np.concatenate([[0.0], np.cumsum(d)])
    lags = np.unique(np.round(np.geomspace(1, max(2, n // 4), 14)).astype(int))
    vs, ls = [], []
    for lag in lags:
        a, b = u[lag:], u[:-lag]
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 20:
            continue
        dd = a[ok] - b[ok]
        mad = 1.4826 * np.median(np.abs(dd - np.median(dd)))
        vs.append(mad * mad)
        ls.append(lag)
    if len(vs) < 3 or ls[0] != 1:
        return None
    v, lg = np.asarray(vs), np.asarray(ls, dtype=float)
    q_max = v[0] / 3.0

    def fit(q_fixed):
        best = None
        for rho in np.concatenate([[0.0], 1.0 - np.geomspace(0.5, 1e-3, 40)]):
            x = 2.0 * (1.0 - rho**lg)
            if q_fixed is None:
                a = np.stack([lg, x], axis=1) / np.maximum(v, 1e-12)[:, None]
                coef, *_ = np.linalg.lstsq(a, np.ones_like(v), rcond=None)
                q, s2 = np.maximum(coef, 0.0)
            else:
                q = q_fixed
                xs, rest = x / np.maximum(v, 1e-12), (v - q * lg) / np.maximum(v, 1e-12)
                s2 = max(float(np.sum(xs * rest) / max(float(np.sum(xs * xs)), 1e-300)), 0.0)
            err = float(np.sum(((q * lg + s2 * x) / np.maximum(v, 1e-12) - 1.0) ** 2))
            if best is None or err < best[0]:
                best = (err, float(q), float(s2), rho)
        return best[1:]

    q, s2, rho = fit(None)
    if q > q_max:
        q, s2, rho = fit(q_max)
    return q, s2 * (1.0 + rho) / (1.0 - rho)


def _solve(x0, d, q, z, r, li, lj, rho, r_loop, robust_iters: int = 4) -> np.ndarray:
    """Least-squares shifts ``x`` of the chain of increments, absolute measurements and loops.

    Minimizes ``sum (x_i - x_{i-1} - d_i)^2 / q_i + sum w_z (x_i - z_i)^2 / r
    + sum w_l (x_i - x_j - rho_ij)^2 / r_loop``; ``w`` are Cauchy weights
    ``1 / (1 + (e / 3 sigma)^2)`` of the previous solution's residuals ``e``, starting
    from ``x0`` (absolute measurements and loops may be wrong matches; the increments
    are trusted as given, through ``q_i``: a robust weight on an increment would make it
    the link where the chain's accumulated disagreement with the other measurements is
    discharged, splitting the sequence into segments with offsets of their own).  Without
    loops and robust weights this is the Rauch-Tung-Striebel smoother's solution.  A sparse
    symmetric system per iteration.
    """
    n = len(x0)
    zi = np.flatnonzero(np.isfinite(z))
    x = x0.copy()
    i1 = np.arange(1, n)
    a_inc = 1.0 / np.broadcast_to(np.asarray(q, dtype=np.float64), (n - 1,))
    for _ in range(robust_iters + 1):
        ez = (x[zi] - z[zi]) / (3.0 * np.sqrt(r))
        wz = 1.0 / (1.0 + ez * ez)
        el = (x[li] - x[lj] - rho) / (3.0 * np.sqrt(r_loop))
        wl = 1.0 / (1.0 + el * el)
        a_z = wz / r
        a_l = wl / r_loop
        rows = np.concatenate([i1, i1 - 1, i1, i1 - 1, zi, li, lj, li, lj, [0]])
        cols = np.concatenate([i1, i1 - 1, i1 - 1, i1, zi, li, lj, lj, li, [0]])
        vals = np.concatenate([a_inc, a_inc, -a_inc, -a_inc, a_z, a_l, a_l, -a_l, -a_l,
                               [1e-9 * float(np.max(a_inc, initial=1.0))]])
        mat = coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsc()
        rhs = np.zeros(n)
        np.add.at(rhs, i1, a_inc * d)
        np.add.at(rhs, i1 - 1, -a_inc * d)
        np.add.at(rhs, zi, a_z * z[zi])
        np.add.at(rhs, li, a_l * rho)
        np.add.at(rhs, lj, -a_l * rho)
        rhs[0] += 1e-9 * float(np.max(a_inc, initial=1.0)) * x0[0]
        x = spsolve(mat, rhs)
    return x


def _fuse(imgs, params, cols, x_f, z, d, d_ok, dth, q, r, half) -> np.ndarray:
    """Final shifts of a tracked sequence: the batch fusion (module docstring).

    The increments ``d`` (odometry, or image ``i`` against image ``i-1``), the absolute
    A.1 measurements ``z`` (Procedure 1 for the first M frames) and the relative rotations of
    frame pairs that revisit one place on different passes (:func:`_loop_pairs`, all
    rotations of the one image scored against the other by FFT, :func:`_relative`) are fused
    by robust least squares (:func:`_solve`); every increment, a sharp turn's too, has the
    variance ``q`` (module docstring).  The variances of the increments and of A.1 come from the
    sequence itself (:func:`_noise_levels`; the forward filter's ``q`` and ``r`` when it has
    too few measurements), that of the loops from their mutual consistency
    (:func:`_loop_noise`).  The frame-0 reference of the forward pass is kept.
    """
    n, _, w = imgs.shape
    m = min(params.m_initial, n)
    d = d.copy()
    col_per_rad = w / (2.0 * np.pi)
    for i in range(1, m):
        if dth is not None:
            d[i - 1] = float(dth[i - 1]) * col_per_rad
        else:
            d[i - 1], d_ok[i - 1] = frame_increment(
                imgs[i - 1], imgs[i], params, cols[i], half,
                imgs[i + 1] if i + 1 < n else None, imgs[i - 2] if i >= 2 else None,
            )
    r_z = r
    q_ok = q
    est = _noise_levels(d, z)
    if est is not None:
        floor = (0.02 * (w / 360.0)) ** 2  # (0.02 deg)^2 in columns^2
        q_ok = max(est[0], floor)
        # A.1 is never trusted less than a heading uniform on the circle (variance W^2 / 12)
        r_z = float(np.clip(est[1], 0.01 * r, w * w / 12.0))
    rho = np.zeros(0)
    li, lj = _loop_pairs(imgs, params)
    if li.size:
        weights = column_weights(w, params.weighting, params.weight_floor, params.weight_power)
        rel = np.array(
            [_relative(imgs[i], imgs[j], weights, cols[i]) for i, j in zip(li, lj, strict=True)]
        )
        pred = x_f[li] - x_f[lj]
        rho = pred + wrap_shift(rel[:, 0] - pred, w)
        keep = np.abs(rho - pred) <= half  # a loop the forward pass cannot reach is aliased
        li, lj, rho = li[keep], lj[keep], rho[keep]
    r_loop = _loop_noise(li, lj, rho, d, d_ok, r_z, w) if li.size else r_z
    # the first M frames start from the increments back from frame M, so that a frame
    # Procedure 1 got wrong (on a sparse capture) is seen as an outlier by the robust fit
    x0 = x_f.copy()
    if m < n:
        x0[:m] = x_f[m] - np.cumsum(d[:m][::-1])[::-1]
    x = _solve(x0, d, q_ok, z, r_z, li, lj, rho, r_loop)
    return x - (x[0] - x_f[0])


def _loop_noise(li, lj, rho, d, d_ok, r_z, w) -> float:
    """Variance of one loop's relative rotation from the loops' mutual consistency.

    Two loops ``(i, j)`` and ``(i+1, j+1)`` differ by the two passes' increments ``d[i]``
    (into frame ``i+1``) and ``d[j]``: ``e = rho_{i+1,j+1} - rho_{i,j} - d[i] + d[j]`` has
    variance ``2 r_loop + 2 q``; ``r_loop = var(e) / 2`` (robust, from the median absolute
    deviation; an upper bound, as ``q`` is not known apart from the loops), at least
    ``(0.05 deg)^2``; ``r_z`` when fewer than 10 such couples.
    """
    key = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(li, lj, strict=True))}
    e = []
    for k, (a, b) in enumerate(zip(li, lj, strict=True)):
        k2 = key.get((int(a) + 1, int(b) + 1))
        if k2 is not None and d_ok[a] and d_ok[b]:
            e.append(rho[k2] - rho[k] - d[a] + d[b])
    floor = (0.05 * w / 360.0) ** 2
    if len(e) < 10:
        return r_z
    e = np.asarray(e)
    var = (1.4826 * float(np.median(np.abs(e - np.median(e))))) ** 2
    return max(var / 2.0, floor)


def _check_motion_inputs(n, odometry_dtheta, travel_azimuth):
    dth = az = None
    if odometry_dtheta is not None:
        dth = np.asarray(odometry_dtheta)
        if dth.shape != (n - 1,):
            raise HierlocError(
                f"odometry_dtheta: expected shape ({n - 1},) for {n} images (one heading "
                f"increment per consecutive pair), got shape {dth.shape}"
            )
        dth = _finite(dth, "odometry_dtheta")
    if travel_azimuth is not None:
        az = np.asarray(travel_azimuth)
        if az.shape != (n,):
            raise HierlocError(
                f"travel_azimuth: expected shape ({n},) (one direction per image), got "
                f"shape {az.shape}"
            )
        az = _finite(az, "travel_azimuth")
    return dth, az
