"""Kidnap detector (augmented-MCL averages): oracle averages, sudden drops flagged within a
few frames, stationary streams never flagged, and a kidnapped aspect filter that recovers."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import (
    AspectFilter,
    ErrorLikelihood,
    KidnapDetector,
    KidnapParams,
    TransitionModel,
)
from tests.test_bayes_particles import planted_corridor


def stream(rng, n, sd, drop_at=None, drop=0.0):
    """Log evidence bounded above by 0 (as normalized likelihoods give): -|N(0, sd^2)|,
    lowered by ``drop`` nats from ``drop_at`` on."""
    e = -np.abs(rng.normal(0.0, sd, n))
    if drop_at is not None:
        e[drop_at:] -= drop
    return e


def first_flag(det, e):
    for t, v in enumerate(e):
        flag, frac = det.step(v)
        if flag:
            return t, frac
    return None, 0.0


def test_averages_match_linear_oracle():
    rng = np.random.default_rng(0)
    e = rng.normal(-1, 0.5, 50)
    p = KidnapParams(alpha_slow=0.05, alpha_fast=0.4)
    det = KidnapDetector(p)
    slow = fast = np.exp(e[0])
    det.step(e[0])
    for v in e[1:]:
        slow += p.alpha_slow * (np.exp(v) - slow)
        fast += p.alpha_fast * (np.exp(v) - fast)
        det.step(v)
        assert det.log_w_slow == pytest.approx(np.log(slow), abs=1e-12)
        assert det.ratio == pytest.approx(fast / slow, rel=1e-10)
    # the log-domain averages do not care about the magnitude of the evidence
    det2 = KidnapDetector(p)
    for v in e:
        det2.step(v + 1e5)
    assert det2.ratio == pytest.approx(det.ratio, rel=1e-9)


@pytest.mark.parametrize("sd", [0.5, 1.0, 1.5])
def test_never_flags_on_stationary_streams(sd):
    for seed in range(5):
        det = KidnapDetector()
        t, _ = first_flag(det, stream(np.random.default_rng(seed), 5000, sd))
        assert t is None, (sd, seed, t)


def test_isolated_bad_frames_never_flag():
    rng = np.random.default_rng(1)
    e = stream(rng, 3000, 0.7)
    e[::7] = -1e6  # one hopeless frame in seven
    e[3::50] = -np.inf  # and some zero-likelihood ones
    assert first_flag(KidnapDetector(), e)[0] is None


@pytest.mark.parametrize("sd,drop", [(0.5, 3.0), (1.0, 4.0), (1.5, 6.0)])
def test_flags_sudden_drop_within_a_few_frames(sd, drop):
    lat = []
    for seed in range(10):
        det = KidnapDetector()
        e = stream(np.random.default_rng(100 + seed), 400, sd, drop_at=300, drop=drop)
        t, frac = first_flag(det, e)
        assert t is not None and t >= 300, (seed, t)
        lat.append(t - 300)
        assert 0.9 <= frac <= 1.0  # inject_fraction = 1 - w_fast / w_slow
    assert max(lat) <= 5


def test_implausible_trigger_and_reset():
    det = KidnapDetector(KidnapParams(implausible_patience=3, implausible_inject=0.5))
    for _ in range(20):
        assert det.step(-0.1) == (False, 0.0)
    assert not det.step(-0.1, implausible=True)[0]
    assert not det.step(-0.1, implausible=True)[0]
    assert not det.step(-0.1, implausible=False)[0]  # the run is broken
    det.step(-0.1, True)
    det.step(-0.1, True)
    flag, frac = det.step(-0.1, True)
    assert flag and frac == pytest.approx(0.5)
    det.reset()
    assert det.ratio == 1.0 and det.n_steps == 0 and det.log_w_slow is None


def test_bad_input():
    det = KidnapDetector()
    for bad in (np.nan, np.inf, "x"):
        with pytest.raises(HierlocError):
            det.step(bad)
    for kw in (dict(alpha_slow=0.5, alpha_fast=0.5), dict(alpha_fast=0.0),
               dict(threshold=1.5), dict(implausible_patience=0)):
        with pytest.raises(HierlocError):
            KidnapParams(**kw)


def test_kidnapped_aspect_filter_no_false_alarm_and_recovers():
    """A robot walks a chain of 10 aspects and is carried from aspect 2 to aspect 8 (no
    odometry of the carry).  The detector, fed the filter's real evidence stream, never flags
    before the kidnapping, and the MAP is back on the true aspect within a few frames.  (On
    the aspect level the transition floor and the likelihood's outlier floor already allow
    this without the detector, see the particle test below for where injection matters.)"""

    def chain(a):
        adj = np.zeros((a, a), bool)
        i = np.arange(a - 1)
        adj[i, i + 1] = adj[i + 1, i] = True
        return adj

    def run(use_detector, seed):
        rng = np.random.default_rng(seed)
        a, ext, step = 10, 10.0, 0.5
        tr_lab = np.repeat(np.arange(a), 30)
        tr_err = np.abs(np.arange(a)[None, :] - tr_lab[:, None]) + 1.0 \
            + rng.normal(0, 1.0, (len(tr_lab), a))
        lk = ErrorLikelihood.calibrate(tr_err, tr_lab)
        f = AspectFilter(TransitionModel(chain(a), np.full(a, ext), floor=1e-4))
        det = KidnapDetector()
        pos = np.r_[np.arange(10.0, 29.0, step), np.arange(80.0, 95.0, step)]
        kidnap_at = int(np.sum(pos < 29.0))
        found = None
        for t, x in enumerate(pos):
            truth = int(x // ext)
            f.predict(step)
            err = np.abs(np.arange(a) - truth) + 1.0 + rng.normal(0, 1.0, a)
            f.update(lk.log_likelihood(err))
            if use_detector:
                flag, frac = det.step(f.last_log_evidence)
                assert t >= kidnap_at or not flag  # no false alarm before the kidnapping
                if flag:
                    f.flatten(frac)
            if t >= kidnap_at and found is None and f.map_estimate == truth \
                    and f.posterior[truth] > 0.5:
                found = t - kidnap_at
        return found

    with_det = [run(True, s) for s in range(4)]
    assert all(v is not None and v <= 8 for v in with_det), with_det


def run_kidnapped_corridor(seed, use_detector):
    """Particle filter on the planted corridor of test_bayes_particles (60 frames, helix
    appearance of period ~25 frames, noise 0.3); the robot is carried 13 frames ahead (half a
    period, so no appearance alias of the new place is near the old belief) at frame 30.
    Returns the position errors (layout units) and the frames flagged."""
    rng = np.random.default_rng(seed)
    phi = 0.3
    u, off, app, proj, pf, scale = planted_corridor(rng, phi)
    det = KidnapDetector()
    x, err, flags = 2.0, [], []
    for t in range(60):
        if t == 30:
            x = 30.0  # kidnapped from about 17 to 30
        x += (0.125 + rng.normal(0, 0.01)) / scale
        pf.predict((0.125, 0.0, 0.0), phi + rng.normal(0, 0.02), scale, rng=rng)
        d = np.linalg.norm(proj - (app(x) + rng.normal(0, 0.3, 3)), axis=1)
        flag, frac = det.step(pf.update(d, rng))
        if flag:
            flags.append(t)
            if use_detector:
                pf.inject(frac, rng, frame_weights=np.exp(pf.frame_log_likelihood(d)))
        err.append(np.linalg.norm(pf.estimate().position - (x * u + off)))
    return np.array(err), flags


def test_kidnapped_particle_filter_recovers_only_with_injection():
    for seed in range(4):
        err, flags = run_kidnapped_corridor(seed, True)
        assert np.max(err[20:30]) < 1.5  # tracking before the kidnapping
        assert flags and min(flags) >= 30 and min(flags) <= 37  # flagged within 7 frames
        assert np.mean(err[-10:]) < 1.0  # recovered
        err_no, _ = run_kidnapped_corridor(seed, False)
        assert np.min(err_no[-10:]) > 8.0  # without injection it stays lost
