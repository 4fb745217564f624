"""Scoring every rotation of a panorama against an eigenspace (Štivec et al., Appendix A.1).

Shift and heading convention (binding for the whole compass and its users)
--------------------------------------------------------------------------
A candidate *shift* ``s`` (in columns) means the image rotated by ``np.roll(image, s,
axis=1)``: the aligned image is the input rolled by ``+s`` columns.  By DATASET.md a robot
turned by ``+a`` radians sees its content shifted by ``-a*W/(2*pi)`` columns, so an image
rolled by ``s`` columns back into the reference was taken at heading ``+2*pi*s/W`` in that
reference::

    heading = wrap_angle(2*pi*shift/W)      # radians CCW, in [-pi, pi) (hierloc.angles)

Shifts are wrapped by :func:`hierloc.angles.wrap_shift` to ``(-W/2, W/2]``.

Scoring all rotations at once
-----------------------------
For the rotation ``x_s`` of an image ``x`` and an eigenspace (mean ``m``, orthonormal basis
``U``), the squared residual of eq. A.1 is::

    r(s) = ||x||^2 - 2 x_s.m + ||m||^2 - sum_k (x_s.u_k - m.u_k)^2

``x_s.m`` and ``x_s.u_k`` for every ``s`` are circular cross-correlations along the columns,
summed over the rows; they are computed for all ``W`` shifts at once with a real FFT along
axis 1 (``irfft(sum_rows(M_f * conj(X_f)))``).  The cost per image is ``O(p H W log W)``
instead of ``O(p H W^2)`` for rotating and projecting ``W`` times.  The best integer shift is
refined below one column by fitting a parabola through the residuals at ``s-1, s, s+1``.

Column weights by the direction of travel (:func:`column_weights`): the travel weights are
rolled onto the measured direction of motion in the robot's frame (reusing the eigenspace's
weighted matrices, :meth:`RotationScorer.residuals_rolled_weights`), since translational
parallax vanishes only there.  Under occlusion the best FFT candidates are re-scored with
robust coefficients (``CompassParams.robust``, :func:`_robust_choice`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hierloc._util import HierlocError
from hierloc.angles import wrap_angle, wrap_shift
from hierloc.compass.params import CompassParams
from hierloc.subspace.robust import RobustParams, robust_coefficients

__all__ = [
    "RotationScorer",
    "best_shifts",
    "column_weights",
    "heading_from_shift",
    "refine_shifts",
    "rotation_residuals",
    "rotation_residuals_batch",
    "shift_from_heading",
    "turn_columns",
    "windowed_shift",
]

_ORTHO_TOL = 1e-3
#: hill-climbing steps of the robust re-scoring around its best candidate
_MAX_ROBUST_STEPS = 4


# ----------------------------------------------------------------------------- conventions


def heading_from_shift(shift, width: int):
    """Heading (radians CCW, in ``[-pi, pi)``) of an image aligned by
    ``np.roll(image, shift, axis=1)``: ``wrap_angle(2 pi shift / W)``."""
    return wrap_angle(2.0 * np.pi * np.asarray(shift, dtype=np.float64) / int(width))


def shift_from_heading(heading, width: int):
    """Inverse of :func:`heading_from_shift`: ``wrap_angle(heading) W / (2 pi)``, columns in
    ``[-W/2, W/2)``."""
    return wrap_angle(heading) * int(width) / (2.0 * np.pi)


def turn_columns(turn: float, width: int) -> float:
    """Columns by which a turn of ``turn`` radians moves the compass shift, not wrapped (a
    shift plus this is where the view of a turned robot aligns)."""
    return float(turn) * int(width) / (2.0 * np.pi)


# ----------------------------------------------------------------------------- validation


def _as_image(image, name: str = "image") -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise HierlocError(f"{name}: expected a 2-D panorama (H, W), got shape {arr.shape}")
    return _check_values(arr, name)


def _stack(images, name: str) -> np.ndarray:
    """``images`` as an array of shape (n, H, W) with n >= 1, else one clear error."""
    arr = np.asarray(images)
    if arr.ndim != 3:
        raise HierlocError(
            f"{name}: expected a stack of panoramas (n, H, W), got shape {arr.shape}"
        )
    if arr.shape[0] == 0:
        raise HierlocError(f"{name}: expected at least one panorama, got an empty stack")
    return arr


def _as_images(images, name: str = "images") -> np.ndarray:
    return _check_values(_stack(images, name), name)


class Float64Rows:
    """A stack of panoramas ``(n, H, W)`` read as float64 one index or slice at a time.

    ``rows[i]`` and ``rows[a:b]`` are ``float64`` arrays, bit for bit those of
    ``images.astype(np.float64)[...]`` (a float32 value converts exactly), so the compass's
    arithmetic is the same as on a full float64 copy, which for a run of 12,000 panoramas of
    48 x 192 pixels would be 0.9 GB held beside the images."""

    def __init__(self, images: np.ndarray):
        self._a = images
        self.shape = images.shape
        self.ndim = images.ndim

    def __len__(self) -> int:
        return int(self.shape[0])

    def __getitem__(self, key) -> np.ndarray:
        return np.asarray(self._a[key], dtype=np.float64)


_FINITE_CHUNK = 1024       # panoramas checked for NaN / inf at once


def _as_image_rows(images, name: str = "images") -> Float64Rows:
    """:func:`_as_images`'s checks without its float64 copy: the stack as
    :class:`Float64Rows` (finiteness checked in chunks of :data:`_FINITE_CHUNK` panoramas)."""
    arr = _stack(images, name)
    _check_values(arr[:1], name)
    if arr.dtype.kind == "f":
        for a in range(0, arr.shape[0], _FINITE_CHUNK):
            if not np.all(np.isfinite(arr[a:a + _FINITE_CHUNK])):
                raise HierlocError(f"{name}: contains NaN or infinite values")
    return Float64Rows(arr)


def _check_values(arr: np.ndarray, name: str) -> np.ndarray:
    if arr.size == 0:
        raise HierlocError(f"{name}: empty array of shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise HierlocError(f"{name}: expected numbers, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise HierlocError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    if arr.shape[-1] < 3:
        raise HierlocError(f"{name}: expected at least 3 columns (W >= 3), got shape {arr.shape}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise HierlocError(f"{name}: contains NaN or infinite values")
    return arr


def _as_eigenspace(
    mean, basis, shape: tuple[int, int], check_orthonormal: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    d = h * w
    m = np.asarray(mean)
    if m.ndim != 1 or m.shape[0] != d:
        raise HierlocError(
            f"mean: expected shape ({d},) for {h}x{w} panoramas, got shape {m.shape}"
        )
    u = np.asarray(basis)
    if u.ndim == 1 and u.size == 0:
        u = u.reshape(d, 0)
    if u.ndim != 2 or u.shape[0] != d:
        raise HierlocError(
            f"basis: expected shape ({d}, p) for {h}x{w} panoramas, got shape {u.shape}"
        )
    m = _finite(m, "mean")
    u = _finite(u, "basis")
    if check_orthonormal and u.shape[1]:
        gram = u.T @ u
        err = float(np.max(np.abs(gram - np.eye(u.shape[1]))))
        if err > _ORTHO_TOL:
            raise HierlocError(
                f"basis: expected orthonormal columns (U^T U = I), deviation {err:.2g}"
            )
    return m, u


def _finite(arr: np.ndarray, name: str) -> np.ndarray:
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise HierlocError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise HierlocError(f"{name}: contains NaN or infinite values")
    return arr


def _eigenspace_arrays(eigenspace) -> tuple[np.ndarray, np.ndarray]:
    """(mean, basis) of an eigenspace-like object or a ``(mean, basis)`` pair."""
    if isinstance(eigenspace, tuple) and len(eigenspace) == 2:
        return eigenspace
    for mean_attr, basis_attr in (("mean", "basis"), ("mean_", "basis_")):
        if hasattr(eigenspace, mean_attr) and hasattr(eigenspace, basis_attr):
            return getattr(eigenspace, mean_attr), getattr(eigenspace, basis_attr)
    raise HierlocError(
        "eigenspace: expected an object with mean/basis (or mean_/basis_) or a "
        f"(mean, basis) pair, got {type(eigenspace).__name__}"
    )


# ----------------------------------------------------------------------------- FFT scoring core


class RotationScorer:
    """Squared residuals of all circular column shifts against one eigenspace.

    The FFTs of the mean and the eigenimages are computed once here, so scoring
    many images against the same eigenspace costs one ``rfft`` per image plus a
    small per-frequency matrix product.

    With ``weights`` (one per column of the *input* image, i.e. in the robot's
    frame, see :func:`column_weights`) the residual of shift ``s`` is the weighted
    least-squares residual ``min_c sum_px w (x_s - m - U c)^2`` where each pixel
    keeps the weight of the column it came from.  Everything it needs (``U^T W_s
    U``, ``U^T W_s (x_s - m)``) is again a circular correlation along the columns,
    so all shifts are still scored at once by FFT (plus ``W`` small ``p x p``
    solves, precomputed per eigenspace).

    Parameters
    ----------
    mean : (D,) array
    basis : (D, p) array with orthonormal columns (``p`` may be 0)
    shape : (H, W) with ``H * W == D``
    check_orthonormal : bool, default True
        Verify ``U^T U = I`` (costs ``O(D p^2)``; the compass skips it for the
        eigenspaces it builds itself).
    weights : (W,) array of positive numbers, or None (all ones)
    """

    def __init__(
        self,
        mean,
        basis,
        shape: tuple[int, int],
        check_orthonormal: bool = True,
        weights=None,
    ):
        h, w = int(shape[0]), int(shape[1])
        if h < 1 or w < 3:
            raise HierlocError(f"shape: expected (H, W) with H >= 1, W >= 3, got {shape}")
        self.shape = (h, w)
        m, u = _as_eigenspace(mean, basis, self.shape, check_orthonormal)
        self.dim = p = u.shape[1]
        # Row 0 the mean, rows 1..p the eigenimages: (p+1, H, W) -> (F, p+1, H).
        stack = np.concatenate([m[None, :], u.T], axis=0).reshape(p + 1, h, w)
        self._stack_f = np.ascontiguousarray(np.fft.rfft(stack, axis=-1).transpose(2, 0, 1))
        self._weights = None
        if weights is not None:
            wt = _finite(np.asarray(weights), "weights")
            if wt.shape != (w,) or np.any(wt <= 0):
                raise HierlocError(
                    f"weights: expected {w} positive numbers (one per column), got shape "
                    f"{wt.shape}" + ("" if wt.shape != (w,) else " with values <= 0")
                )
            self._weights = wt
            # G_s[k, l] = sum_px w[j - s] S_k S_l: correlate the column sums of S_k S_l with w.
            cols = np.ascontiguousarray(stack.transpose(2, 0, 1))  # (W, p+1, H)
            prod = cols @ cols.transpose(0, 2, 1)  # (W, p+1, p+1): column sums of S_k S_l
            g = np.fft.irfft(
                np.fft.rfft(prod, axis=0) * np.conj(np.fft.rfft(wt))[:, None, None], n=w, axis=0
            )  # (W, p+1, p+1)
            self._g00 = g[:, 0, 0]
            self._gu0 = g[:, 1:, 0]  # (W, p)
            self._guu_inv = np.linalg.inv(g[:, 1:, 1:]) if p else np.zeros((w, 0, 0))
        self._mm = float(m @ m)
        self._um = u.T @ m  # (p,)

    def residuals(self, image) -> np.ndarray:
        """``(W,)`` squared residual of ``np.roll(image, s, axis=1)`` for every ``s``."""
        img = _as_image(image)
        return self._score(img[None])[0]

    def residuals_batch(self, images, chunk: int = 256) -> np.ndarray:
        """``(n, W)`` squared residuals of every shift of every image of ``images (n, H, W)``."""
        imgs = _as_images(images)
        out = np.empty((imgs.shape[0], self.shape[1]))
        for start in range(0, imgs.shape[0], chunk):
            out[start : start + chunk] = self._score(imgs[start : start + chunk])
        return out

    def _correlate(self, imgs: np.ndarray) -> np.ndarray:
        """``(n, p+1, W)``: ``x_s . S_k`` for every shift ``s`` (``S_0`` the mean)."""
        xf = np.fft.rfft(imgs, axis=-1)  # (n, H, F)
        # corr[f, k, n] = sum_h S_k[h, f] conj(X_n[h, f]);  irfft gives x_s . S_k for all s.
        corr_f = self._stack_f @ np.conj(xf).transpose(2, 1, 0)  # (F, p+1, n)
        return np.fft.irfft(corr_f, n=self.shape[1], axis=0).transpose(2, 1, 0)

    def residuals_rolled_weights(self, image, column: int) -> np.ndarray:
        """:meth:`residuals` with this scorer's weights rolled by ``column`` columns.

        The weights ``np.roll(weights, column)`` put the weight of column 0 on
        column ``column`` of the input image (e.g. the direction of travel).  The
        per-eigenspace matrices are reused: with ``w[j] = w0[j - c]`` the weighted
        Gram matrix of shift ``s`` is that of shift ``s + c`` under ``w0``.
        """
        img = _as_image(image)
        if self._weights is None:
            raise HierlocError("residuals_rolled_weights: this scorer has no column weights")
        return self._score(img[None], np.array([int(column)]))[0]

    def _score(self, imgs: np.ndarray, columns=None) -> np.ndarray:
        if imgs.shape[1:] != self.shape:
            raise HierlocError(
                f"image: expected panoramas of shape {self.shape} for this eigenspace, "
                f"got {imgs.shape[1:]}"
            )
        if self._weights is not None:
            return self._score_weighted(imgs, columns)
        corr = self._correlate(imgs)
        xm = corr[:, 0, :]  # (n, W)
        xu = corr[:, 1:, :] - self._um[None, :, None]  # (n, p, W)
        xx = np.einsum("nhw,nhw->n", imgs, imgs)
        return xx[:, None] - 2.0 * xm + self._mm - np.einsum("npw,npw->nw", xu, xu)

    def _score_weighted(self, imgs: np.ndarray, columns=None) -> np.ndarray:
        w = self.shape[1]
        if columns is None:
            xw = imgs * self._weights  # each pixel carries the weight of its own column
            idx = np.broadcast_to(np.arange(w), (imgs.shape[0], w))
        else:
            cols = np.asarray(columns, dtype=int) % w
            xw = imgs * self._weights[(np.arange(w)[None, :] - cols[:, None]) % w][:, None, :]
            idx = (np.arange(w)[None, :] + cols[:, None]) % w  # G of shift s is G0 of s + c
        corr = self._correlate(xw)  # sum_px w[j - s] x_s S_k
        a = np.einsum("nhw,nhw->n", xw, imgs)[:, None] - 2.0 * corr[:, 0, :] + self._g00[idx]
        beta = corr[:, 1:, :].transpose(0, 2, 1) - self._gu0[idx]  # (n, W, p)
        gb = np.einsum("nwpq,nwq->nwp", self._guu_inv[idx], beta)
        return a - np.einsum("nwp,nwp->nw", beta, gb)


def column_weights(
    width: int, kind: str = "uniform", floor: float = 0.1, power: int = 1, center: float = 0.0
) -> np.ndarray | None:
    """Per-column weights in the robot's frame (column ``j`` at azimuth ``2*pi*j/W``).

    ``"uniform"``: None (all columns alike, the paper's eq. A.1).  ``"travel"``:
    ``floor + (1 - floor) * (cos(azimuth - center)^2)^power``, largest towards the
    direction of travel ``center`` (radians in the robot frame, 0 = straight
    ahead) and its opposite.  A robot driving forward sees no translational
    parallax there (the flow ``v sin(azimuth - center) / distance`` vanishes at the
    foci of expansion and contraction), while a rotation shifts every column
    alike, so these columns carry the heading with the least bias from near
    objects on one side; a larger ``power`` narrows the two lobes.
    """
    if kind == "uniform":
        return None
    if kind == "travel":
        if not 0.0 < floor <= 1.0:
            raise HierlocError(f"floor: expected a number in (0, 1], got {floor!r}")
        if isinstance(power, bool) or not isinstance(power, (int, np.integer)) or power < 1:
            raise HierlocError(f"power: expected an integer >= 1, got {power!r}")
        phi = 2.0 * np.pi * np.arange(int(width)) / int(width) - float(center)
        return floor + (1.0 - floor) * (np.cos(phi) ** 2) ** int(power)
    raise HierlocError(f"column weighting: expected 'uniform' or 'travel', got {kind!r}")


def rotation_residuals(image, mean, basis) -> np.ndarray:
    """Squared residual (eq. A.1) of every circular column shift of ``image``.

    ``out[s]`` is ``||x_s - m||^2 - sum_k (u_k . (x_s - m))^2`` with
    ``x_s = np.roll(image, s, axis=1).ravel()``, computed for all ``W`` shifts at
    once by FFT.  ``image`` is ``(H, W)``, ``mean`` ``(H*W,)``, ``basis``
    ``(H*W, p)`` with orthonormal columns.
    """
    img = _as_image(image)
    return RotationScorer(mean, basis, img.shape).residuals(img)


def rotation_residuals_batch(images, mean, basis) -> np.ndarray:
    """:func:`rotation_residuals` for a stack ``(n, H, W)``: returns ``(n, W)``."""
    imgs = _as_images(images)
    return RotationScorer(mean, basis, imgs.shape[1:]).residuals_batch(imgs)


def refine_shifts(residuals, best=None) -> np.ndarray:
    """Sub-column offsets in ``[-0.5, 0.5]`` by a parabola through ``best-1, best, best+1``.

    ``residuals`` is ``(W,)`` or ``(n, W)``; ``best`` the integer minima (default
    the argmin).  Returns ``(n,)`` offsets (``n = 1`` for a single row).
    Neighbours wrap around circularly.  A flat or concave triple gives offset 0.
    """
    r = np.atleast_2d(np.asarray(residuals, dtype=np.float64))
    w = r.shape[-1]
    b = np.argmin(r, axis=-1) if best is None else np.atleast_1d(np.asarray(best, dtype=int))
    rows = np.arange(r.shape[0])
    r0 = r[rows, b % w]
    rm = r[rows, (b - 1) % w]
    rp = r[rows, (b + 1) % w]
    denom = rm - 2.0 * r0 + rp
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(denom > 0, 0.5 * (rm - rp) / denom, 0.0)
    return np.clip(off, -0.5, 0.5)


def best_shifts(residuals, refine: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Best shift per row of ``residuals (n, W)``: ``(float shifts (n,), integer shifts (n,))``.

    Float shifts are wrapped to ``(-W/2, W/2]``; integer shifts to ``[0, W)``.
    """
    r = np.atleast_2d(np.asarray(residuals, dtype=np.float64))
    b = np.argmin(r, axis=-1)
    off = refine_shifts(r, b) if refine else np.zeros(r.shape[0])
    return wrap_shift(b + off, r.shape[-1]), b


# ----------------------------------------------------------------------------- robust re-scoring


def _candidate_shifts(residuals: np.ndarray, n_candidates: int) -> np.ndarray:
    """The ``n_candidates`` deepest circular local minima (filled by the smallest values)."""
    r = residuals
    w = r.shape[0]
    is_min = (r <= np.roll(r, 1)) & (r <= np.roll(r, -1))
    minima = np.flatnonzero(is_min)
    minima = minima[np.argsort(r[minima], kind="stable")][:n_candidates]
    if minima.size < n_candidates:
        rest = np.setdiff1d(np.argsort(r, kind="stable"), minima, assume_unique=False)
        order = rest[np.argsort(r[rest], kind="stable")]
        minima = np.concatenate([minima, order[: n_candidates - minima.size]])
    return minima % w


def _robust_choice(
    image: np.ndarray,
    residuals: np.ndarray,
    mean: np.ndarray,
    basis: np.ndarray,
    rng: np.random.Generator,
    params: CompassParams,
) -> tuple[float, int, float]:
    """Re-score the best FFT candidates (and neighbours) robustly; (shift, int shift, error).

    Each candidate rotation gets robust coefficients (``robust_coefficients``, the
    same random pixel subsets for every candidate of one image, so that they are
    compared on equal terms).  The candidates are then compared by the truncated
    quadratic ``sum(min(r^2, theta^2))`` over all pixels with one common
    threshold ``theta`` (the smallest of the candidates' thresholds): this is the
    MDL savings ``K1 |C| - K2 xi / theta^2`` of Štivec et al. Sect. 3.2 with K1 = K2 = 1,
    up to sign and constants, so an occluded pixel costs the same at every shift.
    """
    rp = RobustParams() if params.robust_params is None else params.robust_params
    w = image.shape[1]
    seed = int(rng.integers(0, 2**63 - 1))
    fits: dict[int, Any] = {}

    def fit(shifts) -> None:
        for s in np.unique(np.asarray(shifts) % w).tolist():
            if s not in fits:
                x = np.roll(image, s, axis=1).ravel()
                fits[s] = robust_coefficients(x, mean, basis, np.random.default_rng(seed), rp)

    def scores() -> np.ndarray:
        theta = min(float(f.theta) for f in fits.values())
        out = np.full(w, np.inf)
        for s, f in fits.items():
            r = np.asarray(f.residual, dtype=np.float64)
            out[s] = float(np.sum(np.minimum(r * r, theta * theta)))
        return out

    # Stage 1: the deepest local minima of the plain residual.  Stage 2: walk to a
    # neighbour while it scores lower (the FFT minimum may be off under occlusion).
    fit(_candidate_shifts(residuals, params.n_candidates))
    best = int(np.argmin(scores()))
    for _ in range(_MAX_ROBUST_STEPS):
        fit([best - 1, best + 1])
        errors = scores()
        new = int(np.argmin(errors))
        if new == best:
            break
        best = new
    errors = scores()
    nb = errors[[(best - 1) % w, best, (best + 1) % w]]
    off = 0.0
    if params.refine and np.all(np.isfinite(nb)):
        off = float(refine_shifts(nb, 1)[0])
    return wrap_shift(best + off, w), best, float(errors[best])


# ----------------------------------------------------------------------------- one image's choice


def _choose(image, mean, basis, params, rng, column=0, prior=None) -> tuple[float, int, float]:
    """Best (float shift, integer shift, residual) of one image against (mean, basis).

    ``column``: travel column of the image (the weights are rolled there).
    ``prior``: None, or ``(predicted float shift, half-width in columns)``: only the
    shifts within the window are candidates; returns a NaN float shift when the
    best candidate lies on the window's edge (no minimum inside).
    """
    w = image.shape[1]
    weights = column_weights(w, params.weighting, params.weight_floor, params.weight_power)
    sc = RotationScorer(mean, basis, image.shape, False, weights)
    r = sc._score(image[None], None if weights is None else np.array([int(column)]))[0]
    if not params.robust:
        return windowed_shift(r, prior, params.refine)
    out = _robust_choice(
        image, _in_window(r, prior), np.asarray(mean, float), np.asarray(basis, float), rng,
        params,
    )
    return _edge_rejected(out, prior, w)


def _in_window(r: np.ndarray, prior) -> np.ndarray:
    """``r`` with every shift farther than ``prior[1]`` columns from ``prior[0]`` set to inf."""
    if prior is None:
        return r
    dist = np.abs(wrap_shift(np.arange(r.shape[0]) - prior[0], r.shape[0]))
    return np.where(dist <= prior[1], r, np.inf)


def _edge_rejected(out: tuple[float, int, float], prior, w: int) -> tuple[float, int, float]:
    """``out`` with a NaN float shift when its integer shift lies within a column of the
    window's edge (the window holds no minimum: the measurement is rejected)."""
    if prior is not None and abs(wrap_shift(out[1] - prior[0], w)) > prior[1] - 1.0:
        return float("nan"), out[1], out[2]
    return out


def windowed_shift(r, prior=None, refine: bool = True) -> tuple[float, int, float]:
    """Best shift of the residuals ``r (W,)`` of one image within a window of rotations.

    ``prior``: None (every rotation) or ``(predicted float shift, half-width in columns)``.
    Returns ``(float shift in (-W/2, W/2], integer shift b, r[b])``, the float shift refined
    by the parabola through ``b-1, b, b+1`` (:func:`refine_shifts`) when ``refine``, and NaN
    when ``b`` lies within a column of the window's edge (no minimum inside it).  The choice
    of the A.1 step of the batch and of the online compass.
    """
    r = np.asarray(r, dtype=np.float64)
    w = r.shape[0]
    b = int(np.argmin(_in_window(r, prior)))
    off = float(refine_shifts(r, b)[0]) if refine else 0.0
    return _edge_rejected((wrap_shift(b + off, w), b, float(r[b])), prior, w)
