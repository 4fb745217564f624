"""Aligning a query panorama to the map's reference heading (Štivec et al., Appendix A).

The map's eigenspaces describe compass-aligned images (the build rolls every training
panorama into one reference heading, Appendix A).  A query may come at any heading, so before
it is projected it is scored at all its W rotations at once against the map's global
eigenspace (eq. A.1 by FFT, :class:`hierloc.compass.RotationScorer`, prepared once; the
eigenspace truncated to ``dim`` eigenimages, ~12, which carry the heading).

Occlusion (Štivec et al. Sect. 3.2) biases the plain residual of eq. A.1, so with ``robust=True``
the ``n_candidates`` deepest local minima of the FFT residual (plus, in the tracker, the shift
predicted from the previous heading and the odometry turn) are re-scored together, as one
array operation over the candidates, by a trimmed least-squares fit: plain projection, then
``refits`` refits on the pixels with ``|r| < theta`` (weighted normal equations from a
precomputed table of per-pixel outer products of the eigenimages), and the truncated quadratic
``sum_i min(r_i^2, theta^2)`` with one common ``theta`` for all candidates, so an occluded pixel
costs the same at every rotation (as in :func:`hierloc.compass.align_to` with
``robust=True``, which does the same with the full robust procedure per candidate and is ~50x
slower).  The winner's neighbours are scored too and a parabola through the three gives the
sub-column shift.

Heavy occlusion defeats both steps: the plain FFT residual is dominated by the occluders and the
trimmed refits start from that corrupted plain fit.  :class:`MatchCompass` adds candidates that
do not go through a least-squares fit at all: for every rotation and every aspect mean image the
number of pixels whose grey level matches (the ``K1 |C|`` term of the MDL savings of Jogan et al.
Sect. 3.2 with the aspect mean as the model), counted for all W rotations at once by FFT
cross-correlation of grey-level indicator images; an occluded pixel simply does not count.

Both steps score rotations against models of the map's images (its eigenspaces, its aspect
means), never against the training views themselves, and on a map learned from few, unlike
images (a sparse capture, a tour) those models explain no view well at any rotation: the rotation
of least model residual is then not the view's.  :class:`ViewMatcher` scores every rotation
against every training frame instead, by lower bounds on the image distance from the projections
and residuals the map stores; a view that lies within half the gap between a training frame and
its nearest other frame is recognized as that frame, at the rotation where it matches.

Convention (hierloc.compass): the aligned query is ``np.roll(image, round(shift), axis=1)``
and the robot's heading in the map frame is ``heading_from_shift(shift, W)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import erfinv

from hierloc._util import HierlocError
from hierloc.compass import RotationScorer, heading_from_shift, wrap_shift

__all__ = ["QueryAligner", "MatchCompass", "StackedProjections", "ViewMatch", "ViewMatcher",
           "ViewProjections", "roll_columns"]


class QueryAligner:
    """All-rotation alignment of query panoramas against one eigenspace (module docstring).

    Parameters
    ----------
    mean : (D,) ; basis : (D, P) orthonormal ; shape : (H, W) with H * W = D
    dim : eigenimages used (the first ``min(dim, P)``).
    robust : re-score the FFT candidates by the trimmed fit.
    n_candidates : FFT candidates re-scored.
    refits : trimmed refits per candidate.
    theta_scale, scale_quantile, theta_min : the common threshold
        ``max(theta_scale * min_c quantile(|r_c|, q) / z_q, theta_min)``.
    pixel_step : the trimmed fit uses every ``pixel_step``-th row and column of the aligned
        image (default 2: a quarter of the pixels, 4x faster, same ranking in practice).
    """

    def __init__(self, mean, basis, shape, dim: int = 12, robust: bool = True,
                 n_candidates: int = 4, refits: int = 2, theta_scale: float = 3.0,
                 scale_quantile: float = 0.25, theta_min: float = 1e-3, pixel_step: int = 2):
        h, w = int(shape[0]), int(shape[1])
        mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        basis = np.asarray(basis, dtype=np.float64)
        if mean.size != h * w or basis.ndim != 2 or basis.shape[0] != h * w:
            raise HierlocError(f"QueryAligner: mean/basis of {mean.size} / {basis.shape} pixels "
                               f"do not match the image shape {shape}")
        k = int(min(max(int(dim), 0), basis.shape[1]))
        self.shape = (h, w)
        self.dim = k
        self.robust = bool(robust)
        self.n_candidates = max(1, int(n_candidates))
        self.refits = max(0, int(refits))
        self.theta_scale = float(theta_scale)
        self.theta_min = float(theta_min)
        self.q = float(scale_quantile)
        self._zq = float(math.sqrt(2.0) * erfinv(self.q))
        U = basis[:, :k]
        self.scorer = RotationScorer(mean, U, (h, w), check_orthonormal=False)
        st = max(1, int(pixel_step))
        self._rows = np.arange(0, h, st)
        self._cols = np.arange(0, w, st)
        sub = (self._rows[:, None] * w + self._cols[None, :]).reshape(-1)
        self._mean = mean[sub].astype(np.float32)
        self._U = np.ascontiguousarray(U[sub], dtype=np.float32)          # (S, k)
        self._outer = np.ascontiguousarray(
            (self._U[:, :, None] * self._U[:, None, :]).reshape(sub.size, k * k))  # (S, k*k)
        # the upper triangle of the same products (the normal matrix is symmetric): the
        # columns robust_scores_many multiplies by, and where they go in the k x k matrix
        self._tri = np.triu_indices(k)
        self._outer_tri = np.ascontiguousarray(self._outer[:, self._tri[0] * k + self._tri[1]])
        self._ridge = 1e-8
        self._last = None        # (image, its residuals) of the last residuals() call

    # ------------------------------------------------------------------ pieces
    def residuals(self, image: np.ndarray) -> np.ndarray:
        """Plain eq. A.1 residual of every shift, (W,).  The last image's are kept: a
        localizer step aligns one view twice (for the recognition of the map's own views and
        for its method, with the prediction), and the FFT residuals do not depend on the
        prediction."""
        img = np.asarray(image)
        last = self._last
        if last is not None and last[0].shape == img.shape and last[0].dtype == img.dtype \
                and np.array_equal(last[0], img):
            return last[1].copy()
        r = self.scorer.residuals(img)
        self._last = (img.copy(), r.copy())
        return r

    def candidates(self, r: np.ndarray, extra=()) -> np.ndarray:
        """The deepest circular local minima of ``r`` (at most ``n_candidates``) + ``extra``."""
        w = r.shape[0]
        mins = deepest_minima(r, self.n_candidates)
        if extra is not None and len(extra):
            mins = np.concatenate([mins, np.asarray(extra, dtype=np.int64) % w])
        return np.unique(mins)

    def _plain_residual(self, Y: np.ndarray) -> np.ndarray:
        """``Y - U U^T Y`` of the centred rows ``Y`` (N, S) on the subsampled eigenimages."""
        if self.dim == 0:
            return Y
        return Y - (Y @ self._U) @ self._U.T

    def robust_scores(self, image: np.ndarray, shifts: np.ndarray,
                      theta: float | None = None) -> tuple[np.ndarray, float]:
        """Truncated-quadratic scores of the rotations ``shifts`` of ``image`` and the common
        threshold used (derived from the candidates unless ``theta`` is given)."""
        w = self.shape[1]
        cols = (self._cols[None, :] - np.asarray(shifts)[:, None]) % w      # roll by s
        X = image.astype(np.float32, copy=False)[self._rows][:, cols].transpose(1, 0, 2)
        X = X.reshape(len(shifts), -1)                                      # (C, S)
        Y = X - self._mean
        R = self._plain_residual(Y)
        aR = np.abs(R)
        if theta is None:
            kq = int(round(self.q * (R.shape[1] - 1)))
            sig = float(np.partition(aR, kq, axis=1)[:, kq].min()) / self._zq
            theta = max(self.theta_scale * sig, self.theta_min)
        theta = np.float32(theta)
        k = self.dim
        for _ in range(self.refits if k else 0):
            wgt = (aR < theta).astype(np.float32)                           # (C, D)
            G = (wgt @ self._outer).reshape(-1, k, k).astype(np.float64)
            G[:, np.arange(k), np.arange(k)] += self._ridge
            rhs = ((wgt * Y) @ self._U).astype(np.float64)
            c = np.linalg.solve(G, rhs[..., None])[..., 0].astype(np.float32)
            R = Y - c @ self._U.T
            aR = np.abs(R)
        return np.minimum(R * R, theta * theta).sum(axis=1, dtype=np.float64), float(theta)

    # ------------------------------------------------------------------ API
    def align(self, image: np.ndarray, predicted: float | None = None, window: int = 0,
              gate: float | None = None, gate_margin: float = 0.0
              ) -> tuple[np.ndarray, float, float]:
        """Return ``(aligned image (H, W), shift (columns, float), heading (rad))``.

        ``predicted`` (columns, optional): a shift expected from the last heading and the
        odometry; the ``window`` columns either side of it are scored too.  With ``gate``, a
        best rotation further than ``gate`` columns from the prediction is kept only if its
        score is below ``gate_margin`` times the best score inside the window (0: never, a
        hard gate); otherwise the best one inside the window is taken.
        """
        img = np.asarray(image)
        return self._align(img, self.residuals(img), predicted, window, gate, gate_margin)

    # images aligned together by align_many: their candidates' rows (a few MB) stay in the
    # cache and the allocator's free lists
    MANY = 64

    def align_many(self, images) -> list:
        """:meth:`align` (no prediction) of every image of ``images`` (B, H, W): the FFT
        residuals of all of them at once (``RotationScorer.residuals_batch``), then the
        trimmed re-scoring of every image's candidates as one array operation over all
        images' candidates (:meth:`robust_scores_many`: one ``(sum C, S)`` product per refit,
        one threshold per image), and of the two columns beside every image's best the same
        way (the best's own score is its candidate's), in groups of :attr:`MANY` images.  The
        same rotations and shifts as :meth:`align` image by image, to the rounding of the
        products taken over more rows at once."""
        imgs = np.asarray(images)
        if len(imgs) > self.MANY:
            return [al for b in range(0, len(imgs), self.MANY)
                    for al in self.align_many(imgs[b:b + self.MANY])]
        r = self.scorer.residuals_batch(imgs)
        if not self.robust or len(imgs) == 0:
            return [self._align(img, rr) for img, rr in zip(imgs, r, strict=True)]
        w = self.shape[1]
        cands = [self.candidates(rr) for rr in r]
        sc, theta = self.robust_scores_many(imgs, cands)
        first = [int(np.argsort(s, kind="stable")[0]) for s in sc]
        best = np.array([int(c[i]) for c, i in zip(cands, first, strict=True)], dtype=np.int64)
        # the best's own score is the candidates' (same rotation, same threshold): only its
        # two neighbours are scored again
        side, _ = self.robust_scores_many(imgs, list(np.stack([best - 1, best + 1], 1) % w),
                                          theta)
        out = []
        for img, b, s, i, (lo, hi) in zip(imgs, best, sc, first, side, strict=True):
            v = (lo, s[i], hi)
            denom = v[0] - 2.0 * v[1] + v[2]
            off = 0.5 * (v[0] - v[2]) / denom if denom > 0 else 0.0
            off = float(np.clip(off, -0.5, 0.5))
            shift = wrap_shift(int(b) + off, w)
            out.append((np.roll(img, int(b), axis=1), float(shift),
                        float(heading_from_shift(shift, w))))
        return out

    def robust_scores_many(self, images, shifts: list, thetas=None
                           ) -> tuple[list, np.ndarray]:
        """:meth:`robust_scores` of the rotations ``shifts[b]`` of every image ``images[b]``
        (B, H, W) at once: the rows of all images' rotations stacked ``(sum C, S)``, one
        product with the eigenimages per refit, the trimmed refits with each row's image's
        threshold (the least quantile over that image's rows, :meth:`robust_scores`' rule,
        unless ``thetas`` (B,) are given) and one batched solve.  Returns the scores of every
        image's rotations (list of (C_b,)) and the thresholds (B,)."""
        imgs = np.asarray(images)
        B = len(shifts)
        w = self.shape[1]
        sizes = np.array([len(s) for s in shifts], dtype=np.int64)
        owner = np.repeat(np.arange(B), sizes)
        sh = np.concatenate([np.asarray(s, dtype=np.int64).reshape(-1) for s in shifts])
        # column c of roll(image, s) is column (c - s) mod W of the image: a strided slice
        # of the image's columns twice over, from (-s) mod W
        sub = imgs[:, self._rows].astype(np.float32, copy=False)           # (B, h, W)
        sub = np.concatenate([sub, sub], axis=2)
        st = int(self._cols[1] - self._cols[0]) if self._cols.size > 1 else 1
        c0, nc = int(self._cols[0]), self._cols.size
        X = np.empty((sh.size, self._rows.size, nc), dtype=np.float32)
        for i, (b, s0) in enumerate(zip(owner.tolist(), ((c0 - sh) % w).tolist(),
                                        strict=True)):
            X[i] = sub[b, :, s0: s0 + st * (nc - 1) + 1: st]
        Y = X.reshape(sh.size, -1)
        Y -= self._mean                                                     # (N, S)
        k = self.dim
        R = self._plain_residual(Y)
        aR = np.abs(R)
        if thetas is None:
            kq = int(round(self.q * (R.shape[1] - 1)))
            low = np.partition(aR, kq, axis=1)[:, kq]
            start = np.r_[0, np.cumsum(sizes)[:-1]]
            sig = np.minimum.reduceat(low, start).astype(np.float64) / self._zq
            th = np.maximum(self.theta_scale * sig, self.theta_min)
        else:
            th = np.asarray(thetas, dtype=np.float64).reshape(B)
        th32 = th.astype(np.float32)
        trow = th32[owner][:, None]                                         # (N, 1)
        iu, ju = self._tri
        for _ in range(self.refits if k else 0):
            wgt = (aR < trow).astype(np.float32)                            # (N, S)
            T = (wgt @ self._outer_tri).astype(np.float64)                  # (N, k(k+1)/2)
            G = np.empty((sh.size, k, k))
            G[:, iu, ju] = T
            G[:, ju, iu] = T
            G[:, np.arange(k), np.arange(k)] += self._ridge
            rhs = (np.multiply(wgt, Y, out=wgt) @ self._U).astype(np.float64)
            c = np.linalg.solve(G, rhs[..., None])[..., 0].astype(np.float32)
            R = Y - c @ self._U.T
            aR = np.abs(R)
        sc = np.minimum(R * R, trow * trow).sum(axis=1, dtype=np.float64)
        return np.split(sc, np.cumsum(sizes)[:-1]), th32.astype(np.float64)

    def _align(self, img: np.ndarray, r: np.ndarray, predicted: float | None = None,
               window: int = 0, gate: float | None = None, gate_margin: float = 0.0):
        """:meth:`align` of ``img`` with its FFT residuals ``r`` (W,)."""
        w = self.shape[1]
        win = np.zeros(0, dtype=np.int64)
        if predicted is not None:
            p0 = int(round(float(predicted)))
            win = (p0 + np.arange(-int(window), int(window) + 1)) % w
        if not self.robust:
            best = int(np.argmin(r))
            if gate is not None and predicted is not None and \
                    _circ(best - float(predicted), w) > gate:
                b_in = int(win[int(np.argmin(r[win]))])
                if not r[best] < gate_margin * r[b_in]:
                    best = b_in
            nb = r[[(best - 1) % w, best, (best + 1) % w]]
        else:
            cand = self.candidates(r, win)
            sc, theta = self.robust_scores(img, cand)
            order = np.argsort(sc, kind="stable")
            best = int(cand[order[0]])
            if gate is not None and predicted is not None and \
                    _circ(best - float(predicted), w) > gate:
                inwin = np.isin(cand, win)
                j = int(np.argmin(np.where(inwin, sc, np.inf)))
                if not sc[order[0]] < gate_margin * sc[j]:
                    best = int(cand[j])
            nbs = np.array([(best - 1) % w, best, (best + 1) % w])
            nb, _ = self.robust_scores(img, nbs, theta)
        denom = nb[0] - 2.0 * nb[1] + nb[2]
        off = 0.5 * (nb[0] - nb[2]) / denom if denom > 0 else 0.0
        off = float(np.clip(off, -0.5, 0.5))
        shift = wrap_shift(best + off, w)
        aligned = np.roll(img, best, axis=1)
        return aligned, float(shift), float(heading_from_shift(shift, w))


def roll_columns(image: np.ndarray, shift: float, fractional: bool = True) -> np.ndarray:
    """``np.roll(image, shift, axis=1)`` for a shift in columns; a fractional shift
    ``b + f`` (``0 <= f < 1``) gives ``(1 - f) roll(b) + f roll(b + 1)`` (linear interpolation
    around the circle), or with ``fractional=False`` the nearest whole column."""
    img = np.asarray(image)
    if not fractional:
        return np.roll(img, int(round(float(shift))), axis=1)
    b = int(np.floor(float(shift)))
    f = float(shift) - b
    if f == 0.0:
        return np.roll(img, b, axis=1)
    return (1.0 - f) * np.roll(img, b, axis=1) + f * np.roll(img, b + 1, axis=1)


def deepest_minima(r: np.ndarray, k: int) -> np.ndarray:
    """The at most ``k`` deepest circular local minima of the scores ``r`` (W,), deepest first
    (ties in capture order of the shifts)."""
    r = np.asarray(r)
    mins = np.flatnonzero((r <= np.roll(r, 1)) & (r <= np.roll(r, -1)))
    return mins[np.argsort(r[mins], kind="stable")][: int(k)]


def _circ(d: float, w: int) -> float:
    """Circular distance in columns."""
    return abs(wrap_shift(d, w))


class MatchCompass:
    """Rotation candidates from grey-level matches against the aspects' mean images.

    For the template ``m_a`` (the mean image of aspect a) and a query ``y``, the score of the
    rotation s is ``sum_pixels [bin(roll(y, s)) within spread bins of bin(m_a)]``, grey levels
    quantized into ``n_bins`` bins over the templates' range: a count of compatible pixels,
    insensitive to how wrong the others are.  All W rotations and all templates are scored at
    once: rfft along the columns of the query's one-hot bin images (n_bins, H, W), one
    batched product per frequency with the prepared template spectra, one inverse rfft.

    Parameters
    ----------
    templates : (A, H, W) mean images (the aspects' means).
    n_bins : grey-level bins (default 16).  spread : a template pixel accepts the query bins
        within ``spread`` of its own (default 0).  row_step : use every ``row_step``-th row
        (default 2; half the cost, same ranking in practice).
    single : keep the spectra in single precision and round the counts to the integers they
        are (default False).  The product reads every template's spectra for every query, so
        a large set is memory-bound: 128 templates at 48 x 192 take 38 instead of 75 MB and
        score about 2x faster; the rounding error is below 1e-4 there, but ties between
        rotations then go to the first instead of to double-precision noise.
    """

    def __init__(self, templates, n_bins: int = 16, spread: int = 0, row_step: int = 2,
                 single: bool = False):
        t = np.asarray(templates, dtype=np.float64)
        if t.ndim != 3 or t.shape[0] < 1 or not np.all(np.isfinite(t)):
            raise HierlocError(f"MatchCompass: expected finite templates (A, H, W), got shape "
                               f"{t.shape}")
        if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 2:
            raise HierlocError(f"MatchCompass: n_bins must be an integer >= 2, got {n_bins!r}")
        if isinstance(spread, bool) or not isinstance(spread, (int, np.integer)) or spread < 0:
            raise HierlocError(f"MatchCompass: spread must be an integer >= 0, got {spread!r}")
        self.shape = (t.shape[1], t.shape[2])
        self.n_bins = int(n_bins)
        self._rows = np.arange(0, t.shape[1], max(1, int(row_step)))
        t = t[:, self._rows]
        self.lo = float(t.min())
        self.span = max(float(t.max()) - self.lo, 1e-12)
        A, h, w = t.shape
        bt = self._bins(t)
        onehot = np.zeros((A, self.n_bins, h, w))
        for d in range(-int(spread), int(spread) + 1):
            np.put_along_axis(onehot, np.clip(bt + d, 0, self.n_bins - 1)[:, None], 1.0, axis=1)
        G = np.fft.rfft(onehot, axis=-1).reshape(A, self.n_bins * h, -1)     # (A, Q, F)
        self.single = bool(single)
        self._G = np.ascontiguousarray(G.transpose(2, 0, 1),               # (F, A, Q)
                                       dtype=np.complex64 if self.single else np.complex128)

    def _bins(self, x):
        b = ((x - self.lo) * (self.n_bins / self.span)).astype(np.int64)
        return np.clip(b, 0, self.n_bins - 1)

    def scores(self, image) -> np.ndarray:
        """(A, W) matching pixels of template a at every rotation s (``np.roll(image, s)``)."""
        img = np.asarray(image)
        if img.shape != self.shape:
            raise HierlocError(f"MatchCompass: expected an image {self.shape}, got {img.shape}")
        y = img[self._rows]
        h, w = y.shape
        oh = np.zeros((self.n_bins, h, w))
        np.put_along_axis(oh, self._bins(y)[None], 1.0, axis=0)
        F = np.conj(np.fft.rfft(oh, axis=-1)).reshape(self.n_bins * h, -1)  # (Q, F)
        F = np.ascontiguousarray(F.T, dtype=self._G.dtype)                  # (F, Q)
        C = np.matmul(self._G, F[:, :, None])[..., 0]                       # (F, A)
        S = np.fft.irfft(C.T.astype(np.complex128, copy=False), n=w, axis=-1)
        return np.rint(S) if self.single else S

    def best_scores(self, image) -> np.ndarray:
        """(W,) matching pixels of the best-matching template at every rotation."""
        return self.scores(image).max(axis=0)

    def candidates(self, image, n: int) -> np.ndarray:
        """The ``n`` best circular local maxima of the best template's score (rotations)."""
        best = self.best_scores(image)
        is_max = (best >= np.roll(best, 1)) & (best >= np.roll(best, -1))
        mx = np.flatnonzero(is_max)
        return mx[np.argsort(-best[mx], kind="stable")][: max(1, int(n))]


@dataclass(frozen=True, eq=False)
class ViewMatch:
    """The nearest training view of a query (:meth:`ViewMatcher.match`).

    shift : the whole-column rotation ``s`` at which ``np.roll(query, s, axis=1)`` matches.
    frame : the matched training frame (position in the map's frame list, capture order).
    distance : the lower bound on ``||roll(query, s) - x_frame||`` (:meth:`ViewMatcher.distances`).
    gap : half the lower-bound distance from the frame to its nearest other training frame.
    distances : (n,) the lower bounds to every training frame at ``shift`` (computed on first
        access when the match gives a function for them: a recognition among the frames near
        the view costs nothing per stored frame until they are asked for).
    offset : the sub-column part of the rotation, in ``[-0.5, 0.5]``: the vertex of the
        parabola through the squared bounds at ``shift - 1``, ``shift``, ``shift + 1``, or 0
        when the view is the training image itself (:attr:`identical`), whose rotation is a
        whole number of columns.
    identical : the bound is zero up to single-precision rounding, ``distance <= 1e-6 ||y||``
        (the images are single precision).
    """

    shift: int
    frame: int
    distance: float
    gap: float
    _row: object = field(repr=False)    # (n,) array, or a function () -> (n,) array
    offset: float = 0.0
    identical: bool = False

    @functools.cached_property
    def distances(self) -> np.ndarray:
        return self._row() if callable(self._row) else self._row

    @property
    def recognized(self) -> bool:
        """The view lies within :attr:`gap` of the frame: nearer to it than half the way to
        any other training frame.  With exact distances no other frame could then be nearer
        (triangle inequality); with the bounds it is a test, as sharp as the map's
        projections: on a map whose eigenspaces hold little of its images, views of new
        places pass it too."""
        return bool(self.distance <= self.gap)


@dataclass(frozen=True, eq=False)
class ViewProjections:
    """The projections of one aligned view ``x`` (:meth:`ViewMatcher.view_at`): ``g`` (P,)
    its global coefficients ``V^T (x - mean)``, ``c`` its coefficients ``U_a^T (x - m_a)`` in
    every aspect (list of (p_a,)), ``e`` (A,) its squared residual norms
    ``||x - m_a||^2 - ||c_a||^2`` there (clipped at 0)."""

    g: np.ndarray
    c: list
    e: np.ndarray


class StackedProjections:
    """The projections of B images at every rotation (:meth:`ViewMatcher.prepare_many`; the
    rotation s of image b is row ``s B + b``), computed where they are asked for.

    The correlations of image b with the K rows (global eigenimages, aspect means, aspect
    eigenimages) at the rotation s are the inverse real DFT of their frequency products
    ``P_b[f, k]`` (one product per column frequency, ``P`` (B, F, K)) at s alone:
    ``C_b[s, k] = sum_f c_f Re(P_b[f, k] exp(2 pi i f s / W))`` with ``c_f = 1 / W`` at
    ``f = 0`` and (W even) ``f = W / 2``, ``2 / W`` otherwise (``numpy.fft.irfft``'s sum).
    The first ``q`` global coefficients of every row (:attr:`gq`, what the search's screens
    and k-d tree read at every rotation) come from one inverse FFT of those q columns; a
    row's whole projections from the DFT at its rotation, on the first request of it
    (:meth:`take`), and are kept (their first q coefficients are :attr:`gq`'s).  A batch of
    views needs all K columns at a few rotations of each (its compass view, the rotations
    of the pairs the recognition scores), so the inverse transform of all K columns at all
    W rotations is never taken.
    """

    def __init__(self, matcher: ViewMatcher, products: np.ndarray, yy: np.ndarray, q: int):
        self.vm = matcher
        self.P = products                                         # (B, F, K) complex
        self.B = int(products.shape[0])
        self.W = int(matcher.shape[1])
        self.yy = np.asarray(yy, dtype=np.float64).reshape(self.B)
        self.q = int(q)
        gq = np.fft.irfft(products[:, :, : self.q], n=self.W, axis=1)         # (B, W, q)
        self.gq = np.ascontiguousarray(gq.transpose(1, 0, 2)).reshape(-1, self.q) - \
            matcher._gm[: self.q]
        self.rows = self.W * self.B
        self._slot = np.full(self.rows, -1, dtype=np.int64)
        n0 = min(self.rows, 2 * self.B)
        self._g = np.empty((n0, matcher.P))
        self._e = np.empty((n0, matcher.A))
        self._cat = np.empty((n0, int(matcher._off[-1])))
        self._n = 0

    def take(self, rows) -> tuple:
        """``(g, cs, e, cat)`` (:meth:`ViewMatcher.prepare`'s parts) at the rows ``rows``."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        slot = self._slot[rows]
        if (slot < 0).any():
            self._compute(np.unique(rows[slot < 0]))
            slot = self._slot[rows]
        off = self.vm._off
        cat = self._cat[slot]
        return (self._g[slot], [cat[:, off[a]: off[a + 1]] for a in range(self.vm.A)],
                self._e[slot], cat)

    def _compute(self, rows: np.ndarray) -> None:
        """The projections at the rows ``rows`` (distinct, none known yet): the inverse DFT
        at every row's rotation of its image's products, images with several rows as one
        product (zero-padded to the most rows of an image)."""
        B = self.B
        s, b = rows // B, rows % B
        order = np.argsort(b, kind="stable")
        s, b, rows = s[order], b[order], rows[order]
        imgs, start, cnt = np.unique(b, return_index=True, return_counts=True)
        at = np.arange(rows.size) - np.repeat(start, cnt)              # row's place in image
        tw = self.vm._twiddles()                                       # (W, F)
        if 4 * imgs.size >= B:                                         # every image's products
            E = np.zeros((B, int(cnt.max()), tw.shape[1]), dtype=np.complex128)
            E[b, at] = tw[s]
            C = np.matmul(E, self.P).real[b, at]
        else:
            E = np.zeros((imgs.size, int(cnt.max()), tw.shape[1]), dtype=np.complex128)
            k = np.repeat(np.arange(imgs.size), cnt)
            E[k, at] = tw[s]
            C = np.matmul(E, self.P[imgs]).real[k, at]
        g, _, e, cat = self.vm._parts(C, self.yy[b][:, None])
        g[:, : self.q] = self.gq[rows]
        n = self._n + rows.size
        if n > self._g.shape[0]:
            cap = min(self.rows, max(n, 2 * self._g.shape[0]))
            self._g = np.resize(self._g, (cap, self._g.shape[1]))
            self._e = np.resize(self._e, (cap, self._e.shape[1]))
            self._cat = np.resize(self._cat, (cap, self._cat.shape[1]))
        self._g[self._n: n], self._e[self._n: n], self._cat[self._n: n] = g, e, cat
        self._slot[rows] = np.arange(self._n, n)
        self._n = n

    def image(self, b: int) -> ImageRows:
        """The rows of image ``b`` (rotation s as row s)."""
        return ImageRows(self, int(b))


class ImageRows:
    """The projections of one image of a :class:`StackedProjections` at every rotation
    (row s: rotation s), as :meth:`ViewMatcher.prepare`'s parts are read."""

    def __init__(self, stacked: StackedProjections, b: int):
        self.stacked, self.b = stacked, int(b)
        self.rows = stacked.W
        self.gq = stacked.gq[self.b:: stacked.B]

    def take(self, rows) -> tuple:
        return self.stacked.take(np.asarray(rows, dtype=np.int64) * self.stacked.B + self.b)


class ViewMatcher:
    """The nearest training view of a query over all its rotations, from what a map stores.

    The map keeps no training image, only every frame's projections: its global coefficients
    ``g_j`` (all frames), its coefficients ``c_j`` in its aspect's eigenspace and the norm of its
    residual there, ``rho_j = ||x_j - m_a - U_a c_j||`` (members), and, for a transitional
    frame, its distance to the nearest aspect subspace ``phi_j = min_a ||(I - U_a U_a^T)
    (x_j - m_a)||`` (``own_errors``: ``rho_j^2 / D``, ``phi_j^2 / D``).  Each gives a lower bound
    on the image distance ``||x - x_j||`` of an aligned query ``x``:

    * ``||V^T (x - x_j)|| = ||g(x) - g_j||`` (orthonormal global basis ``V``);
    * ``sqrt(||c_a(x) - c_j||^2 + (rho_a(x) - rho_j)^2)`` for a member of aspect a: ``x - x_j``
      splits orthogonally into ``U_a (c_a(x) - c_j)`` and the difference of the two residuals,
      whose norm is at least the difference of their norms;
    * ``|phi(x) - phi_j|`` for a transitional frame: the distance to the nearest of the
      aspects' subspaces is 1-Lipschitz.

    The distance of frame j is the largest of its bounds.  It is zero at the rotation at which a
    training view was aligned, however few dimensions the eigenspaces have (a dimension-0
    aspect, whose members its coefficients cannot tell apart, still has their residual norms),
    and on a map whose eigenspaces hold its views it is the image distance itself.  All
    rotations are scored at once: the correlations of the query with the global eigenimages,
    the aspects' means and their eigenimages at every rotation are one FFT product per column
    frequency (as :class:`hierloc.compass.RotationScorer` does for eq. A.1), and the bounds of
    all rotations and frames are matrix products.

    Parameters
    ----------
    shape : (H, W).
    g_mean (D,), g_basis (D, P), g_coeffs (n, P) : the global eigenspace (P may be 0).
    means (A, D), bases : the aspects' means and a list of A bases (D, p_a) (p_a may be 0).
    coeffs : list of A (n_a, p_a) member coefficients; members : list of A (n_a,) positions of
        the members in the frame list.
    own : (n,) ``own_errors`` (mean squared residual per pixel), or None (then only the
        coefficient bounds).
    """

    def __init__(self, shape, g_mean, g_basis, g_coeffs, means, bases, coeffs, members,
                 own=None):
        h, w = int(shape[0]), int(shape[1])
        D = h * w
        V = np.asarray(g_basis, dtype=np.float64).reshape(D, -1)
        G = np.asarray(g_coeffs, dtype=np.float64).reshape(-1, V.shape[1])
        M = np.asarray(means, dtype=np.float64).reshape(-1, D)
        A = M.shape[0]
        n = G.shape[0]
        if len(bases) != A or len(coeffs) != A or len(members) != A:
            raise HierlocError(f"ViewMatcher: {A} aspect means but {len(bases)} bases, "
                               f"{len(coeffs)} coefficient sets, {len(members)} member lists")
        self.shape = (h, w)
        self.n, self.A, self.P, self.D = n, A, V.shape[1], D
        Us = [np.asarray(b, dtype=np.float64).reshape(D, -1) for b in bases]
        self.dims = np.array([u.shape[1] for u in Us], dtype=np.int64)
        self._off = np.r_[0, np.cumsum(self.dims)].astype(np.int64)
        rows = np.concatenate([V.T, M] + [u.T for u in Us], axis=0)          # (K, D)
        spec = np.fft.rfft(rows.reshape(-1, h, w), axis=-1)                  # (K, H, F)
        self._spec = np.ascontiguousarray(spec.transpose(2, 0, 1))          # (F, K, H)
        self._spec_t = None                  # (F, H, K), for many images (prepare_many)
        self._tw = None                      # (W, F) inverse-DFT factors (StackedProjections)
        self._V, self._g_mean = V, np.asarray(g_mean, dtype=np.float64).reshape(D)
        self._M, self._U = M, Us
        self._gm = V.T @ self._g_mean                                        # (P,)
        self._mm = np.einsum("ad,ad->a", M, M)                               # (A,)
        self._um = [u.T @ m for u, m in zip(Us, M, strict=True)]             # (p_a,)
        members = [np.asarray(p, dtype=np.int64).reshape(-1) for p in members]
        self.aspect = np.full(n, -1, dtype=np.int64)
        for a, p in enumerate(members):
            self.aspect[p] = a
        self.trans = np.flatnonzero(self.aspect < 0)
        # the frames reordered aspect by aspect, transitional frames last, so that every
        # aspect's bounds fill one block of columns; _order[k] is the frame of column k
        self._order = np.concatenate(members + [self.trans]).astype(np.int64)
        self._block = np.r_[0, np.cumsum([p.size for p in members] + [self.trans.size])]
        self.members = members
        # every aspect's members' global coefficients and residual norms side by side
        # (member_distances reads them for every clean query)
        self._member_g = [None] * A
        rho = np.zeros(n)
        self._has_rho = own is not None
        if own is not None:
            e = np.asarray(own, dtype=np.float64).reshape(-1)
            if e.shape != (n,):
                raise HierlocError(f"ViewMatcher: own errors of shape {e.shape}, expected ({n},)")
            ok = np.isfinite(e)
            rho[ok] = np.sqrt(np.maximum(e[ok], 0.0) * D)
            self._rho_ok = ok
        else:
            self._rho_ok = np.zeros(n, dtype=bool)
        self.rho = rho
        self.g = G
        # ||g_s - g_j||^2 as one product: [g_s, ||g_s||^2, 1] . [-2 g_j, 1, ||g_j||^2]
        Go = G[self._order]
        self._g_t = np.ascontiguousarray(np.concatenate(
            [-2.0 * Go.T, np.ones((1, n)), np.einsum("ij,ij->i", Go, Go)[None]], axis=0))
        # the members' aspect bounds as one product: ||[c_s, r_s] - [c_j, rho_j]||^2 in the
        # coordinates of j's aspect, [c_j, rho_j] in that aspect's rows of one (R, members)
        # matrix (R = sum of p_a + 1), zero elsewhere (rho_j and its weight 0 where the own
        # error is unknown)
        self.c = [np.asarray(coeffs[a], dtype=np.float64).reshape(p.size, -1)
                  for a, p in enumerate(members)]
        # the members' coefficients by frame, one (n, p) table per dimension p of the aspects
        # (zero rows for the other frames): the bounds of many pairs at once (_bounds_at)
        self._mc = {}
        for p in np.unique(self.dims):
            t = np.zeros((n, int(p)))
            for a, pos in enumerate(members):
                if self.dims[a] == p:
                    t[pos] = self.c[a]
            self._mc[int(p)] = t
        # and the whole bound of the members as one product too, [q_s, ||c_s^a||^2 (A),
        # r_s^a^2 (A), 1] . [-2 [c_j, rho_j], onehot(a_j), w_j onehot(a_j), ||[c_j, rho_j]||^2]
        # (w_j = 1 where the member's own error is known)
        self._rows = np.r_[0, np.cumsum(self.dims + 1)].astype(np.int64)
        nm = int(self._block[A])
        R = int(self._rows[A])
        self._rho_w = self._rho_ok[self._order].astype(np.float64)
        aug = np.zeros((R, nm))
        for a, p in enumerate(members):
            lo, hi, r0 = self._block[a], self._block[a + 1], self._rows[a]
            aug[r0: r0 + self.dims[a], lo:hi] = self.c[a].T
            aug[r0 + self.dims[a], lo:hi] = rho[p]
        onehot = np.zeros((A, nm))
        onehot[self.aspect[self._order[:nm]], np.arange(nm)] = 1.0
        self._b_t = np.ascontiguousarray(np.concatenate(
            [-2.0 * aug, onehot, onehot * self._rho_w[:nm], np.einsum("ij,ij->j", aug, aug)[None]],
            axis=0))
        self._products = {np.dtype(t): (self._g_t.astype(t), self._b_t.astype(t))
                          for t in (np.float32, np.float64)}
        self._gap = np.full(n, np.nan)
        self._search = None            # the index of :meth:`recognition`, built when asked

    # ------------------------------------------------------------------ sub-linear search
    def _pair_d2(self, j: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The squared bound of :meth:`gap` between stored frames ``j`` and ``k`` (arrays),
        element by element the arithmetic of :meth:`gap`."""
        d2 = np.sum((self.g[j] - self.g[k]) ** 2, axis=1)
        a, b = self.aspect[j], self.aspect[k]
        ok = self._rho_ok[j] & self._rho_ok[k]
        same = (a >= 0) & (a == b)
        for aa in np.unique(a[same]):
            sel = np.flatnonzero(same & (a == aa))
            pos = self.members[aa]
            cj = self.c[aa][np.searchsorted(pos, j[sel])]
            ck = self.c[aa][np.searchsorted(pos, k[sel])]
            b2 = np.sum((ck - cj) ** 2, axis=1)
            b2 = b2 + (self.rho[k[sel]] - self.rho[j[sel]]) ** 2 * ok[sel]
            d2[sel] = np.maximum(d2[sel], b2)
        both = (a < 0) & (b < 0) & self._has_rho
        d2[both] = np.maximum(d2[both], (self.rho[k[both]] - self.rho[j[both]]) ** 2 * ok[both])
        return d2

    def _gap_near(self, j: int) -> float:
        """:meth:`gap` of frame ``j`` from the frames near it only: its nearest frame by the
        bound lies within twice the upper bound of its gap (:meth:`_index`), so within that
        radius of its first global coordinates (the k-d tree's ball)."""
        j = int(j)
        if not np.isnan(self._gap[j]):
            return float(self._gap[j])
        tree, q, tau, ub = self._index()
        if tree is None or not np.isfinite(ub[j]):
            return self.gap(j)
        cand = np.asarray(tree.query_ball_point(self.g[j, :q], r=2.0 * ub[j] * (1.0 + 1e-9)
                                                + 1e-12), dtype=np.int64)
        cand = cand[cand != j]
        if cand.size == 0:
            return self.gap(j)
        d2 = self._pair_d2(np.full(cand.size, j), cand)
        self._gap[j] = 0.5 * float(np.sqrt(max(float(d2.min()), 0.0)))
        return float(self._gap[j])

    def _index(self):
        """The search index of :meth:`recognition` (built once, O(n log n)): a k-d tree over
        the first ``q = min(P, 8)`` global coefficients of the frames, ``ub`` (n,) an upper
        bound on every frame's :meth:`gap` (half its bound to the frame before or after it
        in capture order, which is at least half its bound to the nearest frame) and ``tau``
        their largest.  Returns ``(tree, q, tau, ub)``.  Beside it: the frames sorted by
        their first global coefficient (:meth:`_screen`), ``_col`` (n,), the column of
        every frame in the aspect-block order of :meth:`_squared`, ``_ubt`` (n,) a tighter
        upper bound on the gaps (:meth:`_tight_ub`) and ``_ub_tree``, a k-d tree over the
        points ``[g_j[:q], sqrt(T^2 - ubt_j^2)]`` (T the largest ``ubt``): a query point
        ``[x, 0]`` lies within ``T`` of frame j's exactly when ``||x - g_j[:q]|| <=
        ubt_j``, so one ball of radius ``T`` gives every frame within its own gap's bound
        (:meth:`_near_best`)."""
        if self._search is None:
            from scipy.spatial import cKDTree

            n = self.n
            q = int(min(self.P, 8))
            tree = cKDTree(self.g[:, :q]) if q and n else None
            ub = np.full(n, np.inf)
            if n >= 2:
                i = np.arange(n - 1)
                d2 = self._pair_d2(i, i + 1)
                ub[:-1] = d2
                ub[1:] = np.minimum(ub[1:], d2)
                ub = 0.5 * np.sqrt(np.maximum(ub, 0.0))
            tau = float(ub.max()) if n else np.inf
            if q and n:
                by0 = np.argsort(self.g[:, 0], kind="stable")
                self._by0 = (by0, np.ascontiguousarray(self.g[by0, 0]),
                             np.ascontiguousarray(self.g[:, :q]))
            self._col = np.empty(n, dtype=np.int64)
            self._col[self._order] = np.arange(n)
            self._ub_tree, self._ubt = None, ub
            if tree is not None and np.isfinite(tau):
                ubt = self._tight_ub(tree, q, ub)
                top = float(ubt.max())
                lift = np.sqrt(np.maximum(top * top - ubt * ubt, 0.0))[:, None]
                self._ub_tree = cKDTree(np.concatenate([self.g[:, :q], lift], axis=1))
                self._ubt, self._ub_top = ubt, top
            self._search = (tree, q, tau, ub)
        return self._search

    def _tight_ub(self, tree, q: int, ub: np.ndarray, near: int = 8, steps: int = 3
                  ) -> np.ndarray:
        """(n,) ``min(ub_j, min_k bound(j, k) / 2)`` over the ``near`` frames nearest to j in
        the first ``q`` coordinates and the ``steps`` frames either side in capture order:
        half the bound to any other frame is at least :meth:`gap` (the least of those
        bounds), so this is an upper bound on it too, nearer to it than ``ub`` (the nearest
        frame by the bound is mostly among those nearest in the first coordinates)."""
        n = self.n
        _, nb = tree.query(self.g[:, :q], k=min(near + 1, n))
        nb = np.asarray(nb, dtype=np.int64).reshape(n, -1)
        j = np.arange(n)
        side = np.concatenate([j[:, None] + d for d in range(-steps, steps + 1) if d], axis=1)
        cand = np.concatenate([nb, np.clip(side, 0, n - 1)], axis=1)
        out = ub.copy()
        for lo in range(0, n, 4096):
            c = cand[lo: lo + 4096]
            jj = np.repeat(j[lo: lo + c.shape[0]], c.shape[1])
            kk = c.reshape(-1)
            ok = (kk != jj) & (kk < n)
            d2 = np.full(jj.size, np.inf)
            d2[ok] = self._pair_d2(jj[ok], kk[ok])
            half = 0.5 * np.sqrt(np.maximum(d2.reshape(c.shape).min(axis=1), 0.0))
            np.minimum(out[lo: lo + c.shape[0]], half, out=out[lo: lo + c.shape[0]])
        return out

    # pairs a slab of the first coordinate may hold before the k-d tree is asked instead
    SLAB_PAIRS = 20000

    def _screen(self, Gq: np.ndarray, r) -> tuple[np.ndarray, np.ndarray]:
        """Every pair (query point i, frame j) with ``||Gq[i] - g_j[:q]|| <= r`` (``r`` a
        number or one per point): the frames whose first coefficient lies within ``r`` of
        the point's (a slab of the sorted coefficients, two binary searches per point), their
        distance in all ``q`` coordinates when the slabs hold few pairs (a small radius),
        else the k-d tree's balls.  Returns ``(i, j)`` in no particular order."""
        tree, q, _, _ = self._index()
        by0, v0, gq = self._by0
        Gq = np.asarray(Gq, dtype=np.float64).reshape(-1, q)
        m = Gq.shape[0]
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (m,))
        lo = np.searchsorted(v0, Gq[:, 0] - r, side="left")
        cnt = np.searchsorted(v0, Gq[:, 0] + r, side="right") - lo
        tot = int(cnt.sum())
        if tot == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        if tot > self.SLAB_PAIRS:
            lists = tree.query_ball_point(Gq, r=r)
            sizes = np.fromiter((len(v) for v in lists), dtype=np.int64, count=m)
            if not sizes.any():
                return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
            return (np.repeat(np.arange(m), sizes),
                    np.concatenate([np.asarray(v, dtype=np.int64) for v in lists if len(v)]))
        i = np.repeat(np.arange(m), cnt)
        j = by0[np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(tot)]
        d = Gq[i] - gq[j]
        ok = np.einsum("ij,ij->i", d, d) <= r[i] * r[i]
        return i[ok], j[ok]

    def recognition(self, image, near=None, parts=None) -> ViewMatch | None:
        """:meth:`match` for recognition, without scoring every frame: the same
        :class:`ViewMatch` whenever it is :attr:`~ViewMatch.recognized`, None otherwise (then
        the match is no training view), at a cost that grows with the frames near the view,
        not with the map.

        A recognized match has a bound within its frame's :meth:`gap`, so within ``tau``,
        the largest gap (:meth:`_index`); the global coefficients' part of the bound is at
        least the distance of their first ``q`` coordinates.  So the k-d tree gives, for every
        rotation, every frame that can lie within ``tau`` (a ball of radius ``tau`` in those
        coordinates), their exact bounds decide the match among them (none within ``tau``:
        no match is recognized), its frame's gap comes from the frames near that frame
        (:meth:`_gap_near`), and its distances and sub-column offset from the bounds of the
        frames in the ball at its rotation and beside it (the nearest frame at a rotation
        lies in the ball whenever the match does).

        ``parts``: the image's :meth:`prepare` if the caller has them.
        ``near`` (a shift in columns, or a function returning it, asked only when needed): the
        match only where it is the training image itself (:attr:`ViewMatch.identical`) or
        lies within 2 columns of ``near``, None otherwise; what
        :meth:`~hierloc.localize.model.MapModel.recognize` accepts with the compass's shift
        (a recognized view away from the compass is refused there).  Then only the rotations
        near ``near`` are searched to ``tau``: the image itself lies within ``1e-6 ||y||`` of
        its frame (a ball that small at every rotation, from the sorted first coefficients),
        and a match there is checked against the other rotations within its own distance."""
        y = np.asarray(image, dtype=np.float64)
        if parts is None:
            parts = self._projections(y)
        if near is None:
            return self._recognition(y, parts)
        yy = np.array([float(np.einsum("ij,ij->", y, y))])
        return self._recognition_near([y], parts, yy, [near])[0]

    def prepare(self, image):
        """The projections of ``image`` at every rotation (:meth:`projections` and the
        aspects' coefficients side by side), for :meth:`recognition` (``parts``) and
        :meth:`view_at`."""
        return self._projections(image)

    def take(self, parts, rows) -> tuple:
        """``(g, cs, e, cat)`` at the rows ``rows`` of the parts of one image
        (:meth:`prepare`, an :class:`ImageRows`) or of many (:meth:`prepare_many`)."""
        if isinstance(parts, tuple):
            g, cs, e, cat = parts
            return g[rows], [c[rows] for c in cs], e[rows], cat[rows]
        return parts.take(rows)

    def _gq(self, parts) -> np.ndarray:
        """The first ``q`` global coefficients (:meth:`_index`) of every row of ``parts``."""
        if isinstance(parts, tuple):
            return parts[0][:, : self._index()[1]]
        return parts.gq

    @staticmethod
    def _n_rows(parts) -> int:
        return parts[0].shape[0] if isinstance(parts, tuple) else parts.rows

    def view_at(self, parts, row: int) -> ViewProjections:
        """The projections of one rotation (``row`` of :meth:`prepare`'s parts, or of the
        stacked parts of many images) as a :class:`ViewProjections`."""
        g, cs, e, _ = self.take(parts, np.array([int(row)]))
        return ViewProjections(g[0].copy(), [c[0].copy() for c in cs], e[0].copy())

    def recognition_many(self, images, near=None, prepared=None) -> list:
        """:meth:`recognition` of every image of ``images`` (B, H, W), the projections and
        the searches of all of them at once (:meth:`prepare_many`, or ``prepared`` if the
        caller has it); ``near`` None or one shift (or function) per image."""
        Y = np.asarray(images, dtype=np.float64)
        parts, yy = self.prepare_many(Y) if prepared is None else prepared
        if near is not None:
            return self._recognition_near(Y, parts, yy, list(near))
        B = Y.shape[0]
        return [self._recognition(y, self._slice(parts, b, B)) for b, y in enumerate(Y)]

    def _slice(self, parts, b: int, B: int):
        """The projections of image ``b`` of the stacked parts of ``B`` images
        (:meth:`prepare_many`: rotation s of image b in row ``s B + b``)."""
        if isinstance(parts, StackedProjections):
            return parts.image(b)
        g, cs, e, cat = parts
        sl = slice(b, None, B)
        return g[sl], [c[sl] for c in cs], e[sl], cat[sl]

    def _first(self, d2: np.ndarray, srot: np.ndarray, fr: np.ndarray) -> int:
        """Index of the least bound among the pairs, ties as in :meth:`match`: the first
        rotation, then the frames in the aspect-block order."""
        return int(np.lexsort((self._col[fr], srot, d2))[0])

    @staticmethod
    def _pairs(lists) -> tuple[np.ndarray, np.ndarray]:
        """The k-d tree's balls as pairs ``(ball, member)``."""
        sizes = np.fromiter((len(v) for v in lists), dtype=np.int64, count=len(lists))
        if not sizes.any():
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return (np.repeat(np.arange(len(lists)), sizes),
                np.concatenate([np.asarray(v, dtype=np.int64) for v in lists if len(v)]))

    def _near_best(self, parts, rows: np.ndarray, owner: np.ndarray) -> tuple:
        """For every owner (an image) of the rows ``rows`` of ``parts`` (its rotations): the
        pair (row, frame) of least bound among the frames within ``tau`` of its rows
        (:meth:`recognition`'s search; ties: :meth:`_first`), for the owners where that pair
        can be recognized, ``distance <= gap <= ubt`` of its frame (:meth:`_index`).

        The frames within their own ``ubt`` of a row come from one ball in ``_ub_tree``; an
        owner without such a pair can have no recognized match (its best pair lies outside its
        frame's gap) and is left out; for the others the least of those bounds, ``r``, bounds
        the best pair's, which then lies in the ball of radius ``r`` of its rows in the first
        ``q`` coordinates.  Returns ``(owner, row, frame, squared bound)`` of those best
        pairs, by owner."""
        tree, q, tau, _ = self._index()
        ub = self._ubt
        none = (np.zeros(0, dtype=np.int64),) * 3 + (np.zeros(0),)
        if rows.size == 0:
            return none
        gq = self._gq(parts)[rows]
        keep2 = tau * tau * (1.0 + 1e-9) + 1e-12
        i, fr = self._pairs(self._ub_tree.query_ball_point(
            np.concatenate([gq, np.zeros((rows.size, 1))], axis=1),
            r=self._ub_top * (1.0 + 1e-6) + 1e-12))
        if i.size == 0:
            return none
        i, fr, d2 = self._within(parts, rows, i, fr, np.minimum(
            (ub[fr] * (1.0 + 1e-6) + 1e-12) ** 2, keep2))
        if i.size == 0:
            return none
        # the least such bound of every owner: the radius of its search
        own = owner[i]
        rad = np.full(int(owner.max()) + 1, np.inf)
        np.minimum.at(rad, own, np.sqrt(np.maximum(d2, 0.0)))
        sel = np.flatnonzero(np.isfinite(rad)[owner])                  # rows of those owners
        i, fr = self._pairs(tree.query_ball_point(
            gq[sel], r=rad[owner[sel]] * (1.0 + 1e-9) + 1e-12))
        if i.size == 0:
            return none
        i = sel[i]
        i, fr, d2 = self._within(parts, rows, i, fr, np.minimum(
            rad[owner[i]] ** 2 * (1.0 + 1e-6) + 1e-12, keep2))
        if i.size == 0:
            return none
        bi, rot = owner[i], rows[i] // (self._n_rows(parts) // self.shape[1])
        order = np.lexsort((self._col[fr], rot, d2, bi))
        first = order[np.r_[True, bi[order][1:] != bi[order][:-1]]]    # the best of each
        return bi[first], rows[i[first]], fr[first], d2[first]

    def _within(self, parts, rows, i, fr, lim2) -> tuple:
        """The pairs (row ``rows[i[k]]``, frame ``fr[k]``) whose squared bound is within
        ``lim2`` (one per pair), with their bounds: the cheaper bound of the first ``q``
        global coefficients (:meth:`_bounds_at`) first, the whole bound of the pairs that
        pass it."""
        q = self._index()[1]
        lo = self._bounds_at(parts, rows[i], fr, q=q)
        ok = lo <= lim2 * (1.0 + 1e-9)
        i, fr, lim2 = i[ok], fr[ok], lim2[ok]
        d2 = self._bounds_at(parts, rows[i], fr)
        ok = d2 <= lim2
        return i[ok], fr[ok], d2[ok]

    def _ball(self, parts, row: int) -> np.ndarray:
        """The frames within ``tau`` of the row ``row`` of ``parts`` (the k-d tree's ball in
        the first ``q`` coordinates, then their bounds): where the nearest frame at that
        rotation lies when a match there is recognized (:meth:`_finish`)."""
        return self._balls(parts, np.array([int(row)]))[0]

    def _balls(self, parts, rows: np.ndarray) -> list:
        """:meth:`_ball` of every row of ``rows``, one search and one set of bounds; the
        projections of the rows beside them (their rotations -1, +1, which :meth:`_finish`
        reads) computed with them."""
        tree, q, tau, _ = self._index()
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if not isinstance(parts, tuple):
            w = self.shape[1]
            B = self._n_rows(parts) // w
            s, b = rows // B, rows % B
            self.take(parts, np.concatenate([((s + d) % w) * B + b for d in (-1, 0, 1)]))
        i, fr = self._pairs(tree.query_ball_point(self._gq(parts)[rows],
                                                  r=tau * (1.0 + 1e-9) + 1e-12))
        if i.size == 0:
            return [fr] * rows.size
        d2 = self._bounds_at(parts, rows[i], fr)
        ok = d2 <= tau * tau * (1.0 + 1e-9) + 1e-12
        i, fr = i[ok], fr[ok]
        return np.split(fr, np.searchsorted(i, np.arange(1, rows.size)))

    def _recognition(self, y: np.ndarray, parts) -> ViewMatch | None:
        tree, q, tau, _ = self._index()
        if tree is None or not np.isfinite(tau):
            vm = self.match(y)
            return vm if vm.recognized else None
        w = self.shape[1]
        _, rows, fr, d2 = self._near_best(parts, np.arange(w), np.zeros(w, dtype=np.int64))
        if rows.size == 0:
            return None
        s = int(rows[0])
        if np.sqrt(max(float(d2[0]), 0.0)) > self._gap_near(int(fr[0])) * (1.0 + 1e-9):
            return None                 # the match is this pair, and it is not within the gap
        return self._finish(y, parts, s, self._ball(parts, s))

    def _recognition_near(self, Y, parts, yy: np.ndarray, near: list) -> list:
        """:meth:`recognition` with ``near`` of the images ``Y`` (B, H, W) whose stacked
        projections are ``parts`` (rotation s of image b in row ``s B + b``,
        :meth:`prepare_many`; one image: row s) and squared norms ``yy`` (B,)."""
        tree, q, tau, _ = self._index()
        w = self.shape[1]
        B = len(Y)
        out: list = [None] * B
        if tree is None or not np.isfinite(tau):
            for b in range(B):
                vm = self.match(Y[b])
                out[b] = vm if vm.recognized else None
            return out
        gq = self._gq(parts)
        cols = np.arange(w)
        # 1. the training image itself: a bound within 1e-6 ||y|| at any rotation
        rid = 1e-6 * np.sqrt(yy)
        i, fr = self._screen(gq, np.tile(rid * (1.0 + 1e-6) + 1e-12, w))
        done = np.zeros(B, dtype=bool)
        ident = []
        if i.size:
            d2 = self._bounds_at(parts, i, fr)
            img, rot = i % B, i // B
            for b in np.unique(img):
                sel = np.flatnonzero(img == b)
                k = sel[self._first(d2[sel], rot[sel], fr[sel])]
                if np.sqrt(max(float(d2[k]), 0.0)) > rid[b] * (1.0 + 1e-6):
                    continue
                done[b] = True
                if np.sqrt(max(float(d2[k]), 0.0)) <= self._gap_near(int(fr[k])) * (1.0 + 1e-9):
                    at = sel[rot[sel] == rot[k]]
                    ident.append((int(b), int(rot[k]), fr[at]))
        if ident and not isinstance(parts, tuple):       # the rows _finish reads, at once
            self.take(parts, np.array([((s + d) % w) * B + b for b, s, _ in ident
                                       for d in (-1, 0, 1)], dtype=np.int64))
        for b, s, cand in ident:
            out[b] = self._finish(Y[b], self._slice(parts, b, B), s, cand)
        # 2. the rotations within 2 columns of the compass's shift, to tau
        rows, owner = [], []
        for b in np.flatnonzero(~done):
            sh = near[b]() if callable(near[b]) else near[b]
            if sh is None:
                continue
            d = np.abs((cols - float(sh) + 0.5 * w) % w - 0.5 * w)
            rows.append(cols[d <= 2.0 + 1e-9] * B + b)
            owner.append(np.full(rows[-1].size, b))
        if not rows:
            return out
        rows, owner = np.concatenate(rows), np.concatenate(owner)
        best = []
        for b, r, f, d2k in zip(*self._near_best(parts, rows, owner), strict=True):
            dn = float(np.sqrt(max(float(d2k), 0.0)))
            if dn <= self._gap_near(int(f)) * (1.0 + 1e-9):
                best.append((int(b), int(r) // B, int(r), int(f), float(d2k), dn))
            # else the best near pair, and it is not within the gap
        # 3. no pair at the other rotations as near (it would be the match, away from the
        # compass): frames within the match's own distance there, for all those images at
        # once (a pair at the rim of the screen is no nearer than the match either way)
        fin = []
        if best:
            other = [np.setdiff1d(cols, rows[owner == b] // B) for b, *_ in best]
            pts = np.concatenate([o * B + c[0] for o, c in zip(other, best, strict=True)])
            who = np.repeat(np.arange(len(best)), [o.size for o in other])
            dns = np.array([c[5] for c in best])
            j2, f2 = self._screen(gq[pts], dns[who] * (1.0 + 1e-6) + 1e-12)
            e2 = self._bounds_at(parts, pts[j2], f2) if j2.size else np.zeros(0)
            k2 = who[j2]
            ok = e2 <= np.array([c[4] for c in best])[k2]
            for k, (b, s, r, f, d2k, _) in enumerate(best):
                sel = ok & (k2 == k)
                if sel.any():
                    allr = np.r_[pts[j2[sel]] // B, s]
                    alld = np.r_[e2[sel], d2k]
                    allf = np.r_[f2[sel], f]
                    if self._first(alld, allr, allf) != allr.size - 1:
                        continue
                fin.append((b, s, r))
        if fin:
            balls = self._balls(parts, np.array([r for _, _, r in fin]))
            for (b, s, _), cand in zip(fin, balls, strict=True):
                out[b] = self._finish(Y[b], self._slice(parts, b, B), s, cand)
        return out

    def _finish(self, y: np.ndarray, parts, s: int, cand: np.ndarray) -> ViewMatch | None:
        """The :class:`ViewMatch` at rotation ``s`` as :meth:`match` gives it, from the frames
        ``cand`` (positions in the frame list) that can be nearest there: the frame of least
        bound (:meth:`_at`); the distances to every frame at ``s`` when asked for.  None
        unless :attr:`~ViewMatch.recognized`."""
        w = self.shape[1]
        cols = np.unique(self._col[np.asarray(cand, dtype=np.int64)])
        rows = np.array(sorted({(s - 1) % w, s, (s + 1) % w}))
        near = self.take(parts, rows)          # the rotations s - 1, s, s + 1: all it reads
        si = int(np.flatnonzero(rows == s)[0])
        D2 = self._squared(near, rows=np.array([si]), cols=cols)
        j = int(self._order[cols[int(np.argmin(D2[0]))]])
        dist, off, identical = self._at(y, near, s, j, rows)

        def row() -> np.ndarray:
            out = np.empty(self.n)
            d2 = self._squared(near)[si]
            out[self._order] = np.sqrt(np.maximum(d2, 0.0))
            return out
        vm = ViewMatch(s, j, dist, self._gap_near(j), row, off, identical)
        return vm if vm.recognized else None

    def _at(self, y: np.ndarray, parts, s: int, j: int, rows=None
            ) -> tuple[float, float, bool]:
        """The match of frame ``j`` at rotation ``s``: its distance (the bound, from the
        differences of the projections rather than the expanded products, which leave the
        bound of the training view itself at the rounding of ``||g||^2``), whether the view
        is the training image itself (``distance <= 1e-6 ||y||``) and, if not, the
        sub-column offset: the vertex of the parabola through the squared bounds at
        ``s - 1``, ``s``, ``s + 1``.  ``rows`` (increasing): the rotations ``parts`` holds,
        if not all of them."""
        w = self.shape[1]
        rot = np.array([(s - 1) % w, s, (s + 1) % w])
        if rows is not None:
            rot = np.searchsorted(rows, rot)
        a, b, c = (float(max(v, 0.0)) for v in self._bounds_at(parts, rot, np.full(3, j)))
        dist = float(np.sqrt(b))
        identical = dist <= 1e-6 * float(np.sqrt(np.einsum("ij,ij->", y, y)))
        off = 0.0
        if not identical:
            den = a - 2.0 * b + c
            off = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 0 else 0.0
        return dist, off, identical

    def _bounds_at(self, parts, srot: np.ndarray, fr: np.ndarray, q: int | None = None
                   ) -> np.ndarray:
        """The squared bounds (:meth:`distances`) of the pairs (projection row ``srot[i]``,
        frame ``fr[i]``), computed for those pairs only: the members of all aspects of one
        dimension at once (their coefficients gathered from the stacked coefficients of
        :meth:`_parts`).  ``q``: the global coefficients' part from the first ``q`` of them
        only, a smaller lower bound (the aspects' parts are the same)."""
        if isinstance(parts, tuple):
            g, _, e, cat = parts
        else:
            srot, inv = np.unique(srot, return_inverse=True)
            g, _, e, cat = parts.take(srot)
            srot = inv.reshape(-1)
        if q is None:
            d2 = np.sum((g[srot] - self.g[fr]) ** 2, axis=1)
        else:
            d2 = np.sum((g[srot, :q] - self.g[fr, :q]) ** 2, axis=1)
        a = self.aspect[fr]
        mem = np.flatnonzero(a >= 0)
        if mem.size:
            am, sm, fm = a[mem], srot[mem], fr[mem]
            b2 = np.empty(mem.size)
            pa = self.dims[am]
            for p in np.unique(pa):
                t = np.flatnonzero(pa == p)
                idx = self._off[am[t]][:, None] + np.arange(p)
                b2[t] = np.sum((cat[sm[t][:, None], idx] - self._mc[p][fm[t]]) ** 2, axis=1)
            b2 += (np.sqrt(e[sm, am]) - self.rho[fm]) ** 2 * self._rho_ok[fm]
            d2[mem] = np.maximum(d2[mem], b2)
        t = np.flatnonzero(a < 0)
        if t.size and self._has_rho and self.A:
            phi = np.sqrt(e[srot[t]]).min(axis=1)
            t2 = (phi - self.rho[fr[t]]) ** 2 * self._rho_ok[fr[t]]
            d2[t] = np.maximum(d2[t], t2)
        return d2

    # ------------------------------------------------------------------ projections
    def projections(self, image) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """At every rotation s of ``image``: the global coefficients (W, P), the coefficients
        in every aspect (list of (W, p_a)) and the squared residual norms in every aspect
        (W, A) of ``np.roll(image, s, axis=1)``."""
        return self._projections(image)[:3]

    def _projections(self, image):
        """:meth:`projections` and the aspects' coefficients side by side (W, sum p_a)."""
        y = np.asarray(image, dtype=np.float64)
        if y.shape != self.shape:
            raise HierlocError(f"ViewMatcher: expected an image {self.shape}, got {y.shape}")
        w = self.shape[1]
        Y = np.conj(np.fft.rfft(y, axis=-1)).T[:, :, None]                   # (F, H, 1)
        C = np.fft.irfft(np.matmul(self._spec, Y)[..., 0], n=w, axis=0)     # (W, K)
        return self._parts(C, float(np.einsum("ij,ij->", y, y)))

    def projections_many(self, images) -> list:
        """:meth:`projections` of every image of ``images`` (B, H, W): one FFT and one
        product per column frequency for all of them."""
        parts, yy = self.prepare_many(images)
        w = self.shape[1]
        return [self.take(parts, np.arange(w) * yy.size + b)[:3] for b in range(yy.size)]

    def prepare_many(self, images):
        """:meth:`prepare` of every image of ``images`` (B, H, W) as one set of parts whose
        rows are the B W rotations of all images (rotation s of image b in row ``s B + b``),
        and the images' squared norms (B,): one FFT and one product per column frequency
        for all of them, a row's projections computed when it is read
        (:class:`StackedProjections`)."""
        Y = np.asarray(images, dtype=np.float64)
        if Y.ndim != 3 or Y.shape[1:] != self.shape:
            raise HierlocError(f"ViewMatcher: expected images (B, {self.shape[0]}, "
                               f"{self.shape[1]}), got {Y.shape}")
        if self._spec_t is None:
            self._spec_t = np.ascontiguousarray(self._spec.transpose(0, 2, 1))   # (F, H, K)
        R = np.fft.rfft(Y, axis=-1).transpose(2, 0, 1)                      # (F, B, H)
        S = np.conjugate(R, out=np.empty(R.shape, dtype=np.complex128))
        F, B, K = S.shape[0], S.shape[1], self._spec_t.shape[2]
        prod = np.empty((B, F, K), dtype=np.complex128)                     # image by image
        np.matmul(S, self._spec_t, out=prod.transpose(1, 0, 2))
        yy = np.einsum("bij,bij->b", Y, Y)
        return StackedProjections(self, prod, yy, int(min(self.P, 8))), yy

    def _twiddles(self) -> np.ndarray:
        """(W, F) the inverse real DFT's factors ``c_f exp(2 pi i f s / W)`` at every
        rotation s (:class:`StackedProjections`), the angle from ``f s mod W``."""
        if self._tw is None:
            w = self.shape[1]
            f = np.arange(w // 2 + 1)
            c = np.full(f.size, 2.0 / w)
            c[0] = 1.0 / w
            if w % 2 == 0:
                c[-1] = 1.0 / w
            k = (np.arange(w)[:, None] * f[None, :]) % w
            self._tw = c * np.exp(2j * np.pi * k / w)
        return self._tw

    def _parts(self, C: np.ndarray, yy):
        P, A = self.P, self.A
        g = C[:, :P] - self._gm
        e = yy - 2.0 * C[:, P:P + A] + self._mm                              # ||x_s - m_a||^2
        cs = []
        for a in range(A):
            ca = C[:, P + A + self._off[a]: P + A + self._off[a + 1]] - self._um[a]
            e[:, a] -= np.einsum("ij,ij->i", ca, ca)
            cs.append(ca)
        cat = np.concatenate(cs, axis=1) if cs else np.zeros((C.shape[0], 0))
        return g, cs, np.maximum(e, 0.0), cat

    def distances(self, image) -> np.ndarray:
        """(W, n) the lower bound (class docstring) on ``||roll(image, s) - x_j||`` for every
        rotation s and training frame j."""
        out = np.empty((self.shape[1], self.n))
        out[:, self._order] = np.sqrt(np.maximum(self._squared(self._projections(image)), 0.0))
        return out

    def _squared(self, parts, rows=None, dtype=np.float64, cols=None) -> np.ndarray:
        """(len(rows), n) the squared bounds at the rotations ``rows`` (all by default) from
        :meth:`projections`' ``parts``, frames in the order ``_order`` (aspect blocks), in
        ``dtype``; rounding may leave them a little below zero.  ``cols`` (increasing): only
        those columns of the order."""
        if rows is None and isinstance(parts, tuple):
            g, cs, e, _ = parts
        else:
            g, cs, e, _ = self.take(parts, np.arange(self._n_rows(parts)) if rows is None
                                    else rows)
        one = np.ones((g.shape[0], 1))
        gt, bt = self._products[np.dtype(dtype)]
        b = self._block
        nm = int(b[self.A])
        lo, hi = nm, int(b[self.A + 1])
        if cols is None:
            cols = slice(None)
            mcols, k = slice(None, nm), nm
            tcols = np.arange(lo, hi)
            tk = slice(lo, hi)
        else:
            cols = np.asarray(cols, dtype=np.int64)
            k = int(np.searchsorted(cols, nm))
            mcols = cols[:k]
            tcols = cols[k:]
            tk = slice(k, cols.size)
        q = np.concatenate([g, np.einsum("ij,ij->i", g, g)[:, None], one], axis=1)
        d2 = q.astype(dtype, copy=False) @ gt[:, cols]
        r = np.sqrt(e)                                                         # (m, A)
        if k:
            cn = np.stack([np.einsum("ij,ij->i", c, c) for c in cs], axis=1)  # (m, A)
            q = np.concatenate([np.concatenate([cs[a], r[:, a:a + 1]], axis=1)
                                for a in range(self.A)] + [cn, e, one], axis=1)
            np.maximum(d2[:, :k], q.astype(dtype, copy=False) @ bt[:, mcols], out=d2[:, :k])
        if tcols.size and self._has_rho and self.A:
            phi = r.min(axis=1)
            t2 = (phi[:, None] - self.rho[self._order[tcols]][None, :]) ** 2 * \
                self._rho_w[tcols]
            np.maximum(d2[:, tk], t2.astype(dtype, copy=False), out=d2[:, tk])
        return d2

    def member_distances(self, x, a: int, view: ViewProjections | None = None) -> np.ndarray:
        """(n_a,) the lower bounds (class docstring) from the aligned view ``x`` (D,) to the
        members of aspect ``a``, at this one rotation.  ``view``: the view's projections if
        known (:meth:`view_at` of its rotation; the same numbers from the FFT products),
        else they are computed from ``x``."""
        if view is not None:
            g, c = view.g, view.c[a]
            r = float(np.sqrt(max(float(view.e[a]), 0.0)))
        else:
            x = np.asarray(x, dtype=np.float64).reshape(-1)
            g = self._V.T @ (x - self._g_mean)
            y = x - self._M[a]
            c = self._U[a].T @ y
            r = float(np.sqrt(max(float(y @ y) - float(c @ c), 0.0)))
        gm, rho, ok = self._member_arrays(a)
        d2 = np.sum((gm - g) ** 2, axis=1)
        b2 = np.sum((self.c[a] - c) ** 2, axis=1) + (rho - r) ** 2 * ok
        return np.sqrt(np.maximum(np.maximum(d2, b2), 0.0))

    def _member_arrays(self, a: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Aspect ``a``'s members' global coefficients, residual norms and whether those
        are known, side by side (gathered once per aspect)."""
        if self._member_g[a] is None:
            pos = self.members[a]
            self._member_g[a] = (np.ascontiguousarray(self.g[pos]), self.rho[pos],
                                 self._rho_ok[pos])
        return self._member_g[a]

    def member_match_many(self, g: np.ndarray, cs: list, e: np.ndarray, a) -> np.ndarray:
        """(F,) the member (local index) of least :meth:`member_distances` in the aspect
        ``a[i]`` of each of F aligned views whose projections are ``g`` (F, P), ``cs`` (list
        of A (F, p_a)) and ``e`` (F, A) (:meth:`take`'s rows): the views of one aspect
        against its members at once, element by element :meth:`member_distances`'
        arithmetic."""
        a = np.asarray(a, dtype=np.int64).reshape(-1)
        out = np.empty(a.size, dtype=np.int64)
        for asp in np.unique(a):
            i = np.flatnonzero(a == asp)
            gm, rho, ok = self._member_arrays(asp)
            r = np.sqrt(np.maximum(e[i, asp], 0.0))[:, None]                  # (f, 1)
            d2 = np.sum((gm[None] - g[i][:, None]) ** 2, axis=2)             # (f, n_a)
            b2 = np.sum((self.c[asp][None] - cs[asp][i][:, None]) ** 2, axis=2) + \
                (rho - r) ** 2 * ok
            out[i] = np.argmin(np.sqrt(np.maximum(np.maximum(d2, b2), 0.0)), axis=1)
        return out

    def gap(self, j: int) -> float:
        """Half the lower-bound distance from training frame ``j`` to its nearest other
        training frame (the same bounds between stored frames: the global coefficients; the
        aspect's coefficients and residual norms for two members of one aspect; the distances
        to the nearest aspect subspace for two transitional frames)."""
        j = int(j)
        if not np.isnan(self._gap[j]):
            return float(self._gap[j])
        if self.n < 2:
            self._gap[j] = np.inf
            return np.inf
        d2 = np.sum((self.g - self.g[j]) ** 2, axis=1)
        a = int(self.aspect[j])
        rho, ok = self.rho, self._rho_ok
        if a >= 0:
            pos = self.members[a]
            k = int(np.flatnonzero(pos == j)[0])
            b2 = np.sum((self.c[a] - self.c[a][k]) ** 2, axis=1)
            b2 = b2 + (rho[pos] - rho[j]) ** 2 * (ok[pos] & ok[j])
            d2[pos] = np.maximum(d2[pos], b2)
        elif self._has_rho:
            t = self.trans
            d2[t] = np.maximum(d2[t], (rho[t] - rho[j]) ** 2 * (ok[t] & ok[j]))
        d2[j] = np.inf
        self._gap[j] = 0.5 * float(np.sqrt(max(float(d2.min()), 0.0)))
        return float(self._gap[j])

    def match(self, image) -> ViewMatch:
        """The rotation and training frame of least lower-bound distance (ties: the first
        rotation, then the aspects in order, transitional frames last).

        All rotations and frames are screened in single precision; the 8 rotations of least
        screened bound, and their neighbours, are scored again in double precision, and the
        least of those is the match (the bound of the training view itself is zero,
        single-precision rounding of the products of norms about ``1e-7 ||g||^2``)."""
        y = np.asarray(image, dtype=np.float64)
        parts = self._projections(y)
        w = self.shape[1]
        best = self._squared(parts, dtype=np.float32).min(axis=1)               # (W,)
        k = min(8, w)
        cand = np.sort(np.argpartition(best, k - 1)[:k])
        rows = np.unique(np.concatenate([cand - 1, cand, cand + 1]) % w)
        d2 = self._squared(parts, rows=rows)                                   # exact
        inc = np.isin(rows, cand)
        sub = np.where(inc[:, None], d2, np.inf)
        i, kk = np.unravel_index(int(np.argmin(sub)), sub.shape)
        s = int(rows[i])
        j = int(self._order[kk])
        row = np.empty(self.n)
        row[self._order] = np.sqrt(np.maximum(d2[i], 0.0))
        dist, off, identical = self._at(y, parts, s, j)
        return ViewMatch(s, j, dist, self.gap(j), row, off, identical)
