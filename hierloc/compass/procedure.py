"""Aligning a sequence of panoramas to one reference heading (Štivec et al., Appendix A).

The first ``M`` images are aligned jointly by Procedure 1 (A.2): the set of their rotations is
iterated until it converges; every further image is scored at all its rotations (FFT,
:mod:`hierloc.compass.score`) against the incremental eigenspace of the images aligned so far
(eq. A.1, Jogan et al., Sections 3.2 and 3.3, :mod:`hierloc.subspace`), and the rotated image
is added to it; the heading is tracked through the sequence (:mod:`hierloc.compass.tracking`).

Choices not fixed by the paper
------------------------------
* Procedure 1 rebuilds the eigenspace for image ``i`` from the *other* ``M-1`` images
  (leave-one-out).  With image ``i`` itself in the eigenspace its current rotation lies in the
  span and always scores zero, so the procedure could never move it.  Images are updated one
  after another (as in the pseudocode, the eigenspace is rebuilt inside the loop over ``i``).
* The start is deterministic: ``init="sequential"`` (default) aligns image ``i`` against the
  eigenspace of the images ``0..i-1`` already aligned; ``init="zero"`` starts with every shift
  at zero.
* After Procedure 1 all shifts are offset so that frame 0 has integer shift 0: the reference
  heading is that of the first frame (up to its sub-column part).
* ``residuals`` reports the plain squared residual of eq. A.1 at the chosen integer shift (the
  robust error when ``robust=True``); for the first M images it is the leave-one-out residual
  of the final sweep.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.angles import wrap_shift
from hierloc.compass.params import CompassParams
from hierloc.compass.score import (
    RotationScorer,
    _as_eigenspace,
    _as_image,
    _as_image_rows,
    _choose,
    _eigenspace_arrays,
    column_weights,
    heading_from_shift,
    refine_shifts,
)
from hierloc.compass.tracking import _check_motion_inputs, _fuse, track
from hierloc.subspace.incremental import IncrementalEigenspace

__all__ = ["CompassResult", "align_sequence", "align_to"]


@dataclass(frozen=True)
class CompassResult:
    """Output of :func:`align_sequence`.

    shifts : (n,) float columns; the aligned image is ``np.roll(image, round(shift), axis=1)``
    headings : (n,) radians CCW in the compass reference (frame 0 ~ 0), wrapped to [-pi, pi)
    residuals : (n,) squared residual at the chosen integer shift (robust error if robust)
    aligned : (n, H, W) float32 images rolled by their integer shifts (None with
        ``keep_aligned=False``)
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


# ----------------------------------------------------------------------- the sequence, one query


def align_sequence(
    images,
    params: CompassParams | None = None,
    rng=None,
    *,
    odometry_dtheta=None,
    travel_azimuth=None,
    keep_aligned: bool = True,
) -> CompassResult:
    """Align a sequence of panoramas ``(n, H, W)`` to one reference heading.

    The first ``min(M, n)`` images are aligned jointly by Procedure 1 (A.2); every
    further image is scored at all rotations (FFT) against the incremental
    eigenspace of the images aligned so far (A.1) and the rotated image (integer
    shift) is added to the eigenspace.

    With ``params.tracking.enabled`` (default) the heading is tracked
    (:func:`hierloc.compass.tracking.track`): the heading of image ``i`` is predicted as that
    of image ``i-1`` plus an increment, the odometry's ``odometry_dtheta[i-1]`` (radians,
    ``theta_i - theta_{i-1}``) when given, else the compass's own frame-to-frame increment
    (image ``i`` scored at all rotations against image ``i-1``, travel-weighted).  Only the
    A.1 shifts within ``max_turn_deg`` of the prediction are candidates (no catastrophic
    jumps); the A.1 measurement and the prediction are fused by a forward Kalman filter
    (``step_sigma_deg``, ``measurement_sigma_deg``) and the images are added to the
    eigenspace at the forward-filtered shifts.  The final shifts are the batch fusion of the
    increments, the A.1 measurements and the loop closures (module docstring of
    :mod:`hierloc.compass.tracking`); ``aligned`` uses them.

    ``travel_azimuth (n,)`` (radians, robot frame, see
    :func:`hierloc.compass.odometry_motion`) centres the travel weights of every image on its
    direction of motion instead of straight ahead.  ``rng`` (seed or Generator) is used only
    by the robust variant.  ``keep_aligned=False`` leaves ``aligned`` None (a pass that needs
    only the headings holds no second copy of the images).
    """
    params = CompassParams() if params is None else params
    if not isinstance(params, CompassParams):
        raise HierlocError(f"params: expected CompassParams, got {type(params).__name__}")
    imgs = _as_image_rows(images)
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

    inc = IncrementalEigenspace(max_dim=params.max_dim)
    for i in range(m):
        inc.add(np.roll(imgs[i], int_shifts[i], axis=1).ravel())

    x_f, z_meas, d_meas, d_ok, q, r_meas, half = track(
        imgs, inc, params, gen, cols, dth, shifts, int_shifts, resid, m
    )
    shifts = x_f.copy()
    if params.tracking.enabled and n > m:
        shifts = _fuse(imgs, params, cols, x_f, z_meas, d_meas, d_ok, dth, q, r_meas, half)
    shifts = wrap_shift(shifts, w)
    aligned = np.empty((n, h, w), dtype=np.float32) if keep_aligned else None
    for i in range(n if keep_aligned else 0):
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
        params = replace(params, robust=bool(robust))
    mean, basis = _eigenspace_arrays(eigenspace)
    mean, basis = _as_eigenspace(mean, basis, img.shape)
    gen = as_generator(rng) if params.robust else None
    shift, _, res = _choose(img, mean, basis, params, gen)
    shift = wrap_shift(shift, img.shape[1])
    return shift, heading_from_shift(shift, img.shape[1]), res
