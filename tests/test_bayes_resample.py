"""Resamplers (deterministic cores, unbiasedness over seeded repeats) and log-weight helpers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp as sp_logsumexp

from hierloc._util import HierlocError
from hierloc.bayes import (
    effective_sample_size,
    inverse_cdf_indices,
    log_sum_exp,
    multinomial_indices,
    multinomial_resample,
    normalize_log,
    residual_count,
    residual_indices,
    residual_resample,
    stratified_indices,
    stratified_resample,
    systematic_indices,
    systematic_resample,
)

RESAMPLERS = [systematic_resample, stratified_resample, multinomial_resample, residual_resample]
TRAP = np.array([0.5, 0.3, 0.2])


def _count_stats(fn, w, n, repeats, rng):
    """Per-item mean count, its standard error, and the pooled counts over seeded repeats."""
    counts = np.stack([np.bincount(fn(w, rng, n), minlength=len(w)) for _ in range(repeats)])
    assert np.all(counts.sum(axis=1) == n)
    mean = counts.mean(axis=0)
    se = counts.std(axis=0, ddof=1) / np.sqrt(repeats)
    return mean, se, counts.sum(axis=0)


def _assert_unbiased(fn, w, n, repeats=3000, seed=0):
    w = np.asarray(w, float)
    p = w / w.sum()
    mean, se, pooled = _count_stats(fn, w, n, repeats, np.random.default_rng(seed))
    expected = n * p
    # z-score of every item's mean count (an item whose count never varies must be exact)
    dev = np.abs(mean - expected)
    assert np.all(dev <= 4.5 * se + 1e-9), (fn.__name__, mean, expected, se)
    # pooled chi-square against multinomial variance (conservative for the low-variance ones)
    pos = expected > 0
    chi2 = np.sum((pooled[pos] - repeats * expected[pos]) ** 2 / (repeats * expected[pos]))
    assert stats.chi2.sf(chi2, pos.sum() - 1) > 1e-4, (fn.__name__, chi2)
    assert np.all(pooled[~pos] == 0)


# ----------------------------------------------------------------------- unbiasedness


@pytest.mark.parametrize("fn", RESAMPLERS, ids=lambda f: f.__name__)
def test_trap_case_unbiased(fn):
    # filterpy 2.0.0's residual_resample draws [.5, .3, .2] at about [.33, .67, 0]
    _assert_unbiased(fn, TRAP, 3)


@pytest.mark.parametrize("fn", RESAMPLERS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("case", range(3))
def test_random_weights_unbiased(fn, case):
    rng = np.random.default_rng(10 + case)
    k = [7, 12, 5][case]
    w = rng.dirichlet(np.full(k, 0.7))
    if case == 1:
        w[[2, 5]] = 0.0  # zero weights
    n = [k, 20, 3][case]  # n != N too
    _assert_unbiased(fn, w, n, repeats=2000, seed=case)


def test_check_detects_a_biased_residual_resampler():
    # a wrong residual step (residual draw from the original weights) must fail the check
    def biased(w, rng, n):
        w = np.asarray(w) / np.sum(w)
        copies = np.floor(n * w).astype(int)
        r = n - copies.sum()
        extra = multinomial_resample(w, rng, r) if r else np.array([], int)
        return np.concatenate([np.repeat(np.arange(len(w)), copies), extra])

    with pytest.raises(AssertionError):
        _assert_unbiased(biased, TRAP, 3)


def test_systematic_counts_within_floor_and_ceil():
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(1, 15))
        w = rng.dirichlet(np.full(k, 0.5))
        n = int(rng.integers(1, 40))
        u = rng.random()
        c = np.bincount(systematic_indices(w, u, n), minlength=k)
        assert c.sum() == n
        assert np.all(c >= np.floor(n * w) - 1e-12)
        assert np.all(c <= np.ceil(n * w) + 1e-12)


def test_residual_keeps_deterministic_copies():
    rng = np.random.default_rng(4)
    for _ in range(200):
        k = int(rng.integers(1, 10))
        w = rng.dirichlet(np.ones(k))
        n = int(rng.integers(1, 30))
        c = np.bincount(residual_resample(w, rng, n), minlength=k)
        assert c.sum() == n
        assert np.all(c >= np.floor(n * w + 1e-9))


# ----------------------------------------------------------------------- deterministic cores


def test_cores_hand_values():
    # cdf [.5, .8, 1]
    assert systematic_indices(TRAP, 0.5).tolist() == [0, 1, 2]  # points 1/6, 1/2, 5/6
    assert systematic_indices(TRAP, 0.0).tolist() == [0, 0, 1]  # points 0, 1/3, 2/3
    assert stratified_indices(TRAP, [0.9, 0.0, 0.5]).tolist() == [0, 0, 2]  # .3, .33, .83
    assert multinomial_indices(TRAP, [0.1, 0.5, 0.79, 0.8]).tolist() == [0, 1, 1, 2]
    # residual: floor(3w) = [1, 0, 0]; residual weights [.25, .45, .3], cdf [.25, .7, 1]
    assert residual_count(TRAP) == 2
    assert residual_indices(TRAP, [0.1, 0.9]).tolist() == [0, 0, 2]
    assert residual_indices(TRAP, [0.3, 0.6]).tolist() == [0, 1, 1]
    # exact multiples: no residual draw at all
    assert residual_count([0.25, 0.75], 4) == 0
    assert residual_indices([0.25, 0.75], [], 4).tolist() == [0, 1, 1, 1]


def test_inverse_cdf_matches_explicit_loop_and_skips_zero_weights():
    rng = np.random.default_rng(5)
    w = rng.random(9)
    w[[0, 4, 8]] = 0.0
    pts = np.sort(rng.random(500))
    got = inverse_cdf_indices(w, pts)
    c = np.cumsum(w / w.sum())
    want = [next(i for i in range(len(w)) if p < c[i]) for p in pts]
    assert got.tolist() == want
    assert not np.isin(got, [0, 4, 8]).any()
    # the last point below one never reaches a trailing zero weight
    assert inverse_cdf_indices(w, [np.nextafter(1.0, 0.0)])[0] == 7


def test_stratified_with_equal_uniforms_is_systematic():
    w = np.random.default_rng(6).dirichlet(np.ones(6))
    assert np.array_equal(stratified_indices(w, np.full(6, 0.37)), systematic_indices(w, 0.37))


def test_unnormalized_weights_equal_normalized():
    w = np.array([2.0, 6.0, 0.0, 2.0])
    for fn in RESAMPLERS:
        a = fn(w, np.random.default_rng(7))
        b = fn(w / w.sum(), np.random.default_rng(7))
        assert np.array_equal(a, b)
    # nearly normalized (rounding) weights are accepted
    assert systematic_indices([0.1] * 10, 0.05).tolist() == list(range(10))


@pytest.mark.parametrize("fn", RESAMPLERS, ids=lambda f: f.__name__)
def test_seeded_reproducible(fn):
    w = np.random.default_rng(8).dirichlet(np.ones(20))
    assert np.array_equal(fn(w, 42), fn(w, np.random.default_rng(42)))
    assert np.array_equal(fn(w, 1), fn(w, 1))


@pytest.mark.parametrize("bad", [[0.5, -0.1, 0.6], [0.5, np.nan], [0.0, 0.0], [np.inf, 1.0],
                                 [], [[0.5, 0.5]]])
def test_bad_weights_raise(bad):
    for fn in RESAMPLERS:
        with pytest.raises(HierlocError):
            fn(bad, np.random.default_rng(0))


def test_bad_uniforms_raise():
    with pytest.raises(HierlocError):
        systematic_indices(TRAP, 1.0)
    with pytest.raises(HierlocError):
        multinomial_indices(TRAP, [0.5, 0.2])  # not sorted
    with pytest.raises(HierlocError):
        stratified_indices(TRAP, [0.1, -0.1, 0.2])
    with pytest.raises(HierlocError):
        residual_indices(TRAP, [0.5])  # needs exactly residual_count = 2
    with pytest.raises(HierlocError):
        systematic_resample(TRAP, np.random.default_rng(0), n=0)


# ----------------------------------------------------------------------- log space


def test_log_sum_exp_and_normalize():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(4, 6)) * 50
    assert np.isclose(log_sum_exp(a), sp_logsumexp(a))
    assert np.allclose(log_sum_exp(a, axis=1), sp_logsumexp(a, axis=1))
    assert log_sum_exp([-np.inf, -np.inf]) == -np.inf
    assert np.isclose(log_sum_exp([1e308, 1e308]), 1e308)
    lw = np.array([-np.inf, 1000.0, 1001.0, -1e308])
    n = normalize_log(lw)
    assert np.isclose(np.exp(n).sum(), 1.0) and n[0] == -np.inf and not np.isnan(n).any()
    with pytest.raises(HierlocError):
        normalize_log([-np.inf, -np.inf])
    with pytest.raises(HierlocError):
        normalize_log([0.0, np.nan])


def test_effective_sample_size():
    rng = np.random.default_rng(10)
    assert np.isclose(effective_sample_size(np.zeros(50)), 50)
    assert np.isclose(effective_sample_size([0.0, -np.inf, -np.inf]), 1.0)
    lw = rng.normal(size=30) * 2
    w = np.exp(lw) / np.exp(lw).sum()
    assert np.isclose(effective_sample_size(lw), 1 / np.sum(w ** 2))
    assert np.isclose(effective_sample_size(lw + 1e6), effective_sample_size(lw))
    with pytest.raises(HierlocError):
        effective_sample_size([np.inf, 0.0])
