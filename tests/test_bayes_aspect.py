"""Aspect filter: transition matrices, predict/update oracles (explicit loop, filterpy on a
ring), proper-distribution invariants (hypothesis), calibration of the error likelihood."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from filterpy import discrete_bayes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierloc._util import HierlocError
from hierloc.bayes import AspectFilter, ErrorLikelihood, TransitionModel


def ring(a: int, directed: bool = False) -> np.ndarray:
    adj = np.zeros((a, a), bool)
    i = np.arange(a)
    adj[i, (i + 1) % a] = True
    if not directed:
        adj[i, (i - 1) % a] = True
    return adj


def chain(a: int) -> np.ndarray:
    adj = np.zeros((a, a), bool)
    i = np.arange(a - 1)
    adj[i, i + 1] = adj[i + 1, i] = True
    return adj


def random_graph(a: int, rng) -> np.ndarray:
    adj = rng.random((a, a)) < 0.3
    adj = adj | adj.T
    adj[0, :] = False  # an isolated aspect
    adj[:, 0] = False
    return adj


def assert_proper(p):
    assert not np.isnan(p).any()
    assert np.all(p >= 0)
    assert np.isclose(p.sum(), 1.0, atol=1e-12)


# ----------------------------------------------------------------------- transition model


def test_matrix_formula_and_rows():
    rng = np.random.default_rng(0)
    a = 9
    adj = random_graph(a, rng)
    ext = rng.uniform(1, 5, a)
    d = 1.7
    t0 = TransitionModel(adj, ext, floor=0.0).matrix(d)
    deg = adj.sum(1) - np.diag(adj)
    for i in range(a):
        stay = np.exp(-d / ext[i]) if deg[i] else 1.0
        assert np.isclose(t0[i, i], stay)
        for j in range(a):
            if j != i:
                want = (1 - stay) / deg[i] if adj[i, j] else 0.0
                assert np.isclose(t0[i, j], want)
    fl = 1e-3
    t = TransitionModel(adj, ext, floor=fl).matrix(d)
    assert np.allclose(t.sum(1), 1.0)
    assert np.allclose(t, (t0 + fl) / (1 + a * fl))
    assert t.min() > 0


def test_matrix_limits_and_default_step():
    a = 5
    m = TransitionModel(chain(a), np.full(a, 4.0), floor=0.0)
    assert np.allclose(m.matrix(0.0), np.eye(a))
    far = m.matrix(1e6)
    assert np.allclose(np.diag(far), 0.0)  # everyone left
    assert np.isclose(far[0, 1], 1.0) and np.isclose(far[2, 1], 0.5)
    assert m.step_without_odometry == pytest.approx(1.0)  # 0.25 * median extent
    assert np.allclose(m.matrix(None), m.matrix(1.0))
    m2 = TransitionModel(chain(a), np.full(a, 4.0), default_step=2.0)
    assert np.allclose(m2.matrix(), m2.matrix(2.0))


@pytest.mark.parametrize("kw", [dict(adjacency=np.zeros((3, 2), bool), extent=np.ones(3)),
                                dict(adjacency=np.eye(3, dtype=bool), extent=np.ones(2)),
                                dict(adjacency=np.eye(3, dtype=bool), extent=[1, 0, 1]),
                                dict(adjacency=np.full((2, 2), 2), extent=[1, 1]),
                                dict(adjacency=np.eye(2, dtype=bool), extent=[1, 1], floor=-1),
                                dict(adjacency=np.eye(2, dtype=bool), extent=[1, 1],
                                     default_step=np.nan)])
def test_transition_bad_input(kw):
    with pytest.raises(HierlocError):
        TransitionModel(**kw)


def test_bad_distance():
    m = TransitionModel(chain(3), np.ones(3))
    for d in (-1.0, np.nan, np.inf, "x"):
        with pytest.raises(HierlocError):
            m.matrix(d)


# ----------------------------------------------------------------------- predict oracles


def test_predict_equals_explicit_loop():
    rng = np.random.default_rng(1)
    a = 11
    model = TransitionModel(random_graph(a, rng), rng.uniform(0.5, 3, a), floor=2e-3)
    p = rng.dirichlet(np.ones(a))
    f = AspectFilter(model, prior=p)
    f.predict(0.8)
    t = model.matrix(0.8)
    want = np.zeros(a)
    for i in range(a):
        for j in range(a):
            want[i] += p[j] * t[j, i]
    assert np.allclose(f.posterior, want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("floor", [0.0, 1e-2])
def test_predict_equals_filterpy_on_ring(floor):
    a, d, ext = 7, 0.9, 2.0
    rng = np.random.default_rng(2)
    p = rng.dirichlet(np.ones(a))
    s = np.exp(-d / ext)
    # undirected ring: half of the leaving mass to each side
    f = AspectFilter(TransitionModel(ring(a), np.full(a, ext), floor=floor), prior=p)
    f.predict(d)
    if floor == 0:
        kernel = [(1 - s) / 2, s, (1 - s) / 2]
    else:
        t = np.zeros(a)  # circulant row: t[k] = T[j, j + k]
        t[0], t[1], t[-1] = s, (1 - s) / 2, (1 - s) / 2
        t = (t + floor) / (1 + a * floor)
        kernel = t[(np.arange(a) - a // 2) % a]
    want = discrete_bayes.predict(p.copy(), 0, kernel, mode="wrap")
    assert np.allclose(f.posterior, want, atol=1e-14)
    # directed ring (one way only): a shift by one with probability 1 - s, an asymmetric kernel
    g = AspectFilter(TransitionModel(ring(a, directed=True), np.full(a, ext), floor=floor),
                     prior=p)
    g.predict(d)
    if floor == 0:
        want = discrete_bayes.predict(p.copy(), 1, [s, 1 - s, 0.0], mode="wrap")
    else:
        t = np.zeros(a)
        t[0], t[1] = s, 1 - s
        t = (t + floor) / (1 + a * floor)
        want = discrete_bayes.predict(p.copy(), 0, t[(np.arange(a) - a // 2) % a], mode="wrap")
    assert np.allclose(g.posterior, want, atol=1e-14)


def test_update_equals_filterpy_update():
    rng = np.random.default_rng(3)
    a = 8
    p = rng.dirichlet(np.ones(a))
    lik = rng.uniform(0.01, 2, a)
    f = AspectFilter(TransitionModel(ring(a), np.ones(a)), prior=p)
    ev = f.update(np.log(lik))
    assert np.allclose(f.posterior, discrete_bayes.update(lik, p.copy()))
    assert np.isclose(ev, np.log(np.sum(p * lik)))
    assert np.isclose(f.last_log_evidence_ratio, np.log(np.sum(p * lik)) - np.log(lik.max()))


# ----------------------------------------------------------------------- invariants

_vals = st.one_of(st.floats(-1e308, 1e308, allow_nan=False, allow_infinity=False),
                  st.just(-np.inf), st.just(np.inf), st.sampled_from([0.0, -1e300, 1e300]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.lists(_vals, min_size=6, max_size=6),
                          st.one_of(st.none(), st.floats(0, 1e6))), min_size=1, max_size=8),
       st.sampled_from([0.0, 1e-3]))
def test_posterior_always_proper(steps, floor):
    model = TransitionModel(chain(6), np.array([1.0, 2, 3, 1, 0.5, 4]), floor=floor)
    f = AspectFilter(model)
    for ll, dist in steps:
        f.predict(dist)
        assert_proper(f.posterior)
        f.update(np.array(ll))
        assert_proper(f.posterior)
        assert not np.isnan(f.log_posterior).any()
        assert not np.isnan(f.last_log_evidence)


_errs = st.one_of(st.floats(-1e308, 1e308, allow_nan=False, allow_infinity=False),
                  st.just(np.inf), st.sampled_from([0.0, 1.0, 1e300]))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.lists(_errs, min_size=5, max_size=5),
                          st.floats(0, 1e308).map(lambda v: [v] * 5)),  # equal: black image
                min_size=1, max_size=6))
def test_posterior_proper_through_error_likelihood(frames):
    rng = np.random.default_rng(0)
    tr_lab = np.repeat(np.arange(5), 10)
    tr_err = np.abs(np.arange(5)[None, :] - tr_lab[:, None]) + rng.uniform(0, 1, (50, 5))
    lk = ErrorLikelihood.calibrate(tr_err, tr_lab)
    f = AspectFilter(TransitionModel(ring(5), np.ones(5)))
    for e in frames:
        ll = lk.log_likelihood(np.array(e))
        assert not np.isnan(ll).any() and np.isclose(np.exp(ll).sum(), 1.0)
        f.predict(None)
        f.update(ll)
        assert_proper(f.posterior)
        assert np.isfinite(f.last_log_evidence)


def test_special_likelihoods():
    a = 5
    rng = np.random.default_rng(4)
    p = rng.dirichlet(np.ones(a))
    f = AspectFilter(TransitionModel(chain(a), np.ones(a)), prior=p)
    f.update(np.full(a, -np.inf))  # nothing explains the frame: belief kept
    assert np.allclose(f.posterior, p) and f.last_log_evidence == -np.inf
    f.update(np.full(a, 123.4))  # all equal (a black image): belief kept
    assert np.allclose(f.posterior, p)
    assert f.last_log_evidence == pytest.approx(123.4)
    assert f.last_log_evidence_ratio == pytest.approx(0.0, abs=1e-12)
    f.update(np.array([1e308, -1e308, 1e308, 0.0, -np.inf]))  # huge: onto 0 and 2
    assert np.allclose(f.posterior, np.array([p[0], 0, p[2], 0, 0]) / (p[0] + p[2]))
    f.reset(p)
    f.update(np.array([0.0, np.inf, 0.0, np.inf, 0.0]))  # +inf: certainly 1 or 3
    assert np.allclose(f.posterior, np.array([0, p[1], 0, p[3], 0]) / (p[1] + p[3]))
    for bad in (np.array([0.0, np.nan, 0, 0, 0]), np.zeros(4)):
        with pytest.raises(HierlocError):
            f.update(bad)


def test_zero_prior_where_likelihood_is_restarts_from_likelihood():
    a = 4
    f = AspectFilter(TransitionModel(chain(a), np.ones(a), floor=0.0), prior=[1, 0, 0, 0])
    f.update(np.array([-np.inf, 0.0, np.log(3.0), -np.inf]))
    assert np.allclose(f.posterior, [0, 0.25, 0.75, 0])


def test_flatten_and_prior_validation():
    a = 4
    p = np.array([0.7, 0.1, 0.2, 0.0])
    f = AspectFilter(TransitionModel(chain(a), np.ones(a)), prior=p)
    f.flatten(0.4)
    assert np.allclose(f.posterior, 0.6 * p + 0.4 / a)
    f.flatten(1.0)
    assert np.allclose(f.posterior, 0.25)
    for bad in ([1, 0, 0], [1, -1, 1, 1], [0, 0, 0, 0], [np.nan, 1, 1, 1]):
        with pytest.raises(HierlocError):
            AspectFilter(TransitionModel(chain(a), np.ones(a)), prior=bad)
    with pytest.raises(HierlocError):
        f.flatten(1.5)


# ----------------------------------------------------------------------- likelihood


def planted_errors(n, a, temp, rng):
    """Errors and labels drawn from the softmax model itself at temperature ``temp``."""
    e = rng.uniform(0, 10, (n, a))
    logits = -e / temp
    prob = np.exp(logits - logits.max(1, keepdims=True))
    prob /= prob.sum(1, keepdims=True)
    lab = np.array([rng.choice(a, p=q) for q in prob])
    return e, lab


def test_calibration_recovers_planted_temperature():
    rng = np.random.default_rng(5)
    for temp in (0.5, 2.0):
        e, lab = planted_errors(3000, 5, temp, rng)
        lk = ErrorLikelihood.calibrate(e, lab, outlier=0.0)
        assert lk.temperature == pytest.approx(temp, rel=0.12)


def test_calibration_scales_with_errors_and_stays_finite_when_separable():
    rng = np.random.default_rng(6)
    e, lab = planted_errors(500, 4, 1.0, rng)
    a = ErrorLikelihood.calibrate(e, lab)
    b = ErrorLikelihood.calibrate(e * 37.0, lab)
    assert b.temperature == pytest.approx(37.0 * a.temperature, rel=1e-4)
    assert b.tau == pytest.approx(a.tau, rel=1e-4)
    # separable training set (own aspect always best): finite positive temperature, confident
    lab2 = e.argmin(1)
    c = ErrorLikelihood.calibrate(e, lab2)
    assert 0 < c.temperature < np.inf
    ll = c.log_likelihood(e)
    assert np.mean(ll.argmax(1) == lab2) == 1.0
    assert np.mean(np.exp(ll[np.arange(len(lab2)), lab2])) > 0.8


def test_log_likelihood_properties():
    rng = np.random.default_rng(7)
    e, lab = planted_errors(400, 6, 1.0, rng)
    lk = ErrorLikelihood.calibrate(e, lab, outlier=0.02)
    ll = lk.log_likelihood(np.array([0.1, 3, 3, 5, 9, 9]))
    assert np.isclose(np.exp(ll).sum(), 1.0) and ll.argmax() == 0
    assert np.all(ll >= np.log(0.02 / 6) - 1e-12)  # the outlier floor bounds any ratio
    assert np.allclose(lk.log_likelihood(np.full(6, 4.2)), np.log(1 / 6))  # black image
    assert np.allclose(lk.log_likelihood(np.full(6, np.inf)), np.log(1 / 6))
    inf1 = lk.log_likelihood(np.array([1.0, np.inf, 2, 2, 2, 2]))
    assert np.isclose(inf1[1], np.log(0.02 / 6)) and not np.isnan(inf1).any()
    assert lk.log_likelihood(e[:3]).shape == (3, 6)
    # surprise: empirical CDF of the own-aspect training errors at the best error
    own = np.sort(e[np.arange(len(lab)), lab])
    assert lk.surprise(np.full(6, own[-1] + 1)) == 1.0
    assert lk.surprise(np.full(6, -1.0)) == 0.0
    assert lk.surprise(np.full(6, own[200])) == pytest.approx(200 / 400)
    with pytest.raises(HierlocError):
        lk.log_likelihood(np.zeros(5))
    with pytest.raises(HierlocError):
        lk.log_likelihood(np.array([np.nan, 1, 1, 1, 1, 1]))


def test_round_trip_and_validation():
    rng = np.random.default_rng(9)
    e, lab = planted_errors(100, 3, 1.0, rng)
    lk = ErrorLikelihood.calibrate(e, lab)
    back = ErrorLikelihood.from_dict(json.loads(json.dumps(lk.to_dict())))
    assert np.array_equal(back.log_likelihood(e), lk.log_likelihood(e))
    assert back.surprise(e[0]) == lk.surprise(e[0])
    for kw in (dict(tau=0.0), dict(scale=np.nan), dict(outlier=1.0), dict(n_aspects=0),
               dict(own_errors=np.array([]))):
        with pytest.raises(HierlocError):
            dataclasses.replace(lk, **kw)
    with pytest.raises(HierlocError):
        ErrorLikelihood.from_dict({"tau": 1.0})


def test_calibrate_bad_input():
    e = np.ones((4, 3))
    for args in ((e, [0, 1, 2]), (e, [0, 1, 2, 3]), (e[0], [0]), (e * np.nan, [0, 0, 0, 0]),
                 (e, [0.5, 1, 1, 1])):
        with pytest.raises(HierlocError):
            ErrorLikelihood.calibrate(*args)
    with pytest.raises(HierlocError):
        ErrorLikelihood.calibrate(e, [0, 1, 2, 0], outlier=1.0)


# ----------------------------------------------------------------------- tracking


def _walk(seed, tau_factor=1.0):
    """A walk along a chain of 8 aspects (10 m each, 0.5 m per frame) with noisy robust errors
    (own aspect 1, k aspects away 1 + k, noise sd 1); returns (single-frame argmin accuracy,
    filter MAP accuracy).  The likelihood is calibrated on training errors of the same kind."""
    rng = np.random.default_rng(seed)
    a, ext, step, sd = 8, 10.0, 0.5, 1.0
    truth = np.minimum((np.arange(0, a * ext, step) // ext).astype(int), a - 1)
    tr_lab = np.repeat(np.arange(a), 40)
    tr_err = np.abs(np.arange(a)[None, :] - tr_lab[:, None]) + 1.0 \
        + rng.normal(0, sd, (len(tr_lab), a))
    lk = ErrorLikelihood.calibrate(tr_err, tr_lab)
    if tau_factor != 1.0:
        lk = dataclasses.replace(lk, tau=lk.tau * tau_factor)
    f = AspectFilter(TransitionModel(chain(a), np.full(a, ext)))
    hits_f = hits_1 = 0
    for t in truth:
        err = np.abs(np.arange(a) - t) + 1.0 + rng.normal(0, sd, a)
        f.predict(step)
        f.update(lk.log_likelihood(err))
        assert_proper(f.posterior)
        hits_f += f.map_estimate == t
        hits_1 += int(np.argmin(err)) == t
    return hits_1 / len(truth), hits_f / len(truth)


def test_filter_beats_single_frame_argmin_on_a_planted_walk():
    """The filter's MAP is right far more often than the per-frame least error (Štivec et al.'s
    single-frame rule), and the calibrated temperature beats a 4x colder or hotter one."""
    res = np.array([_walk(s) for s in range(4)])
    single, filt = res.mean(axis=0)
    assert single < 0.7
    assert filt > 0.78 and filt > single + 0.12
    for factor in (0.25, 4.0):
        other = np.mean([_walk(s, factor)[1] for s in range(4)])
        assert other < filt
