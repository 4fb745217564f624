"""Filtered eigenspaces: illumination-insensitive coefficients (Jogan et al. 2002).

Implements Jogan et al., Section 3.2 (illumination paragraph and Fig. 4): following Jogan,
Leonardis, Wildenauer & Bischof, "Mobile robot localization under varying illumination",
ICPR 2002, the eigenimages and the input image are convolved with linear filters; because
the eigenspace model is linear, F(x) = F(m) + sum_j a_j F(e_j) holds exactly, so the stored
model (mean, eigenimages, training coefficients) does not change: only the mean and the
eigenimages are filtered (once per eigenspace and filter bank, cached), and the coefficients
of a new image are solved by least squares over all filter channels (the filtered
eigenimages are not orthonormal), optionally robustly with :mod:`.robust`.  See
METHOD_NOTES.md ("Filtered eigenspaces for illumination").

Default bank: zero-DC derivative-of-Gaussian filters in x (azimuth, columns; wrapping around
the panorama) and y (rows; reflected at the top and bottom), sigma 1.5 pixels.  Their
responses ignore a constant offset and a slowly varying illumination factor g changes a
response approximately to g * response, which the least-squares fit over the many pixels
largely averages out.  The identity filter can be added (``include_identity=True``).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hierloc._util import HierlocError
from hierloc.subspace.eigenspace import Eigenspace, as_image_vector
from hierloc.subspace.robust import RobustParams, robust_coefficients

__all__ = ["FilterBank", "filter_images", "filtered_basis", "filtered_coefficients"]


@dataclass(frozen=True)
class FilterBank:
    """A bank of linear filters for panoramas.

    sigma : Gaussian scale in pixels of the derivative filters (default 1.5).
    derivatives : which derivative-of-Gaussian channels, a subset of ("x", "y")
        (default both).  "x" differentiates along columns (azimuth, circular), "y" along
        rows (reflect boundary); each is smoothed by the Gaussian in the other direction.
    include_identity : add the unfiltered image as a channel (default False).
    truncate : Gaussian support in sigmas (default 4).
    """

    sigma: float = 1.5
    derivatives: tuple = ("x", "y")
    include_identity: bool = False
    truncate: float = 4.0

    def __post_init__(self):
        if not (isinstance(self.sigma, (int, float)) and self.sigma > 0):
            raise HierlocError(f"FilterBank: sigma must be > 0, got {self.sigma!r}")
        ders = tuple(self.derivatives)
        if any(d not in ("x", "y") for d in ders) or len(set(ders)) != len(ders):
            raise HierlocError(f"FilterBank: derivatives must be distinct items of ('x', "
                               f"'y'), got {self.derivatives!r}")
        object.__setattr__(self, "derivatives", ders)
        if not ders and not self.include_identity:
            raise HierlocError("FilterBank: no channel (no derivative and no identity)")
        if not self.truncate > 0:
            raise HierlocError(f"FilterBank: truncate must be > 0, got {self.truncate}")

    @property
    def n_channels(self) -> int:
        return len(self.derivatives) + int(bool(self.include_identity))

    def apply(self, images) -> np.ndarray:
        """Filter images (..., H, W) -> (..., n_channels, H, W), float64."""
        a = np.asarray(images, dtype=np.float64)
        if a.ndim < 2 or a.shape[-1] < 2 or a.shape[-2] < 2:
            raise HierlocError(f"FilterBank.apply: expected images (..., H, W), got shape "
                               f"{a.shape}")
        out = []
        if self.include_identity:
            out.append(a)
        kw = {"truncate": self.truncate}
        for d in self.derivatives:
            if d == "x":
                f = gaussian_filter1d(a, self.sigma, axis=-1, order=1, mode="wrap", **kw)
                f = gaussian_filter1d(f, self.sigma, axis=-2, order=0, mode="reflect", **kw)
            else:
                f = gaussian_filter1d(a, self.sigma, axis=-2, order=1, mode="reflect", **kw)
                f = gaussian_filter1d(f, self.sigma, axis=-1, order=0, mode="wrap", **kw)
            out.append(f)
        return np.stack(out, axis=-3)


def filter_images(images, bank: FilterBank = FilterBank()) -> np.ndarray:
    """Shorthand for ``bank.apply(images)``."""
    return bank.apply(images)


# cache: Eigenspace -> {(bank, shape): (F(mean) (C*D,), F(basis) (C*D, p))}
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _model(model, shape):
    if isinstance(model, Eigenspace):
        if shape is None:
            raise HierlocError("filtered_coefficients: give the image shape (H, W): pass an "
                               "(H, W) image or shape=")
        return model.mean, model.basis, tuple(shape), model
    try:
        mean, basis, shp = model
    except (TypeError, ValueError):
        raise HierlocError("filtered_coefficients: model must be an Eigenspace or a tuple "
                           "(mean, basis, (H, W))") from None
    mean = np.asarray(mean, dtype=np.float64).reshape(-1)
    basis = np.asarray(basis, dtype=np.float64)
    shp = tuple(int(s) for s in shp)
    if len(shp) != 2 or shp[0] * shp[1] != mean.size:
        raise HierlocError(f"filtered_coefficients: shape {shp} does not match {mean.size} "
                           "pixels")
    if basis.ndim != 2 or basis.shape[0] != mean.size:
        raise HierlocError(f"filtered_coefficients: basis must be ({mean.size}, p), got "
                           f"{basis.shape}")
    return mean, basis, shp, None


def filtered_basis(model, bank: FilterBank = FilterBank(), shape=None):
    """Filtered mean (C*D,) and filtered eigenimages (C*D, p) of an eigenspace (cached per
    Eigenspace and bank)."""
    mean, basis, shp, es = _model(model, shape)
    if shp[0] * shp[1] != mean.size:
        raise HierlocError(f"filtered_basis: shape {shp} does not match {mean.size} pixels")
    key = (bank, shp)
    if es is not None:
        hit = _CACHE.get(es, {}).get(key)
        if hit is not None:
            return hit
    H, W = shp
    stack = np.concatenate([mean[None, :], basis.T], axis=0).reshape(-1, H, W)
    F = bank.apply(stack).reshape(stack.shape[0], -1)      # (p + 1, C*D)
    res = (F[0].copy(), np.ascontiguousarray(F[1:].T))
    res[0].flags.writeable = False
    res[1].flags.writeable = False
    if es is not None:
        _CACHE.setdefault(es, {})[key] = res
    return res


def filtered_coefficients(x, model, bank: FilterBank = FilterBank(), robust: bool = False,
                          rng=None, params: RobustParams | None = None, shape=None,
                          return_details: bool = False):
    """Coefficients (p,) of image ``x`` from the filtered image and filtered eigenimages.

    ``model``: an :class:`Eigenspace` (then ``x`` should be an (H, W) image, or give
    ``shape``) or a tuple ``(mean, basis, (H, W))``.  Least squares over all filter channels;
    ``robust=True`` uses the hypothesize-and-select solver of :mod:`.robust` on the stacked
    channels (``rng``, ``params``).  With ``return_details`` also returns a dict with the
    filtered-domain ``error`` (mean squared residual; over inliers when robust) and, when
    robust, the :class:`~hierloc.subspace.robust.RobustResult`.
    """
    if not isinstance(bank, FilterBank):
        raise HierlocError(f"filtered_coefficients: bank must be a FilterBank, got "
                           f"{type(bank).__name__}")
    xa = np.asarray(x)
    if shape is None and xa.ndim == 2:
        shape = xa.shape
    if shape is None and not isinstance(model, Eigenspace):
        shape = model[2] if isinstance(model, tuple) and len(model) == 3 else None
    Fm, FB = filtered_basis(model, bank, shape)
    mean = model.mean if isinstance(model, Eigenspace) else np.asarray(model[0])
    D = np.asarray(mean).size
    H, W = tuple(shape)
    v = as_image_vector(xa, D, "filtered_coefficients: x")
    Fx = bank.apply(v.reshape(H, W)).reshape(-1)
    p = FB.shape[1]
    details = {}
    if robust:
        rr = robust_coefficients(Fx, Fm, FB, rng, params)
        c = rr.coeffs
        details = {"error": rr.error, "robust": rr}
    else:
        y = Fx - Fm
        if p:
            c, *_ = np.linalg.lstsq(FB, y, rcond=None)
        else:
            c = np.zeros(0)
        r = y - FB @ c
        details = {"error": float(r @ r / r.size)}
    return (c, details) if return_details else c
