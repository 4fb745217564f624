"""Kidnap posterior (the transition floor as the model of a teleport) and the particle filter's
relocalization mixture: slow-loop oracles, the parts adding up to the aspect filter, planted
traverses that must not flag (aspect boundaries crossed) and teleports that must."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import (
    AspectFilter,
    ErrorLikelihood,
    KidnapPosterior,
    TransitionModel,
)
from tests.test_bayes_particles import planted_corridor


def chain(a):
    adj = np.zeros((a, a), bool)
    i = np.arange(a - 1)
    adj[i, i + 1] = adj[i + 1, i] = True
    return adj


def random_model(rng, a=6, floor=2e-3):
    adj = rng.random((a, a)) < 0.4
    adj = adj | adj.T
    return TransitionModel(adj, rng.uniform(0.5, 3.0, a), floor=floor)


# ----------------------------------------------------------------------- oracles


def test_kidnap_prior_is_the_floor_share_of_every_entry():
    rng = np.random.default_rng(0)
    for floor in (0.0, 1e-3, 0.05):
        m = random_model(rng, 7, floor)
        k = m.kidnap_prior
        assert k == pytest.approx(7 * floor / (1 + 7 * floor))
        for d in (0.0, 0.3, 5.0, None):
            t = m.matrix(d)
            walk = (t - k / 7) / (1 - k)
            assert walk.min() >= -1e-15
            assert np.allclose(walk.sum(axis=1), 1.0)
            # the walk is the floor-free model
            assert np.allclose(walk, TransitionModel(m.adjacency, m.extent, 0.0).matrix(d))


def test_one_frame_kidnap_posterior_formula():
    rng = np.random.default_rng(1)
    m = random_model(rng)
    f = AspectFilter(m, prior=rng.dirichlet(np.ones(6)))
    for _ in range(20):
        before = f.posterior
        f.predict(0.4)
        prior = before @ m.matrix(0.4)
        ll = rng.normal(0, 3, 6)
        f.update(ll)
        L = np.exp(ll)
        expect = m.kidnap_prior * L.mean() / (prior @ L)
        assert f.last_kidnap_posterior == pytest.approx(expect, rel=1e-9)
        assert 0.0 <= f.last_kidnap_posterior <= 1.0
    f.update(rng.normal(0, 1, 6))   # no prediction before it: no arrival to explain
    assert f.last_kidnap_posterior == 0.0


def slow_recent_arrival(model, prior, dists, lls, window):
    """Forward pass over the augmented state (aspect, age) with age in 1..window (arrived
    through the floor that many frames ago) or window + 1 (no recent arrival), with an
    explicit transition built entry by entry; returns P(age <= window | z_1..t) per frame."""
    a = model.n_aspects
    k = model.kidnap_prior
    none = window + 1
    belief = {(i, none): prior[i] for i in range(a)}
    out = []
    for d, ll in zip(dists, lls, strict=True):
        w = (model.matrix(d) - k / a) / (1 - k)
        new = {(j, g): 0.0 for j in range(a) for g in range(1, none + 1)}
        for (i, age), p in belief.items():
            for j in range(a):
                new[(j, 1)] += p * k / a                     # a teleport now
                nxt = none if age >= window else age + 1     # else the walk, one frame older
                new[(j, nxt)] += p * (1 - k) * w[i, j]
        tot = 0.0
        for (j, g) in new:
            new[(j, g)] *= np.exp(ll[j])
            tot += new[(j, g)]
        belief = {key: v / tot for key, v in new.items()}
        out.append(sum(v for (j, g), v in belief.items() if g <= window))
    return np.array(out)


@pytest.mark.parametrize("window", [1, 2, 4])
def test_recent_arrival_matches_augmented_state_loop_and_the_filter(window):
    rng = np.random.default_rng(2 + window)
    model = random_model(rng, 5, floor=0.01)
    prior = rng.dirichlet(np.ones(5))
    dists = rng.uniform(0, 2, 25)
    lls = rng.normal(0, 2.5, (25, 5))
    f = AspectFilter(model, prior=prior)
    kp = KidnapPosterior(5, window=window, prior=prior)
    got = []
    for d, ll in zip(dists, lls, strict=True):
        t = model.matrix(d)
        f.predict(d)
        f.update(ll)
        _, p = kp.step(t, model.kidnap_prior, ll)
        got.append(p)
        assert np.allclose(kp.belief, f.posterior, atol=1e-12)   # the parts add up
        assert np.isclose(kp.parts.sum(), 1.0)
        if window == 1:
            assert p == pytest.approx(f.last_kidnap_posterior, rel=1e-9)
    assert np.allclose(got, slow_recent_arrival(model, prior, dists, lls, window), atol=1e-12)


def test_kidnap_posterior_edge_cases():
    m = TransitionModel(chain(4), np.ones(4), floor=1e-3)
    kp = KidnapPosterior(4)
    t = m.matrix(0.5)
    # uninformative frames (equal, all -inf, a +inf) never make a kidnapping probable
    for ll in (np.zeros(4), np.full(4, -np.inf), np.array([0.0, np.inf, 0.0, 0.0])):
        flag, p = kp.step(t, m.kidnap_prior, ll)
        assert not flag and 0.0 <= p <= 1.5 * 3 * m.kidnap_prior   # ~ window * k
        assert np.isclose(kp.belief.sum(), 1.0) and np.all(np.isfinite(kp.belief))
    with pytest.raises(HierlocError):
        kp.step(t, m.kidnap_prior, np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(HierlocError):
        kp.step(t[:3], m.kidnap_prior, np.zeros(4))
    with pytest.raises(HierlocError):
        kp.step(t, 1.0, np.zeros(4))
    for kw in (dict(window=0), dict(level=1.0), dict(level=0.0), dict(prior=[1, 0, 0]),
               dict(confirm=0), dict(confirm=1), dict(confirm="yes")):
        with pytest.raises(HierlocError):
            KidnapPosterior(4, **kw)


# ----------------------------------------------------------------------- planted traverses


def planted_chain_run(seed, kidnap_at=None, n=80, a=10, ext=10.0, step=0.5, noise=1.0,
                      spike_at=None, confirm=True, outlier=0.01):
    """A robot walks a chain of ``a`` aspects (``ext`` m each, ``step`` m per frame), the
    errors of every frame are ``|aspect - truth| + 1 + N(0, noise^2)``, the likelihood is
    calibrated on training errors of the same kind.  With ``kidnap_at`` the robot is carried
    from where it is to 45 m further on (no odometry of the carry); with ``spike_at`` that one
    frame alone shows the view from 45 m further on.  Returns the flags, the posteriors, the
    frames at which the walk crossed an aspect boundary and the frames at which
    :attr:`KidnapPosterior.confirmed` was set."""
    rng = np.random.default_rng(seed)
    tr_lab = np.repeat(np.arange(a), 30)
    tr_err = np.abs(np.arange(a)[None, :] - tr_lab[:, None]) + 1.0 \
        + rng.normal(0, noise, (len(tr_lab), a))
    lik = ErrorLikelihood.calibrate(tr_err, tr_lab, outlier=outlier)
    model = TransitionModel(chain(a), np.full(a, ext), floor=1e-3)
    f = AspectFilter(model)
    kp = KidnapPosterior(a, confirm=confirm)
    x = 3.0
    flags, post, crossings, confirmed = [], [], [], []
    for t in range(n):
        if t == kidnap_at:
            x += 45.0
        before = int(x // ext)
        x += step
        if int(x // ext) != before and t != kidnap_at:
            crossings.append(t)
        seen = int((x + 45.0) // ext) if t == spike_at else int(x // ext)
        err = np.abs(np.arange(a) - seen) + 1.0 + rng.normal(0, noise, a)
        ll = lik.log_likelihood(err)
        t_mat = model.matrix(step)
        f.predict(step)
        f.update(ll)
        flag, p = kp.step(t_mat, model.kidnap_prior, ll)
        flags.append(flag)
        post.append(p)
        if kp.confirmed:
            confirmed.append(t)
    return np.array(flags), np.array(post), crossings, confirmed


def test_clean_traverse_across_aspect_boundaries_never_flags():
    for seed in range(6):
        flags, post, crossings, _ = planted_chain_run(seed)
        assert len(crossings) >= 3            # the walk does cross aspect boundaries
        assert not flags.any(), (seed, np.flatnonzero(flags))
        assert post.max() < 0.5


def test_teleport_is_flagged_within_two_frames_once():
    for seed in range(6):
        flags, post, _, confirmed = planted_chain_run(seed, kidnap_at=40)
        f = np.flatnonzero(flags)
        assert f.size == 1 and 40 <= f[0] <= 41, (seed, f)
        assert not flags[:40].any()
        assert post[f[0]] > 0.5
        # reported once, on the next frame, which is still above the level
        assert confirmed == [f[0] + 1], (seed, confirmed)
        assert post[f[0] + 1] > 0.5
    for seed in range(3):
        flags, _, _, confirmed = planted_chain_run(seed, kidnap_at=40, confirm=False)
        assert confirmed == np.flatnonzero(flags).tolist()


def test_one_odd_frame_acts_but_is_not_reported():
    """One frame that looks like a place 45 m away lifts the posterior above the level for
    that frame only: the flag to act on is raised, the report is not, since the next frame
    puts the posterior back below the level and the belief back where it was.  With
    confirm=False it would be reported."""
    sharp = dict(spike_at=40, noise=0.5, outlier=1e-3)   # one frame can carry ~0.9
    for seed in range(6):
        flags, post, _, confirmed = planted_chain_run(seed, **sharp)
        assert flags[40] and post[40] > 0.5   # the spike does cross the level
        assert not flags[:40].any() and not flags[41:].any()
        assert post[41] < 0.5
        assert confirmed == [], (seed, confirmed)
        _, _, _, confirmed = planted_chain_run(seed, confirm=False, **sharp)
        assert confirmed == [40]


def test_confirmation_is_the_one_frame_lag_posterior():
    """The extra part changes neither the posterior nor the belief, and the report is decided
    by the posterior of an arrival 2 .. window + 1 frames ago, the same as a filter with a
    window one longer holds in its parts K_2 .. K_window+1."""
    rng = np.random.default_rng(11)
    for window in (1, 3):
        model = random_model(rng, 5, floor=0.02)
        a = KidnapPosterior(5, window=window)                       # confirm=True
        b = KidnapPosterior(5, window=window, confirm=False)
        c = KidnapPosterior(5, window=window + 1, confirm=False)
        flagged = False
        for _ in range(60):
            d = rng.uniform(0, 2)
            ll = rng.normal(0, 3.0, 5)
            t = model.matrix(d)
            fa, pa = a.step(t, model.kidnap_prior, ll)
            fb, pb = b.step(t, model.kidnap_prior, ll)
            c.step(t, model.kidnap_prior, ll)
            assert fa == fb and pa == pytest.approx(pb, abs=1e-12)
            assert np.allclose(a.belief, b.belief, atol=1e-12)
            assert np.allclose(a.parts, b.parts, atol=1e-12)
            lag = c.parts[2:].sum()
            assert a.confirmed == (flagged and lag > a.level)
            flagged = fa
            assert b.confirmed == fb


def test_report_waits_for_the_next_frame():
    """A frame of aspect 3 after ten of aspect 0 (two hops away) raises the flag to act on but
    no report; the next frame decides: back at aspect 0, nothing is reported, still at 3, the
    kidnapping is, once.  (A next frame whose posterior of an arrival in ITS window has fallen
    while the lagged one has not is the teleport of test_localize's planted map.)"""
    m = TransitionModel(chain(4), np.ones(4), floor=1e-3)
    t = m.matrix(0.5)
    near0 = np.log(np.array([0.97, 0.01, 0.01, 0.01]))
    at3 = np.log(np.array([1e-3, 1e-3, 1e-3, 0.997]))
    for second, reported in ((near0, False), (at3, True)):
        kp = KidnapPosterior(4)
        for _ in range(10):
            kp.step(t, m.kidnap_prior, near0)
        assert not kp.confirmed and int(np.argmax(kp.belief)) == 0
        flag, p = kp.step(t, m.kidnap_prior, at3)   # aspect 3: two hops away
        assert flag and p > 0.5 and not kp.confirmed
        kp.step(t, m.kidnap_prior, second)
        assert kp.confirmed == reported
        assert (int(np.argmax(kp.belief)) != 0) == reported
        kp.step(t, m.kidnap_prior, second)
        assert not kp.confirmed                      # once per excursion


# ----------------------------------------------------------------------- particles


def test_arrival_posterior_formula_and_no_op_while_tracking():
    rng = np.random.default_rng(5)
    u, off, app, proj, pf, scale = planted_corridor(rng, 0.3)
    x = 2.0
    for t in range(30):
        x += 0.125 / scale
        pf.predict((0.125, 0.0, 0.0), 0.3, scale, rng=rng)
        d = np.linalg.norm(proj - (app(x) + rng.normal(0, 0.3, 3)), axis=1)
        fll = pf.frame_log_likelihood(d)
        w = pf.weights
        pll = fll[pf.nearest_frames]
        eps = 0.01
        pf.update(d, rng, arrival=eps, arrival_level=0.5)
        expect = eps * np.exp(fll).mean() / ((1 - eps) * (w @ np.exp(pll))
                                              + eps * np.exp(fll).mean())
        assert pf.last_arrival_posterior == pytest.approx(expect, rel=1e-9)
        if t >= 10:      # tracking: an arrival from anywhere is improbable
            assert pf.last_arrival_posterior < 0.5
    with pytest.raises(HierlocError):
        pf.update(d, rng, arrival=1.0)
    with pytest.raises(HierlocError):
        pf.update(d, rng, arrival=-0.1)


def test_arrival_mixture_recovers_a_teleport_inside_the_aspect():
    """The corridor of test_bayes_kidnap: the robot is carried 13 frames ahead at frame 30; the
    particles alone stay lost there, with the arrival mixture they are back within a few
    frames."""
    for seed in range(4):
        rng = np.random.default_rng(seed)
        u, off, app, proj, pf, scale = planted_corridor(rng, 0.3)
        x, err, arr = 2.0, [], []
        for t in range(60):
            if t == 30:
                x = 30.0
            x += (0.125 + rng.normal(0, 0.01)) / scale
            pf.predict((0.125, 0.0, 0.0), 0.3 + rng.normal(0, 0.02), scale, rng=rng)
            d = np.linalg.norm(proj - (app(x) + rng.normal(0, 0.3, 3)), axis=1)
            pf.update(d, rng, arrival=0.01, arrival_level=0.5)
            arr.append(pf.last_arrival_posterior)
            err.append(np.linalg.norm(pf.estimate().position - (x * u + off)))
        err = np.array(err)
        assert np.max(err[20:30]) < 1.5
        assert max(arr[10:30]) < 0.5                  # no reset while tracking
        assert max(arr[30:36]) > 0.5                  # the teleport makes one
        assert np.mean(err[-10:]) < 1.0
