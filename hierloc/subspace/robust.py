"""Robust eigenspace coefficients by hypothesize-and-select (Leonardis & Bischof 2000).

Implements the robust recovery of coefficients of Leonardis & Bischof, "Robust recognition
using eigenimages", CVIU 78(1), 2000, as used in Jogan et al., Section 3.2 ("Adaptable Robust
Recognition Module", Fig. 3) and Štivec et al., Section 3.2 (minimize
E(r) = sum_i (x_{r_i} - sum_j w_j v_{j, r_i})^2 over random point subsets r, alpha-trimming,
MDL selection of hypotheses).  Parameter defaults follow METHOD_NOTES.md ("Robust
coefficients").

One hypothesis (all hypotheses, and in :func:`robust_coefficients_multi` all eigenspaces,
are processed together as array operations along hypothesis / eigenspace axes; the only
Python loops are over the few trimming and refitting rounds):

1. draw ``k_factor * p`` random pixels (with replacement; duplicates are rare and harmless;
   the subsets are shared by all eigenspaces of one call);
2. least squares on them; alpha-trimming: keep the ``ceil(alpha * m)`` points of smallest
   |residual| and re-solve, until ``s_factor * p`` points remain;
3. compatibility threshold theta, the domain of compatible points
   C = {pixels with |residual| < theta}, and ``n_refine`` least-squares refits on C (to save
   time only the ``n_keep`` hypotheses of largest savings before refitting are refitted;
   ``n_keep >= n_hypotheses`` refits all);
4. MDL selection: the hypotheses of one eigenspace all describe the same image and overlap
   almost completely, so maximizing m^T Q m selects a single hypothesis, the one of largest
   savings ``K1 |C| - K2 xi / theta^2`` (xi = sum of squared residuals on C, measured in units
   of theta^2 so that K1, K2 are unit-free; with K1 = K2 = 1 a pixel at the threshold
   brings no savings).

Speed-up (documented deviation): steps 3-4 are computed on ``eval_pixels`` randomly chosen
pixels (shared by all hypotheses and eigenspaces) instead of all D; the selected hypothesis
is then refitted ``final_refits`` times on its compatible domain over the whole image, and
its residual, inlier mask and error are computed on all pixels.  ``eval_pixels=None`` (or
>= D) runs steps 3-4 on all pixels (the paper's procedure).

Compatibility threshold theta (first rule that applies), one value per eigenspace so that
its hypotheses compete on equal terms:
``params.theta`` if set; else ``theta_scale * residual_scale`` when the caller passes the
eigenspace's noise scale (e.g. from the left-out energy, :func:`residual_scale`); else
``theta_scale * sigma`` with the robust scale ``sigma = min over hypotheses of
quantile(|r_h|, scale_quantile) / z`` (r_h the hypothesis' residuals on the evaluated pixels
after trimming, z the same quantile of |N(0, 1)|: consistent for Gaussian noise, and
unaffected by up to ``1 - scale_quantile`` of outlying pixels).  theta >= ``theta_min``.

Error of an image in an eigenspace: the mean squared residual over its inliers
(|residual| < theta), as used to pick the aspect in Štivec et al., Section 3.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import erfinv

from hierloc._util import HierlocError, as_generator
from hierloc._validate import Checker, is_num
from hierloc.subspace.eigenspace import Eigenspace, as_image_vector

__all__ = [
    "EigenspaceStack",
    "RobustMultiResult",
    "RobustParams",
    "RobustResult",
    "pad_bases",
    "project",
    "residual_scale",
    "robust_coefficients",
    "robust_coefficients_multi",
]


@dataclass(frozen=True)
class RobustParams:
    """Parameters of the hypothesize-and-select robust coefficients.

    n_hypotheses : number of random hypotheses (default 10).
    k_factor : start with ``k_factor * p`` random pixels, k_factor > 1 (default 48).
    alpha : trim factor, each round keeps this fraction of the points (default 0.85).
    s_factor : trimming stops at ``s_factor * p`` points, 1 <= s_factor < k_factor
        (default 20).
    theta : compatibility threshold on |residual| (None: derived, see module docstring).
    theta_scale : multiplier of the noise scale when theta is derived (default 3).
    theta_min : floor of the threshold (default 1e-3; image values ~[0, 1]).
    scale_quantile : quantile of |residual| giving the robust scale (default 0.25).
    n_refine : refits of each hypothesis on its compatible domain (default 3).
    n_keep : hypotheses kept for refitting, those of largest savings (default 3).
    K1, K2 : MDL weights of a compatible pixel and of its squared residual / theta^2 (1, 1).
    eval_pixels : pixels on which hypotheses are refitted and scored (None: all; 1024).
    final_refits : refits of the selected hypothesis on the whole image (default 1; not
        used when all pixels are evaluated).
    """

    n_hypotheses: int = 10
    k_factor: float = 48.0
    alpha: float = 0.85
    s_factor: float = 20.0
    theta: float | None = None
    theta_scale: float = 3.0
    theta_min: float = 1e-3
    scale_quantile: float = 0.25
    n_refine: int = 3
    n_keep: int = 3
    K1: float = 1.0
    K2: float = 1.0
    eval_pixels: int | None = 1024
    final_refits: int = 1

    def __post_init__(self):
        c = Checker("RobustParams", self)
        c.integer("n_hypotheses", 1)
        c.number("k_factor", 1, lo_open=True)
        c.number("alpha", 0, 1, lo_open=True, hi_open=True)
        if not (is_num(self.s_factor) and 1 <= self.s_factor < self.k_factor):
            c.fail("s_factor", f"a number in [1, k_factor) = [1, {self.k_factor})")
        c.number("theta", 0, lo_open=True, optional=True)
        c.number("theta_scale", 0, lo_open=True)
        c.number("theta_min", 0)
        c.number("scale_quantile", 0, 1, lo_open=True, hi_open=True)
        c.integer("n_refine", 0)
        c.integer("n_keep", 1)
        c.number("K1", 0)
        c.number("K2", 0)
        if self.K1 + self.K2 <= 0:
            c.fail("K1", "> 0 or K2 > 0 (K1 and K2 must not both be 0)")
        c.integer("eval_pixels", 1, optional=True)
        c.integer("final_refits", 0)


@dataclass(frozen=True, eq=False)
class RobustResult:
    """Robust coefficients of one image in one eigenspace.

    coeffs (p,); residual (D,) = x - mean - basis @ coeffs; inliers (D,) bool
    (|residual| < theta); error: mean squared residual over the inliers (inf if none);
    n_inliers; theta; hypotheses: dict with per-hypothesis ``coeffs`` (H, p), ``savings``
    (H,), ``n_compatible`` (H,) (on the evaluated pixels), the ``selected`` index and
    ``n_evaluated`` (pixels scored).
    """

    coeffs: np.ndarray
    residual: np.ndarray
    inliers: np.ndarray
    error: float
    n_inliers: int
    theta: float
    hypotheses: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class RobustMultiResult:
    """Robust coefficients of one image in A eigenspaces.

    coeffs (A, pmax) (zero beyond each eigenspace's dim), errors (A,) mean squared residual
    over the inliers, n_inliers (A,), inliers (A, D) bool, thetas (A,).
    """

    coeffs: np.ndarray
    errors: np.ndarray
    n_inliers: np.ndarray
    inliers: np.ndarray
    thetas: np.ndarray


def project(x, mean, basis) -> np.ndarray:
    """Plain (non-robust) projection ``basis^T (x - mean)`` (Štivec et al., Section 3.2)."""
    mean = np.asarray(mean, dtype=np.float64).reshape(-1)
    basis = np.asarray(basis, dtype=np.float64)
    v = as_image_vector(x, mean.size)
    if basis.ndim != 2 or basis.shape[0] != mean.size:
        raise HierlocError(f"project: basis must be ({mean.size}, p), got {basis.shape}")
    return basis.T @ (v - mean)


def residual_scale(es: Eigenspace, total_variance: float | None = None) -> float:
    """Per-pixel noise scale of an eigenspace, ``sqrt(left-out energy / D)``.

    The left-out energy is ``total_variance - sum(eigenvalues)`` when the total variance
    (trace of the covariance, 1/n normalization) of the training images is given.  Without
    it the images are not at hand, and the smallest kept eigenvalue bounds each left-out
    one: ``sqrt(eigenvalues[-1] / D)`` is returned (0 for a mean-only eigenspace).
    """
    D = es.n_pixels
    if total_variance is not None:
        left = max(float(total_variance) - float(es.eigenvalues.sum()), 0.0)
        return math.sqrt(left / D)
    if es.dim == 0:
        return 0.0
    return math.sqrt(float(es.eigenvalues[-1]) / D)


def pad_bases(bases, dtype=np.float32):
    """Stack (D, p_a) bases into a zero-padded (A, D, pmax) array; returns (array, dims)."""
    if len(bases) == 0:
        raise HierlocError("pad_bases: expected at least one basis")
    D = np.asarray(bases[0]).shape[0]
    dims = np.array([np.asarray(b).shape[1] if np.ndim(b) == 2 else -1 for b in bases],
                    dtype=np.int64)
    out = np.zeros((len(bases), D, max(int(dims.max()), 0)), dtype=dtype)
    for a, b in enumerate(bases):
        b = np.asarray(b)
        if b.ndim != 2 or b.shape[0] != D:
            raise HierlocError(f"pad_bases: basis {a} has shape {b.shape}, expected ({D}, p)")
        out[a, :, : b.shape[1]] = b
    return out, dims


class EigenspaceStack:
    """A prepared set of A eigenspaces for fast robust (and plain) coefficients.

    Holds the zero-padded bases in the two memory layouts the computation needs
    (pixel-major (D, A, pmax) for gathering random pixels, (A, pmax, D) for whole-image
    residuals).  Build it once per map and call :meth:`robust` per query.

    ``means`` (A, D), ``bases`` (A, D, pmax) zero-padded beyond ``dims`` (A,), or use
    :meth:`from_eigenspaces`.  ``dtype`` float32 (default, fast) or float64.
    """

    def __init__(self, means, bases, dims, dtype=np.float32):
        dtype = np.dtype(dtype)
        if dtype not in (np.float32, np.float64):
            raise HierlocError(f"EigenspaceStack: dtype must be float32 or float64, got {dtype}")
        B = np.asarray(bases)
        if B.ndim != 3 or B.shape[0] == 0 or B.shape[1] == 0:
            raise HierlocError(f"EigenspaceStack: bases must be (A, D, pmax) with A, D >= 1, "
                               f"got shape {B.shape}")
        A, D, P = B.shape
        M = np.asarray(means)
        if M.shape != (A, D):
            raise HierlocError(f"EigenspaceStack: means must be ({A}, {D}), got shape "
                               f"{M.shape}")
        d = np.asarray(dims)
        if d.shape != (A,) or not np.issubdtype(d.dtype, np.integer) \
                or (A and (d.min() < 0 or d.max() > P)):
            raise HierlocError(f"EigenspaceStack: dims must be ({A},) integers in [0, {P}], "
                               f"got {d!r}")
        if not (np.all(np.isfinite(B)) and np.all(np.isfinite(M))):
            raise HierlocError("EigenspaceStack: means and bases must be finite")
        B = B.astype(dtype, copy=True)
        # zero the padding so that a careless caller cannot leak values into it
        B *= (np.arange(P)[None, None, :] < d[:, None, None])
        self.dtype = dtype
        self.n_spaces, self.n_pixels, self.pmax = A, D, P
        self.dims = d.astype(np.int64)
        self.means = np.ascontiguousarray(M, dtype=dtype)
        self.bases_t = np.ascontiguousarray(B.transpose(0, 2, 1))     # (A, P, D)
        self.bases_pix = np.ascontiguousarray(B.transpose(1, 0, 2))   # (D, A, P)
        self.means_pix = np.ascontiguousarray(self.means.T)           # (D, A)
        self._pad = (np.arange(P)[None, :] >= self.dims[:, None]).astype(np.float64)
        self._outer_full = None
        self._outer_full_pix = None

    def _outer_pix(self, sidx) -> np.ndarray:
        """Per-pixel outer products of the basis rows, pixel-major (n, A, P*P)."""
        A, P, D = self.n_spaces, self.pmax, self.n_pixels
        if self._outer_full_pix is None and A * P * P * D * self.dtype.itemsize \
                <= _OUTER_CACHE_BYTES:
            Bp = self.bases_pix
            self._outer_full_pix = (Bp[:, :, :, None] * Bp[:, :, None, :]).reshape(D, A, P * P)
        if self._outer_full_pix is not None:
            return self._outer_full_pix[sidx]
        Bp = self.bases_pix[sidx]
        return (Bp[:, :, :, None] * Bp[:, :, None, :]).reshape(len(sidx), A, P * P)

    def _outer(self, sidx=None) -> np.ndarray:
        """Per-pixel outer products of the basis rows, (A, P*P, n) for pixels ``sidx``
        (None: all pixels).  The whole table is cached when it is small enough."""
        A, P, D = self.n_spaces, self.pmax, self.n_pixels
        if self._outer_full is None and A * P * P * D * self.dtype.itemsize \
                <= _OUTER_CACHE_BYTES:
            Bt = self.bases_t
            self._outer_full = (Bt[:, :, None, :] * Bt[:, None, :, :]).reshape(A, P * P, D)
        if self._outer_full is not None:
            return self._outer_full if sidx is None else self._outer_full[:, :, sidx]
        Bt = self.bases_t if sidx is None else self.bases_t[:, :, sidx]
        return (Bt[:, :, None, :] * Bt[:, None, :, :]).reshape(A, P * P, Bt.shape[-1])

    @classmethod
    def from_eigenspaces(cls, spaces, dtype=np.float32) -> EigenspaceStack:
        """Stack a list of :class:`Eigenspace` (same D)."""
        spaces = list(spaces)
        if not spaces:
            raise HierlocError("EigenspaceStack.from_eigenspaces: expected at least one")
        D = spaces[0].n_pixels
        for i, es in enumerate(spaces):
            if not isinstance(es, Eigenspace) or es.n_pixels != D:
                raise HierlocError(f"EigenspaceStack.from_eigenspaces: item {i} is not an "
                                   f"Eigenspace of {D} pixels")
        B, dims = pad_bases([es.basis for es in spaces], dtype=dtype)
        M = np.stack([es.mean for es in spaces])
        return cls(M, B, dims, dtype=dtype)

    def project(self, x) -> np.ndarray:
        """Plain projections (A, pmax) of one image into every eigenspace."""
        v = as_image_vector(x, self.n_pixels).astype(self.dtype)
        Y = v[None, :] - self.means
        return np.matmul(self.bases_t, Y[:, :, None])[:, :, 0].astype(np.float64)

    def robust(self, x, rng=None, params: RobustParams | None = None,
               residual_scales=None) -> RobustMultiResult:
        """Robust coefficients of one image in every eigenspace (module docstring)."""
        params = _check_params(params)
        rng = as_generator(rng)
        v = as_image_vector(x, self.n_pixels, "robust: x").astype(self.dtype)
        scales = _check_scales(residual_scales, self.n_spaces)
        c, R, inl, err, nin, th, _ = _core(v, self, rng, params, scales, False)
        return RobustMultiResult(coeffs=c, errors=err, n_inliers=nin, inliers=inl,
                                 thetas=th)


# ---------------------------------------------------------------------------- core
_ZQ_CACHE: dict = {}
_BIG = 1e30
#: largest per-pixel outer-product table (bytes) an EigenspaceStack keeps in memory
_OUTER_CACHE_BYTES = 48 * 2**20


def _zq(q: float) -> float:
    """The q-quantile of |N(0, 1)|."""
    if q not in _ZQ_CACHE:
        _ZQ_CACHE[q] = float(math.sqrt(2.0) * erfinv(q))
    return _ZQ_CACHE[q]


def _check_params(params):
    if params is None:
        return RobustParams()
    if not isinstance(params, RobustParams):
        raise HierlocError(f"params must be RobustParams, got {type(params).__name__}")
    return params


def _check_scales(scales, A):
    if scales is None:
        return None
    s = np.asarray(scales, dtype=np.float64).reshape(-1)
    if s.shape != (A,) or not np.all(np.isfinite(s)) or np.any(s < 0):
        raise HierlocError(f"residual scales must be {A} finite non-negative numbers, got "
                           f"{np.asarray(scales)!r}")
    return s


def _solve(G, rhs, pad):
    """Batched solve of (G + tiny ridge) c = rhs; padded dimensions are pinned to zero."""
    G = G.astype(np.float64)
    P = G.shape[-1]
    diag = np.einsum("...ii->...i", G)          # writable view of the diagonals
    ridge = 1e-10 * float(diag.mean()) + 1e-30
    diag += ridge + pad
    return np.linalg.solve(G, rhs.astype(np.float64)[..., None])[..., 0] if P else rhs


def _core(v, st: EigenspaceStack, rng, params: RobustParams, scales, keep_hypotheses):
    """Robust coefficients of image ``v`` (D,) in the stacked eigenspaces ``st``."""
    A, D, P = st.n_spaces, st.n_pixels, st.pmax
    dt = st.dtype
    H = int(params.n_hypotheses)
    fixed_theta = None
    if params.theta is not None:
        fixed_theta = np.full(A, float(params.theta))
    elif scales is not None:
        fixed_theta = np.maximum(params.theta_scale * scales, params.theta_min)
    n_eval = D if params.eval_pixels is None else min(D, int(params.eval_pixels))
    hyp = None

    if P == 0:
        Y = v[None, :] - st.means
        c_best = np.zeros((A, 0))
        if fixed_theta is None:
            q = np.quantile(np.abs(Y), params.scale_quantile, axis=1)
            theta_best = np.maximum(params.theta_scale * q / _zq(params.scale_quantile),
                                    params.theta_min)
        else:
            theta_best = fixed_theta
        R = Y
    else:
        pad = st._pad
        padh = np.broadcast_to(pad[:, None, :], (A, H, P))
        # ---- 1-2: random subsets, least squares, alpha-trimming (masks, no re-gathering)
        k0 = int(min(D, math.ceil(params.k_factor * P)))
        stop = int(max(min(k0, math.ceil(params.s_factor * P)), P + 1))
        idx = rng.integers(0, D, size=(H, k0))
        # layout (A, H, P, k0): the long pixel axis innermost keeps elementwise work fast
        BsT = np.ascontiguousarray(st.bases_pix[idx].transpose(2, 0, 3, 1))   # (A,H,P,k0)
        Bs = np.swapaxes(BsT, -1, -2)                                          # view
        ys = np.ascontiguousarray((v[idx][..., None] - st.means_pix[idx]).transpose(2, 0, 1))
        w = np.ones((A, H, k0), dtype=dt)
        wy = ys
        Bw = BsT
        m = k0
        while True:
            G = np.matmul(Bw, Bs)
            c = _solve(G, np.matmul(BsT, wy[..., None])[..., 0], padh)
            if m <= stop:
                break
            keep = max(int(math.ceil(params.alpha * m)), stop)
            res = np.abs(ys - np.matmul(c.astype(dt)[:, :, None, :], BsT)[:, :, 0, :])
            res += (1 - w) * _BIG                # inactive points sort last
            kth = np.partition(res, keep - 1, axis=-1)[..., keep - 1: keep]
            w = (res <= kth).astype(dt)
            Bw = BsT * w[:, :, None, :]
            wy = ys * w
            m = keep

        # ---- 3: compatible domain on the evaluated pixels, refits; 4: MDL savings
        if n_eval < D:
            sidx = np.sort(rng.choice(D, size=n_eval, replace=False))
            # row gathers from the pixel-major tables; the transposed views are BLAS-ready
            BeT = st.bases_pix[sidx].transpose(1, 2, 0)                    # (A, P, n)
            ye = np.ascontiguousarray((v[sidx][:, None] - st.means_pix[sidx]).T)   # (A, n)
            OeT = st._outer_pix(sidx).transpose(1, 0, 2)                   # (A, n, P*P)
        else:
            BeT, ye = st.bases_t, v[None, :] - st.means
            OeT = np.swapaxes(st._outer(None), 1, 2)
        byT = np.swapaxes(BeT * ye[:, None, :], 1, 2)      # (A, n, P) view
        R = ye[:, None, :] - np.matmul(c.astype(dt), BeT)  # (A, H, n)
        if fixed_theta is None:
            step = max(1, n_eval // 512)
            Rs = np.abs(R[..., ::step])
            kq = int(round(params.scale_quantile * (Rs.shape[-1] - 1)))
            q = np.partition(Rs, kq, axis=-1)[..., kq].astype(np.float64)
            sig = q.min(axis=1) / _zq(params.scale_quantile)
            theta_a = np.maximum(params.theta_scale * sig, params.theta_min)
        else:
            theta_a = fixed_theta
        th = theta_a.astype(dt)[:, None, None]
        th2 = np.maximum(theta_a[:, None] ** 2, 1e-300)

        def savings_of(R):
            inl = np.abs(R) < th
            ncomp = inl.sum(axis=-1)
            Ri = R * inl
            xi = np.einsum("ahn,ahn->ah", Ri, Ri).astype(np.float64)
            return params.K1 * ncomp - params.K2 * xi / th2, ncomp

        K = min(int(params.n_keep), H)
        kept = np.broadcast_to(np.arange(H)[None, :], (A, H))
        if params.n_refine and K < H:
            s0, _ = savings_of(R)
            kept = np.argsort(-s0, axis=1, kind="stable")[:, :K]     # (A, K)
            ar = np.arange(A)[:, None]
            c, R = c[ar, kept], R[ar, kept]
            padh = np.broadcast_to(pad[:, None, :], (A, K, P))
        for _ in range(int(params.n_refine)):
            w = (np.abs(R) < th).astype(dt)                # (A, K, n)
            G = np.matmul(w, OeT).reshape(A, -1, P, P)
            c = _solve(G, np.matmul(w, byT), padh)
            R = ye[:, None, :] - np.matmul(c.astype(dt), BeT)
        savings, ncomp = savings_of(R)
        sel = np.argmax(savings, axis=1)
        c_best = c[np.arange(A), sel]                      # (A, P)
        theta_best = theta_a
        if keep_hypotheses:
            hyp = {"coeffs": c, "savings": savings, "n_compatible": ncomp,
                   "selected": sel, "kept": np.asarray(kept), "n_evaluated": n_eval}

        # ---- the selected hypothesis on the whole image
        Y = v[None, :] - st.means
        Bt = st.bases_t
        R = Y - np.matmul(c_best.astype(dt)[:, None, :], Bt)[:, 0, :]
        if n_eval < D:
            thb = theta_best.astype(dt)[:, None]
            for _ in range(int(params.final_refits)):
                wf = (np.abs(R) < thb).astype(dt)
                G = np.matmul(st._outer(None), wf[:, :, None])[:, :, 0].reshape(A, P, P)
                rhs = np.matmul(Bt, (wf * Y)[:, :, None])[:, :, 0]
                c_best = _solve(G, rhs, pad)
                R = Y - np.matmul(c_best.astype(dt)[:, None, :], Bt)[:, 0, :]

    thb = theta_best.astype(dt)[:, None]
    inliers = np.abs(R) < thb
    nin = inliers.sum(axis=1)
    sq = np.where(inliers, R * R, 0).sum(axis=1, dtype=np.float64)
    err = np.full(A, np.inf)
    ok = nin > 0
    err[ok] = sq[ok] / nin[ok]
    return (np.asarray(c_best, dtype=np.float64), R, inliers, err, nin,
            np.asarray(theta_best, dtype=np.float64), hyp)


# ---------------------------------------------------------------------------- public
def robust_coefficients(x, mean, basis, rng=None, params: RobustParams | None = None,
                        residual_scale: float | None = None) -> RobustResult:
    """Robust coefficients of one image ``x`` ((D,) or (H, W)) in the eigenspace
    (``mean`` (D,), ``basis`` (D, p)), computed in float64.

    ``rng``: Generator or seed.  ``residual_scale`` (optional): the eigenspace's noise scale,
    used to derive theta (module docstring).
    """
    params = _check_params(params)
    rng = as_generator(rng)
    mean = np.asarray(mean, dtype=np.float64).reshape(-1)
    basis = np.asarray(basis, dtype=np.float64)
    if basis.ndim != 2 or basis.shape[0] != mean.size:
        raise HierlocError(f"robust_coefficients: basis must be ({mean.size}, p), got "
                           f"shape {basis.shape}")
    v = as_image_vector(x, mean.size, "robust_coefficients: x")
    st = EigenspaceStack(mean[None, :], basis[None], np.array([basis.shape[1]]),
                         dtype=np.float64)
    scales = _check_scales(None if residual_scale is None else [residual_scale], 1)
    c, R, inl, err, nin, th, hyp = _core(v, st, rng, params, scales, True)
    info = {}
    if hyp is not None:
        info = {"coeffs": hyp["coeffs"][0], "savings": hyp["savings"][0],
                "n_compatible": hyp["n_compatible"][0], "selected": int(hyp["selected"][0]),
                "n_evaluated": hyp["n_evaluated"]}
    return RobustResult(coeffs=c[0], residual=R[0], inliers=inl[0], error=float(err[0]),
                        n_inliers=int(nin[0]), theta=float(th[0]), hypotheses=info)


def robust_coefficients_multi(x, means, bases, dims, rng=None,
                              params: RobustParams | None = None,
                              residual_scales=None) -> RobustMultiResult:
    """Robust coefficients of one image in A eigenspaces at once.

    ``means`` (A, D), ``bases`` (A, D, pmax) zero-padded beyond ``dims`` (A,) (see
    :func:`pad_bases`), or pass an :class:`EigenspaceStack` as ``means`` with
    ``bases = dims = None`` (much faster for repeated queries: no per-call re-layout).
    Computed in float32 for array input.  ``residual_scales`` (A,) optional noise scales.
    """
    if isinstance(means, EigenspaceStack):
        if bases is not None or dims is not None:
            raise HierlocError("robust_coefficients_multi: with an EigenspaceStack pass "
                               "bases=None and dims=None")
        st = means
    else:
        st = EigenspaceStack(means, bases, dims, dtype=np.float32)
    return st.robust(x, rng, params, residual_scales)
