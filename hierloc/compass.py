"""Visual compass: align panoramas to one reference heading.

Implements the improved visual compass of Stivec, Jogan & Leonardis (seed 000),
Appendix A: A.1 (every image scored at all its rotations against an incremental
eigenspace of the images aligned so far, eq. A.1, the best rotation kept and the
rotated image added incrementally) and A.2 / Procedure 1 (the first M images
aligned by iterating until their set of rotations converges).  The incremental
eigenspace and the robust coefficients are those of Jogan et al. (seed 001,
Sections 3.2 and 3.3), taken from :mod:`hierloc.subspace`.

Shift and heading convention (binding for every function here)
--------------------------------------------------------------
A candidate *shift* ``s`` (in columns) means the image rotated by
``np.roll(image, s, axis=1)``: the aligned image is the input rolled by ``+s``
columns.  By DATASET.md a robot turned by ``+a`` radians sees its content shifted
by ``-a*W/(2*pi)`` columns, so an image rolled by ``s`` columns back into the
reference was taken at heading ``+2*pi*s/W`` in that reference::

    heading = wrap(2*pi*shift/W)         # radians CCW, in (-pi, pi]

Scoring all rotations at once
-----------------------------
For the rotation ``x_s`` of an image ``x`` and an eigenspace (mean ``m``,
orthonormal basis ``U``), the squared residual of eq. A.1 is::

    r(s) = ||x||^2 - 2 x_s.m + ||m||^2 - sum_k (x_s.u_k - m.u_k)^2

``x_s.m`` and ``x_s.u_k`` for every ``s`` are circular cross-correlations along
the columns, summed over the rows; they are computed for all ``W`` shifts at
once with a real FFT along axis 1 (``irfft(sum_rows(M_f * conj(X_f)))``).  The
cost per image is ``O(p H W log W)`` instead of ``O(p H W^2)`` for rotating and
projecting ``W`` times.  The best integer shift is refined below one column by
fitting a parabola through the residuals at ``s-1, s, s+1``.

Choices not fixed by the paper (documented so that results can be read)
-----------------------------------------------------------------------
* Procedure 1 rebuilds the eigenspace for image ``i`` from the *other* ``M-1``
  images (leave-one-out).  With image ``i`` itself in the eigenspace its current
  rotation lies in the span and always scores zero, so the procedure could never
  move it.  Images are updated one after another (as in the pseudocode, the
  eigenspace is rebuilt inside the loop over ``i``).
* The start is deterministic: ``init="sequential"`` (default) aligns image ``i``
  against the eigenspace of the images ``0..i-1`` already aligned;
  ``init="zero"`` starts with every shift at zero.
* After Procedure 1 all shifts are offset so that frame 0 has integer shift 0:
  the reference heading is that of the first frame (up to its sub-column part).
* ``residuals`` reports the plain squared residual of eq. A.1 at the chosen
  integer shift (the robust error when ``robust=True``); for the first M images
  it is the leave-one-out residual of the final sweep.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hierloc._util import HierlocError, as_generator, atomic_file

__all__ = [
    "CompassParams",
    "CompassResult",
    "RotationScorer",
    "align_sequence",
    "align_to",
    "best_shifts",
    "column_weights",
    "heading_from_shift",
    "refine_shifts",
    "rotation_residuals",
    "rotation_residuals_batch",
    "shift_from_heading",
    "wrap_angle",
    "write_headings_csv",
]

_ORTHO_TOL = 1e-3
#: hill-climbing steps of the robust re-scoring around its best candidate
_MAX_ROBUST_STEPS = 4


# ----------------------------------------------------------------------------- conventions


def wrap_angle(a):
    """Wrap angles (radians) to ``(-pi, pi]``; scalars stay scalars."""
    out = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return float(out) if np.ndim(out) == 0 else out


def heading_from_shift(shift, width: int):
    """Heading (radians CCW, wrapped) of an image aligned by ``np.roll(image, shift, axis=1)``."""
    return wrap_angle(2.0 * np.pi * np.asarray(shift, dtype=np.float64) / int(width))


def shift_from_heading(heading, width: int):
    """Inverse of :func:`heading_from_shift`: columns in ``(-W/2, W/2]``."""
    return wrap_angle(heading) * int(width) / (2.0 * np.pi)


def _wrap_shift(shift, width: int):
    """Shifts (columns) wrapped to ``(-W/2, W/2]``."""
    w = float(width)
    out = w / 2.0 - np.mod(w / 2.0 - np.asarray(shift, dtype=np.float64), w)
    return float(out) if np.ndim(out) == 0 else out


# ----------------------------------------------------------------------------- validation


def _as_image(image, name: str = "image") -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise HierlocError(f"{name}: expected a 2-D panorama (H, W), got shape {arr.shape}")
    return _check_values(arr, name)


def _as_images(images, name: str = "images") -> np.ndarray:
    arr = np.asarray(images)
    if arr.ndim != 3:
        raise HierlocError(
            f"{name}: expected a stack of panoramas (n, H, W), got shape {arr.shape}"
        )
    if arr.shape[0] == 0:
        raise HierlocError(f"{name}: expected at least one panorama, got an empty stack")
    return _check_values(arr, name)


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

    def _score(self, imgs: np.ndarray) -> np.ndarray:
        if imgs.shape[1:] != self.shape:
            raise HierlocError(
                f"image: expected panoramas of shape {self.shape} for this eigenspace, "
                f"got {imgs.shape[1:]}"
            )
        if self._weights is not None:
            return self._score_weighted(imgs)
        corr = self._correlate(imgs)
        xm = corr[:, 0, :]  # (n, W)
        xu = corr[:, 1:, :] - self._um[None, :, None]  # (n, p, W)
        xx = np.einsum("nhw,nhw->n", imgs, imgs)
        return xx[:, None] - 2.0 * xm + self._mm - np.einsum("npw,npw->nw", xu, xu)

    def _score_weighted(self, imgs: np.ndarray) -> np.ndarray:
        wt = self._weights
        xw = imgs * wt  # each pixel carries the weight of its own column
        corr = self._correlate(xw)  # sum_px w[j - s] x_s S_k
        a = np.einsum("nhw,nhw->n", xw, imgs)[:, None] - 2.0 * corr[:, 0, :] + self._g00
        beta = corr[:, 1:, :].transpose(0, 2, 1) - self._gu0[None]  # (n, W, p)
        gb = np.einsum("wpq,nwq->nwp", self._guu_inv, beta)
        return a - np.einsum("nwp,nwp->nw", beta, gb)


def column_weights(width: int, kind: str = "uniform", floor: float = 0.1) -> np.ndarray | None:
    """Per-column weights in the robot's frame (column ``j`` at azimuth ``2*pi*j/W``).

    ``"uniform"``: None (all columns alike, the paper's eq. A.1).  ``"travel"``:
    ``floor + (1 - floor) * cos(azimuth)^2``, largest towards the front and the
    back.  A robot driving forward sees little translational parallax there (the
    flow ``v sin(azimuth) / distance`` vanishes at the foci of expansion and
    contraction), while a rotation shifts every column alike, so these columns
    carry the heading with the least bias from near objects on one side.
    """
    if kind == "uniform":
        return None
    if kind == "travel":
        if not 0.0 < floor <= 1.0:
            raise HierlocError(f"floor: expected a number in (0, 1], got {floor!r}")
        phi = 2.0 * np.pi * np.arange(int(width)) / int(width)
        return floor + (1.0 - floor) * np.cos(phi) ** 2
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
    return _wrap_shift(b + off, r.shape[-1]), b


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
    MDL savings ``K1 |C| - K2 xi / theta^2`` of seed 000 Sect. 3.2 with K1 = K2 = 1,
    up to sign and constants, so an occluded pixel costs the same at every shift.
    """
    from hierloc.subspace.robust import RobustParams, robust_coefficients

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
    return _wrap_shift(best + off, w), best, float(errors[best])


# ----------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class CompassParams:
    """Parameters of the visual compass (seed 000, Appendix A).

    Attributes
    ----------
    m_initial : int, default 15
        M, the number of first images aligned jointly by Procedure 1 (A.2); the
        paper used 15.
    initial_dim : int or None, default None
        Dimension of the leave-one-out eigenspace in Procedure 1; None means
        full (``M - 2``, all the other images' affine span).
    max_dim : int or None, default 12
        Dimension cap of the incremental eigenspace of A.1 (keeps the cost per
        image flat); None means no cap.
    max_iter : int, default 30
        Cap on Procedure 1 sweeps (the paper reports 10 to 20).
    init : {"sequential", "zero"}, default "sequential"
        Deterministic start of Procedure 1.
    refine : bool, default True
        Refine the best shift below one column (parabolic interpolation).
    robust : bool, default False
        Re-score the best FFT candidates with robust coefficients (occlusion).
    n_candidates : int, default 8
        Number of FFT candidates (the deepest local minima of the plain
        residual) re-scored robustly; from the best of them the search walks to
        a neighbouring shift while that scores lower (at most 4 steps).
    robust_params : hierloc.subspace.robust.RobustParams or None, default None
        Parameters passed to ``robust_coefficients``; None means its defaults.
    weighting : {"uniform", "travel"}, default "travel"
        Column weights of the residual in the robot's frame (:func:`column_weights`):
        "uniform" is eq. A.1 as in the paper; "travel" favours the columns
        towards the direction of travel and its opposite (less parallax).
    weight_floor : float, default 0.05
        Smallest column weight of ``weighting="travel"``, in (0, 1].
    """

    m_initial: int = 15
    initial_dim: int | None = None
    max_dim: int | None = 12
    max_iter: int = 30
    init: str = "sequential"
    refine: bool = True
    robust: bool = False
    n_candidates: int = 8
    robust_params: Any = field(default=None, compare=False)
    weighting: str = "travel"
    weight_floor: float = 0.05

    def __post_init__(self):
        def _int(name, lo, allow_none=False):
            v = getattr(self, name)
            if v is None and allow_none:
                return
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise HierlocError(
                    f"CompassParams.{name}: expected an integer >= {lo}"
                    f"{' or None' if allow_none else ''}, got {v!r}"
                )

        _int("m_initial", 1)
        _int("initial_dim", 0, allow_none=True)
        _int("max_dim", 1, allow_none=True)
        _int("max_iter", 1)
        _int("n_candidates", 1)
        if self.weighting not in ("uniform", "travel"):
            raise HierlocError(
                f"CompassParams.weighting: expected 'uniform' or 'travel', got {self.weighting!r}"
            )
        wf = self.weight_floor
        if isinstance(wf, bool) or not isinstance(wf, (int, float)) or not 0.0 < wf <= 1.0:
            raise HierlocError(
                f"CompassParams.weight_floor: expected a number in (0, 1], got {wf!r}"
            )
        if self.init not in ("sequential", "zero"):
            raise HierlocError(
                f"CompassParams.init: expected 'sequential' or 'zero', got {self.init!r}"
            )
        if self.robust_params is not None:
            from hierloc.subspace.robust import RobustParams

            if not isinstance(self.robust_params, RobustParams):
                raise HierlocError(
                    "CompassParams.robust_params: expected RobustParams or None, got "
                    f"{type(self.robust_params).__name__}"
                )
        for name in ("refine", "robust"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise HierlocError(
                    f"CompassParams.{name}: expected True or False, got {getattr(self, name)!r}"
                )


@dataclass(frozen=True)
class CompassResult:
    """Output of :func:`align_sequence`.

    shifts : (n,) float columns; the aligned image is ``np.roll(image, round(shift), axis=1)``
    headings : (n,) radians CCW in the compass reference (frame 0 ~ 0), wrapped to (-pi, pi]
    residuals : (n,) squared residual at the chosen integer shift (robust error if robust)
    aligned : (n, H, W) float32 images rolled by their integer shifts
    n_iter_initial : Procedure 1 sweeps run (the last one changed nothing unless capped)
    converged : whether Procedure 1 converged within ``max_iter``
    eigenspace : the incremental eigenspace of all aligned images (hierloc.subspace)
    """

    shifts: np.ndarray
    headings: np.ndarray
    residuals: np.ndarray
    aligned: np.ndarray
    n_iter_initial: int
    converged: bool
    eigenspace: Any


# ----------------------------------------------------------------------------- Procedure 1 (A.2)


def _pca(vectors: np.ndarray, dim: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Batch eigenspace (mean, orthonormal basis) of the rows of ``vectors (n, D)``."""
    mean = vectors.mean(axis=0)
    centred = vectors - mean
    if vectors.shape[0] < 2:
        return mean, np.zeros((vectors.shape[1], 0))
    # Gram form: n is small (M - 1 images), D large.
    gram = centred @ centred.T
    vals, vecs = np.linalg.eigh(gram)
    order = np.argsort(vals)[::-1]
    vals, vecs = vals[order], vecs[:, order]
    keep = vals > max(float(vals[0]), 1e-300) * 1e-10
    if dim is not None:
        keep[dim:] = False
    vals, vecs = vals[keep], vecs[:, keep]
    basis = centred.T @ vecs / np.sqrt(vals)
    # Re-orthonormalize (Gram form loses a little accuracy).
    basis, _ = np.linalg.qr(basis)
    return mean, basis


def _procedure1(
    imgs: np.ndarray, params: CompassParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Align ``imgs (M, H, W)`` jointly.

    Returns integer shifts, sub-column offsets, residuals, sweeps run, converged.
    """
    m, h, w = imgs.shape
    shifts = np.zeros(m, dtype=int)
    offsets = np.zeros(m)
    resid = np.zeros(m)
    if m == 1:
        return shifts, offsets, resid, 0, True
    dim = params.initial_dim
    weights = column_weights(w, params.weighting, params.weight_floor)

    def rolled(i):
        return np.roll(imgs[i], shifts[i], axis=1).ravel()

    if params.init == "sequential":
        for i in range(1, m):
            mean, basis = _pca(np.stack([rolled(j) for j in range(i)]), dim)
            r = RotationScorer(mean, basis, (h, w), False, weights)._score(imgs[i][None])[0]
            shifts[i] = int(np.argmin(r))

    converged = False
    n_iter = 0
    for n_iter in range(1, params.max_iter + 1):  # noqa: B007 - reported below
        changed = False
        for i in range(m):
            others = np.stack([rolled(j) for j in range(m) if j != i])
            mean, basis = _pca(others, dim)
            r = RotationScorer(mean, basis, (h, w), False, weights)._score(imgs[i][None])[0]
            s = int(np.argmin(r))
            if r[s] < r[shifts[i]] - 1e-12 * max(1.0, abs(r[shifts[i]])):
                shifts[i] = s
                changed = True
            offsets[i] = refine_shifts(r, shifts[i])[0] if params.refine else 0.0
            resid[i] = r[shifts[i]]
        if not changed:
            converged = True
            break
    # Reference: frame 0 at integer shift 0.
    shifts = (shifts - shifts[0]) % w
    return shifts, offsets, resid, n_iter, converged


# ----------------------------------------------------------------------------- A.1 and public API


def _new_incremental(max_dim):
    from hierloc.subspace.incremental import IncrementalEigenspace

    return IncrementalEigenspace(max_dim=max_dim)


def _choose(image, mean, basis, params, rng) -> tuple[float, int, float]:
    """Best (float shift, integer shift, residual) of one image against (mean, basis)."""
    weights = column_weights(image.shape[1], params.weighting, params.weight_floor)
    r = RotationScorer(mean, basis, image.shape, False, weights)._score(image[None])[0]
    if params.robust:
        return _robust_choice(
            image, r, np.asarray(mean, float), np.asarray(basis, float), rng, params
        )
    shift, best = best_shifts(r, refine=params.refine)
    return float(shift[0]), int(best[0]), float(r[best[0]])


def align_sequence(images, params: CompassParams | None = None, rng=None) -> CompassResult:
    """Align a sequence of panoramas ``(n, H, W)`` to one reference heading.

    The first ``min(M, n)`` images are aligned jointly by Procedure 1 (A.2); every
    further image is scored at all rotations against the incremental eigenspace
    of the images aligned so far (A.1), its best rotation (refined below one
    column) taken and the rotated image (integer shift) added to the eigenspace.
    ``rng`` (seed or Generator) is used only by the robust variant.
    """
    params = CompassParams() if params is None else params
    if not isinstance(params, CompassParams):
        raise HierlocError(f"params: expected CompassParams, got {type(params).__name__}")
    imgs = _as_images(images)
    gen = as_generator(rng) if params.robust else None
    n, h, w = imgs.shape
    m = min(params.m_initial, n)

    int_shifts = np.zeros(n, dtype=int)
    shifts = np.zeros(n)
    resid = np.zeros(n)
    int_shifts[:m], offs, resid[:m], n_iter, converged = _procedure1(imgs[:m], params)
    shifts[:m] = int_shifts[:m] + offs

    inc = _new_incremental(params.max_dim)
    aligned = np.empty((n, h, w), dtype=np.float32)
    for i in range(m):
        aligned[i] = np.roll(imgs[i], int_shifts[i], axis=1)
        inc.add(aligned[i].astype(np.float64).ravel())
    for i in range(m, n):
        shifts[i], int_shifts[i], resid[i] = _choose(imgs[i], inc.mean_, inc.basis_, params, gen)
        aligned[i] = np.roll(imgs[i], int_shifts[i], axis=1)
        inc.add(aligned[i].astype(np.float64).ravel())

    shifts = _wrap_shift(shifts, w)
    return CompassResult(
        shifts=shifts,
        headings=heading_from_shift(shifts, w),
        residuals=resid,
        aligned=aligned,
        n_iter_initial=int(n_iter),
        converged=bool(converged),
        eigenspace=inc,
    )


def align_to(
    image, eigenspace, robust: bool = False, rng=None, params: CompassParams | None = None
) -> tuple[float, float, float]:
    """Align one query panorama ``(H, W)`` to an existing reference eigenspace.

    ``eigenspace`` is an object with ``mean``/``basis`` (or ``mean_``/``basis_``)
    or a ``(mean, basis)`` pair.  Returns ``(shift, heading, residual)``: the
    query rolled by ``round(shift)`` columns matches the reference, taken at
    ``heading`` radians in the reference's frame.
    """
    img = _as_image(image)
    params = CompassParams() if params is None else params
    if not isinstance(params, CompassParams):
        raise HierlocError(f"params: expected CompassParams, got {type(params).__name__}")
    if robust != params.robust:
        params = CompassParams(**{**params.__dict__, "robust": bool(robust)})
    mean, basis = _eigenspace_arrays(eigenspace)
    mean, basis = _as_eigenspace(mean, basis, img.shape)
    gen = as_generator(rng) if params.robust else None
    shift, _, res = _choose(img, mean, basis, params, gen)
    shift = _wrap_shift(shift, img.shape[1])
    return shift, heading_from_shift(shift, img.shape[1]), res


def write_headings_csv(path, frame_indices, headings, residuals) -> None:
    """Write ``frame,heading,residual`` rows to ``path`` atomically (DATASET.md frame indices)."""
    frames = np.asarray(frame_indices)
    hd = np.asarray(headings, dtype=np.float64)
    rs = np.asarray(residuals, dtype=np.float64)
    if frames.ndim != 1 or hd.ndim != 1 or rs.ndim != 1:
        raise HierlocError(
            "write_headings_csv: expected 1-D frame_indices, headings and residuals, got shapes "
            f"{frames.shape}, {hd.shape}, {rs.shape}"
        )
    if not (frames.shape == hd.shape == rs.shape):
        raise HierlocError(
            "write_headings_csv: frame_indices, headings and residuals differ in length "
            f"({frames.size}, {hd.size}, {rs.size})"
        )
    if frames.size and (not np.issubdtype(frames.dtype, np.integer) or np.any(frames < 0)):
        raise HierlocError("write_headings_csv: frame_indices must be non-negative integers")
    if not (np.all(np.isfinite(hd)) and np.all(np.isfinite(rs))):
        raise HierlocError("write_headings_csv: headings and residuals must be finite")
    with atomic_file(path, "w") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["frame", "heading", "residual"])
        for f, a, r in zip(frames.tolist(), hd.tolist(), rs.tolist(), strict=True):
            writer.writerow([int(f), repr(float(a)), repr(float(r))])
