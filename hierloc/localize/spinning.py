"""``spinning``: localization in the eigenspace of spinning images (Jogan et al., Sect. 3.1).

The eigenspace of all rotations of the training panoramas
(:class:`~hierloc.subspace.spinning.SpinningEigenspace`; Jogan & Leonardis) is the same
subspace whatever the robot's heading: rotating an image by ``s`` columns multiplies its
coefficient at column frequency ``k`` by ``exp(-2 pi i k s / N)``.  So a query needs no
visual compass: its coefficients are matched against every training view at every rotation
at once (the distances for all ``N`` shifts of one training view are one inverse FFT of the
products of the coefficients), and the rotation of the best match, the phase of the
coefficients, gives the heading.

:class:`SpinningModel` is what a map stores (``HierarchicalMap.spinning``, built by
:func:`build_spinning` from the training images and their compass shifts ``t_j``):

* the eigenspace: ``mean_rows`` (R,) (the mean of all rotations is constant along a row),
  the kept components' column frequencies ``freqs`` (c,), row profiles ``vectors`` (c, R)
  complex, ``multiplicity`` (1 or 2 real eigenimages) and ``eigenvalues``;
* ``coeffs`` (n, c) complex: each training view's coefficients as the map aligns it,
  ``np.roll(image_j, round(t_j), axis=1)``, and ``fractions`` (n,) ``t_j - round(t_j)``: a
  match with view ``j`` at rotation ``s`` (the query ~ ``np.roll(view_j, s)``) means the
  query's compass shift is ``fractions[j] - s`` and its heading ``heading_from_shift`` of it;
* ``errors`` (n,): each training image's own plain reconstruction error (mean squared over
  the pixels), the level of a view explained like a training image.

:class:`SpinningQuery` localizes one view: the nearest training view at every rotation by
the plain eigenspace distance; when that match leaves a block of the image explained worse
than the training images are (an occluder, a passer-by), the nearest by a robust distance in
which every block's error is capped (:class:`SpinningQuery`), refined to a fraction of a
column by a parabola.  A view at distance zero from a training view turned by whole columns
is that view at that turn.  The aspect is the matched frame's (for a transitional frame, that
of the nearest non-transitional frame), the bottom-level position the layout position of
that frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError
from hierloc._validate import Checker
from hierloc.angles import wrap_shift
from hierloc.compass import refine_shifts
from hierloc.subspace.spinning import SpinningEigenspace

__all__ = ["SPINNING_DIM", "SpinningModel", "SpinningQuery", "build_spinning"]

SPINNING_DIM = 64
"""Real eigenimages of the spinning eigenspace a build keeps (default): the rotations of all
training views need more dimensions than the aligned views of the global eigenspace, and the
nearest-view search costs ``n x c`` per query whatever ``c`` is."""

_PREFIX = "spinning/"
_KEYS = ("mean_rows", "freqs", "vectors_re", "vectors_im", "multiplicity", "eigenvalues",
         "coeffs_re", "coeffs_im", "fractions", "errors")


@dataclass
class SpinningModel:
    """The eigenspace of spinning images of a map's training views (module docstring)."""

    shape: tuple[int, int]
    mean_rows: np.ndarray      # (R,)
    freqs: np.ndarray          # (c,) int
    vectors: np.ndarray        # (c, R) complex
    multiplicity: np.ndarray   # (c,) 1 or 2
    eigenvalues: np.ndarray    # (c,)
    coeffs: np.ndarray         # (n, c) complex, training views as the map aligns them
    fractions: np.ndarray      # (n,) t_j - round(t_j) of the compass shifts t_j
    errors: np.ndarray         # (n,) own plain reconstruction errors (mean squared)

    @property
    def dim(self) -> int:
        return int(self.multiplicity.sum())

    # ------------------------------------------------------------------ storage
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The real arrays a model file stores (keys ``spinning/...``)."""
        a = {"mean_rows": self.mean_rows, "freqs": self.freqs,
             "vectors_re": self.vectors.real, "vectors_im": self.vectors.imag,
             "multiplicity": self.multiplicity, "eigenvalues": self.eigenvalues,
             "coeffs_re": self.coeffs.real, "coeffs_im": self.coeffs.imag,
             "fractions": self.fractions, "errors": self.errors}
        return {_PREFIX + k: np.ascontiguousarray(v) for k, v in a.items()}

    @classmethod
    def from_arrays(cls, arrays: dict, shape, n_frames: int) -> SpinningModel | None:
        """The model of the ``spinning/...`` arrays of a model file; None when it has none;
        HierlocError when they do not fit ``shape`` (H, W) and ``n_frames``."""
        if not any(k.startswith(_PREFIX) for k in arrays):
            return None
        missing = [k for k in _KEYS if _PREFIX + k not in arrays]
        if missing:
            raise HierlocError(f"spinning eigenspace: arrays {', '.join(missing)} missing")
        g = {k: np.asarray(arrays[_PREFIX + k]) for k in _KEYS}
        R, N = (int(v) for v in shape)
        c = g["freqs"].shape[0]
        if (g["mean_rows"].shape != (R,) or g["freqs"].ndim != 1
                or g["vectors_re"].shape != (c, R) or g["vectors_im"].shape != (c, R)
                or g["multiplicity"].shape != (c,) or g["eigenvalues"].shape != (c,)
                or g["coeffs_re"].shape != (n_frames, c) or g["coeffs_im"].shape != (n_frames, c)
                or g["errors"].shape != (n_frames,) or g["fractions"].shape != (n_frames,)
                or (c and (g["freqs"].min() < 0 or g["freqs"].max() > N // 2))):
            raise HierlocError(f"spinning eigenspace arrays do not fit {n_frames} frames of "
                               f"{R}x{N}")
        return cls((R, N), g["mean_rows"].astype(np.float64), g["freqs"].astype(np.int64),
                   g["vectors_re"] + 1j * g["vectors_im"], g["multiplicity"].astype(np.int64),
                   g["eigenvalues"].astype(np.float64), g["coeffs_re"] + 1j * g["coeffs_im"],
                   g["fractions"].astype(np.float64), g["errors"].astype(np.float64))

    # ------------------------------------------------------------------ coefficients
    def coefficients(self, image) -> np.ndarray:
        """Plain complex coefficients (c,) of one (H, W) image: ``v^H Qf[:, k] / sqrt(N)``
        with ``Qf`` the row-wise DFT of the image less the mean."""
        q = np.asarray(image, dtype=np.float64)
        N = self.shape[1]
        Qf = np.fft.rfft(q, axis=-1)
        Qf[..., 0] -= self.mean_rows * N
        sel = Qf[..., self.freqs]                                    # (..., R, c)
        return np.einsum("cr,...rc->...c", np.conj(self.vectors), sel) / np.sqrt(N)

    def plain_errors(self, image, coeffs=None) -> np.ndarray:
        """Mean squared plain reconstruction error of (..., H, W) images (Parseval:
        ``|x - m|^2 - sum_i mult_i |c_i|^2``, over the pixels)."""
        q = np.asarray(image, dtype=np.float64)
        c = self.coefficients(q) if coeffs is None else coeffs
        y = q - self.mean_rows[:, None]
        e = (y * y).sum(axis=(-2, -1)) - (self.multiplicity * np.abs(c) ** 2).sum(axis=-1)
        return np.maximum(e, 0.0) / (self.shape[0] * self.shape[1])

    def real_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The mean image (D,), the orthonormal real eigenimages (D, d) (``sqrt 2`` times
        the real and the imaginary part of every conjugate pair's eigenimage
        ``v(r) exp(2 pi i k n / N) / sqrt(N)``; the real profile of a single one) and the
        (c, 2) complex weights that turn real coefficients ``a`` back into the complex
        coefficients: ``c_i = w_i0 a_i0 + w_i1 a_i1``."""
        R, N = self.shape
        n = np.arange(N)
        cols, weights = [], np.zeros((self.freqs.size, 2), complex)
        for i, (k, v, m) in enumerate(zip(self.freqs, self.vectors, self.multiplicity,
                                          strict=True)):
            u = v[:, None] * np.exp(2j * np.pi * k * n / N)[None, :] / np.sqrt(N)
            if m == 2:
                cols += [np.sqrt(2) * u.real, np.sqrt(2) * u.imag]
                weights[i] = (1 / np.sqrt(2), -1j / np.sqrt(2))
            else:
                ph = np.exp(1j * np.angle(v[int(np.argmax(np.abs(v)))]))
                cols.append((u / ph).real)
                weights[i] = (np.conj(ph), 0.0)
        mean = np.repeat(self.mean_rows[:, None], N, axis=1).reshape(-1)
        basis = (np.stack([c.reshape(-1) for c in cols], axis=1) if cols
                 else np.zeros((R * N, 0)))
        return mean, basis, weights

    # ------------------------------------------------------------------ matching
    @functools.cached_property
    def _onehot(self) -> np.ndarray:
        out = np.zeros((self.freqs.size, self.shape[1] // 2 + 1))
        out[np.arange(self.freqs.size), self.freqs] = 1.0
        return out

    @functools.cached_property
    def _train_energy(self) -> np.ndarray:
        return (self.multiplicity[None, :] * np.abs(self.coeffs) ** 2).sum(axis=1)

    def energy(self, coeffs) -> float:
        """Squared norm of the eigenspace part of coefficients (c,): ``sum mult |c|^2``."""
        return float((self.multiplicity * np.abs(coeffs) ** 2).sum())

    def distances(self, coeffs) -> np.ndarray:
        """Squared eigenspace distances (n, N) between coefficients ``coeffs`` (c,) and
        every training view rolled by every shift ``s`` (``np.roll(view, s, axis=1)``):
        ``|c|^2 + |c_j|^2 - 2 <c, c_j rolled by s>``, the cross terms of all ``s`` by one
        inverse FFT (irfft counts a bin ``0 < k < N/2`` twice, ``k`` and ``N - k``: the two
        real eigenimages of a pair; a single component's bin once)."""
        N = self.shape[1]
        cross = np.fft.irfft((self.coeffs.conj() * coeffs[None, :]) @ self._onehot, n=N,
                             axis=1) * N
        return np.maximum(self.energy(coeffs) + self._train_energy[:, None] - 2.0 * cross, 0.0)


def build_spinning(images, shifts, dim: int = SPINNING_DIM) -> SpinningModel:
    """The :class:`SpinningModel` of training ``images`` (n, H, W) as captured, with their
    compass ``shifts`` (n,) (columns; the view at the map heading is ``np.roll(image, shift,
    axis=1)``) and ``dim`` real eigenimages (capped at what the images span)."""
    X = images if isinstance(images, np.ndarray) else np.asarray(images, dtype=np.float64)
    if X.ndim != 3:
        raise HierlocError(f"build_spinning: expected images (n, H, W), got shape {X.shape}")
    n, R, N = X.shape
    t = np.asarray(shifts, dtype=np.float64).reshape(-1)
    if t.shape != (n,) or not np.all(np.isfinite(t)):
        raise HierlocError(f"build_spinning: expected {n} finite shifts, got shape {t.shape}")
    dim = int(min(int(dim), n * N - 1, R * N))
    sp = SpinningEigenspace.fit(X, dim=dim)
    # rolling by r columns multiplies the coefficient at frequency k by exp(-2 pi i k r / N)
    r = np.round(t)
    phase = np.exp(-2j * np.pi * np.outer(r, sp.freqs) / N)
    model = SpinningModel((R, N), np.asarray(sp.mean_rows, np.float64),
                          np.asarray(sp.freqs, np.int64), np.asarray(sp.vectors, complex),
                          np.asarray(sp.multiplicity, np.int64),
                          np.asarray(sp.eigenvalues, np.float64), sp.train_coeffs * phase,
                          t - r, np.zeros(n))
    step = SpinningEigenspace.CHUNK                 # in chunks: bounded memory on long runs
    model.errors = np.concatenate([
        model.plain_errors(np.asarray(X[a:a + step], np.float64), sp.train_coeffs[a:a + step])
        for a in range(0, n, step)])
    return model


@dataclass(frozen=True)
class SpinningParams:
    """Settings of :class:`SpinningQuery`.

    bands, sectors : the image is cut into ``bands`` bands of rows times ``sectors`` sectors of
        columns (default 2 x 8 blocks) for the robust distance.
    truncate : a block's mean squared residual counts at most ``truncate`` times the
        ``plain_match`` quantile of the training images' own errors (default 2.0).
    plain_match : the quantile of the training images' own plain errors that sets the block
        cap (default 0.99).
    robust : use the robust (block-truncated) distance for a view whose nearest training view
        by the plain distance leaves a block above the cap (default True; False: always the
        plain distance).

    The defaults were chosen on the tune world indoor-0 (90 test frames, occlusion as in
    ``hierloc evaluate occlusion``): 2 x 8 blocks capped at 2.0 found the aspect of 94% of
    the views at 30% occlusion; 3 x 8 blocks capped at 1.0 97% at a third of the speed;
    1 x 8 blocks 82%.
    """

    bands: int = 2
    sectors: int = 8
    truncate: float = 2.0
    plain_match: float = 0.99
    robust: bool = True

    def __post_init__(self):
        c = Checker("SpinningParams", self)
        c.integer("bands", 1)
        c.integer("sectors", 1)
        c.number("truncate", 0, lo_open=True)
        c.number("plain_match", 0, 1)
        c.boolean("robust")


class SpinningQuery:
    """Localize views in a map's :class:`SpinningModel` (module docstring).

    The plain distance of a view to a training view ``j`` rolled by ``s`` columns is the
    eigenspace distance of their coefficients, all ``j`` and ``s`` at once
    (:meth:`SpinningModel.distances`).  The robust distance cuts the image into blocks
    (``SpinningParams.bands`` x ``sectors``) and sums over the blocks ``g`` the block's squared
    residual capped at ``truncate`` times the training level per pixel,
    ``sum_g min(|z_g - P_g roll(y_j, s)|^2 / |g|, tau) |g|``: an occluded block costs at most
    ``tau`` whatever it shows, as an outlying pixel does in Jogan et al.'s robust
    recognition (Sect. 3.2).  Every term is exact and comes for all ``j, s`` from FFTs: with
    ``z_g`` the view less the mean on block ``g`` (zero elsewhere) and ``y_j`` the
    reconstruction of training view ``j`` less the mean (in the eigenspace), ``<z_g, roll(y_j,
    s)>`` is the eigenspace correlation of ``z_g``'s coefficients with ``y_j``'s (``roll(y_j,
    s)`` lies in the eigenspace), and ``|roll(y_j, s)|^2`` over the block a window sum of
    ``y_j``'s column energies in the block's rows.  The robust coefficients by random pixel
    subsets (:func:`~hierloc.subspace.robust_fast.robust_project`) do not serve here: an
    eigenspace of all rotations of all views is flexible enough to fit an occluder with its
    many coefficients, and the blocks keep the fit to the training views themselves.
    """

    def __init__(self, model: SpinningModel, params: SpinningParams | None = None):
        self.model = model
        self.params = SpinningParams() if params is None else params
        if not isinstance(self.params, SpinningParams):
            raise HierlocError(f"SpinningQuery: params must be SpinningParams, got "
                               f"{type(self.params).__name__}")
        p = self.params
        R, N = model.shape
        n = model.coeffs.shape[0]
        self.level = float(np.quantile(model.errors, p.plain_match)) if n else np.inf
        self.tau = p.truncate * self.level
        # blocks: row bands x column sectors
        rows = np.array_split(np.arange(R), min(p.bands, R))
        cols = np.array_split(np.arange(N), min(p.sectors, N))
        self._band = np.repeat(np.arange(len(rows)), len(cols))
        self._start = np.tile([int(c[0]) for c in cols], len(rows))
        self._len = np.tile([len(c) for c in cols], len(rows))
        G = len(rows) * len(cols)
        self._mask = np.zeros((G, R, N), bool)
        for g, (b, c) in enumerate((b, c) for b in rows for c in cols):
            self._mask[g][np.ix_(b, c)] = True
        self._size = self._mask.sum(axis=(1, 2)).astype(np.float64)
        # components by frequency, for summing the products of one bin
        order = np.argsort(model.freqs, kind="stable")
        self._order = order
        self._bins, self._first = np.unique(model.freqs[order], return_index=True)
        self._conj = np.ascontiguousarray(model.coeffs.conj()[:, order])
        self._vh = np.conj(model.vectors[order])
        self._freqs = model.freqs[order]
        # column energies of the training reconstructions (less the mean) per band, as
        # cumulative sums over two turns: E[j, b, m:m+L] sums to C[j, b, m+L] - C[j, b, m]
        mean, basis, self._weights = model.real_basis()
        a = self.real_coefficients(model.coeffs)
        E = np.zeros((n, len(rows), N))
        for i in range(0, n, 256):
            y = (a[i:i + 256] @ basis.T).reshape(-1, R, N)
            for b, r in enumerate(rows):
                E[i:i + 256, b] = np.einsum("jrn,jrn->jn", y[:, r], y[:, r])
        cum = np.concatenate([np.zeros((n, len(rows), 1)),
                              np.cumsum(np.concatenate([E, E], axis=2), axis=2)], axis=2)
        # |roll(y_j, s)|^2 over block g: the window of its sector, shifted back by s
        start = (self._start[:, None] - np.arange(N)[None, :]) % N                 # (G, N)
        self._energy = np.empty((G, n, N))
        for g in range(G):
            c = cum[:, self._band[g]]
            self._energy[g] = c[:, start[g] + self._len[g]] - c[:, start[g]]
        self._mean_image = mean.reshape(R, N)
        self._basis, self._a = basis, a

    def real_coefficients(self, coeffs) -> np.ndarray:
        """Real coefficients (..., d) on :meth:`SpinningModel.real_basis` of complex ones
        (..., c)."""
        c = np.asarray(coeffs)
        w = self._weights
        parts = []
        for i, m in enumerate(self.model.multiplicity):
            if m == 2:
                parts += [np.sqrt(2) * c[..., i].real, -np.sqrt(2) * c[..., i].imag]
            else:
                parts.append((c[..., i] / w[i, 0]).real)
        return np.stack(parts, axis=-1) if parts else np.zeros(c.shape[:-1] + (0,))

    def block_distances(self, image) -> np.ndarray:
        """Mean squared residuals (G, n, N) of every block of the view against every training
        view rolled by every shift (class docstring)."""
        m = self.model
        R, N = m.shape
        z = np.asarray(image, dtype=np.float64) - self._mean_image
        Zb = z[None] * self._mask                                        # (G, R, N)
        Qf = np.fft.rfft(Zb, axis=2)[:, :, self._freqs]                  # (G, R, c)
        cz = np.einsum("cr,grc->gc", self._vh, Qf) / np.sqrt(N)           # (G, c)
        prod = cz[:, None, :] * self._conj[None]                          # (G, n, c)
        Z = np.zeros(prod.shape[:2] + (N // 2 + 1,), complex)
        Z[:, :, self._bins] = np.add.reduceat(prod, self._first, axis=2)
        d = np.fft.irfft(Z, n=N, axis=2)                                  # (G, n, N)
        d *= -2.0 * N                                      # -2 <z_g, roll(y_j, s)>
        d += self._energy
        d += np.einsum("grn,grn->g", Zb, Zb)[:, None, None]
        np.maximum(d, 0.0, out=d)
        d /= self._size[:, None, None]
        return d

    def match_blocks(self, image, j: int, s: int) -> np.ndarray:
        """Mean squared residuals (G,) of every block of the view against training view ``j``
        rolled by ``s`` columns (its reconstruction in the eigenspace)."""
        R, N = self.model.shape
        y = np.roll((self._a[j] @ self._basis.T).reshape(R, N), s, axis=1)
        r = np.asarray(image, dtype=np.float64) - self._mean_image - y
        return np.einsum("grn,rn->g", self._mask, r * r) / self._size

    def localize(self, image) -> tuple[int, float, np.ndarray, bool]:
        """(training row of the nearest view, the view's compass shift (columns; heading
        ``heading_from_shift(shift, W)``), distances (n,) of every training view at its best
        rotation, whether the plain distance decided) of one view (H, W)."""
        m = self.model
        N = m.shape[1]
        c = m.coefficients(image)
        Dm = m.distances(c)
        j, s = (int(t) for t in np.unravel_index(int(np.argmin(Dm)), Dm.shape))
        plain = True
        if Dm[j, s] <= 1e-9 * max(m.energy(c), 1e-300):
            # a training view turned by whole columns: that view at that turn
            return j, float(wrap_shift(m.fractions[j] - s, N)), Dm.min(axis=1), True
        if self.params.robust and self.match_blocks(image, j, s).max() > self.tau:
            B = np.minimum(self.block_distances(image), self.tau)
            Dm = np.einsum("g,gjs->js", self._size, B)
            j, s = (int(t) for t in np.unravel_index(int(np.argmin(Dm)), Dm.shape))
            plain = False
        off = float(refine_shifts(Dm[j], s)[0])
        return j, float(wrap_shift(m.fractions[j] - (s + off), N)), Dm.min(axis=1), plain
