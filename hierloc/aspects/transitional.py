"""Transitional fields between eigenspace clusters, and per-aspect eigenspaces.

Implements Stivec, Jogan & Leonardis (Štivec et al., Section 2.2, Fig. 3): with the reconstruction
error e_ij = ||x_i - xhat_ij|| of image i in each eigenspace j from the multiple eigenspace
analysis (Section 2.1), r_i = e_ik / e_il is the ratio of the smallest to the second-smallest
error; with eta = mean(r) + 1.5 iqr(r), an image with r_i > eta falls into a transitional
field (label -1); every other image belongs to the visual aspect of least error.

Conventions chosen here (the paper does not define them):

* With a single eigenspace there is no second-smallest error: r_i = 0 for every image (no
  competitor, no ambiguity), so eta = 0 and no image is transitional.
* 0 / 0 (an image encoded exactly by two eigenspaces) gives r_i = 1 (fully ambiguous).
* iqr is the 75th minus the 25th percentile (linear interpolation, numpy's default).
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError
from hierloc.subspace import Eigenspace, fit_eigenspace

__all__ = ["aspect_eigenspaces", "relabel_by_first_appearance", "transitional_fields"]


def transitional_fields(errors) -> tuple[np.ndarray, np.ndarray, float]:
    """Split images into aspects and transitional fields (Štivec et al. Sect. 2.2).

    errors : (n, A) reconstruction errors e_ij >= 0 (norms, not squared), A >= 1.
    Returns (aspect_of_frame (n,) int with -1 for transitional, r (n,), eta).
    """
    try:
        E = np.asarray(errors, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"transitional_fields: expected a numeric (n, A) error matrix, got "
                           f"{type(errors).__name__}") from None
    if E.ndim != 2 or E.shape[0] == 0 or E.shape[1] == 0:
        raise HierlocError(f"transitional_fields: expected an (n, A) error matrix with n >= 1 "
                           f"images and A >= 1 eigenspaces, got shape {E.shape}")
    if not np.all(np.isfinite(E)) or np.any(E < 0):
        raise HierlocError("transitional_fields: errors must be finite and >= 0")
    n, A = E.shape
    best = np.argmin(E, axis=1)
    if A == 1:
        r = np.zeros(n)
        eta = 0.0
    else:
        s = np.partition(E, 1, axis=1)[:, :2]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(s[:, 1] > 0, s[:, 0] / np.where(s[:, 1] > 0, s[:, 1], 1.0), 1.0)
        q25, q75 = np.percentile(r, [25, 75])
        eta = float(np.mean(r) + 1.5 * (q75 - q25))
    aspect = best.astype(np.int64)
    aspect[r > eta] = -1
    return aspect, r, eta


def relabel_by_first_appearance(aspect_of_frame) -> tuple[np.ndarray, np.ndarray]:
    """Renumber labels >= 0 as 0, 1, ... in order of first appearance; -1 stays.

    Returns (new labels, old label of each new label).
    """
    a = np.asarray(aspect_of_frame, dtype=np.int64)
    valid = a[a >= 0]
    _, first = np.unique(valid, return_index=True)
    old = valid[np.sort(first)]
    lut = np.full(int(a.max()) + 1 if a.size and a.max() >= 0 else 0, -1, dtype=np.int64)
    lut[old] = np.arange(old.size)
    out = np.where(a >= 0, lut[np.maximum(a, 0)] if lut.size else -1, -1)
    return out, old


def aspect_eigenspaces(X, aspect_of_frame, dims) -> list[Eigenspace]:
    """Refit each aspect's eigenspace on its (non-transitional) members.

    X : (n, D) images.  aspect_of_frame : (n,) labels 0..A-1 (every label used) or -1.
    dims : (A,) the wanted dimension per aspect, capped at members - 1.
    """
    a = np.asarray(aspect_of_frame, dtype=np.int64)
    dims = np.asarray(dims, dtype=np.int64).reshape(-1)
    out = []
    for j in range(dims.size):
        idx = np.flatnonzero(a == j)
        if idx.size == 0:
            raise HierlocError(f"aspect_eigenspaces: aspect {j} has no members")
        out.append(fit_eigenspace(X[idx], dim=int(min(dims[j], idx.size - 1))))
    return out
