"""Batch eigenspace (PCA) of panoramic images, with energy or MDL choice of dimension.

Implements the panoramic eigenspace model of Jogan et al., "A Framework for Robust and
Incremental Self-localization of a Mobile Robot" (Jogan et al., Section 2.2: images represented
by their projections onto the eigenvectors of the training set; matching in the
low-dimensional space) and the per-aspect eigenspaces of Stivec, Jogan & Leonardis (Štivec et al.,
Section 2.1, eq. 1: x ~ mean + sum_k c_k u_k, and Section 3.2: w_y = V^T (y - mean)).

Conventions
-----------
* An image vector is the row-major flattening of an (H, W) panorama, D = H * W.
* ``eigenvalues`` are those of the sample covariance with the 1/n normalization
  (``sum_i (x_i - m)(x_i - m)^T / n``), so ``coeffs @ coeffs.T == n * diag(eigenvalues)``;
  the incremental eigenspace uses the same convention and reproduces them exactly.
* Each eigenvector's sign is fixed so that its component of largest magnitude is positive
  (as scikit-learn's ``svd_flip``): the same data always gives the same basis.
* When n < D the n x n Gram matrix of the centred images is diagonalized (cost O(n^2 D));
  otherwise the D x D covariance.

MDL choice of dimension (``criterion="mdl"``)
--------------------------------------------
The n training images are coded as: the mean and p eigenimages (D (p + 1) numbers), the
p coefficients of every image (n p numbers) and the residual of every pixel under an
i.i.d. Gaussian noise model whose variance is the mean squared residual
``s2(p) = n * sum_{j > p} lambda_j / (n D)``.  With parameters coded to the usual
``0.5 log2(n D)`` bits each (BIC / two-part MDL) the total length in bits is

    L(p) = (n D / 2) log2(max(s2(p), q^2 / 12) / (q^2 / 12))
           + 0.5 (D (p + 1) + n p) log2(n D)

where ``q = mdl_step`` (default 1/255, one grey level of an 8-bit image) is the precision to
which pixels are coded: a residual smaller than the quantization noise ``q^2 / 12`` costs
nothing more.  The chosen p minimizes L(p) over 0 <= p <= min(n - 1, D, max_dim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError

__all__ = [
    "Eigenspace",
    "as_image_matrix",
    "as_image_vector",
    "fit_eigenspace",
    "fix_signs",
    "mdl_description_length",
]

#: default retained-energy fraction when ``criterion="energy"`` and no ``energy`` is given
DEFAULT_ENERGY = 0.9
#: default pixel coding precision for the MDL criterion (one 8-bit grey level)
DEFAULT_MDL_STEP = 1.0 / 255.0


def as_image_matrix(X, n_pixels: int | None = None, name: str = "X") -> np.ndarray:
    """Validate a set of images and return it as a float64 (n, D) matrix.

    Accepts (n, D) image vectors or an (n, H, W) stack (flattened row-major).  Rejects
    non-numeric input, an empty set, NaN or infinite pixels, and (when ``n_pixels`` is given)
    a pixel count other than ``n_pixels``; all with :class:`HierlocError`.
    """
    try:
        A = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"{name}: expected a numeric array of images, got "
                           f"{type(X).__name__}") from None
    if A.ndim == 3:
        A = A.reshape(A.shape[0], -1)
    if A.ndim != 2:
        raise HierlocError(f"{name}: expected images as an (n, D) matrix or (n, H, W) stack, "
                           f"got an array of shape {A.shape}")
    if A.shape[0] == 0 or A.shape[1] == 0:
        raise HierlocError(f"{name}: expected at least one image with at least one pixel, "
                           f"got shape {A.shape}")
    if n_pixels is not None and A.shape[1] != int(n_pixels):
        raise HierlocError(f"{name}: expected images of {int(n_pixels)} pixels, got "
                           f"{A.shape[1]} (shape {A.shape})")
    if not np.all(np.isfinite(A)):
        bad = int(np.count_nonzero(~np.isfinite(A)))
        raise HierlocError(f"{name}: {bad} pixel(s) are NaN or infinite; images must be finite")
    return A


def as_image_vector(x, n_pixels: int | None = None, name: str = "x") -> np.ndarray:
    """Validate one image and return it as a float64 (D,) vector.

    Accepts a (D,) vector or an (H, W) panorama (flattened row-major).
    """
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"{name}: expected a numeric image, got {type(x).__name__}") from None
    if v.ndim == 2:
        v = v.reshape(-1)
    if v.ndim != 1 or v.size == 0:
        raise HierlocError(f"{name}: expected one image as a (D,) vector or (H, W) array, "
                           f"got shape {np.shape(x)}")
    if n_pixels is not None and v.size != int(n_pixels):
        raise HierlocError(f"{name}: expected an image of {int(n_pixels)} pixels, got "
                           f"{v.size} (shape {np.shape(x)})")
    if not np.all(np.isfinite(v)):
        raise HierlocError(f"{name}: {int(np.count_nonzero(~np.isfinite(v)))} pixel(s) are "
                           "NaN or infinite; images must be finite")
    return v


def fix_signs(basis: np.ndarray, coeffs: np.ndarray | None = None):
    """Flip columns of ``basis`` so each one's largest-magnitude component is positive.

    Rows of ``coeffs`` (if given) are flipped with their columns.  Returns (basis, coeffs).
    """
    if basis.shape[1] == 0:
        return basis, coeffs
    # the largest-magnitude entry is the column's maximum or its minimum; comparing the two
    # (ties: the one that comes first, as argmax(abs) would) avoids an |basis| copy, 1.5x
    # faster at 9216 x 61 (the online mapper's global eigenspace, every frame)
    cols = np.arange(basis.shape[1])
    imax, imin = np.argmax(basis, axis=0), np.argmin(basis, axis=0)
    vmax, vmin = basis[imax, cols], -basis[imin, cols]
    s = np.where(vmax > vmin, 1.0, np.where(vmax < vmin, -1.0,
                                            np.where(imax <= imin, 1.0, -1.0)))
    s[(vmax == 0) & (vmin == 0)] = 1.0
    basis = basis * s
    if coeffs is not None:
        coeffs = coeffs * s[:, None]
    return basis, coeffs


@dataclass(frozen=True, eq=False)
class Eigenspace:
    """An eigenspace: mean image, orthonormal eigenimages, eigenvalues, training coefficients.

    Attributes
    ----------
    mean : (D,) float64 mean image.
    basis : (D, p) float64 with orthonormal columns (the eigenimages), p may be 0.
    eigenvalues : (p,) float64, non-increasing, covariance eigenvalues (1/n normalization).
    coeffs : (p, n) float64 coefficients of the n training images, or None.

    Arrays are stored read-only.  Instances compare and hash by identity.
    """

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray
    coeffs: np.ndarray | None = None

    def __post_init__(self):
        mean = np.array(self.mean, dtype=np.float64)
        basis = np.array(self.basis, dtype=np.float64)
        if mean.ndim != 1 or mean.size == 0:
            raise HierlocError(f"Eigenspace: mean must be a non-empty (D,) vector, got shape "
                               f"{mean.shape}")
        D = mean.size
        if basis.ndim == 1 and basis.size == 0:
            basis = basis.reshape(D, 0)
        if basis.ndim != 2 or basis.shape[0] != D:
            raise HierlocError(f"Eigenspace: basis must be ({D}, p), got shape {basis.shape}")
        p = basis.shape[1]
        ev = np.array(self.eigenvalues, dtype=np.float64).reshape(-1)
        if ev.shape != (p,):
            raise HierlocError(f"Eigenspace: eigenvalues must have shape ({p},), got {ev.shape}")
        co = None
        if self.coeffs is not None:
            co = np.array(self.coeffs, dtype=np.float64)
            if co.ndim == 1 and p == 0:
                co = co.reshape(0, -1)
            if co.ndim != 2 or co.shape[0] != p:
                raise HierlocError(f"Eigenspace: coeffs must be ({p}, n), got shape {co.shape}")
        for arr in (mean, basis, ev, co):
            if arr is not None:
                if not np.all(np.isfinite(arr)):
                    raise HierlocError("Eigenspace: arrays must be finite (NaN/inf found)")
                arr.flags.writeable = False
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "eigenvalues", ev)
        object.__setattr__(self, "coeffs", co)

    # ----------------------------------------------------------------- properties
    @property
    def dim(self) -> int:
        """Number of eigenimages p."""
        return int(self.basis.shape[1])

    @property
    def n_pixels(self) -> int:
        """Pixels per image D."""
        return int(self.mean.size)

    @property
    def n_images(self) -> int | None:
        """Number of training images whose coefficients are stored (None if not stored)."""
        return None if self.coeffs is None else int(self.coeffs.shape[1])

    # ----------------------------------------------------------------- operations
    def _as_input(self, X, name="X"):
        arr = np.asarray(X)
        if arr.ndim == 1 or (arr.ndim == 2 and arr.shape[-1] != self.n_pixels
                             and arr.size == self.n_pixels):
            return as_image_vector(arr, self.n_pixels, name), True
        return as_image_matrix(arr, self.n_pixels, name), False

    def project(self, X) -> np.ndarray:
        """Coefficients ``basis^T (x - mean)``: (p,) for one image (D,) or (H, W); (p, m) for
        (m, D) or (m, H, W)."""
        A, single = self._as_input(X)
        if single:
            return self.basis.T @ (A - self.mean)
        return self.basis.T @ (A - self.mean).T

    def reconstruct(self, A) -> np.ndarray:
        """Images ``mean + basis @ a``: (D,) for coefficients (p,), (m, D) for (p, m)."""
        a = np.asarray(A, dtype=np.float64)
        p = self.dim
        if a.ndim == 1:
            if a.shape != (p,):
                raise HierlocError(f"reconstruct: expected ({p},) coefficients, got {a.shape}")
            return self.mean + self.basis @ a
        if a.ndim != 2 or a.shape[0] != p:
            raise HierlocError(f"reconstruct: expected ({p},) or ({p}, m) coefficients, got "
                               f"shape {a.shape}")
        return self.mean[None, :] + (self.basis @ a).T

    def residual(self, X) -> np.ndarray:
        """``x - reconstruct(project(x))``, (D,) or (m, D)."""
        A, single = self._as_input(X)
        c = A - self.mean
        if single:
            return c - self.basis @ (self.basis.T @ c)
        return c - (c @ self.basis) @ self.basis.T

    def errors(self, X):
        """Squared reconstruction error ``||x - mean - U U^T (x - mean)||^2`` per image:
        a float for one image, an (m,) array for m images."""
        r = self.residual(X)
        if r.ndim == 1:
            return float(r @ r)
        return np.einsum("ij,ij->i", r, r)

    def truncate(self, p: int) -> Eigenspace:
        """The eigenspace of the first ``p`` eigenimages (0 <= p <= dim)."""
        p = int(p)
        if not 0 <= p <= self.dim:
            raise HierlocError(f"truncate: p must be in [0, {self.dim}], got {p}")
        co = None if self.coeffs is None else self.coeffs[:p]
        return Eigenspace(self.mean, self.basis[:, :p], self.eigenvalues[:p], co)

    def __repr__(self) -> str:
        return (f"Eigenspace(D={self.n_pixels}, dim={self.dim}, n_images={self.n_images})")


def mdl_description_length(eigenvalues, n: int, D: int,
                           step: float = DEFAULT_MDL_STEP) -> np.ndarray:
    """Description length L(p) in bits for p = 0..len(eigenvalues) (module docstring).

    ``eigenvalues`` are all non-zero covariance eigenvalues (1/n normalization) of n images
    of D pixels, in non-increasing order.
    """
    lam = np.clip(np.asarray(eigenvalues, dtype=np.float64), 0.0, None)
    tail = np.concatenate([np.cumsum(lam[::-1])[::-1], [0.0]])  # sum_{j>p} lam_j, p=0..r
    s2 = n * tail / (n * D)
    floor = step * step / 12.0
    p = np.arange(lam.size + 1)
    data = 0.5 * n * D * np.log2(np.maximum(s2, floor) / floor)
    model = 0.5 * (D * (p + 1) + n * p) * np.log2(max(n * D, 2))
    return data + model


def complete_basis(U: np.ndarray, extra: int, rows=None) -> np.ndarray:
    """Append ``extra`` orthonormal columns orthogonal to ``U`` (deterministic): unit vectors
    tried in the order ``rows`` (default: rows of ``U`` with the least energy first), each
    orthogonalized twice against the columns so far and kept when it has not vanished."""
    if rows is None:
        rows = np.argsort(np.einsum("ij,ij->i", U, U), kind="stable")
    D = U.shape[0]
    Q = U
    added = 0
    for r in rows:
        if added >= extra:
            break
        e = np.zeros(D)
        e[r] = 1.0
        for _ in range(2):
            e = e - Q @ (Q.T @ e)
        nrm = np.linalg.norm(e)
        if nrm > 1e-6:
            Q = np.column_stack([Q, e / nrm])
            added += 1
    return Q


def fit_eigenspace(X, dim: int | None = None, energy: float | None = None,
                   criterion: str = "energy", max_dim: int | None = None,
                   mdl_step: float = DEFAULT_MDL_STEP) -> Eigenspace:
    """Batch eigenspace of the images ``X`` ((n, D) or (n, H, W)).

    Dimension: ``dim`` if given (0 = mean only; more than min(n - 1, D) raises
    HierlocError); otherwise by ``criterion``: ``"energy"`` keeps the fewest eigenimages
    whose eigenvalues hold at least ``energy`` (default 0.9) of the total variance;
    ``"mdl"`` minimizes the description length of the module docstring.  ``max_dim``
    caps the automatic choice.  Returned coefficients are those of the training images.
    """
    A = as_image_matrix(X)
    n, D = A.shape
    limit = min(n - 1, D)
    if dim is not None:
        if energy is not None:
            raise HierlocError("fit_eigenspace: give either dim or energy, not both")
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)):
            raise HierlocError(f"fit_eigenspace: dim must be an integer, got {dim!r}")
        dim = int(dim)
        if dim < 0 or dim > limit:
            raise HierlocError(f"fit_eigenspace: dim must be in [0, {limit}] for {n} images of "
                               f"{D} pixels, got {dim}")
    if criterion not in ("energy", "mdl"):
        raise HierlocError(f"fit_eigenspace: criterion must be 'energy' or 'mdl', got "
                           f"{criterion!r}")
    if energy is not None and not (0.0 < float(energy) <= 1.0):
        raise HierlocError(f"fit_eigenspace: energy must be in (0, 1], got {energy}")
    if max_dim is not None and int(max_dim) < 0:
        raise HierlocError(f"fit_eigenspace: max_dim must be >= 0, got {max_dim}")
    if not mdl_step > 0:
        raise HierlocError(f"fit_eigenspace: mdl_step must be > 0, got {mdl_step}")

    mean = A.mean(axis=0)
    C = A - mean
    if n <= D:
        G = C @ C.T
        w, V = np.linalg.eigh(G)
        w, V = w[::-1], V[:, ::-1]
    else:
        S = C.T @ C
        w, V = np.linalg.eigh(S)
        w, V = w[::-1], V[:, ::-1]
    w = np.clip(w, 0.0, None)
    tol = max(w[0] if w.size else 0.0, 0.0) * max(n, D) * np.finfo(np.float64).eps
    rank = int(min(np.count_nonzero(w > tol), limit))
    lam = w[:rank] / n

    if dim is None:
        cap = rank if max_dim is None else min(rank, int(max_dim))
        if criterion == "energy":
            frac = DEFAULT_ENERGY if energy is None else float(energy)
            total = lam.sum()
            if total <= 0:
                dim = 0
            else:
                cum = np.cumsum(lam) / total
                dim = int(np.searchsorted(cum, frac - 1e-12) + 1)
            dim = min(dim, cap)
        else:
            L = mdl_description_length(lam, n, D, mdl_step)
            dim = int(np.argmin(L[: cap + 1]))

    k = min(dim, rank)
    if n <= D:
        U = (C.T @ V[:, :k]) / np.sqrt(w[:k])
        # one re-orthonormalization pass keeps the columns orthonormal to machine precision
        if k:
            U, R = np.linalg.qr(U)
            U = U * np.sign(np.diag(R))
    else:
        U = V[:, :k].copy()
    if dim > k:
        U = complete_basis(U, dim - k)
    ev = np.concatenate([lam[:k], np.zeros(dim - k)])
    U, _ = fix_signs(U)
    coeffs = U.T @ C.T
    return Eigenspace(mean, U, ev, coeffs)
