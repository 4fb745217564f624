"""Visual compass: align panoramas to one reference heading.

Implements the improved visual compass of Stivec, Jogan & Leonardis,
Appendix A: A.1 (every image scored at all its rotations against an incremental
eigenspace of the images aligned so far, eq. A.1, the best rotation kept and the
rotated image added incrementally) and A.2 / Procedure 1 (the first M images
aligned by iterating until their set of rotations converges).  The incremental
eigenspace and the robust coefficients are those of Jogan et al. (Jogan et al.,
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

Tracking the heading (``motion_prior``, default on; not in the paper)
---------------------------------------------------------------------
A robot turns by a bounded angle between consecutive frames.  The A.1 step is
kept as it is (all rotations scored by FFT against the incremental eigenspace,
the rotated image added), but its argmin is taken only within ``max_turn_deg`` of
the heading predicted from the previous frame, and the result is treated as a
measurement of a 1-D Kalman filter on the heading, whose prediction adds either
the odometry's heading increment (``odometry_dtheta``) or the compass's own
frame-to-frame increment (image ``i`` scored at all rotations against image
``i-1``).  Why (measured on the simulated training runs,
evaluation/compass_accuracy.py): the A.1 argmin alone jumps by up to 180 deg on
campus, and its errors are place-dependent (parallax of near objects biases the
whole-image best shift by several degrees, with a correlation length of tens of
frames) while consecutive frames give increments with small error.

Batch fusion (``smooth``, default on; not in the paper)
------------------------------------------------------
The forward filter places every image in the eigenspace; the final headings are the
robust least-squares solution of three kinds of measurement of the whole sequence:

* the increments between consecutive frames (odometry, or image against image);
* the A.1 measurements against the incremental eigenspace (Procedure 1 for the first
  M frames);
* loop closures: pairs of frames from different passes at one place, found by
  rotation-invariant signatures (the magnitudes of each row's column spectrum), whose
  relative rotation is scored over all rotations by FFT.  Two views from one place see
  near objects at the same azimuths, so these pairs carry no translational parallax,
  whichever way the robot was travelling on either pass.

Without loops and with fixed noise this is the Rauch-Tung-Striebel smoother of the
forward filter.  The noise levels come from the sequence itself (``adapt_noise``): the
structure function of the A.1 measurements against the integrated increments gives the
increments' per-frame variance and the A.1 error's variance and correlation length (a
correlated A.1 error is averaged over as many frames as it stays correlated), and the
loops' mutual consistency gives theirs; so that captures of other spacings and image
sizes need no retuning.  Measured on the procedural tune worlds (numbers 0-9 of each
family, routes looped both ways) the loops and the measured noise levels remove the
direction-dependent error and most of the place-dependent one.

Options measured and dropped: re-aligning every image against the batch
eigenspace of all aligned images (20 or 60 dimensions; the image itself is in
that eigenspace, so its current rotation wins: median changed by < 0.1 deg);
an odometry-bias state in the filter (better on outdoor, worse on campus).

Column weights by the direction of travel (``travel_azimuth``, e.g. from
:func:`odometry_motion`): the travel weights are rolled onto the measured
direction of motion in the robot's frame (reusing the eigenspace's weighted
matrices, see :meth:`RotationScorer.residuals_rolled_weights`) and narrowed
(``travel_weight_power``), since translational parallax vanishes only there.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field, replace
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
    "odometry_motion",
    "refine_shifts",
    "rotation_residuals",
    "rotation_residuals_batch",
    "shift_from_heading",
    "turn_columns",
    "wrap_angle",
    "wrap_shift",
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


def turn_columns(turn: float, width: int) -> float:
    """Columns by which a turn of ``turn`` radians moves the compass shift, not wrapped (a
    shift plus this is where the view of a turned robot aligns)."""
    return float(turn) * int(width) / (2.0 * np.pi)


def wrap_shift(shift, width: int):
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


def odometry_motion(odometry) -> tuple[np.ndarray, np.ndarray]:
    """Heading increments and directions of travel from dead-reckoned poses ``(n, 3)``.

    ``odometry`` rows are ``x, y, theta`` (DATASET.md).  Returns ``dtheta (n-1,)``,
    ``wrap(theta[i+1] - theta[i])``, and ``travel_azimuth (n,)``: the direction of
    motion at frame ``i`` in the robot's frame (radians CCW from forward), from the
    sum of the steps into and out of frame ``i`` (0 where the robot did not move).
    These are the optional ``odometry_dtheta`` and ``travel_azimuth`` of
    :func:`align_sequence`.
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
    return wrap_shift(best + off, w), best, float(errors[best])


# ----------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class CompassParams:
    """Parameters of the visual compass (Štivec et al., Appendix A).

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
    weight_power : int, default 1
        Exponent of the travel weights of the A.1 residual (:func:`column_weights`)
        when the direction of travel is not given (weights centred on column 0,
        straight ahead; broad, because the robot need not move straight ahead).
    travel_weight_power : int, default 8
        The exponent when ``travel_azimuth`` is given (weights centred on the
        measured direction of travel, so they can be narrow).
    motion_prior : bool, default True
        Track the heading through the sequence (see :func:`align_sequence`): the
        A.1 candidates are restricted to ``max_turn_deg`` around the heading
        predicted from the previous frame, and the A.1 measurement is fused with
        that prediction (forward Kalman filter, then a backward smoothing pass).
        False: every image takes the plain A.1 argmin over all rotations.
    max_turn_deg : float, default 25
        Half-width of the candidate window around the predicted heading (degrees);
        a measurement whose best candidate lies on the window's edge is rejected.
    step_sigma_deg : float, default 0.15
        Standard deviation of the predicted heading increment per frame (degrees):
        of the odometry's ``dtheta`` when given, else of the frame-to-frame
        increment measured by the compass itself (image ``i`` against image ``i-1``).
        Used by the forward filter, and by the batch fusion without ``adapt_noise``.
    measurement_sigma_deg : float, default 3.75
        Standard deviation of one A.1 measurement against the incremental
        eigenspace (degrees); its errors come from parallax and vary from place to
        place, hence the large value.  Used as ``step_sigma_deg`` is.
    smooth : bool, default True
        Replace the forward-filtered headings by the batch fusion of the whole
        sequence (:func:`align_sequence`); False keeps the forward filter's.
    increment_weight_power : int, default 4
        Exponent of the travel weights (floor ``weight_floor``) of the
        frame-to-frame increment used when no odometry is given.
    adapt_noise : bool, default True
        Batch fusion: take the variances of the increments and of A.1 from the
        sequence's own structure function instead of the two sigmas above.
    loop_closures : bool, default True
        Batch fusion: add the relative rotations of frames that revisit one place on
        different passes (no translational parallax between them).
    loop_distance : float, default 1.5
        A pair is a loop when its signatures are nearer than this many times the
        median distance of consecutive frames (scale-free in the capture's spacing).
    loop_neighbours : int, default 2
        At most this many loop partners per frame (its nearest earlier ones).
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
    weight_power: int = 1
    travel_weight_power: int = 8
    motion_prior: bool = True
    max_turn_deg: float = 25.0
    step_sigma_deg: float = 0.15
    measurement_sigma_deg: float = 3.75
    smooth: bool = True
    increment_weight_power: int = 4
    adapt_noise: bool = True
    loop_closures: bool = True
    loop_distance: float = 1.5
    loop_neighbours: int = 2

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
        _int("weight_power", 1)
        _int("travel_weight_power", 1)
        _int("increment_weight_power", 1)
        for name, lo, hi in (
            ("max_turn_deg", 0.0, 180.0),
            ("step_sigma_deg", 0.0, np.inf),
            ("measurement_sigma_deg", 0.0, np.inf),
        ):
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, (int, float, np.floating))
            if not ok or not (np.isfinite(v) and lo < v <= hi):
                raise HierlocError(
                    f"CompassParams.{name}: expected a finite number in ({lo:g}, {hi:g}], "
                    f"got {v!r}"
                )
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
        _int("loop_neighbours", 1)
        ld = self.loop_distance
        if isinstance(ld, bool) or not isinstance(ld, (int, float)) or not (
            np.isfinite(ld) and ld > 0
        ):
            raise HierlocError(
                f"CompassParams.loop_distance: expected a finite number > 0, got {ld!r}"
            )
        for name in ("refine", "robust", "motion_prior", "smooth", "adapt_noise",
                     "loop_closures"):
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
    # Re-orthonormalize (Gram form loses a little accuracy): B L^-T with B^T B = L L^T,
    # a p x p Cholesky instead of a D x p QR.
    chol = np.linalg.cholesky(basis.T @ basis)
    basis = np.linalg.solve(chol, basis.T).T
    return mean, basis


def _procedure1(
    imgs: np.ndarray, params: CompassParams, columns: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Align ``imgs (M, H, W)`` jointly.

    ``columns`` (M,) are the travel columns of the images (weights rolled there).
    Returns integer shifts, sub-column offsets, residuals, sweeps run, converged.
    """
    m, h, w = imgs.shape
    shifts = np.zeros(m, dtype=int)
    offsets = np.zeros(m)
    resid = np.zeros(m)
    if m == 1:
        return shifts, offsets, resid, 0, True
    dim = params.initial_dim
    weights = column_weights(w, params.weighting, params.weight_floor, params.weight_power)
    cols = np.zeros(m, dtype=int) if columns is None else np.asarray(columns, dtype=int)

    def score(mean, basis, i):
        sc = RotationScorer(mean, basis, (h, w), False, weights)
        return sc._score(imgs[i][None], None if weights is None else cols[i : i + 1])[0]

    def rolled(i):
        return np.roll(imgs[i], shifts[i], axis=1).ravel()

    if params.init == "sequential":
        for i in range(1, m):
            mean, basis = _pca(np.stack([rolled(j) for j in range(i)]), dim)
            r = score(mean, basis, i)
            shifts[i] = int(np.argmin(r))

    converged = False
    n_iter = 0
    for n_iter in range(1, params.max_iter + 1):  # noqa: B007 - reported below
        changed = False
        for i in range(m):
            others = np.stack([rolled(j) for j in range(m) if j != i])
            mean, basis = _pca(others, dim)
            r = score(mean, basis, i)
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
    rr = r
    if prior is not None:
        dist = np.abs(wrap_shift(np.arange(w) - prior[0], w))
        rr = np.where(dist <= prior[1], r, np.inf)
    if params.robust:
        out = _robust_choice(
            image, rr, np.asarray(mean, float), np.asarray(basis, float), rng, params
        )
    else:
        b = int(np.argmin(rr))
        off = float(refine_shifts(r, b)[0]) if params.refine else 0.0
        out = (wrap_shift(b + off, w), b, float(r[b]))
    if prior is not None and abs(wrap_shift(out[1] - prior[0], w)) > prior[1] - 1.0:
        return float("nan"), out[1], out[2]
    return out


def _increment(
    prev, image, params, column, half, following=None, preceding=None
) -> tuple[float, bool]:
    """Shift ``d`` (columns, wrapped) with ``np.roll(image, d) ~ prev``, all rotations by FFT.

    The best shift within ``+-half`` columns is taken when it is a minimum inside that
    window and the best over the whole circle is not below half its residual
    (``(d, True)``); otherwise (a sharp turn, e.g. turning on the spot) the best over the
    whole circle (``(d, False)``).  A sharp turn must persist: when ``following`` (the next
    image) matches ``prev`` without one, or ``image`` matches ``preceding`` (the image before
    ``prev``) without one, one of the two is taken for an outlier (e.g. a half-turned
    reflection) and the window's best is kept.
    """
    w = image.shape[1]
    weights = column_weights(w, "travel", params.weight_floor, params.increment_weight_power)
    dist = np.abs(wrap_shift(np.arange(w), w))

    def best(img, ref):
        sc = RotationScorer(ref.ravel(), np.zeros((ref.size, 0)), image.shape, False, weights)
        r = sc._score(img[None], np.array([int(column)]))[0]
        b = int(np.argmin(np.where(dist <= half, r, np.inf)))
        turn = abs(wrap_shift(b, w)) > half - 1.0 or float(np.min(r)) < 0.5 * float(r[b])
        return r, b, turn

    r, b, turn = best(image, prev)
    if turn and abs(wrap_shift(b, w)) <= half - 1.0:
        if following is not None:
            turn = best(following, prev)[2]
        if turn and preceding is not None:
            turn = best(image, preceding)[2]
    if turn:
        b = int(np.argmin(r))
    return float(wrap_shift(b + refine_shifts(r, b)[0], w)), not turn


def _descriptors(imgs: np.ndarray) -> np.ndarray:
    """Rotation-invariant signatures ``(n, H*K)``: the magnitudes of every row's column
    spectrum at frequencies ``1..K`` (``K = max(1, W // 8)``), unit length.

    A rotation only changes the phases of the column spectrum, so two views from one place
    have near signatures whatever their headings (the Fourier signature of panoramas).
    """
    n, _, w = imgs.shape
    k = max(1, w // 8)
    v = np.abs(np.fft.rfft(imgs, axis=-1)[:, :, 1 : k + 1]).reshape(n, -1)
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
    thr = params.loop_distance * max(c, 1e-12)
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
    k = params.loop_neighbours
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
    its residual."""
    w = image.shape[1]
    sc = RotationScorer(other.ravel(), np.zeros((other.size, 0)), image.shape, False, weights)
    r = sc._score(image[None], None if weights is None else np.array([int(column)]))[0]
    b = int(np.argmin(r))
    return float(wrap_shift(b + refine_shifts(r, b)[0], w)), float(r[b])


def _noise_levels(d, z, valid_d) -> tuple[float, float] | None:
    """Per-frame variances ``(q, r)`` of the increments and of the absolute measurements.

    With ``u = z - cumsum(d)`` the structure function ``V(L) = var(u[i+L] - u[i])`` (robust,
    from the median absolute deviation) of a random walk of the increments plus an AR(1)
    measurement error (variance ``s2``, lag-one correlation ``rho``) is
    ``V(L) = q L + 2 s2 (1 - rho^L)``; it is fitted over lags ``1 .. n/4`` (least squares
    in relative error, ``rho`` on a grid of correlation times ``1 / (1 - rho)`` from 1 to
    1000 frames).  ``r = s2 (1 + rho) / (1 - rho)`` is the variance
    of a white measurement with the same integrated autocorrelation, so that the fusion
    averages a correlated error over as many frames as it stays correlated.  Returns None
    when there are too few measurements.
    """
    n = len(z)
    u = z - np.concatenate([[0.0], np.cumsum(np.where(valid_d, d, 0.0))])
    # a frame after an unreliable increment starts a new segment (its jump is not a drift)
    seg = np.concatenate([[0], np.cumsum(~valid_d)])
    lags = np.unique(np.round(np.geomspace(1, max(2, n // 4), 14)).astype(int))
    vs, ls = [], []
    for lag in lags:
        a, b = u[lag:], u[:-lag]
        ok = np.isfinite(a) & np.isfinite(b) & (seg[lag:] == seg[:-lag])
        if ok.sum() < 20:
            continue
        dd = a[ok] - b[ok]
        mad = 1.4826 * np.median(np.abs(dd - np.median(dd)))
        vs.append(mad * mad)
        ls.append(lag)
    if len(vs) < 3:
        return None
    v, lg = np.asarray(vs), np.asarray(ls, dtype=float)
    best = None
    for rho in np.concatenate([[0.0], 1.0 - np.geomspace(0.5, 1e-3, 40)]):
        a = np.stack([lg, 2.0 * (1.0 - rho**lg)], axis=1) / np.maximum(v, 1e-12)[:, None]
        coef, *_ = np.linalg.lstsq(a, np.ones_like(v), rcond=None)
        coef = np.maximum(coef, 0.0)
        err = float(np.sum((a @ coef - 1.0) ** 2))
        if best is None or err < best[0]:
            best = (err, coef, rho)
    _, (q, s2), rho = best
    return float(q), float(s2 * (1.0 + rho) / (1.0 - rho))


def _solve(x0, d, q, z, r, li, lj, rho, r_loop, robust_iters: int = 4) -> np.ndarray:
    """Least-squares shifts ``x`` of the chain of increments, absolute measurements and loops.

    Minimizes ``sum (x_i - x_{i-1} - d_i)^2 / q_i + sum w_z (x_i - z_i)^2 / r
    + sum w_l (x_i - x_j - rho_ij)^2 / r_loop``; ``w`` are Cauchy weights
    ``1 / (1 + (e / 3 sigma)^2)`` of the previous solution's residuals ``e``, starting
    from ``x0`` (absolute measurements and loops may be wrong matches; the increments
    are trusted as given, through ``q_i``).  Without loops and robust weights this is the
    Rauch-Tung-Striebel smoother's solution.  A sparse symmetric system per iteration.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    n = len(x0)
    zi = np.flatnonzero(np.isfinite(z))
    x = x0.copy()
    i1 = np.arange(1, n)
    for _ in range(robust_iters + 1):
        ez = (x[zi] - z[zi]) / (3.0 * np.sqrt(r))
        wz = 1.0 / (1.0 + ez * ez)
        el = (x[li] - x[lj] - rho) / (3.0 * np.sqrt(r_loop))
        wl = 1.0 / (1.0 + el * el)
        a_inc = 1.0 / q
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
    """Final shifts of a tracked sequence: the batch fusion of :func:`align_sequence`.

    The increments ``d`` (odometry, or image ``i`` against image ``i-1``), the absolute
    A.1 measurements ``z`` (Procedure 1 for the first M frames) and, with
    ``loop_closures``, the relative rotations of frame pairs that revisit one place on
    different passes (:func:`_loop_pairs`, all rotations of the one image scored against
    the other by FFT) are fused by robust least squares (:func:`_solve`).  With
    ``adapt_noise`` the variances of the increments and of A.1 come from the sequence
    itself (:func:`_noise_levels`) instead of ``step_sigma_deg`` and
    ``measurement_sigma_deg``, and that of the loops from their own residuals.  The frame-0
    reference of the forward pass is kept.
    """
    n, _, w = imgs.shape
    m = min(params.m_initial, n)
    d = d.copy()
    col_per_rad = w / (2.0 * np.pi)
    for i in range(1, m):
        if dth is not None:
            d[i - 1] = float(dth[i - 1]) * col_per_rad
        else:
            d[i - 1], d_ok[i - 1] = _increment(
                imgs[i - 1], imgs[i], params, cols[i], half,
                imgs[i + 1] if i + 1 < n else None, imgs[i - 2] if i >= 2 else None,
            )
    r_z = r
    q_ok = q
    if params.adapt_noise:
        est = _noise_levels(d, z, d_ok)
        if est is not None:
            floor = (0.02 * (w / 360.0)) ** 2  # (0.02 deg)^2 in columns^2
            q_ok = max(est[0], floor)
            r_z = float(np.clip(est[1], 0.01 * r, half * half))
    qi = np.where(d_ok, q_ok, half * half)
    li = lj = np.zeros(0, int)
    rho = np.zeros(0)
    if params.loop_closures:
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
    x = _solve(x0, d, qi, z, r_z, li, lj, rho, r_loop)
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


def align_sequence(
    images,
    params: CompassParams | None = None,
    rng=None,
    *,
    odometry_dtheta=None,
    travel_azimuth=None,
) -> CompassResult:
    """Align a sequence of panoramas ``(n, H, W)`` to one reference heading.

    The first ``min(M, n)`` images are aligned jointly by Procedure 1 (A.2); every
    further image is scored at all rotations (FFT) against the incremental
    eigenspace of the images aligned so far (A.1) and the rotated image (integer
    shift) is added to the eigenspace.

    With ``params.motion_prior`` (default) the heading is tracked: the heading of
    image ``i`` is predicted as that of image ``i-1`` plus an increment, the
    odometry's ``odometry_dtheta[i-1]`` (radians, ``theta_i - theta_{i-1}``) when
    given, else the compass's own frame-to-frame increment (image ``i`` scored at
    all rotations against image ``i-1``, travel-weighted).  Only the A.1 shifts
    within ``max_turn_deg`` of the prediction are candidates (no catastrophic
    jumps); the A.1 measurement and the prediction are fused by a forward Kalman
    filter (``step_sigma_deg``, ``measurement_sigma_deg``) and the images are added
    to the eigenspace at the forward-filtered shifts.  With ``params.smooth`` the
    final shifts are the batch fusion of the increments, the A.1 measurements and
    the loop closures (:func:`_fuse`, module docstring); ``aligned`` uses them.

    ``travel_azimuth (n,)`` (radians, robot frame, see :func:`odometry_motion`)
    centres the travel weights of every image on its direction of motion instead
    of straight ahead.  ``rng`` (seed or Generator) is used only by the robust
    variant.
    """
    params = CompassParams() if params is None else params
    if not isinstance(params, CompassParams):
        raise HierlocError(f"params: expected CompassParams, got {type(params).__name__}")
    imgs = _as_images(images)
    gen = as_generator(rng) if params.robust else None
    n, h, w = imgs.shape
    dth, az = _check_motion_inputs(n, odometry_dtheta, travel_azimuth)
    col_per_rad = w / (2.0 * np.pi)
    cols = np.zeros(n, dtype=int) if az is None else np.round(az * col_per_rad).astype(int) % w
    m = min(params.m_initial, n)
    if az is not None and params.weight_power != params.travel_weight_power:
        params = replace(params, weight_power=params.travel_weight_power)

    int_shifts = np.zeros(n, dtype=int)
    shifts = np.zeros(n)
    resid = np.zeros(n)
    int_shifts[:m], offs, resid[:m], n_iter, converged = _procedure1(imgs[:m], params, cols[:m])
    # unwrapped float shifts (columns) of the first M frames, frame 0 near 0
    shifts[:m] = wrap_shift(int_shifts[:m] + offs, w)
    if m > 1:
        shifts[:m] = shifts[0] + np.concatenate(
            [[0.0], np.cumsum(wrap_shift(np.diff(shifts[:m]), w))]
        )

    inc = _new_incremental(params.max_dim)
    for i in range(m):
        inc.add(np.roll(imgs[i], int_shifts[i], axis=1).ravel())

    prior = params.motion_prior
    half = params.max_turn_deg * np.pi / 180.0 * col_per_rad
    q = (params.step_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
    r_meas = (params.measurement_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
    # forward Kalman filter on the (unwrapped) shift: x_f, P_f filtered; x_p, P_p predicted
    x_f = shifts.copy()
    p_f = np.full(n, r_meas)
    x_p = shifts.copy()
    p_p = np.full(n, r_meas)
    z_meas = np.full(n, np.nan)
    z_meas[:m] = shifts[:m]
    d_meas = np.zeros(n - 1)
    d_ok = np.ones(n - 1, dtype=bool)
    for i in range(m, n):
        if not prior:
            shifts[i], int_shifts[i], resid[i] = _choose(
                imgs[i], inc.mean_, inc.basis_, params, gen, cols[i]
            )
            x_f[i] = shifts[i]
        else:
            q_i = q
            if dth is not None:
                d = float(dth[i - 1]) * col_per_rad
            else:
                d, inside = _increment(
                    imgs[i - 1], imgs[i], params, cols[i], half,
                    imgs[i + 1] if i + 1 < n else None, imgs[i - 2] if i >= 2 else None,
                )
                if not inside:  # a sharp turn (or a false match): trust A.1 more
                    q_i = half * half
                    d_ok[i - 1] = False
            d_meas[i - 1] = d
            x_p[i] = x_f[i - 1] + d
            p_p[i] = p_f[i - 1] + q_i
            z, b, resid[i] = _choose(
                imgs[i], inc.mean_, inc.basis_, params, gen, cols[i], (x_p[i], half)
            )
            if np.isfinite(z):
                z = x_p[i] + wrap_shift(z - x_p[i], w)
                z_meas[i] = z
                gain = p_p[i] / (p_p[i] + r_meas)
                x_f[i] = x_p[i] + gain * (z - x_p[i])
                p_f[i] = (1.0 - gain) * p_p[i]
            else:  # rejected measurement: keep the prediction
                x_f[i], p_f[i] = x_p[i], p_p[i]
        int_shifts[i] = int(np.round(x_f[i])) % w
        inc.add(np.roll(imgs[i], int_shifts[i], axis=1).ravel())

    shifts = x_f.copy()
    if prior and params.smooth and n > m:
        shifts = _fuse(imgs, params, cols, x_f, z_meas, d_meas, d_ok, dth, q, r_meas, half)
    shifts = wrap_shift(shifts, w)
    aligned = np.empty((n, h, w), dtype=np.float32)
    for i in range(n):
        aligned[i] = np.roll(imgs[i], int(np.round(shifts[i])), axis=1)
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
    shift = wrap_shift(shift, img.shape[1])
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
