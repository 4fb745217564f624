"""EM-PCA with missing pixels (Roweis 1998) and robust PCA by masking outliers.

Implements the learning module of Jogan et al., Section 3.1: principal axes computed by the EM
algorithm of Roweis, "EM algorithms for PCA and SPCA", NIPS 1998 (E-step: estimate the
coefficients with the current eigenvectors; M-step: the eigenvectors that maximize the
expected joint likelihood), run on the observed subset of pixels so that outlying pixels,
treated as missing, do not distort the subspace (robust PCA, Jogan et al. ref. [20]).  Details
follow METHOD_NOTES.md ("EM-PCA with missing data; robust PCA").

Model: image i is ``y_i ~ m + C x_i`` (C: D x p).

* E-step: for each image, x_i by least squares on its observed pixels only
  (``x_i = (C_o^T C_o)^-1 C_o^T (y_o - m_o)``); missing pixels are imputed with m + C x_i.
* M-step: mean and C jointly by least squares on the completed images,
  ``[C, m] = Y [X; 1]^T ([X; 1][X; 1]^T)^-1``.
* Stop when the mean squared error on the observed pixels changes by less than ``tol``
  (relative), or after ``n_iter`` iterations.
* At the end C is orthonormalized and rotated to principal axes (PCA of the p x n
  coefficients), giving an :class:`Eigenspace` whose eigenvalues are those of the model
  part (the reconstructions), 1/n normalization, sign rule as in :mod:`.eigenspace`.

Robust version (:func:`robust_em_pca`): starting from EM-PCA on all pixels, for each c of an
annealing schedule (default 6, 5, 4, 3, 3, 3, 2.5) pixels whose residual against the current
model exceeds ``c * 1.4826 * MAD`` (MAD of all residuals) are marked missing and EM-PCA is
re-run, warm-started from the current model.
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.subspace.eigenspace import Eigenspace, as_image_matrix, fix_signs

__all__ = ["em_pca", "robust_em_pca"]


def _check_dim(dim, n, D, who):
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)):
        raise HierlocError(f"{who}: dim must be an integer, got {dim!r}")
    dim = int(dim)
    limit = min(n - 1, D)
    if dim < 0 or dim > limit:
        raise HierlocError(f"{who}: dim must be in [0, {limit}] for {n} images of {D} pixels, "
                           f"got {dim}")
    return dim


def _e_step(Y, W, mean, C, full):
    """Coefficients (n, p) by least squares on the observed pixels (W: (n, D) 0/1)."""
    p = C.shape[1]
    Yc = Y - mean
    if full:
        G = C.T @ C + 1e-12 * np.eye(p) * max(np.trace(C.T @ C), 1e-300)
        return np.linalg.solve(G, C.T @ Yc.T).T
    outer = (C[:, :, None] * C[:, None, :]).reshape(C.shape[0], p * p)
    G = (W @ outer).reshape(-1, p, p)
    tr = np.trace(G, axis1=1, axis2=2)[:, None, None]
    G = G + np.eye(p) * (1e-10 * tr + 1e-12)
    rhs = (W * Yc) @ C
    return np.linalg.solve(G, rhs[:, :, None])[:, :, 0]


def _finish(mean, C, Xc):
    """Orthonormalize and rotate to principal axes: returns an Eigenspace."""
    n = Xc.shape[0]
    p = C.shape[1]
    if p == 0:
        return Eigenspace(mean, np.zeros((mean.size, 0)), np.zeros(0), np.zeros((0, n)))
    Q, R = np.linalg.qr(C)
    A = R @ Xc.T                        # (p, n) coefficients in the orthonormal basis Q
    a_mean = A.mean(axis=1)
    mean = mean + Q @ a_mean
    A = A - a_mean[:, None]
    w, V = np.linalg.eigh(A @ A.T)
    w, V = np.clip(w[::-1], 0.0, None), V[:, ::-1]
    U = Q @ V
    coeffs = V.T @ A
    U, coeffs = fix_signs(U, coeffs)
    return Eigenspace(mean, U, w / n, coeffs)


def em_pca(X, dim: int, mask=None, n_iter: int = 100, tol: float = 1e-7, rng=None,
           init: Eigenspace | np.ndarray | None = None) -> Eigenspace:
    """EM-PCA of images ``X`` ((n, D) or (n, H, W)) with ``dim`` components.

    ``mask`` (n, D) bool, True = observed (None: all observed; the values of missing pixels
    are ignored but must still be finite, e.g. 0).  ``init``: starting basis (D, dim) or
    Eigenspace (warm start); otherwise a random Gaussian basis drawn from ``rng``.
    """
    Y = as_image_matrix(X, name="em_pca: X")
    n, D = Y.shape
    dim = _check_dim(dim, n, D, "em_pca")
    if isinstance(n_iter, bool) or not isinstance(n_iter, (int, np.integer)) or n_iter < 1:
        raise HierlocError(f"em_pca: n_iter must be a positive integer, got {n_iter!r}")
    if not tol >= 0:
        raise HierlocError(f"em_pca: tol must be >= 0, got {tol}")
    if mask is None:
        W = np.ones((n, D))
        full = True
    else:
        M = np.asarray(mask)
        if M.shape != (n, D) or M.dtype != bool:
            raise HierlocError(f"em_pca: mask must be a boolean ({n}, {D}) array (True = "
                               f"observed), got {M.dtype} {M.shape}")
        if not M.any():
            raise HierlocError("em_pca: the mask marks every pixel missing")
        W = M.astype(np.float64)
        full = bool(M.all())
    rng = as_generator(rng)
    # initial mean: per-pixel mean of the observed values (0.5-free: overall mean if none)
    cnt = W.sum(axis=0)
    overall = float((W * Y).sum() / W.sum())
    mean = np.where(cnt > 0, (W * Y).sum(axis=0) / np.maximum(cnt, 1), overall)
    if dim == 0:
        return Eigenspace(mean, np.zeros((D, 0)), np.zeros(0), np.zeros((0, n)))
    if init is None:
        C = rng.standard_normal((D, dim))
        C *= np.sqrt(max(float(np.var(Y - mean, where=W > 0)), 1e-12)) / np.sqrt(D)
    else:
        C = np.asarray(init.basis if isinstance(init, Eigenspace) else init, dtype=np.float64)
        if C.shape != (D, dim):
            raise HierlocError(f"em_pca: init basis must be ({D}, {dim}), got {C.shape}")
        if isinstance(init, Eigenspace):
            mean = np.array(init.mean)
        C = C * np.sqrt(np.maximum(
            init.eigenvalues if isinstance(init, Eigenspace) else np.ones(dim), 1e-12))
    Yf = np.where(W > 0, Y, mean)
    prev = np.inf
    ones = np.ones((n, 1))
    for _ in range(int(n_iter)):
        Xc = _e_step(Yf if full else Y, W, mean, C, full)
        Z = mean + Xc @ C.T                          # (n, D) reconstructions
        if not full:
            Yf = np.where(W > 0, Y, Z)
        r = (Yf - Z) if full else W * (Y - Z)
        err = float((r * r).sum() / W.sum())
        # M-step: joint least squares for [C, mean]
        Xa = np.hstack([Xc, ones])                   # (n, p + 1)
        G = Xa.T @ Xa
        G += np.eye(dim + 1) * 1e-12 * max(np.trace(G), 1e-300)
        sol = np.linalg.solve(G, Xa.T @ Yf)          # (p + 1, D)
        C, mean = sol[:dim].T, sol[dim]
        if np.isfinite(prev) and abs(prev - err) <= tol * max(prev, 1e-300):
            break
        prev = err
    Xc = _e_step(Yf if full else Y, W, mean, C, full)
    return _finish(mean, C, Xc)


def robust_em_pca(X, dim: int, rng=None, c_schedule=(6, 5, 4, 3, 3, 3, 2.5),
                  n_iter: int = 50, tol: float = 1e-7, return_mask: bool = False):
    """Robust PCA: EM-PCA treating pixels with |residual| > c * 1.4826 * MAD as missing,
    c annealed along ``c_schedule``.  Returns an Eigenspace (and the final (n, D) mask of
    pixels kept as observed, when ``return_mask``)."""
    Y = as_image_matrix(X, name="robust_em_pca: X")
    n, D = Y.shape
    dim = _check_dim(dim, n, D, "robust_em_pca")
    sched = [float(c) for c in np.atleast_1d(np.asarray(c_schedule, dtype=np.float64))]
    if not sched or any(not c > 0 for c in sched):
        raise HierlocError(f"robust_em_pca: c_schedule must hold positive numbers, got "
                           f"{c_schedule!r}")
    rng = as_generator(rng)
    es = em_pca(Y, dim, None, n_iter=n_iter, tol=tol, rng=rng)
    mask = np.ones((n, D), dtype=bool)
    for c in sched:
        # coefficients of every image from its currently observed pixels, then residuals
        W = mask.astype(np.float64)
        Xc = _e_step(Y, W, es.mean, es.basis, bool(mask.all()))
        R = Y - es.mean - Xc @ es.basis.T
        med = np.median(R)
        s = 1.4826 * np.median(np.abs(R - med))
        if s <= 0:
            break
        mask = np.abs(R - med) <= c * s
        es = em_pca(Y, dim, mask, n_iter=n_iter, tol=tol, rng=rng, init=es)
    return (es, mask) if return_mask else es
