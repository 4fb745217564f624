"""Resampling of weighted particles and log-space weight arithmetic.

Part of the Bayesian layer that this project designs as the "probabilistic function for the
momentary positional estimate" computed with short-range odometry (Jogan et al., Sections 2 and
3.2; the filter itself is the seed's future work, see :mod:`hierloc.bayes`).  The particle
filter inside a visual aspect (Štivec et al., Section 3.2, bottom level) resamples with these.

Four resamplers, each split into

* a deterministic core ``*_indices(weights, uniforms, ...)`` that maps given uniforms in
  [0, 1) through the inverse cumulative distribution of the weights (testable without any
  randomness), and
* a wrapper ``*_resample(weights, rng, n=None)`` that draws the uniforms from a
  ``numpy.random.Generator`` (never numpy's global state).

Methods (N = ``len(weights)``, n outputs, default n = N; ``w`` normalized):

systematic
    one uniform u, points ``(u + k) / n``, k = 0..n-1.  Every count lies in
    ``{floor(n w_i), ceil(n w_i)}``.
stratified
    one uniform per stratum, points ``(k + u_k) / n``.
multinomial
    n independent points (sorted before the inverse-CDF lookup).
residual
    ``floor(n w_i)`` deterministic copies of every particle, then the remaining
    ``R = n - sum floor(n w_i)`` drawn multinomially from the residual weights
    ``(n w_i - floor(n w_i)) / R``.  The expected count is exactly ``n w_i``.

   filterpy 2.0.0's ``monte_carlo.residual_resample`` is biased (``[.5, .3, .2]`` is drawn at
   about ``[.33, .67, 0]``; METHOD_NOTES.md) and all its resamplers use numpy's global random
   state; its systematic and stratified resamplers also need weights that sum to exactly one.
   These are independent implementations without those defects.

Weights may be any non-negative finite numbers with a positive sum (they are normalized);
negative, NaN, infinite or all-zero weights raise :class:`~hierloc._util.HierlocError`.
A particle of weight zero is never drawn.
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError, as_generator

__all__ = [
    "check_weights",
    "effective_sample_size",
    "inverse_cdf_indices",
    "log_sum_exp",
    "multinomial_indices",
    "multinomial_resample",
    "normalize_log",
    "residual_count",
    "residual_indices",
    "residual_resample",
    "stratified_indices",
    "stratified_resample",
    "systematic_indices",
    "systematic_resample",
]

# largest float below one: uniforms are clipped to it so that a rounded (u + k) / n never
# reaches 1.0
_BELOW_ONE = np.nextafter(1.0, 0.0)


# --------------------------------------------------------------------------- validation


def check_weights(weights, name: str = "weights") -> np.ndarray:
    """Validate non-negative weights and return them normalized to sum one (float64, (N,))."""
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise HierlocError(f"{name}: expected a non-empty 1-D array of weights, got shape "
                           f"{w.shape}")
    bad = ~np.isfinite(w)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise HierlocError(f"{name}: weights must be finite, got {w[i]} at index {i}")
    if (w < 0).any():
        i = int(np.flatnonzero(w < 0)[0])
        raise HierlocError(f"{name}: weights must be non-negative, got {w[i]} at index {i}")
    total = w.sum()
    if not total > 0:
        raise HierlocError(f"{name}: all {w.size} weights are zero; nothing to resample")
    return w / total


def _check_n(n, size: int) -> int:
    if n is None:
        return size
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < 1:
        raise HierlocError(f"n: expected a positive integer number of draws, got {n!r}")
    return int(n)


def _check_uniforms(u, name: str, length: int | None = None, sorted_: bool = False):
    u = np.asarray(u, dtype=float)
    if u.ndim != 1:
        raise HierlocError(f"{name}: expected a 1-D array of uniforms, got shape {u.shape}")
    if length is not None and u.size != length:
        raise HierlocError(f"{name}: expected {length} uniforms, got {u.size}")
    if u.size and not (np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() < 1.0):
        raise HierlocError(f"{name}: uniforms must lie in [0, 1), got range "
                           f"[{u.min()}, {u.max()}]")
    if sorted_ and u.size > 1 and np.any(np.diff(u) < 0):
        raise HierlocError(f"{name}: uniforms must be sorted in non-decreasing order")
    return u


def _cdf(w: np.ndarray) -> np.ndarray:
    """Cumulative sums of normalized weights, forced to exactly 1.0 from the last positive one
    on (so rounding can neither select a trailing zero weight nor run past the end)."""
    c = np.minimum(np.cumsum(w), 1.0)
    last = int(np.flatnonzero(w > 0)[-1])
    c[last:] = 1.0
    return c


# --------------------------------------------------------------------------- cores


def inverse_cdf_indices(weights, points) -> np.ndarray:
    """Index i with ``cdf[i-1] <= p < cdf[i]`` for every point p in [0, 1).

    ``points`` need not be sorted (sorted points give sorted indices).  Zero-weight entries are
    never returned.
    """
    w = check_weights(weights)
    p = _check_uniforms(points, "points")
    return np.searchsorted(_cdf(w), p, side="right").astype(np.intp)


def systematic_indices(weights, u: float, n: int | None = None) -> np.ndarray:
    """Systematic resampling with the single uniform ``u`` in [0, 1): points (u + k) / n."""
    w = check_weights(weights)
    n = _check_n(n, w.size)
    u = float(_check_uniforms(np.atleast_1d(np.asarray(u, float)), "u", length=1)[0])
    points = np.minimum((u + np.arange(n)) / n, _BELOW_ONE)
    return np.searchsorted(_cdf(w), points, side="right").astype(np.intp)


def stratified_indices(weights, uniforms) -> np.ndarray:
    """Stratified resampling: one uniform per stratum, points (k + u_k) / n, n = len(uniforms)."""
    w = check_weights(weights)
    u = _check_uniforms(uniforms, "uniforms")
    n = u.size
    if n == 0:
        raise HierlocError("uniforms: expected at least one uniform, got none")
    points = np.minimum((np.arange(n) + u) / n, _BELOW_ONE)
    return np.searchsorted(_cdf(w), points, side="right").astype(np.intp)


def multinomial_indices(weights, sorted_uniforms) -> np.ndarray:
    """Multinomial resampling from n sorted independent uniforms (n = len(sorted_uniforms))."""
    w = check_weights(weights)
    u = _check_uniforms(sorted_uniforms, "sorted_uniforms", sorted_=True)
    if u.size == 0:
        raise HierlocError("sorted_uniforms: expected at least one uniform, got none")
    return np.searchsorted(_cdf(w), u, side="right").astype(np.intp)


def _residual_split(w: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    nw = n * w
    # the 1e-9 guard keeps an exact integer n*w (e.g. 3 * 1/3 rounded to 0.99999...) a copy
    copies = np.floor(nw + 1e-9).astype(np.int64)
    over = int(copies.sum()) - n
    if over > 0:  # only possible through the guard; take the surplus back from the largest
        for i in np.argsort(copies - nw)[::-1][:over]:
            copies[i] -= 1
    rest = np.maximum(nw - copies, 0.0)
    return copies, rest, n - int(copies.sum())


def residual_count(weights, n: int | None = None) -> int:
    """Number R of residual (random) draws residual resampling of n makes for ``weights``."""
    w = check_weights(weights)
    return _residual_split(w, _check_n(n, w.size))[2]


def residual_indices(weights, sorted_uniforms, n: int | None = None) -> np.ndarray:
    """Residual resampling: floor(n w_i) copies of i, then the R residual draws by inverse CDF
    of the residual weights at ``sorted_uniforms`` (exactly R = :func:`residual_count` of them).
    Returns the n indices sorted."""
    w = check_weights(weights)
    n = _check_n(n, w.size)
    copies, rest, r = _residual_split(w, n)
    u = _check_uniforms(sorted_uniforms, "sorted_uniforms", length=r, sorted_=True)
    det = np.repeat(np.arange(w.size, dtype=np.intp), copies)
    if r == 0:
        return det
    drawn = np.searchsorted(_cdf(rest / rest.sum()), u, side="right").astype(np.intp)
    return np.sort(np.concatenate([det, drawn]))


# --------------------------------------------------------------------------- wrappers


def systematic_resample(weights, rng, n: int | None = None) -> np.ndarray:
    """Systematic resampling of ``weights`` with one uniform from ``rng`` (a Generator)."""
    rng = as_generator(rng)
    return systematic_indices(weights, min(rng.random(), _BELOW_ONE), n)


def stratified_resample(weights, rng, n: int | None = None) -> np.ndarray:
    """Stratified resampling of ``weights`` with n uniforms from ``rng``."""
    rng = as_generator(rng)
    w = check_weights(weights)
    return stratified_indices(w, rng.random(_check_n(n, w.size)))


def multinomial_resample(weights, rng, n: int | None = None) -> np.ndarray:
    """Multinomial resampling of ``weights`` with n sorted uniforms from ``rng``."""
    rng = as_generator(rng)
    w = check_weights(weights)
    return multinomial_indices(w, np.sort(rng.random(_check_n(n, w.size))))


def residual_resample(weights, rng, n: int | None = None) -> np.ndarray:
    """Residual resampling (deterministic copies + multinomial residual draw) with ``rng``."""
    rng = as_generator(rng)
    w = check_weights(weights)
    n = _check_n(n, w.size)
    r = residual_count(w, n)
    return residual_indices(w, np.sort(rng.random(r)), n)


# --------------------------------------------------------------------------- log space


def log_sum_exp(a, axis=None) -> np.ndarray | float:
    """``log(sum(exp(a)))`` computed stably; all ``-inf`` gives ``-inf`` (no NaN, no warning).

    NaN and ``+inf`` inputs propagate as for ``np.log(np.sum(np.exp(a)))``.
    """
    a = np.asarray(a, dtype=float)
    m = np.max(a, axis=axis, keepdims=True)
    m_safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        s = np.sum(np.exp(a - m_safe), axis=axis, keepdims=True)
        out = np.log(s) + m_safe
    out = np.where(np.isposinf(m), np.inf, out)
    if axis is None:
        return float(out.reshape(()))
    return np.squeeze(out, axis=axis)


def _check_log_weights(log_w, name: str) -> np.ndarray:
    lw = np.asarray(log_w, dtype=float)
    if lw.ndim != 1 or lw.size == 0:
        raise HierlocError(f"{name}: expected a non-empty 1-D array of log weights, got shape "
                           f"{lw.shape}")
    if np.isnan(lw).any() or np.isposinf(lw).any():
        raise HierlocError(f"{name}: log weights must be finite or -inf, got NaN or +inf")
    if np.isneginf(lw).all():
        raise HierlocError(f"{name}: every log weight is -inf (all weights zero)")
    return lw


def normalize_log(log_w) -> np.ndarray:
    """Log weights shifted so that ``exp`` of them sums to one: ``log_w - logsumexp(log_w)``.

    ``-inf`` entries stay ``-inf``; NaN, ``+inf`` or all ``-inf`` raise HierlocError.
    """
    lw = _check_log_weights(log_w, "log_w")
    return lw - log_sum_exp(lw)


def effective_sample_size(log_w) -> float:
    """Kish's effective sample size ``1 / sum(w^2)`` of normalized ``exp(log_w)``, from log
    weights (in [1, N]): ``exp(-logsumexp(2 l))`` with ``l = normalize_log(log_w)``."""
    lw = _check_log_weights(log_w, "log_w")
    lw = lw - log_sum_exp(lw)
    return float(np.exp(-log_sum_exp(2.0 * lw)))
