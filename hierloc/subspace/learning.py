"""Robust learning from occluded training images (Jogan et al., Sect. 3.1).

Jogan et al., Sect. 3.1: "Since the EM algorithm can run on subsets of image pixels, our
system implements it in order to obtain a consistent subspace representation in the presence
of outlying pixels in the training images.  By treating the outlying points as missing
pixels, we arrive at a robust PCA representation."  :func:`robust_fill` finds the outlying
pixels of a sequence of aligned training panoramas (passers-by), learns the local eigenspace
of the frames around them by EM-PCA with those pixels missing
(:func:`hierloc.subspace.empca.em_pca`) and replaces them by their reconstruction in it;
``hierloc build --learning robust`` then learns every eigenspace from the filled images.

Which pixels are outlying
-------------------------
A pixel is outlying when the frames before and after do not show it and it belongs to a
coherent blob of such pixels:

1. Reference: the per-pixel median ``r_i`` of the frames ``i - K .. i + K`` (every
   ``stride``-th, ``i`` itself left out, the window cut at the ends of the run; ``K =
   neighbours``, default 10).  A passer-by stays in view for a few frames, so it is in fewer
   than half of them; what is fixed in the world is in all of them.
2. Coherence: ``S_i = |box(y_i - r_i)|``, the mean *signed* difference over a ``box x box``
   square (default 7 pixels, wrapping in azimuth), standardized per ``block`` frames (64) by
   its median ``m`` and ``s = 1.4826 MAD``: ``z = (S - m) / s``.  Texture that moves between
   frames (a bookshelf, foliage seen from a few centimetres further on) leaves differences of
   both signs that the mean cancels; an occluder replaces a region by something of another
   brightness, a difference of one sign.
3. Blobs: pixels with ``z > seed_z`` (default 16) seed a blob, which grows over the
   4-connected pixels with ``z > grow_z`` (default 6) around it (hysteresis); of the blob
   only the pixels whose own ``|y_i - r_i|`` is above ``pixel_z`` (default 2) robust
   standard deviations of all of them are kept (the box spreads a blob's score over its
   border).

The variants (the box mean of absolute differences, a global robust eigenspace judged pixel
by pixel as :func:`hierloc.subspace.empca.robust_em_pca` does) are measured against the
simulator's truth by ``evaluation/framework.py --sections detection``; the figures are in
the CHANGELOG.

The fill
--------
Chunk by chunk (``chunk`` frames, with ``context`` frames each side), EM-PCA with missing data
(Roweis 1998; Jogan et al., Sect. 3.1) of dimension ``dim`` (default 8) on the frames with
their outlying pixels missing, started from the PCA of the frames with those pixels replaced
by the reference, ``n_iter`` EM steps (default 3); every outlying pixel of the chunk's frames
becomes its reconstruction ``m + U x_i`` (``x_i`` from the frame's observed pixels).  Memory:
the masks of all frames as packed bits (``n D / 8`` bytes), the images once as bytes for the
medians, and the float64 arrays of one chunk with its context; the images are filled in place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hierloc._util import HierlocError, params_dict
from hierloc.subspace.eigenspace import fit_eigenspace
from hierloc.subspace.empca import em_pca

__all__ = ["LEARNING_MODES", "FillResult", "LearningParams", "outlier_mask", "robust_fill"]

LEARNING_MODES = ("plain", "robust")
_MODE = ("nearest", "nearest", "wrap")      # (frame, elevation, azimuth) edges of the filters


def _int_at_least(v, lo: int, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise HierlocError(f"LearningParams: {what} must be an integer >= {lo}, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class LearningParams:
    """How the training images are learned (module docstring).

    mode : ``plain`` (the images as they are; default) or ``robust`` (outlying pixels found
        and replaced by their reconstruction before the build).
    neighbours, stride : the reference is the median of the frames up to ``neighbours`` (10)
        before and after, every ``stride``-th (1).
    box : side of the square the differences are averaged over, odd (default 7 pixels).
    signed : average the signed differences (default True) or their absolute values.
    seed_z, grow_z, pixel_z : standardized thresholds of a blob's seed, of its growth and of
        its pixels (16, 6, 2; ``pixel_z`` None keeps the whole grown blob).
    block : frames standardized together (64).
    dim, chunk, context, n_iter : the fill's EM-PCA: dimension (8), frames filled together
        (32), frames each side learned with them (16), EM steps (3).
    """

    mode: str = "plain"
    neighbours: int = 10
    stride: int = 1
    box: int = 7
    signed: bool = True
    seed_z: float = 16.0
    grow_z: float = 6.0
    pixel_z: float | None = 2.0
    block: int = 64
    dim: int = 8
    chunk: int = 32
    context: int = 16
    n_iter: int = 3

    def __post_init__(self):
        if self.mode not in LEARNING_MODES:
            raise HierlocError(f"LearningParams: mode must be one of "
                               f"{', '.join(LEARNING_MODES)}, got {self.mode!r}")
        _int_at_least(self.neighbours, 1, "neighbours")
        _int_at_least(self.stride, 1, "stride")
        b = _int_at_least(self.box, 1, "box")
        if b % 2 == 0:
            raise HierlocError(f"LearningParams: box must be odd, got {b}")
        if not isinstance(self.signed, bool):
            raise HierlocError(f"LearningParams: signed must be True or False, got "
                               f"{self.signed!r}")
        for name in ("seed_z", "grow_z", "pixel_z"):
            v = getattr(self, name)
            if name == "pixel_z" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise HierlocError(f"LearningParams: {name} must be a number, got {v!r}")
        if not self.seed_z >= self.grow_z:
            raise HierlocError(f"LearningParams: seed_z ({self.seed_z}) must be at least "
                               f"grow_z ({self.grow_z})")
        _int_at_least(self.block, 1, "block")
        _int_at_least(self.dim, 1, "dim")
        _int_at_least(self.chunk, 1, "chunk")
        _int_at_least(self.context, 0, "context")
        _int_at_least(self.n_iter, 1, "n_iter")

    def to_dict(self) -> dict:
        return params_dict(self)


@dataclass
class FillResult:
    """Output of :func:`robust_fill`.

    images : (n, H, W) float32, the input with its outlying pixels replaced (the input array
        itself when it was float32 and ``copy=False``).
    replaced : (n,) fraction of every frame's pixels replaced.
    mask : (n, H, W) bool, True = replaced (only with ``return_mask``), else None.
    """

    images: np.ndarray
    replaced: np.ndarray
    mask: np.ndarray | None = None

    @property
    def share(self) -> float:
        """Fraction of all pixels replaced."""
        return float(np.mean(self.replaced)) if self.replaced.size else 0.0


def _quantized(images: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The images as uint8 over their range [lo, hi] (the reference needs no finer grey
    levels, and a median of bytes is twice as fast), with lo and the step."""
    lo, hi = float(np.min(images)), float(np.max(images))
    step = (hi - lo) / 255.0 if hi > lo else 1.0
    q = np.empty(images.shape, np.uint8)
    for a in range(0, images.shape[0], 256):
        q[a:a + 256] = np.rint((np.asarray(images[a:a + 256], np.float32) - lo) / step)
    return q, lo, step


def _neighbours(i: int, n: int, K: int, stride: int) -> np.ndarray:
    """Frames ``i + o`` for ``o`` in ``-K..K`` (step ``stride``, 0 left out) inside
    ``0..n-1``: the window is cut at the ends of the run rather than moved inwards, whose
    frames would be further away (the drift of the view over them biases the median)."""
    j = i + np.r_[-K:0:stride, stride:K + 1:stride]
    j = j[(j >= 0) & (j < n)]
    return j if j.size else np.array([i])


def _reference(q: np.ndarray, lo: float, step: float, a: int, b: int, K: int,
               stride: int) -> np.ndarray:
    """Upper median of every frame ``a..b-1``'s neighbours (:func:`_neighbours`) in the
    quantized images ``q``, float32 (b - a, H, W) in the images' units."""
    n = q.shape[0]
    flat = q.reshape(n, -1)
    out = np.empty((b - a, flat.shape[1]), np.uint8)
    for i in range(a, b):
        j = _neighbours(i, n, K, stride)
        h = j.size // 2
        out[i - a] = np.partition(flat[j], h, axis=0)[h]
    return (lo + step * out.astype(np.float32)).reshape((b - a,) + q.shape[1:])


def _hysteresis(z: np.ndarray, hi: float, lo: float) -> np.ndarray:
    """Pixels of (m, H, W) with ``z > lo`` 4-connected (in each image, wrapping in azimuth)
    to a pixel with ``z > hi``."""
    seeds = z > hi
    if not seeds.any():
        return seeds
    pad = min(z.shape[2], 16)
    zp = np.concatenate([z[:, :, -pad:], z, z[:, :, :pad]], axis=2)
    st = np.zeros((3, 3, 3), bool)
    st[1] = ndimage.generate_binary_structure(2, 1)
    grown = ndimage.binary_propagation(zp > hi, structure=st, mask=zp > lo)
    # a blob that crosses the seam grows in the padded columns: folded back
    return grown[:, :, pad:-pad] | _wrap_or(grown, pad)


def _wrap_or(grown: np.ndarray, pad: int) -> np.ndarray:
    """The padded columns folded back onto the image (the growth across the seam)."""
    w = grown.shape[2] - 2 * pad
    out = np.zeros(grown.shape[:2] + (w,), bool)
    out[:, :, w - pad:] |= grown[:, :, :pad]
    out[:, :, :pad] |= grown[:, :, w + pad:]
    return out


def outlier_mask(images, a: int, b: int, params: LearningParams,
                 reference: np.ndarray | None = None) -> np.ndarray:
    """The outlying pixels of frames ``a..b-1`` of the aligned sequence ``images`` (n, H, W)
    (module docstring, steps 1-3, the frames ``a..b-1`` standardized together): (b - a, H, W)
    bool.  ``reference``: their reference images, when already computed."""
    if reference is None:
        q, lo, step = _quantized(images)
        reference = _reference(q, lo, step, a, b, params.neighbours, params.stride)
    r = np.asarray(images[a:b], np.float32) - reference
    k = params.box
    if params.signed:
        S = np.abs(ndimage.uniform_filter(r, size=(1, k, k), mode=_MODE) if k > 1 else r)
    else:
        r = np.abs(r)
        S = ndimage.uniform_filter(r, size=(1, k, k), mode=_MODE) if k > 1 else r
    m = float(np.median(S))
    s = 1.4826 * float(np.median(np.abs(S - m)))
    if not s > 0:
        return np.zeros(S.shape, bool)
    M = _hysteresis((S - m) / s, params.seed_z, params.grow_z)
    if params.pixel_z is not None:
        ar = np.abs(r)
        mp = float(np.median(ar))
        sp = 1.4826 * float(np.median(np.abs(ar - mp)))
        M &= ar > mp + params.pixel_z * sp
    return M


def robust_fill(images, params: LearningParams | None = None, copy: bool = True,
                return_mask: bool = False) -> FillResult:
    """Find the outlying pixels of the aligned sequence ``images`` (n, H, W) and replace them
    by their EM-PCA reconstruction (module docstring).  ``copy=False`` fills a float32 input
    in place.  Deterministic: the EM starts from a PCA, not a random basis."""
    params = LearningParams(mode="robust") if params is None else params
    X = np.asarray(images)
    if X.ndim != 3 or X.shape[0] < 2 or X.shape[1] < 1 or X.shape[2] < 1:
        raise HierlocError(f"robust_fill: expected a sequence of at least 2 images (n, H, W), "
                           f"got an array of shape {X.shape}")
    if not np.issubdtype(X.dtype, np.number) or not np.all(np.isfinite(X)):
        raise HierlocError("robust_fill: the images must be finite numbers")
    out = X.astype(np.float32, copy=copy)
    n, H, W = out.shape
    D = H * W
    q, lo, step = _quantized(out)
    # pass 1: the masks (packed bits) and the reference at the masked pixels (the EM's start)
    packed = np.zeros((n, (D + 7) // 8), np.uint8)
    start: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for a in range(0, n, params.block):
        b = min(n, a + params.block)
        ref = _reference(q, lo, step, a, b, params.neighbours, params.stride)
        M = outlier_mask(out, a, b, params, reference=ref).reshape(b - a, D)
        packed[a:b] = np.packbits(M, axis=1)
        for j in np.flatnonzero(M.any(axis=1)):
            idx = np.flatnonzero(M[j]).astype(np.int32)
            start[a + int(j)] = (idx, ref[j].reshape(-1)[idx])
    del q

    def mask_of(lo_, hi_):
        return np.unpackbits(packed[lo_:hi_], axis=1, count=D).astype(bool)

    # pass 2: EM-PCA with the outlying pixels missing, chunk by chunk, and the fill
    replaced = np.zeros(n)
    flat = out.reshape(n, D)
    C, ctx = params.chunk, params.context
    for a in range(0, n, C):
        b = min(n, a + C)
        Ma = mask_of(a, b)
        if not Ma.any():
            continue
        lo_, hi_ = max(0, a - ctx), min(n, b + ctx)
        Y = flat[lo_:hi_].astype(np.float64)
        for i in range(lo_, hi_):
            if i in start:
                idx, v = start[i]
                Y[i - lo_, idx] = v
        dim = int(min(params.dim, hi_ - lo_ - 1, D))
        if dim >= 1:
            es = em_pca(Y, dim, mask=~mask_of(lo_, hi_), n_iter=params.n_iter,
                        init=fit_eigenspace(Y, dim=dim))
            rec = es.mean + (es.basis @ es.coeffs[:, a - lo_:b - lo_]).T
        else:                     # too few frames for an eigenspace: the reference
            rec = Y[a - lo_:b - lo_]
        chunk = flat[a:b]
        chunk[Ma] = rec[Ma].astype(np.float32)
        replaced[a:b] = Ma.mean(axis=1)
    mask = None
    if return_mask:
        mask = np.unpackbits(packed, axis=1, count=D).astype(bool).reshape(n, H, W)
    return FillResult(out, replaced, mask)
