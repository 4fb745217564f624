"""Localizing under another lighting: filtered eigenimages and a robust fit of the light
(Jogan et al., Sect. 3.2, Fig. 4).

Jogan et al. convolve the eigenimages and the input image with a bank of linear filters
``F``: the eigenspace model is linear, so ``F(x) = F(m) + sum_i a_i F(e_i)`` holds for an image
``x = m + sum_i a_i e_i``, the model itself stays unfiltered, and the coefficients are
estimated robustly on the filtered images (:mod:`hierloc.subspace.filtered`).  A change of the
light's strength multiplies the image, and a light from one side multiplies it by a smooth
function of the direction of view; this module models that factor by the low harmonics of
the panorama's azimuth ``phi`` (column ``2 pi j / W``),
``g(phi) = s_0 + sum_h (s_h cos(h phi) + s'_h sin(h phi))``, and fits

    F(x) ~= sum_h w_h . (F(m) b_h0 + sum_i F(e_i) b_hi)      (w_h: 1, cos(h phi), sin(h phi))

with the ``IlluminationParams.dim`` leading eigenimages ``e_i`` of the map's global eigenspace
by the robust hypothesize-and-select projection (:func:`~hierloc.subspace.robust_fast.
robust_project`) on the filtered pixels: the coefficients of ``w_h . F(m)`` are the light's
``s_h`` (up to the small ``x F(w_h)`` term of a filter applied to a slowly varying product).
The view's rotation comes first: the plain residual of this fit at every rotation, by FFT
along the columns (a filter commutes with turning the panorama), and the robust fit at its
deepest minima, the one of least inlier error winning; the visual compass, whose scores the
changed light misleads, is not used.  The view is then divided by ``g`` column by column
(:meth:`IlluminationCorrector.correct`) and localized by the chosen method as a view under
the map's lighting.

``hierloc build --illumination filtered`` records the filter bank in the model
(``info["illumination"]``, :func:`record_illumination`); ``hierloc localize`` then corrects
every view (``--illumination none`` turns it off).  A view whose fitted ``g`` stays within
``IlluminationParams.min_change`` of 1 everywhere is left as it is.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hierloc._util import HierlocError
from hierloc._validate import Checker
from hierloc.subspace.filtered import FilterBank
from hierloc.subspace.robust import EigenspaceStack
from hierloc.subspace.robust_fast import ProjectionParams, robust_project

__all__ = ["DEFAULT_BANK", "ILLUMINATIONS", "IlluminationParams", "IlluminationCorrector",
           "record_illumination", "illumination_of", "corrector_for"]

#: the lighting modes of ``hierloc build --illumination`` (and ``localize --illumination``)
ILLUMINATIONS = ("none", "filtered")

DEFAULT_BANK = FilterBank(include_identity=True)
"""The bank ``build --illumination filtered`` records: the derivative-of-Gaussian filters in x
and y (sigma 1.5) and the image itself.  The derivatives alone cannot carry the light's
strength: the leading global eigenimages leave about half of a derivative image's energy
unexplained, which shrinks the fitted strength (by 30% on a clean view of the tune world
indoor-0); the image channel fixes it, the derivative channels ignore an additive change."""


@dataclass(frozen=True)
class IlluminationParams:
    """Settings of :class:`IlluminationCorrector`.

    dim : leading eigenimages of the global eigenspace in the fit (default 24; fewer if the
        map keeps fewer): the light needs the view's coarse content, not its detail.
    harmonics : azimuth harmonics of the light's factor ``g`` (default 1: a constant and one
        cosine and sine, a light from one side; 0: the strength alone).
    min_change : ``g`` within this of 1 at every column leaves the view as it is (default
        0.2): on views under the map's own light the fit is off by about 0.1 at its worst
        column (median over the test views of the tune world indoor-0), and dividing by such
        a factor costs a clean view more than it gains.
    min_gain : ``g`` is clipped below at this (default 0.2), so that a bad fit cannot blow up
        a column.
    pixel_step : the robust fit uses every ``pixel_step``-th row and column of the filtered
        view (default 2): the light varies slowly, and a quarter of the pixels fit it four
        times faster.
    candidates : rotations (the deepest minima of the plain fit's residual) fitted robustly
        (default 3).
    """

    dim: int = 24
    harmonics: int = 1
    min_change: float = 0.2
    min_gain: float = 0.2
    pixel_step: int = 2
    candidates: int = 3

    def __post_init__(self):
        c = Checker("IlluminationParams", self)
        c.integer("dim", 1)
        c.integer("harmonics", 0)
        c.number("min_change", 0)
        c.number("min_gain", 0, 1, lo_open=True)
        c.integer("pixel_step", 1)
        c.integer("candidates", 1)


def _bank_dict(bank: FilterBank) -> dict:
    d = asdict(bank)
    d["derivatives"] = list(d["derivatives"])
    return d


def record_illumination(hmap, mode: str, bank: FilterBank | None = None) -> None:
    """Record the lighting mode ``mode`` (:data:`ILLUMINATIONS`) and, for ``filtered``, the
    filter bank (default :data:`DEFAULT_BANK`) in ``hmap.info["illumination"]``."""
    if mode not in ILLUMINATIONS:
        raise HierlocError(f"illumination must be one of {', '.join(ILLUMINATIONS)}, got "
                           f"{mode!r}")
    info = {"mode": mode}
    if mode == "filtered":
        info["bank"] = _bank_dict(DEFAULT_BANK if bank is None else bank)
    hmap.info["illumination"] = info


def illumination_of(hmap) -> tuple[str, FilterBank | None]:
    """The lighting mode a map records and its filter bank (``("none", None)`` for a map
    that records none)."""
    info = hmap.info.get("illumination") if isinstance(hmap.info, dict) else None
    if not isinstance(info, dict) or info.get("mode", "none") == "none":
        return "none", None
    if info.get("mode") != "filtered":
        raise HierlocError(f"the map records an unknown illumination mode {info.get('mode')!r}")
    b = dict(info.get("bank") or {})
    if "derivatives" in b:
        b["derivatives"] = tuple(b["derivatives"])
    try:
        return "filtered", FilterBank(**b)
    except TypeError as exc:
        raise HierlocError(f"the map's filter bank is malformed ({exc})") from None


class IlluminationCorrector:
    """The light of a view from its filtered image, and the view under the map's lighting
    (module docstring).  ``mean`` (D,) and ``basis`` (D, p): the map's global eigenspace of
    aligned views; ``shape`` (H, W)."""

    def __init__(self, mean, basis, shape, bank: FilterBank | None = None,
                 params: IlluminationParams | None = None,
                 projection: ProjectionParams | None = None):
        self.bank = DEFAULT_BANK if bank is None else bank
        self.params = IlluminationParams() if params is None else params
        if not isinstance(self.bank, FilterBank) or not isinstance(self.params,
                                                                    IlluminationParams):
            raise HierlocError("IlluminationCorrector: bank must be a FilterBank and params "
                               "IlluminationParams")
        self.projection = ProjectionParams() if projection is None else projection
        R, N = (int(v) for v in shape)
        self.shape = (R, N)
        mean = np.asarray(mean, np.float64).reshape(-1)
        basis = np.asarray(basis, np.float64)
        d = int(min(self.params.dim, basis.shape[1]))
        stack = np.concatenate([mean[None], basis[:, :d].T], axis=0).reshape(-1, R, N)
        F = self.bank.apply(stack)                                   # (d + 1, C, R, N)
        phi = 2 * np.pi * np.arange(N) / N
        waves = [np.ones(N)]
        for h in range(1, self.params.harmonics + 1):
            waves += [np.cos(h * phi), np.sin(h * phi)]
        self.waves = np.stack(waves)                                 # (Hw, N)
        design = (self.waves[:, None, None, None, :] * F[None]).reshape(
            len(waves) * (d + 1), -1).T                              # (C*D, Hw (d + 1))
        q, _ = np.linalg.qr(design)
        self._d = d
        C = self.bank.n_channels
        # the filtered eigenimages' row spectra: the plain fit at every rotation by FFT
        self._qf = np.conj(np.fft.rfft(q.T.reshape(-1, C, R, N), axis=-1))
        # the robust fit on every pixel_step-th row and column
        st = self.params.pixel_step
        self._sub = np.zeros((C, R, N), bool)
        self._sub[:, ::st, ::st] = True
        qs, self._r = np.linalg.qr(design[self._sub.reshape(-1)])
        self.stack = EigenspaceStack(np.zeros((1, qs.shape[0])), qs[None],
                                     np.array([qs.shape[1]]))

    def rotation_scores(self, fx) -> np.ndarray:
        """Residual energy (W,) of the plain fit of the filtered view ``fx`` (C, H, W) rolled
        by every shift ``s`` (``np.roll(fx, s, axis=-1)``)."""
        N = self.shape[1]
        X = np.fft.rfft(fx, axis=-1)                                   # (C, R, K)
        corr = np.fft.irfft(np.einsum("qcrk,crk->qk", self._qf, X), n=N, axis=-1)   # (q, N)
        proj = corr[:, (-np.arange(N)) % N]                            # (q, s)
        return float(np.sum(fx * fx)) - np.sum(proj * proj, axis=0)

    def fit(self, image, rng) -> tuple[np.ndarray, int]:
        """The light's factor ``g`` (W,) per column of a view (H, W) and the rotation (columns,
        ``np.roll(view, s, axis=1)``) that aligns it: the ``IlluminationParams.candidates``
        deepest minima of :meth:`rotation_scores`, each robustly fitted on the subsampled
        pixels; the one of least inlier error wins."""
        from hierloc.localize.align import deepest_minima

        img = np.asarray(image, dtype=np.float64)
        if img.shape != self.shape:
            raise HierlocError(f"IlluminationCorrector: expected a view of shape {self.shape}, "
                               f"got {img.shape}")
        fx = self.bank.apply(img)                                      # (C, R, N)
        sc = self.rotation_scores(fx)
        cand = ([int(c) for c in deepest_minima(sc, self.params.candidates)]
                or [int(np.argmin(sc))])
        best = None
        for s in cand:
            res = robust_project(np.roll(fx, s, axis=-1)[self._sub], self.stack, rng,
                                 self.projection)
            e = float(res.inlier_errors[0])
            if best is None or e < best[0]:
                best = (e, s, res.coeffs[0])
        _, s, a = best
        beta = np.linalg.solve(self._r, a[: self._r.shape[0]]).reshape(len(self.waves),
                                                                        self._d + 1)
        g_aligned = self.waves.T @ beta[:, 0]
        return np.roll(g_aligned, -s), s

    def gain(self, image, rng) -> np.ndarray:
        """The light's factor ``g`` (W,) per column of a view (H, W) (:meth:`fit`)."""
        return self.fit(image, rng)[0]

    def correct(self, image, rng) -> np.ndarray:
        """The view divided by its light's factor, column by column (float32), or the view
        itself when the factor is within ``min_change`` of 1 everywhere."""
        g = self.gain(image, rng)
        if np.max(np.abs(g - 1.0)) <= self.params.min_change:
            return np.asarray(image, dtype=np.float32)
        g = np.maximum(g, self.params.min_gain)
        return (np.asarray(image, dtype=np.float64) / g[None, :]).astype(np.float32)


def corrector_for(hmap, mode: str | None = None,
                  params: IlluminationParams | None = None) -> IlluminationCorrector | None:
    """The corrector of a map's recorded lighting mode (``mode`` None or ``"model"``, the
    command line's name for it), or of ``mode`` (``none``: None; ``filtered``: the map's
    filter bank, or the default one); None when the mode is ``none``."""
    rec, bank = illumination_of(hmap)
    mode = rec if mode in (None, "model") else mode
    if mode not in ILLUMINATIONS:
        raise HierlocError(f"illumination must be one of {', '.join(ILLUMINATIONS)}, got "
                           f"{mode!r}")
    if mode == "none":
        return None
    return IlluminationCorrector(hmap.global_mean, hmap.global_basis, hmap.image_shape, bank,
                                 params)
