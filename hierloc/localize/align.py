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

Heavy occlusion (60%) defeats both steps: the plain FFT residual is dominated by the occluders and
the trimmed refits start from that corrupted plain fit (measured on the office test run, const
fill: the true rotation among the 6 FFT candidates for 33% of the frames, the trimmed score over
ALL rotations right for 23%).  :class:`MatchCompass` adds candidates that do not go through a
least-squares fit at all: for every rotation and every aspect mean image the number of pixels
whose grey level matches (the ``K1 |C|`` term of the MDL savings of Jogan et al. Sect. 3.2 with the
aspect mean as the model), counted for all W rotations at once by FFT cross-correlation of
grey-level indicator images; an occluded pixel simply does not count.  Its best rotation was
right for 46-50% of the same frames, one of its 4 best local maxima for 64-67%.

Convention (hierloc.compass): the aligned query is ``np.roll(image, round(shift), axis=1)``
and the robot's heading in the map frame is ``heading_from_shift(shift, W)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erfinv

from hierloc._util import HierlocError
from hierloc.compass import RotationScorer, heading_from_shift, wrap_shift

__all__ = ["QueryAligner", "MatchCompass", "roll_columns"]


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
        self._ridge = 1e-8

    # ------------------------------------------------------------------ pieces
    def residuals(self, image: np.ndarray) -> np.ndarray:
        """Plain eq. A.1 residual of every shift, (W,)."""
        return self.scorer.residuals(image)

    def candidates(self, r: np.ndarray, extra=()) -> np.ndarray:
        """The deepest circular local minima of ``r`` (at most ``n_candidates``) + ``extra``."""
        w = r.shape[0]
        mins = deepest_minima(r, self.n_candidates)
        if extra is not None and len(extra):
            mins = np.concatenate([mins, np.asarray(extra, dtype=np.int64) % w])
        return np.unique(mins)

    def robust_scores(self, image: np.ndarray, shifts: np.ndarray,
                      theta: float | None = None) -> tuple[np.ndarray, float]:
        """Truncated-quadratic scores of the rotations ``shifts`` of ``image`` and the common
        threshold used (derived from the candidates unless ``theta`` is given)."""
        w = self.shape[1]
        cols = (self._cols[None, :] - np.asarray(shifts)[:, None]) % w      # roll by s
        X = image.astype(np.float32, copy=False)[self._rows][:, cols].transpose(1, 0, 2)
        X = X.reshape(len(shifts), -1)                                      # (C, S)
        Y = X - self._mean
        if self.dim == 0:
            R = Y
        else:
            c = Y @ self._U                                                 # (C, k)
            R = Y - c @ self._U.T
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
        r = self.residuals(img)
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
