"""Incremental eigenspace with updated coefficients (Artac, Jogan & Leonardis 2002).

Implements the on-line model of Jogan et al., Section 3.3 ("The SLAM Approach": update the
eigenvectors and the low-dimensional representations of all images together, so that the
original images can be discarded immediately) following the update of Artac, Jogan &
Leonardis, "Mobile robot localization using an incremental eigenspace model", ICRA 2002
(METHOD_NOTES.md, "Incremental eigenspace with coefficient update").

Update for a new image x, with state mean m (D,), basis U (D, k), coefficients A (k, n):

    a = U^T (x - m);  r = x - m - U a;  U' = [U, r / |r|];  A' = [[A, a], [0, |r|]]
    PCA of the small (k+1) x (n+1) matrix A': mean m'', eigenvectors U'', values l''
    A <- U''^T (A' - m'');  U <- U' U'';  m <- m + U' m'';  eigenvalues <- l'' / (n + 1)

Only the optional truncation to ``max_dim`` eigenimages loses information; raw images are
not stored.  Without truncation mean, eigenvalues, basis (up to rounding) and coefficients
equal the batch eigenspace of :mod:`.eigenspace` (same 1/n eigenvalue convention; the batch
sign rule, largest-magnitude component of each eigenimage positive, is applied by
:meth:`IncrementalEigenspace.to_eigenspace`).

Factored state (the rotations are not applied to every stored vector at every image, so the
cost per image does not grow with the images seen; Brand 2006, "Fast low-rank modifications
of the thin singular value decomposition", uses the same device):

* basis U = Us R: Us (D, qb) orthonormal storage directions, R (qb, k) orthonormal columns.
  A new direction r / |r| is written in the storage directions (one new column of Us unless
  it lies in their span); U'' is applied to R only, O(qb k^2) instead of O(D k^2).
* coefficients A = T P + c 1^T: P (q, n) storage coordinates, T (k, q) orthonormal rows,
  c (k,).  The new column is stored as T^T (a - c) (plus |r| in a new storage row); the update
  A <- U''^T (A' - m'') becomes T <- U''^T T', c <- U''^T (c' - m''), O(k^2 q), not O(k^2 n).
* the small PCA needs only the Gram matrix A A^T and the row sums of A, kept up to date in
  O(k^3); the squared norms |T p_j|^2 are kept too (minus the components along the truncated
  directions, O(q n) with a tiny constant), so that distances from a query's coefficients
  to all stored ones (:meth:`IncrementalEigenspace.sq_distances`) cost O(q n) without
  forming A.
* when qb or q exceeds 2 k + 8 the rotations are folded in (Us <- Us R, P <- T P):
  amortized O(D k) and O(k n) per image.

Per image the cost is then O(D k) for projecting and extending the basis plus O(k^3) for the
small PCA, never O(D n) or O(k^2 n).
"""

from __future__ import annotations

import math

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
    mean_ (D,), eigenvalues_ (p,), n_seen_ (int); ``basis_`` (D, p) and ``coeffs_`` (p, n),
    the coefficients of all images added so far in the current basis, are formed on demand
    from the factored state (module docstring) and may be assigned to restart from a given
    model.  The sign of an eigenimage is arbitrary here; :meth:`to_eigenspace` applies the
    batch sign rule.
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
        self.eigenvalues_: np.ndarray | None = None
        # factored state (module docstring): basis = Us @ R, coeffs = T @ P[:q, :n] + c
        self._W: np.ndarray | None = None          # (>= qb, D) buffer: storage directions
        self._qb = 0                                # as orthonormal rows, qb in use
        self._R = np.zeros((0, 0))                  # (qb, k) orthonormal columns
        self._P = np.zeros((0, 0))                  # (rows >= q, capacity >= n) buffer
        self._q = 0                                 # storage rows in use
        self._n = 0                                 # stored columns
        self._T = np.zeros((0, 0))                  # (k, q) orthonormal rows
        self._c = np.zeros(0)                       # (k,)
        self._G = np.zeros((0, 0))                  # (k, k) coeffs @ coeffs.T
        self._s = np.zeros(0)                       # (k,) coeffs.sum(axis=1)
        self._nrm = np.zeros(0)                     # (capacity,) |T p_j|^2
        self._version = 0
        self._cache: dict = {}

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
        inc.mean_ = np.array(es.mean, dtype=np.float64)
        inc.basis_ = es.basis[:, :p]
        inc.coeffs_ = es.coeffs[:p]
        inc.eigenvalues_ = np.array(es.eigenvalues[:p])
        inc.n_seen_ = int(es.coeffs.shape[1])
        return inc

    @property
    def dim(self) -> int:
        """Current number of eigenimages p (0 before any image)."""
        return int(self._R.shape[1]) if self._W is not None else 0

    # --------------------------------------------------------- factored state access
    def _cached(self, key, make):
        hit = self._cache.get(key)
        if hit is None or hit[0] != self._version:
            hit = (self._version, make())
            self._cache[key] = hit
        return hit[1]

    @property
    def basis_(self) -> np.ndarray | None:
        """(D, p) orthonormal eigenimages, largest eigenvalue first (formed on demand)."""
        if self._W is None:
            return None
        return self._cached("basis", lambda: self._W[:self._qb].T @ self._R)

    def leading_basis(self, p: int) -> np.ndarray:
        """(D, p) the first ``p`` eigenimages (formed without the others)."""
        self._check_started()
        p = max(0, min(int(p), self.dim))
        return self._W[:self._qb].T @ self._R[:, :p]

    @basis_.setter
    def basis_(self, U) -> None:
        U = np.array(U, dtype=np.float64, ndmin=2)
        k = U.shape[1]
        self._W = np.zeros((2 * (k + 1) + 9, U.shape[0]))
        self._W[:k] = U.T
        self._qb = k
        self._R = np.eye(U.shape[1])
        self._version += 1

    @property
    def coeffs_(self) -> np.ndarray | None:
        """(p, n) coefficients of all images added so far in the current basis."""
        if self._W is None:
            return None
        n, q = self._n, self._q
        return self._cached("coeffs", lambda: self._T @ self._P[:q, :n] + self._c[:, None])

    @coeffs_.setter
    def coeffs_(self, A) -> None:
        A = np.array(A, dtype=np.float64, ndmin=2)
        k, n = A.shape
        self._P = np.zeros((k + 8, max(2 * n, 16)))
        self._P[:k, :n] = A
        self._q, self._n = k, n
        self._T = np.eye(k)
        self._c = np.zeros(k)
        self._G = A @ A.T
        self._s = A.sum(axis=1)
        self._nrm = np.zeros(self._P.shape[1])
        self._nrm[:n] = (A * A).sum(axis=0)
        self._version += 1

    def project_many(self, X) -> np.ndarray:
        """(m, p) coefficients of the images ``X`` ((m, D)) in the current basis."""
        self._check_started()
        A = as_image_matrix(X, self.n_pixels, "IncrementalEigenspace.project_many")
        return ((A - self.mean_) @ self._W[:self._qb].T) @ self._R

    def sq_distances(self, Y, upto: int | None = None) -> np.ndarray:
        """(m, n') squared distances of the coefficient vectors ``Y`` ((m, p) or (p,)) to
        the stored coefficients of the first ``upto`` images (default all), in O(m q n')
        from the factored state: the coefficients are not formed."""
        self._check_started()
        Y = np.atleast_2d(np.asarray(Y, dtype=np.float64))
        if Y.shape[1] != self.dim:
            raise HierlocError(f"sq_distances: coefficient vectors of length {self.dim} "
                               f"expected, got {Y.shape[1]}")
        n = self._n if upto is None else max(0, min(int(upto), self._n))
        Z = Y - self._c
        Wz = Z @ self._T                                          # (m, q)
        d2 = (self._nrm[None, :n] - 2.0 * (Wz @ self._P[:self._q, :n])
              + (Z * Z).sum(axis=1)[:, None])
        return np.maximum(d2, 0.0)

    # ------------------------------------------------------------------ adding
    def add(self, x) -> np.ndarray:
        """Add one image ((D,) or (H, W)); return its (p,) coefficients in the updated basis."""
        v = as_image_vector(x, self.n_pixels, "IncrementalEigenspace.add")
        if self.n_pixels is None:
            self.n_pixels = int(v.size)
        if self.n_seen_ == 0:
            self.mean_ = v.copy()
            self.basis_ = np.zeros((v.size, 0))
            self.coeffs_ = np.zeros((0, 1))
            self.eigenvalues_ = np.zeros(0)
            self.n_seen_ = 1
            return np.zeros(0)
        return self._update(v)

    def add_many(self, X) -> np.ndarray:
        """Add images ((m, D) or (m, H, W)) in order; return their (p, m) coefficients in the
        final basis."""
        A = as_image_matrix(X, self.n_pixels, "IncrementalEigenspace.add_many")
        for row in A:
            self.add(row)
        return self.coeffs_[:, -A.shape[0]:].copy()

    def _room(self, rows: int, cols: int) -> None:
        """Grow the coefficient storage buffer to at least (rows, cols), doubling."""
        r0, c0 = self._P.shape
        if rows <= r0 and cols <= c0:
            return
        R = max(rows, r0 + 8) if rows > r0 else r0
        C = max(cols, 2 * c0) if cols > c0 else c0
        P = np.zeros((R, C))
        P[:r0, :c0] = self._P
        self._P = P
        if C > self._nrm.size:
            nrm = np.zeros(C)
            nrm[:self._nrm.size] = self._nrm
            self._nrm = nrm

    def _room_basis(self, rows: int) -> None:
        """Grow the storage-direction buffer to at least ``rows`` rows (at most
        2 (p + 1) + 9: the storage is folded in past 2 p + 8, see :meth:`_compact`)."""
        if rows > self._W.shape[0]:
            W = np.zeros((max(rows, 2 * (self.dim + 1) + 9), self._W.shape[1]))
            W[:self._W.shape[0]] = self._W
            self._W = W

    def _update(self, x: np.ndarray) -> np.ndarray:
        R, T = self._R, self._T
        if T.shape[0] != R.shape[1]:
            raise HierlocError(f"IncrementalEigenspace: basis_ has {R.shape[1]} eigenimages "
                               f"but coeffs_ {T.shape[0]} rows; assign both together")
        n, k, q, qb = self._n, R.shape[1], self._q, self._qb
        Ws = self._W[:qb]                     # (qb, D) storage directions as rows
        m = self.mean_
        d = x - m
        # project on all storage directions (twice: the residual stays orthogonal to them
        # even when it is tiny); the coefficients in the basis are R^T z
        z = Ws @ d
        rs = d - z @ Ws
        z2 = Ws @ rs
        z, rs = z + z2, rs - z2 @ Ws
        a = R.T @ z
        # the residual from the basis: rs (outside the storage directions) plus bt (inside,
        # along directions truncated earlier)
        bt = z - R @ a
        rsn = float(np.linalg.norm(rs))
        rho = math.sqrt(rsn * rsn + float(bt @ bt))
        dn = float(np.linalg.norm(d))
        grow = rho > _RESIDUAL_RTOL * dn and rho > 0.0
        if grow:
            # the new direction r / rho in the storage directions: bt / rho and, normally,
            # one new storage direction rs / |rs|
            if rsn > _RESIDUAL_RTOL * rho:
                self._room_basis(qb + 1)
                self._W[qb] = rs / rsn
                qb += 1
                Rx = np.zeros((qb, k + 1))
                Rx[:-1, :k] = R
                Rx[:-1, k] = bt / rho
                Rx[-1, k] = rsn / rho
            else:
                Rx = np.column_stack([R, bt / rho])
            v = np.append(a, rho)
            Gx = np.zeros((k + 1, k + 1))
            Gx[:k, :k] = self._G
            sx = np.append(self._s, 0.0)
            cx = np.append(self._c, 0.0)
            Tx = np.zeros((k + 1, q + 1))
            Tx[:k, :q] = T
            Tx[k, q] = 1.0
            q1 = q + 1
        else:
            Rx, v, Gx, sx, cx, Tx, q1 = R, a, self._G, self._s, self._c, T, q
        # the new column in the storage coordinates: Tx @ p = v - cx (Tx has orthonormal rows)
        self._room(q1, n + 1)
        P = self._P
        if grow:
            P[q, n] = rho
        P[:q, n] = T.T @ (a - self._c)
        vc = v - cx
        self._nrm[n] = float(vc @ vc)
        # PCA of the small coefficient matrix [[A, a], [0, rho]], from its Gram and sums
        N = n + 1
        mpp = (sx + v) / N
        S = Gx + np.outer(v, v) - N * np.outer(mpp, mpp)
        S = 0.5 * (S + S.T)
        w, V = np.linalg.eigh(S)
        w, V = w[::-1], V[:, ::-1]
        w = np.clip(w, 0.0, None)
        keep = int(np.count_nonzero(w > (w[0] if w.size else 0.0) * 1e-14 * max(1, w.size)))
        if self.max_dim is not None:
            keep = min(keep, self.max_dim)
        Vk, Vd = V[:, :keep], V[:, keep:]
        self.mean_ = m + (Rx @ mpp) @ self._W[:qb]
        self._qb = qb
        self._R = Rx @ Vk
        # |T p_j|^2 under the new T = Vk^T Tx: minus the parts along the dropped vectors
        if Vd.shape[1]:
            Hd = (Tx.T @ Vd).T @ P[:q1, :N]
            self._nrm[:N] -= (Hd * Hd).sum(axis=0)
        self._T = Vk.T @ Tx
        self._c = Vk.T @ (cx - mpp)
        self._G = Vk.T @ S @ Vk
        self._s = Vk.T @ (sx + v - N * mpp)
        self._q = q1
        self._n = N
        self.eigenvalues_ = w[:keep] / N
        self.n_seen_ += 1
        self._compact()
        self._version += 1
        return Vk.T @ (v - mpp)

    def _compact(self) -> None:
        """Fold the rotations into the stored directions and coefficients once the storage
        has grown past 2 p + 8 (amortized O(D p) and O(p n) per image)."""
        k = self._R.shape[1]
        limit = 2 * k + 8
        if self._qb > limit:
            self._W[:k] = self._R.T @ self._W[:self._qb]
            self._W[k:self._qb] = 0.0
            self._qb = k
            self._R = np.eye(k)
        if self._q > limit:
            n, q = self._n, self._q
            A = self._T @ self._P[:q, :n]
            self._P[:k, :n] = A
            self._P[k:q, :] = 0.0
            self._q = k
            self._T = np.eye(k)
            self._nrm[:n] = (A * A).sum(axis=0)

    # ------------------------------------------------------------------ outputs
    def _check_started(self):
        if self.n_seen_ == 0:
            raise HierlocError("IncrementalEigenspace: no image has been added yet")

    def to_eigenspace(self) -> Eigenspace:
        """The current model as an :class:`Eigenspace` (with the coefficients of all images)."""
        self._check_started()
        basis, coeffs = fix_signs(self.basis_, self.coeffs_)
        return Eigenspace(self.mean_, basis, self.eigenvalues_, coeffs)

    def reconstruct_training(self) -> np.ndarray:
        """(n, D) approximations of all images added so far, from the stored coefficients."""
        self._check_started()
        return self.mean_[None, :] + (self.basis_ @ self.coeffs_).T

    def project(self, x) -> np.ndarray:
        """Coefficients of an image in the current basis (the model is not changed)."""
        self._check_started()
        v = as_image_vector(x, self.n_pixels)
        return self._R.T @ (self._W[:self._qb] @ (v - self.mean_))

    def __repr__(self) -> str:
        return (f"IncrementalEigenspace(max_dim={self.max_dim}, n_seen={self.n_seen_}, "
                f"dim={self.dim})")
