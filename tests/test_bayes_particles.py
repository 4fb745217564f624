"""Particle filter in an aspect: odometry oracle, update oracles, resampling, estimate,
convergence on a planted corridor with noisy appearance, injection."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import (
    NO_NOISE,
    AppearanceLikelihood,
    MotionNoise,
    ParticleFilter,
    ParticleParams,
)


def grid_frames(m=12):
    return np.stack([np.arange(m, dtype=float), 0.5 * np.sin(np.arange(m))], axis=1)


def seeded_filter(n=200, interp="nearest", m=12, seed=0, sigma=0.3):
    pf = ParticleFilter(ParticleParams(n_particles=n, interpolation=interp))
    pf.seed_from_frames(grid_frames(m), np.random.default_rng(seed),
                        appearance=AppearanceLikelihood(sigma))
    return pf


def brute_nearest(x, frames):
    return np.argmin(((x[:, None, :] - frames[None]) ** 2).sum(-1), axis=1)


# ----------------------------------------------------------------------- predict


@pytest.mark.parametrize("heading", [0.0, 0.7, np.pi / 2, -2.5])
def test_predict_moves_by_rotated_odometry(heading):
    pf = seeded_filter()
    before = pf.particles
    dx, dy, scale = 0.3, -0.1, 0.25
    pf.predict((dx, dy, 0.2), heading, scale, NO_NOISE)
    c, s = np.cos(heading), np.sin(heading)
    shift = np.array([c * dx - s * dy, s * dx + c * dy]) / scale
    assert np.allclose(pf.particles - before, shift[None, :], atol=1e-12)
    assert np.array_equal(pf.nearest_frames, brute_nearest(pf.particles, grid_frames()))


def test_predict_noise_is_centred_and_seeded():
    pf = ParticleFilter(ParticleParams(n_particles=20000))
    frames = np.zeros((1, 2))
    pf.seed_from_frames(frames, 0, spread=0.0)
    noise = MotionNoise(length_sigma=0.1, heading_sigma=0.05, turn_sigma=0.0,
                        position_sigma=0.01)
    pf.predict((1.0, 0.0, 0.0), np.pi / 2, 0.5, noise, np.random.default_rng(1))
    x = pf.particles
    # E[R(h + e)(1 + l) (1, 0)] / 0.5 = 2 E[cos e] (0, 1)
    want = 2.0 * np.exp(-0.05 ** 2 / 2) * np.array([0.0, 1.0])
    assert np.allclose(x.mean(0), want, atol=4 * 0.2 / np.sqrt(len(x)))
    assert np.std(x[:, 1]) == pytest.approx(np.hypot(2 * 0.1, 0.02), rel=0.05)
    assert np.std(x[:, 0]) == pytest.approx(np.hypot(2 * 0.05, 0.02), rel=0.05)
    pf2 = ParticleFilter(ParticleParams(n_particles=20000))
    pf2.seed_from_frames(frames, 0, spread=0.0)
    pf2.predict((1.0, 0.0, 0.0), np.pi / 2, 0.5, noise, np.random.default_rng(1))
    assert np.array_equal(pf2.particles, x)


def test_predict_bad_input():
    pf = seeded_filter()
    with pytest.raises(HierlocError):
        pf.predict((1.0, 0.0), 0.0, 1.0, NO_NOISE)
    with pytest.raises(HierlocError):
        pf.predict((1.0, 0.0, 0.0), 0.0, 0.0, NO_NOISE)
    with pytest.raises(HierlocError):
        pf.predict((1.0, 0.0, 0.0), np.nan, 1.0, NO_NOISE)
    with pytest.raises(HierlocError):
        pf.predict((1.0, 0.0, 0.0), 0.0, 1.0)  # noise without an rng
    with pytest.raises(HierlocError):
        ParticleFilter().predict((1.0, 0.0, 0.0), 0.0, 1.0, NO_NOISE)  # not seeded


# ----------------------------------------------------------------------- seeding


def test_seed_near_frames_and_weighted_seed():
    frames = grid_frames()
    pf = ParticleFilter(ParticleParams(n_particles=300))
    pf.seed_from_frames(frames, 3, spread=0.05)
    d = np.min(np.linalg.norm(pf.particles[:, None] - frames[None], axis=-1), axis=1)
    assert d.max() < 0.05 * 5
    assert len(np.unique(pf.nearest_frames)) == len(frames)
    fw = np.zeros(len(frames))
    fw[7] = 1.0
    pf.reseed(frames, 3, spread=0.05, frame_weights=fw, frame_ids=np.arange(100, 112))
    assert np.all(pf.nearest_frames == 7)
    assert pf.estimate().frame_id == 107
    with pytest.raises(HierlocError):
        pf.seed_from_frames(frames[:, :1], 0)
    with pytest.raises(HierlocError):
        pf.seed_from_frames(frames, 0, frame_weights=-fw)


def test_appearance_calibration_oracle():
    proj = np.stack([np.arange(10) * 0.3, np.zeros(10)], axis=1)
    proj[5:, 0] += 1.0  # gap: spacing still 0.3 for most
    al = AppearanceLikelihood.calibrate(proj)
    assert al.sigma == pytest.approx(0.3)
    d = np.array([0.5, 0.1, 0.4])
    s2 = 0.3 ** 2 + 0.1 ** 2
    assert np.allclose(al.log_likelihood(d), -(d ** 2 - 0.01) / (2 * s2))
    with pytest.raises(HierlocError):
        al.log_likelihood([0.1, np.nan])
    with pytest.raises(HierlocError):
        AppearanceLikelihood.calibrate(np.zeros((1, 3)))


# ----------------------------------------------------------------------- update


def test_update_nearest_weights_oracle():
    pf = seeded_filter(n=50, seed=4)
    pf.params = ParticleParams(n_particles=50, ess_fraction=0.0)  # no resampling here
    rng = np.random.default_rng(5)
    d = rng.uniform(0.1, 2.0, 12)
    fll = AppearanceLikelihood(0.3).log_likelihood(d)
    near = pf.nearest_frames
    ev = pf.update(d, rng)
    w = np.exp(fll[near])
    assert np.allclose(pf.weights, w / w.sum())
    assert ev == pytest.approx(np.log(np.mean(w)))


def test_update_kernel_oracle():
    pf = seeded_filter(n=40, interp="kernel", seed=6)
    pf.params = ParticleParams(n_particles=40, interpolation="kernel", ess_fraction=0.0)
    rng = np.random.default_rng(7)
    d = rng.uniform(0.1, 2.0, 12)
    fll = AppearanceLikelihood(0.3).log_likelihood(d)
    x = pf.particles
    frames = grid_frames()
    dnn = np.sort(np.linalg.norm(frames[:, None] - frames[None], axis=-1), axis=1)[:, 1]
    h = np.median(dnn)
    want = np.empty(len(x))
    for i, p in enumerate(x):  # explicit loop over particles and their 4 nearest frames
        dist = np.linalg.norm(frames - p, axis=1)
        idx = np.argsort(dist)[:4]
        k = np.exp(-0.5 * (dist[idx] / h) ** 2)
        want[i] = np.sum(k * np.exp(fll[idx])) / k.sum()
    pf.update(d, rng)
    assert np.allclose(pf.weights, want / want.sum())


def test_resampling_when_ess_drops():
    pf = seeded_filter(n=300, seed=8)
    d = np.full(12, 5.0)
    d[3] = 0.0
    pf.update(d, np.random.default_rng(9))  # very peaked: ESS << N/2 -> resampled
    assert np.allclose(pf.weights, 1 / 300)
    assert np.mean(pf.nearest_frames == 3) > 0.9
    pf2 = seeded_filter(n=300, seed=8)
    pf2.update(np.full(12, 1.0), np.random.default_rng(9))  # flat: no resampling needed
    assert np.allclose(pf2.weights, 1 / 300) and pf2.ess == pytest.approx(300)


def test_estimate_oracle():
    pf = seeded_filter(n=100, seed=10)
    pf.params = ParticleParams(n_particles=100, ess_fraction=0.0)
    rng = np.random.default_rng(11)
    pf.update(rng.uniform(0, 1, 12), rng)
    w, x, near = pf.weights, pf.particles, pf.nearest_frames
    est = pf.estimate()
    mean = (w[:, None] * x).sum(0)
    assert np.allclose(est.position, mean)
    assert est.spread == pytest.approx(np.sqrt(np.sum(w * np.sum((x - mean) ** 2, axis=1))))
    per = np.array([w[near == k].sum() for k in range(12)])
    assert est.frame == int(np.argmax(per)) and est.frame_weight == pytest.approx(per.max())
    assert est.ess == pytest.approx(1 / np.sum(w ** 2))


# ----------------------------------------------------------------------- convergence


def planted_corridor(rng, phi, interp="nearest", m=60, scale=0.25):
    """The corridor of :func:`run_corridor`: map-frame direction ``u`` and offset ``off``, the
    appearance function, the training projections, and a filter seeded over its frames (from
    ``rng``); returns ``(u, off, app, proj, pf, scale)``."""
    s = np.arange(m, dtype=float)
    u = np.array([np.cos(phi), np.sin(phi)])
    off = np.array([3.0, -2.0])

    def app(x):
        x = np.asarray(x, float)
        return np.stack([np.cos(x / 4), np.sin(x / 4), x / 60], axis=-1)

    proj = app(s)
    pf = ParticleFilter(ParticleParams(n_particles=400, interpolation=interp))
    pf.seed_from_frames(s[:, None] * u + off, rng, appearance=AppearanceLikelihood.calibrate(proj))
    return u, off, app, proj, pf, scale


def run_corridor(seed, interp="nearest", steps=40, phi=0.3):
    """Planted 1-D corridor of 60 training frames (1 layout unit = 0.25 m apart) along the
    direction phi of the map frame; the appearance (projection) of a place at corridor
    coordinate s is a helix (cos s/4, sin s/4, s/60) that repeats every ~25 frames, observed
    with noise 0.4 (more than the 0.28 spacing of neighbouring projections).  The robot drives
    0.25 m per frame forward with a compass heading phi.  Returns the filter's position error
    per frame and the single-frame nearest-projection error (layout units)."""
    rng = np.random.default_rng(seed)
    u, off, app, proj, pf, scale = planted_corridor(rng, phi, interp)
    x, err, single = 5.0, [], []
    for _ in range(steps):
        x += (0.25 + rng.normal(0, 0.02)) / scale
        pf.predict((0.25, 0.0, 0.0), phi + rng.normal(0, 0.02), scale, rng=rng)
        d = np.linalg.norm(proj - (app(x) + rng.normal(0, 0.4, 3)), axis=1)
        pf.update(d, rng)
        err.append(np.linalg.norm(pf.estimate().position - (x * u + off)))
        single.append(abs(np.argmin(d) - x))
    return np.array(err), np.array(single)


@pytest.mark.parametrize("interp", ["nearest", "kernel"])
def test_converges_on_planted_corridor(interp):
    for seed in (0, 2, 3):
        err, single = run_corridor(seed, interp)
        assert np.mean(single) > 5.0  # one frame alone is badly ambiguous
        assert err[0] > 5.0  # starts lost (seeded over the whole aspect)
        assert np.mean(err[-15:]) < 1.0 and np.max(err[-15:]) < 2.0


# ----------------------------------------------------------------------- injection


def test_inject():
    pf = seeded_filter(n=200, seed=12)
    d = np.full(12, 5.0)
    d[2] = 0.0
    pf.update(d, 13)
    fw = np.zeros(12)
    fw[9] = 1.0
    k = pf.inject(0.25, np.random.default_rng(14), frame_weights=fw)
    assert k == 50
    near9 = np.linalg.norm(pf.particles - grid_frames()[9], axis=1) < 2.5
    assert near9.sum() == 50  # the fresh ones, around frame 9 (frame 2 is 7 units away)
    assert np.sum(np.linalg.norm(pf.particles - grid_frames()[2], axis=1) < 2.5) == 150
    assert np.allclose(pf.weights, 1 / 200)
    before = pf.particles
    assert pf.inject(0.0, 15) == 0 and np.array_equal(pf.particles, before)
    assert pf.inject(1.0, 16) == 200
    with pytest.raises(HierlocError):
        pf.inject(1.5, 0)


def test_params_validation():
    for kw in (dict(n_particles=0), dict(ess_fraction=1.5), dict(interpolation="linear"),
               dict(kernel_neighbours=0)):
        with pytest.raises(HierlocError):
            ParticleParams(**kw)
    with pytest.raises(HierlocError):
        MotionNoise(length_sigma=-1)
