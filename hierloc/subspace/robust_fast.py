"""Fast robust projection of one image into many eigenspaces at once (query stream).

Štivec et al., Section 3.2 localizes a momentary view ``y`` by robust projections ``w^{U_i}(y)``
into
the eigenspaces of all visual aspects (the hypothesize-and-select method of Leonardis &
Bischof, Jogan et al., Section 3.2, Fig. 3): random point subsets ``r`` of ``k >= p`` pixels, least
squares ``E(r) = sum_i (x_{r_i} - sum_j w_j v_{j, r_i})^2`` on them, alpha-trimming to the
points of small error, the domain of compatible points, and MDL selection among the
hypotheses.

:func:`hierloc.subspace.robust.EigenspaceStack.robust` implements exactly that with the
building-time defaults (10 hypotheses of ``48 p`` points trimmed by 0.85 per round, 1024
evaluation pixels, a final refit over the whole image).  Measured on the office map (6 aspects,
p = 8, one core) it costs ~40 ms per query, 200 ms for the 40-dimensional global eigenspace,
far above the localization budget (5 ms per frame).  This module is the same procedure on the
same prepared arrays of an :class:`~hierloc.subspace.robust.EigenspaceStack`, with settings
chosen for a query stream (documented deviations; :class:`ProjectionParams`):

* fewer, smaller hypotheses (6 of ``12 p`` points), trimmed in larger steps (``alpha`` 0.7)
  down to ``4 p`` points, gathering the kept points instead of masking them;
* selection by the MDL savings on ``eval_pixels`` shared random pixels, written as the
  truncated quadratic ``sum_i [|r_i| < theta] (1 - r_i^2 / theta^2)`` (``K1 = K2 = 1`` of
  Štivec et al. Sect. 3.2 in units of ``theta^2``), the ``n_keep`` best hypotheses refitted on
  their compatible points;
* optional extra hypotheses given as coefficients (``init``: the previous frame's fit, where
  a tracker has one), which compete in the same selection;
* the selected hypothesis refitted ``final_refits`` times on its compatible points over the
  whole image (batched normal equations), and its whole-image residual returned.

Everything is vectorized over aspects and hypotheses; the only Python loops are the few
trimming and refitting rounds.  ``tests/test_localize.py`` checks the result against
:meth:`EigenspaceStack.robust` on a planted occluded case.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erfinv

from hierloc._util import HierlocError
from hierloc._validate import Checker, is_num
from hierloc.subspace.robust import EigenspaceStack

__all__ = ["ProjectionParams", "ProjectionResult", "AveragedProjection", "robust_project",
           "plain_project", "plain_errors_many", "truncated_errors", "inlier_errors",
           "common_inlier_errors", "row_quantiles"]


@dataclass(frozen=True)
class ProjectionParams:
    """Settings of :func:`robust_project` (module docstring; the hypothesize-and-select
    robust coefficients of Leonardis & Bischof as used by Jogan et al., Sect. 2.2).

    n_hypotheses : random hypotheses per eigenspace (default 6); more did not localize
        occluded views better than averaging independent projections
        (``evaluation/ablations/n_hypotheses/``).
    k_factor : a hypothesis starts from ``k_factor * p`` random pixels (default 12, > 1).
    alpha : each trimming round keeps this fraction of the points (default 0.7).
    s_factor : trimming stops at ``s_factor * p`` points (default 4, in [1, k_factor)).
    theta_scale : compatibility threshold = ``theta_scale`` x robust noise scale (default 3).
    theta_min : floor of the threshold (default 1e-3; images ~[0, 1]).
    scale_quantile : quantile of |residual| giving the robust scale (default 0.25; a tighter
        threshold from a lower quantile was measured in
        ``evaluation/ablations/scale_quantile/``).
    eval_pixels : shared random pixels on which hypotheses are scored (default 768).
    n_keep : hypotheses refitted on their compatible points (default 2;
        ``evaluation/ablations/n_keep/``).
    n_refine : refits of the kept hypotheses on the evaluation pixels (default 2;
        ``evaluation/ablations/n_refine/``).
    final_refits : refits of the selected hypothesis over the whole image (default 1; a
        second refit gained little under heavy occlusion and nothing under light,
        ``evaluation/ablations/final_refits/``).
    """

    n_hypotheses: int = 6
    k_factor: float = 12.0
    alpha: float = 0.7
    s_factor: float = 4.0
    theta_scale: float = 3.0
    theta_min: float = 1e-3
    scale_quantile: float = 0.25
    eval_pixels: int = 768
    n_keep: int = 2
    n_refine: int = 2
    final_refits: int = 1

    def __post_init__(self):
        c = Checker("ProjectionParams", self)
        for name, lo in (("n_hypotheses", 1), ("eval_pixels", 8), ("n_keep", 1),
                         ("n_refine", 0), ("final_refits", 0)):
            c.integer(name, lo)
        c.number("k_factor", 1, lo_open=True)
        c.number("alpha", 0, 1, lo_open=True, hi_open=True)
        if not (is_num(self.s_factor) and 1 <= self.s_factor < self.k_factor):
            c.fail("s_factor", f"a number in [1, k_factor) = [1, {self.k_factor})")
        c.number("theta_scale", 0, lo_open=True)
        c.number("theta_min", 0)
        c.number("scale_quantile", 0, 1, lo_open=True, hi_open=True)


@dataclass(frozen=True, eq=False)
class ProjectionResult:
    """coeffs (A, pmax) float64 (zero beyond each dim); residual (A, D) whole-image residual
    ``x - mean - basis @ coeffs`` (the stack's dtype); thetas (A,) compatibility thresholds."""

    coeffs: np.ndarray
    residual: np.ndarray
    thetas: np.ndarray

    @functools.cached_property
    def inlier_errors(self) -> np.ndarray:
        """:func:`inlier_errors` of this result, computed once (read-only): a query's
        rotation is scored, tested against the MatchCompass acceptance level and fed to the
        filter, each from the same (A, D) residual."""
        e = inlier_errors(self.residual, self.thetas)
        e.setflags(write=False)
        return e


@dataclass(frozen=True, eq=False)
class AveragedProjection(ProjectionResult):
    """The first of several independent robust projections of one view (its coefficients,
    residual and thresholds) with the mean of all their :func:`inlier_errors` (``mean_errors``
    (A,)): each projection draws its own random hypotheses, and the mean is a steadier error
    of the view than any one of them."""

    mean_errors: np.ndarray

    @property
    def inlier_errors(self) -> np.ndarray:
        return self.mean_errors

    @classmethod
    def of(cls, results) -> AveragedProjection:
        first = results[0]
        e = np.mean([r.inlier_errors for r in results], axis=0)
        e.setflags(write=False)
        return cls(first.coeffs, first.residual, first.thetas, e)


_ZQ: dict[float, float] = {}


def _zq(q: float) -> float:
    if q not in _ZQ:
        _ZQ[q] = float(math.sqrt(2.0) * erfinv(q))
    return _ZQ[q]


def _solve(G: np.ndarray, rhs: np.ndarray, pad: np.ndarray) -> np.ndarray:
    """Batched ``(G + ridge) c = rhs`` in float64; padded dimensions pinned to zero."""
    G = G.astype(np.float64)
    diag = np.einsum("...ii->...i", G)
    diag += 1e-10 * (float(diag.sum()) / diag.size) + 1e-30 + pad      # sum: mean's overhead
    return np.linalg.solve(G, rhs.astype(np.float64)[..., None])[..., 0]


def robust_project(x, stack: EigenspaceStack, rng: np.random.Generator,
                   params: ProjectionParams | None = None,
                   init: np.ndarray | None = None) -> ProjectionResult:
    """Robust coefficients of one image vector ``x`` (D,) in every eigenspace of ``stack``.

    ``init`` (A, P) or (A, k, P): coefficients of ``k`` more hypotheses per eigenspace (zero
    beyond each dimension), e.g. the previous frame's fit while a robot is tracked.  They join
    the random hypotheses after the trimming (the random point subsets are drawn as without
    them, so the random stream does not change) and compete with them in the MDL selection on
    the shared evaluation pixels; a prior that no longer fits simply loses there.
    """
    p = ProjectionParams() if params is None else params
    A, D, P = stack.n_spaces, stack.n_pixels, stack.pmax
    dt = stack.dtype
    v = np.asarray(x, dtype=dt).reshape(-1)
    if v.size != D:
        raise HierlocError(f"robust_project: expected an image of {D} pixels, got {v.size}")
    zq = _zq(p.scale_quantile)
    Y = v[None, :] - stack.means                                       # (A, D)
    if P == 0:
        q = np.quantile(np.abs(Y), p.scale_quantile, axis=1)
        th = np.maximum(p.theta_scale * q / zq, p.theta_min)
        return ProjectionResult(np.zeros((A, 0)), Y, th.astype(np.float64))
    pad = (np.arange(P)[None, :] >= stack.dims[:, None]).astype(np.float64)   # (A, P)
    H = int(p.n_hypotheses)
    k0 = int(min(D, max(math.ceil(p.k_factor * P), P + 1)))
    stop = int(min(k0, max(math.ceil(p.s_factor * P), P + 1)))

    # ---- hypotheses: random subsets, least squares, alpha-trimming (gather the kept points)
    idx = rng.integers(0, D, size=(H, k0))
    Bs = np.ascontiguousarray(stack.bases_pix[idx].transpose(2, 0, 1, 3))   # (A, H, k, P)
    ys = np.ascontiguousarray((v[idx][..., None] - stack.means_pix[idx]).transpose(2, 0, 1))
    padh = pad[:, None, :]
    ia, ih = np.arange(A)[:, None, None], np.arange(H)[None, :, None]   # gather grids
    m = k0
    while True:
        BsT = np.swapaxes(Bs, -1, -2)                                   # (A, H, P, k)
        c = _solve(np.matmul(BsT, Bs), np.matmul(BsT, ys[..., None])[..., 0], padh)
        if m <= stop:
            break
        keep = max(int(math.ceil(p.alpha * m)), stop)
        res = np.abs(ys - np.matmul(Bs, c.astype(dt)[..., None])[..., 0])   # (A, H, m)
        sel = np.argpartition(res, keep - 1, axis=-1)[..., :keep]
        Bs = Bs[ia, ih, sel]                                            # (A, H, keep, P)
        ys = ys[ia, ih, sel]
        m = keep
    if init is not None:
        extra = np.asarray(init, np.float64)
        if extra.ndim not in (2, 3) or extra.shape[0] != A or extra.shape[-1] != P:
            raise HierlocError(f"robust_project: init must be ({A}, {P}) or ({A}, k, {P}), "
                               f"got {extra.shape}")
        extra = extra.reshape(A, -1, P) * (1.0 - padh)
        c = np.concatenate([c, extra], axis=1)
        H += extra.shape[1]

    # ---- compatible points on shared evaluation pixels; MDL savings; refits of the best
    n_eval = int(min(D, p.eval_pixels))
    sidx = rng.integers(0, D, size=n_eval)
    BeT = np.ascontiguousarray(stack.bases_pix[sidx].transpose(1, 2, 0))    # (A, P, n)
    ye = np.ascontiguousarray(Y[:, sidx])                                   # (A, n)
    R = ye[:, None, :] - np.matmul(c.astype(dt), BeT)                       # (A, H, n)
    Rs = np.abs(R)
    kq = int(round(p.scale_quantile * (n_eval - 1)))
    sig = np.partition(Rs, kq, axis=-1)[..., kq].astype(np.float64).min(axis=1) / zq
    theta = np.maximum(p.theta_scale * sig, p.theta_min)                    # (A,)
    th = theta.astype(dt)[:, None, None]

    def savings(R):
        u = np.minimum((R / th) ** 2, 1.0)
        return (1.0 - u).sum(axis=-1, dtype=np.float64)                     # (A, K)

    K = min(int(p.n_keep), H)
    if K < H:
        kept = np.argsort(-savings(R), axis=1, kind="stable")[:, :K]
        ar = np.arange(A)[:, None]
        c, R = c[ar, kept], R[ar, kept]
    Be = np.swapaxes(BeT, 1, 2)[:, None]                                    # (A, 1, n, P)
    for _ in range(int(p.n_refine)):
        w = (np.abs(R) < th).astype(dt)                                     # (A, K, n)
        Bw = BeT[:, None] * w[:, :, None, :]                                # (A, K, P, n)
        G = np.matmul(Bw, Be)
        rhs = np.matmul(Bw, ye[:, None, :, None])[..., 0]
        c = _solve(G, rhs, padh)
        R = ye[:, None, :] - np.matmul(c.astype(dt), BeT)
    best = np.argmax(savings(R), axis=1)
    c = c[np.arange(A), best]                                               # (A, P)

    # ---- the selected hypothesis over the whole image
    Bt = stack.bases_t                                                      # (A, P, D)
    Rf = Y - np.matmul(c.astype(dt)[:, None, :], Bt)[:, 0, :]
    thf = theta.astype(dt)[:, None]
    for _ in range(int(p.final_refits)):
        w = (np.abs(Rf) < thf).astype(dt)
        Bw = Bt * w[:, None, :]
        G = np.matmul(Bw, np.swapaxes(Bt, 1, 2))
        rhs = np.matmul(Bw, Y[:, :, None])[..., 0]
        c = _solve(G, rhs, pad)
        Rf = Y - np.matmul(c.astype(dt)[:, None, :], Bt)[:, 0, :]
    return ProjectionResult(np.asarray(c, dtype=np.float64), Rf, theta)


def plain_project(x, stack: EigenspaceStack, params: ProjectionParams | None = None
                  ) -> ProjectionResult:
    """Plain projection (least squares over every pixel) of ``x`` (D,) into every eigenspace of
    ``stack``, as a :class:`ProjectionResult` like :func:`robust_project`'s: the estimate for
    a view with no outlying pixels to reject (Štivec et al. Sect. 3.2's standard projection).

    The coefficients are ``U_a^T (x - mean_a)`` (orthonormal bases); each threshold follows
    :func:`robust_project`'s rule, ``max(theta_scale * quantile(|r_a|, scale_quantile) / z,
    theta_min)``, on the fit's residual at every ``D // eval_pixels``-th pixel (a fixed
    sample: no random numbers are drawn).
    """
    p = ProjectionParams() if params is None else params
    D, P = stack.n_pixels, stack.pmax
    dt = stack.dtype
    v = np.asarray(x, dtype=dt).reshape(-1)
    if v.size != D:
        raise HierlocError(f"plain_project: expected an image of {D} pixels, got {v.size}")
    Y = v[None, :] - stack.means                                            # (A, D)
    c = np.matmul(stack.bases_t, Y[:, :, None])[..., 0]                     # (A, P)
    R = Y - np.matmul(c[:, None, :], stack.bases_t)[:, 0, :] if P else Y
    step = max(1, D // int(p.eval_pixels))
    q = row_quantiles(np.abs(R[:, ::step]), p.scale_quantile)
    theta = np.maximum(p.theta_scale * q.astype(np.float64) / _zq(p.scale_quantile),
                       p.theta_min)
    return ProjectionResult(np.asarray(c, dtype=np.float64), R, theta)


def plain_errors_many(X, stack: EigenspaceStack, params: ProjectionParams | None = None,
                      coeffs: np.ndarray | None = None, min_pixels: int = 16,
                      chunk: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`plain_project` of every row of ``X`` (F, D) into every eigenspace of ``stack``
    and the errors the aspects are compared by, :func:`common_inlier_errors` of each
    projection's residual, for many views at once.

    The coefficients ``c_a = U_a^T x - U_a^T mean_a`` of all eigenspaces are one product
    ``X [U_1 ... U_A]`` in double precision (or ``coeffs`` (F, A, pmax) if the caller has them,
    e.g. from the FFT products of the recognition); the residuals ``x - mean_a - U_a c_a`` of
    ``chunk`` views at a time (a few MB), each threshold by :func:`plain_project`'s rule on the
    same pixels, and the mean squared residual over the pixels that are inliers of every
    eigenspace (:func:`truncated_errors` with the smallest threshold below ``min_pixels``
    common inliers).  Returns ``(coeffs (F, A, pmax), thetas (F, A), errors (F, A))``: those
    of :func:`plain_project` and :func:`common_inlier_errors` view by view, to the rounding of
    the products taken in another order.
    """
    p = ProjectionParams() if params is None else params
    D, P, A = stack.n_pixels, stack.pmax, stack.n_spaces
    dt = stack.dtype
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[1] != D:
        raise HierlocError(f"plain_errors_many: expected views (F, {D}), got {X.shape}")
    F = X.shape[0]
    if coeffs is None:
        U64 = stack.bases_t.astype(np.float64).reshape(A * P, D)
        um = np.einsum("apd,ad->ap", stack.bases_t.astype(np.float64),
                       stack.means.astype(np.float64))
        coeffs = (np.asarray(X, dtype=np.float64) @ U64.T).reshape(F, A, P) - um
    else:
        coeffs = np.asarray(coeffs, dtype=np.float64).reshape(F, A, P)
    thetas = np.empty((F, A))
    errors = np.empty((F, A))
    step = max(1, D // int(p.eval_pixels))
    zq = _zq(p.scale_quantile)
    Xd = X.astype(dt, copy=False)
    # [U_a; mean_a] (A, P + 1, D): a view's reconstructions in every eigenspace, one product
    W = np.concatenate([stack.bases_t, stack.means[:, None, :]], axis=1)
    cw = max(1, int(chunk))
    least = max(1, int(min_pixels))
    for f0 in range(0, F, cw):
        sl = slice(f0, min(F, f0 + cw))
        f = sl.stop - f0
        c1 = np.ones((A, f, P + 1), dtype=dt)
        c1[..., :P] = coeffs[sl].transpose(1, 0, 2)
        R = np.matmul(c1, W)                                                # (A, f, D)
        np.subtract(Xd[None, sl], R, out=R)                                 # residuals
        q = row_quantiles(np.abs(R[..., ::step]), p.scale_quantile)         # (A, f)
        th = np.maximum(p.theta_scale * q.astype(np.float64) / zq, p.theta_min)
        thetas[sl] = th.T
        np.square(R, out=R)                                                 # r^2
        t2 = th.astype(dt)
        t2 *= t2
        common = (R < t2[..., None]).all(axis=0)                            # (f, D)
        n = common.sum(axis=1)
        sq = np.matmul(R.transpose(1, 0, 2), common.astype(dt)[:, :, None])[..., 0]
        errors[sl] = sq.astype(np.float64) / np.maximum(n, 1)[:, None]
        for i in np.flatnonzero(n < least):  # truncated_errors with the smallest threshold
            errors[f0 + i] = np.minimum(R[:, i], t2[:, i].min()).mean(axis=-1,
                                                                      dtype=np.float64)
    return coeffs, thetas, errors


def row_quantiles(a: np.ndarray, q) -> np.ndarray:
    """``np.quantile(a, q, axis=-1)`` (its default, linear interpolation) of a finite array
    with the same values, bit for bit, from one partition along the last axis: the two order
    statistics around the virtual index ``(n - 1) q`` and numpy's own interpolation between
    them.  A plain Python number ``q`` only (another is handed to ``np.quantile``, whose
    result type then follows ``q``)."""
    a = np.asarray(a)
    if type(q) not in (int, float) or a.ndim == 0 or a.shape[-1] == 0 or \
            not 0.0 <= q <= 1.0 or a.dtype.kind != "f":
        return np.quantile(a, q, axis=-1)
    n = a.shape[-1]
    v = float((n - 1) * np.float64(q))
    lo = math.floor(v)
    if v >= n - 1:
        lo = hi = n - 1
    else:
        hi = lo + 1
    # one partition at hi (with two kth numpy's partition is several times slower); the
    # order statistic lo = hi - 1 is then the largest of the part before it
    part = np.partition(a, hi, axis=-1)
    y = part[..., hi]
    x = y if lo == hi else part[..., :hi].max(axis=-1)
    t = v - lo
    d = y - x
    return y - d * (1 - t) if t >= 0.5 else x + d * t


def truncated_errors(residual: np.ndarray, theta: float) -> np.ndarray:
    """Robust error comparable across eigenspaces: ``mean_i min(r_i^2, theta^2)`` per row of
    ``residual`` (A, D) with one common threshold ``theta`` (an outlying pixel costs
    ``theta^2`` in every eigenspace)."""
    t2 = np.float32(theta) ** 2 if residual.dtype == np.float32 else float(theta) ** 2
    return np.minimum(residual * residual, t2).mean(axis=-1, dtype=np.float64)


def inlier_errors(residual: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Mean squared residual over the inliers ``|r| < theta_a`` of each row (A, D) (the error of
    :mod:`hierloc.subspace.robust`, that of ``HierarchicalMap.aspect_errors``); inf if none."""
    th = np.asarray(thetas, dtype=residual.dtype)[:, None]
    inl = np.abs(residual) < th
    n = inl.sum(axis=1)
    sq = np.where(inl, residual * residual, 0).sum(axis=1, dtype=np.float64)
    out = np.full(residual.shape[0], np.inf)
    ok = n > 0
    out[ok] = sq[ok] / n[ok]
    return out


def common_inlier_errors(residual: np.ndarray, thetas: np.ndarray, min_pixels: int = 16
                         ) -> np.ndarray:
    """Errors of the eigenspaces compared on ONE pixel set: the mean squared residual over the
    pixels that are inliers (``|r| < theta_a``) of every row of ``residual`` (A, D).

    :func:`inlier_errors` averages each eigenspace over its own inliers (different pixel sets:
    an eigenspace that rejects the hard pixels looks better), :func:`truncated_errors` over all
    pixels with one threshold (under heavy occlusion ``min theta`` is set by one eigenspace's
    fit and the outlier count dominates).  Here every eigenspace is judged on the same pixels,
    those no candidate calls occluded.  Fewer than ``min_pixels`` common inliers: falls back to
    :func:`truncated_errors` with the smallest threshold.
    """
    th = np.asarray(thetas, dtype=residual.dtype)[:, None]
    common = (np.abs(residual) < th).all(axis=0)
    n = int(common.sum())
    if n < max(1, int(min_pixels)):
        return truncated_errors(residual, float(np.min(thetas)))
    # residual[:, common] (column order, whose sums these are), gathered faster
    r = np.asfortranarray(np.compress(common, residual, axis=1))
    return np.einsum("ij,ij->i", r, r, dtype=np.float64) / n
