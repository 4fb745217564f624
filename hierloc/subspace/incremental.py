"""Incremental eigenspace with updated coefficients (Artac, Jogan & Leonardis 2002).

Implements the on-line model of seed 001, Section 3.3 ("The SLAM Approach": update the
eigenvectors and the low-dimensional representations of all images together, so that the
original images can be discarded immediately) following the update of Artac, Jogan &
Leonardis, "Mobile robot localization using an incremental eigenspace model", ICRA 2002
(METHOD_NOTES.md, "Incremental eigenspace with coefficient update").

Update for a new image x, with state mean m (D,), basis U (D, k), coefficients A (k, n):

    a = U^T (x - m);  r = x - m - U a;  U' = [U, r / |r|];  A' = [[A, a], [0, |r|]]
    PCA of the small (k+1) x (n+1) matrix A': mean m'', eigenvectors U'', values l''
    A <- U''^T (A' - m'');  U <- U' U'';  m <- m + U' m'';  eigenvalues <- l'' / (n + 1)

Only the optional truncation to ``max_dim`` eigenimages loses information.  Per image the cost
is O(D k^2) for the basis (plus O(k^2 n) for the small coefficient matrix, with n << D), never
O(D n); raw images are not stored.  Without truncation mean, eigenvalues, basis (up to
rounding) and the coefficients equal the batch eigenspace of :mod:`.eigenspace` (same 1/n
eigenvalue convention, same sign rule: largest-magnitude component of each eigenimage
positive).
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError
from hierloc.subspace.eigenspace import Eigenspace, as_image_matrix, as_image_vector, fix_signs

__all__ = ["IncrementalEigenspace"]

#: a residual |r| at or below this fraction of |x - mean| adds no new direction
_RESIDUAL_RTOL = 1e-10


class IncrementalEigenspace:
    """Eigenspace built one image at a time (Artac, Jogan & Leonardis 2002).

    Parameters
    ----------
    max_dim : int or None
        Keep at most this many eigenimages (None: no truncation, exact).
    n_pixels : int or None
        Expected pixels per image D (None: taken from the first image).

    Attributes (after the first image)
    ----------
    mean_ (D,), basis_ (D, p), eigenvalues_ (p,), coeffs_ (p, n) coefficients of all images
    added so far in the current basis, n_seen_ (int).
    """

    def __init__(self, max_dim: int | None = None, n_pixels: int | None = None):
        if max_dim is not None:
            if isinstance(max_dim, bool) or not isinstance(max_dim, (int, np.integer)) \
                    or int(max_dim) < 0:
                raise HierlocError(f"IncrementalEigenspace: max_dim must be a non-negative "
                                   f"integer or None, got {max_dim!r}")
            max_dim = int(max_dim)
        if n_pixels is not None:
            if isinstance(n_pixels, bool) or not isinstance(n_pixels, (int, np.integer)) \
                    or int(n_pixels) < 1:
                raise HierlocError(f"IncrementalEigenspace: n_pixels must be a positive "
                                   f"integer or None, got {n_pixels!r}")
            n_pixels = int(n_pixels)
        self.max_dim = max_dim
        self.n_pixels = n_pixels
        self.n_seen_ = 0
        self.mean_: np.ndarray | None = None
        self.basis_: np.ndarray | None = None
        self.eigenvalues_: np.ndarray | None = None
        self.coeffs_: np.ndarray | None = None

    # ------------------------------------------------------------------ building
    @classmethod
    def from_eigenspace(cls, es: Eigenspace, max_dim: int | None = None
                        ) -> IncrementalEigenspace:
        """Continue from a batch eigenspace that carries its training coefficients."""
        if es.coeffs is None or es.coeffs.shape[1] == 0:
            raise HierlocError("from_eigenspace: the eigenspace has no stored training "
                               "coefficients; they are needed to continue incrementally")
        inc = cls(max_dim=max_dim, n_pixels=es.n_pixels)
        p = es.dim if max_dim is None else min(es.dim, max_dim)
        inc.mean_ = np.array(es.mean)
        inc.basis_ = np.array(es.basis[:, :p])
        inc.eigenvalues_ = np.array(es.eigenvalues[:p])
        inc.coeffs_ = np.array(es.coeffs[:p])
        inc.n_seen_ = int(es.coeffs.shape[1])
        return inc

    @property
    def dim(self) -> int:
        """Current number of eigenimages p (0 before any image)."""
        return 0 if self.basis_ is None else int(self.basis_.shape[1])

    def add(self, x) -> np.ndarray:
        """Add one image ((D,) or (H, W)); return its (p,) coefficients in the updated basis."""
        v = as_image_vector(x, self.n_pixels, "IncrementalEigenspace.add")
        if self.n_pixels is None:
            self.n_pixels = int(v.size)
        if self.n_seen_ == 0:
            self.mean_ = v.copy()
            self.basis_ = np.zeros((v.size, 0))
            self.eigenvalues_ = np.zeros(0)
            self.coeffs_ = np.zeros((0, 1))
            self.n_seen_ = 1
            return np.zeros(0)
        self._update(v)
        return self.coeffs_[:, -1].copy()

    def add_many(self, X) -> np.ndarray:
        """Add images ((m, D) or (m, H, W)) in order; return their (p, m) coefficients in the
        final basis."""
        A = as_image_matrix(X, self.n_pixels, "IncrementalEigenspace.add_many")
        for row in A:
            self.add(row)
        return self.coeffs_[:, -A.shape[0]:].copy()

    def _update(self, x: np.ndarray) -> None:
        m, U, A = self.mean_, self.basis_, self.coeffs_
        n = A.shape[1]
        k = U.shape[1]
        d = x - m
        a = U.T @ d
        r = d - U @ a
        # second Gram-Schmidt pass: r stays orthogonal to U even when it is tiny
        a2 = U.T @ r
        a = a + a2
        r = r - U @ a2
        rho = float(np.linalg.norm(r))
        dn = float(np.linalg.norm(d))
        grow = rho > _RESIDUAL_RTOL * dn and rho > 0.0
        if grow:
            Up = np.column_stack([U, r / rho])
            Ap = np.zeros((k + 1, n + 1))
            Ap[:k, :n] = A
            Ap[:k, n] = a
            Ap[k, n] = rho
        else:
            Up = U
            Ap = np.column_stack([A, a])
        # PCA of the small coefficient matrix
        mpp = Ap.mean(axis=1)
        B = Ap - mpp[:, None]
        S = B @ B.T
        w, V = np.linalg.eigh(S)
        w, V = w[::-1], V[:, ::-1]
        w = np.clip(w, 0.0, None)
        keep = int(np.count_nonzero(w > (w[0] if w.size else 0.0) * 1e-14 * max(1, w.size)))
        if self.max_dim is not None:
            keep = min(keep, self.max_dim)
        V = V[:, :keep]
        newU = Up @ V
        newA = V.T @ B
        newU, newA = fix_signs(newU, newA)
        self.mean_ = m + Up @ mpp
        self.basis_ = newU
        self.coeffs_ = newA
        self.eigenvalues_ = w[:keep] / (n + 1)
        self.n_seen_ = n + 1

    # ------------------------------------------------------------------ outputs
    def _check_started(self):
        if self.n_seen_ == 0:
            raise HierlocError("IncrementalEigenspace: no image has been added yet")

    def to_eigenspace(self) -> Eigenspace:
        """The current model as an :class:`Eigenspace` (with the coefficients of all images)."""
        self._check_started()
        return Eigenspace(self.mean_, self.basis_, self.eigenvalues_, self.coeffs_)

    def reconstruct_training(self) -> np.ndarray:
        """(n, D) approximations of all images added so far, from the stored coefficients."""
        self._check_started()
        return self.mean_[None, :] + (self.basis_ @ self.coeffs_).T

    def project(self, x) -> np.ndarray:
        """Coefficients of an image in the current basis (the model is not changed)."""
        self._check_started()
        v = as_image_vector(x, self.n_pixels)
        return self.basis_.T @ (v - self.mean_)

    def __repr__(self) -> str:
        return (f"IncrementalEigenspace(max_dim={self.max_dim}, n_seen={self.n_seen_}, "
                f"dim={self.dim})")
