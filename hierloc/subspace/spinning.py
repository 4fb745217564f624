"""Eigenspace of spinning images: rotation-invariant panoramic recognition (Jogan & Leonardis).

Implements Jogan et al., Section 3.1 (second paragraph: the "eigenspace of spinning-images",
which integrates all rotated versions of each panorama and matches an image against the
whole set of rotations at once), after Jogan & Leonardis, "Robust localization using an
omnidirectional appearance-based subspace model of environment", RAS 45(1), 2003.  The
construction follows METHOD_NOTES.md ("Eigenspace of spinning images").

All N circular column shifts of M panoramas (R rows, N columns) have a block-circulant
scatter matrix, diagonalized by the DFT along columns.  With Xf_j = fft(img_j, axis=1):

* for each column frequency k the R x R Hermitian matrix C_k = sum_j Xf_j[:, k] Xf_j[:, k]^H
  (the mean of all rotations only touches k = 0, where Xf_j[:, 0] is centred over j);
* an eigenvector v of C_k with eigenvalue mu gives the complex eigenimage
  u(r, n) = v(r) exp(2 pi i k n / N) / sqrt(N), and mu / (M N) is an eigenvalue of the
  covariance (1/n normalization) of the M N rotated images; frequencies k and N - k give a
  conjugate pair, i.e. two real (cos, sin) eigenimages of equal eigenvalue;
* when M < R the M x M Gram matrices F_k^H F_k (F_k = [Xf_1[:, k] .. Xf_M[:, k]]) are
  diagonalized instead (all frequencies as one batched eigen-decomposition).

The coefficient of an image q on u is c = v^H Qf[:, k] / sqrt(N).  Rotating an image by s
columns (``np.roll(img, s, axis=1)``) multiplies c by exp(-2 pi i k s / N): |c| is rotation
invariant (used to recognize the training image) and the phases give the rotation; the
eigenspace distances to one training image for all N rotations come from one inverse FFT.
Only frequencies 0..N/2 are stored (real input); a component at 0 < k < N/2 stands for two
real dimensions and is weighted 2 in all sums.
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError

__all__ = ["SpinningEigenspace"]


class SpinningEigenspace:
    """Eigenspace of all rotations of a set of panoramas (fit with :meth:`fit`).

    Attributes after fitting: ``shape`` (R, N), ``mean_rows`` (R,) (the mean of all
    rotations is constant along each row), ``freqs`` (c,) column frequency of each kept
    component, ``vectors`` (c, R) complex, ``eigenvalues`` (c,) covariance eigenvalues,
    ``multiplicity`` (c,) 1 or 2 real dimensions, ``dim`` (number of real eigenimages kept),
    ``spectrum`` (all covariance eigenvalues of the rotated set, with multiplicity,
    non-increasing), ``train_coeffs`` (M, c) complex coefficients of the training images
    at rotation 0.
    """

    def __init__(self):
        self.shape = None

    # ------------------------------------------------------------------ fitting
    CHUNK = 512     # images transformed at once by :meth:`fit` (bounded memory)

    @classmethod
    def fit(cls, images, dim: int | None = None) -> SpinningEigenspace:
        """Build from ``images`` (M, H, W); keep the ``dim`` real eigenimages of largest
        eigenvalue (None: all with non-zero eigenvalue).  A conjugate pair counts as two; if
        only one dimension is left for a pair, the next single-frequency component is taken
        instead, so ``dim`` may end one below the request.

        With M >= R the scatter matrices C_k are summed over chunks of :attr:`CHUNK` images
        and the coefficients are computed chunk by chunk, so the memory besides ``images``
        is O(CHUNK R W + K R^2) whatever M (the float64 spectra of 12,000 images of 48 x 192
        alone are 0.9 GB)."""
        X = images if isinstance(images, np.ndarray) else np.asarray(images, dtype=np.float64)
        if X.ndim != 3 or X.shape[0] == 0 or X.shape[1] == 0 or X.shape[2] < 2:
            raise HierlocError(f"SpinningEigenspace.fit: expected images (M, H, W) with M >= 1,"
                               f" W >= 2, got shape {X.shape}")
        M, R, N = X.shape
        D = R * N
        if dim is not None:
            if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 0:
                raise HierlocError(f"SpinningEigenspace.fit: dim must be a non-negative "
                                   f"integer or None, got {dim!r}")
            limit = min(M * N - 1, D)
            if dim > limit:
                raise HierlocError(f"SpinningEigenspace.fit: dim must be <= {limit} for {M} "
                                   f"images of {R}x{N}, got {dim}")
        chunks = [slice(a, min(a + cls.CHUNK, M)) for a in range(0, M, cls.CHUNK)]
        row_sum = np.zeros(R)                                 # sum_j Xf_j[:, 0] (real)
        for sl in chunks:
            part = np.asarray(X[sl], dtype=np.float64)
            if not np.all(np.isfinite(part)):
                raise HierlocError("SpinningEigenspace.fit: images contain NaN or infinite "
                                   "pixels")
            row_sum += part.sum(axis=(0, 2))
        self = cls()
        self.shape = (R, N)
        K = N // 2 + 1
        dc = row_sum / M                                      # mean of Xf[:, :, 0]
        self.mean_rows = dc / N                               # (R,)

        def spectra(sl):                                      # centred half-spectra (m, R, K)
            Xf = np.fft.rfft(np.asarray(X[sl], dtype=np.float64), axis=2)
            Xf[:, :, 0] -= dc
            return Xf

        if M < R:
            Xf = spectra(slice(0, M))
            F = np.ascontiguousarray(Xf.transpose(2, 1, 0))   # (K, R, M)
            G = np.matmul(np.conj(np.swapaxes(F, 1, 2)), F)   # (K, M, M)
            w, Q = np.linalg.eigh(G)
            wpos = np.clip(w, 0.0, None)
            with np.errstate(divide="ignore", invalid="ignore"):
                V = np.matmul(F, Q) / np.sqrt(np.where(wpos > 0, wpos, 1.0))[:, None, :]
        else:
            C = np.zeros((K, R, R), complex)
            for sl in chunks:
                F = np.ascontiguousarray(spectra(sl).transpose(2, 1, 0))   # (K, R, m)
                C += np.matmul(F, np.conj(np.swapaxes(F, 1, 2)))           # (K, R, R)
            w, V = np.linalg.eigh(C)
            wpos = np.clip(w, 0.0, None)
        # candidates over all frequencies
        L = wpos.shape[1]
        kk = np.repeat(np.arange(K), L)
        vv = np.tile(np.arange(L), K)
        mu = wpos.reshape(-1)
        mult = np.where((kk == 0) | ((N % 2 == 0) & (kk == N // 2)), 1, 2)
        tol = (mu.max() if mu.size else 0.0) * max(M * N, D) * np.finfo(float).eps
        good = mu > tol
        order = np.lexsort((kk, -mu))
        order = order[good[order]]
        self.spectrum = np.sort(np.repeat(mu[order], mult[order]))[::-1] / (M * N)
        chosen = []
        left = int(self.spectrum.size if dim is None else dim)
        for i in order:
            if left <= 0:
                break
            if mult[i] <= left:
                chosen.append(i)
                left -= int(mult[i])
        chosen = np.array(chosen, dtype=np.int64)
        self.freqs = kk[chosen]
        self.vectors = V[kk[chosen], :, vv[chosen]] if chosen.size else np.zeros((0, R), complex)
        self.eigenvalues = mu[chosen] / (M * N)
        self.multiplicity = mult[chosen].astype(np.int64)
        self.dim = int(self.multiplicity.sum())
        self.n_images = M
        self.train_coeffs = np.concatenate([self._coeffs_from_fft(spectra(sl))
                                            for sl in chunks])  # (M, c), centred already
        self._onehot = np.zeros((self.freqs.size, K))
        self._onehot[np.arange(self.freqs.size), self.freqs] = 1.0
        self._train_energy = (self.multiplicity * np.abs(self.train_coeffs) ** 2).sum(axis=1)
        return self

    def _coeffs_from_fft(self, Xf):
        """Coefficients (m, c) of centred half-spectra Xf (m, R, K)."""
        N = self.shape[1]
        sel = Xf[:, :, self.freqs]                             # (m, R, c)
        return np.einsum("cr,mrc->mc", np.conj(self.vectors), sel) / np.sqrt(N)

    # ------------------------------------------------------------------ queries
    def _check(self, query):
        if self.shape is None:
            raise HierlocError("SpinningEigenspace: not fitted; use SpinningEigenspace.fit")
        q = np.asarray(query, dtype=np.float64)
        if q.shape != self.shape:
            raise HierlocError(f"SpinningEigenspace: expected a query of shape {self.shape}, "
                               f"got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise HierlocError("SpinningEigenspace: query contains NaN or infinite pixels")
        return q

    def coefficients(self, query) -> np.ndarray:
        """Complex coefficients (c,) of one (H, W) image."""
        q = self._check(query)
        Qf = np.fft.rfft(q, axis=1)
        Qf[:, 0] -= self.mean_rows * self.shape[1]
        return self._coeffs_from_fft(Qf[None])[0]

    def distances(self, query) -> np.ndarray:
        """Squared eigenspace distances (M, N) between the query and every training image
        rotated by every shift s (``np.roll(train, s, axis=1)``)."""
        cq = self.coefficients(query)
        N = self.shape[1]
        Z = (cq[None, :] * np.conj(self.train_coeffs)) @ self._onehot      # (M, K)
        cross = np.fft.irfft(Z, n=N, axis=1) * N
        eq = float((self.multiplicity * np.abs(cq) ** 2).sum())
        return np.maximum(eq + self._train_energy[:, None] - 2.0 * cross, 0.0)

    def magnitude_distances(self, query) -> np.ndarray:
        """Rotation-invariant squared distances (M,) between coefficient magnitudes."""
        cq = self.coefficients(query)
        d = np.abs(self.train_coeffs) - np.abs(cq)[None, :]
        return (self.multiplicity * d * d).sum(axis=1)

    def match(self, query, method: str = "magnitude"):
        """Recognize the training image and the rotation of a query (H, W).

        ``method="magnitude"``: index by the rotation-invariant magnitudes, shift by the
        phases (the best of all N rotations of that image); ``"full"``: the minimum of the
        rotation-compensated distance over all images and shifts.  Returns
        ``(index, shift_columns, distance)`` with np.roll(train[index], shift, axis=1) ~
        query and distance the Euclidean eigenspace distance at that shift.
        """
        if method not in ("magnitude", "full"):
            raise HierlocError(f"match: method must be 'magnitude' or 'full', got {method!r}")
        Dm = self.distances(query)
        if method == "magnitude":
            j = int(np.argmin(self.magnitude_distances(query)))
            s = int(np.argmin(Dm[j]))
        else:
            j, s = (int(t) for t in np.unravel_index(np.argmin(Dm), Dm.shape))
        return j, s, float(np.sqrt(Dm[j, s]))

    def reconstruct(self, coeffs) -> np.ndarray:
        """Image (H, W) from complex coefficients (c,) (e.g. of a rotated training image)."""
        if self.shape is None:
            raise HierlocError("SpinningEigenspace: not fitted")
        c = np.asarray(coeffs)
        if c.shape != self.freqs.shape:
            raise HierlocError(f"reconstruct: expected {self.freqs.shape} coefficients, got "
                               f"{c.shape}")
        R, N = self.shape
        Qf = np.zeros((R, N // 2 + 1), dtype=complex)
        np.add.at(Qf.T, self.freqs, (self.vectors * c[:, None]) * np.sqrt(N))
        Qf[:, 0] = Qf[:, 0].real
        if N % 2 == 0:
            Qf[:, N // 2] = Qf[:, N // 2].real
        Qf[:, 0] += self.mean_rows * N
        return np.fft.irfft(Qf, n=N, axis=1)
