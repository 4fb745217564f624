"""hierloc.localize.tracker, the filter's pieces: the direction of travel along the training
path, the frames of other passes through a place, particles that follow them, the off-path
penalty, the outlier floor of occluded frames, and FilterParams' validation."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import ErrorLikelihood, ParticleFilter, ParticleParams
from hierloc.bayes.particles import NO_NOISE
from hierloc.localize import LocalizeParams
from hierloc.localize.params import FilterParams
from hierloc.localize.tracker import (
    aspect_hops,
    colocated_frames,
    forward_share,
    path_directions,
)


def test_path_directions_from_odometry_and_compass():
    # the robot drives east with its body turned by 0.3 rad against the odometry frame's x
    # axis (it drives sideways-left, dy > 0 in its own frame), the compass says heading 1.0
    n = 6
    od = np.zeros((n, 3))
    od[:, 0] = np.arange(n) * 0.2
    od[:, 2] = -0.3
    headings = np.full(n, 1.0)
    d = path_directions(od, headings)
    # body direction of motion = 0 - (-0.3) = +0.3; in the map frame 1.0 + 0.3
    assert np.allclose(d, 1.3)
    # a frame that does not move has no direction; no odometry: none at all
    od2 = od.copy()
    od2[3, :2] = od2[2, :2]
    assert np.isnan(path_directions(od2, headings)[2])
    assert np.isnan(path_directions(None, headings)).all()
    # turning: the robot drives around a circle counterclockwise facing along each chord to
    # the next frame: the step out of every frame is straight ahead (0); the last frame has no
    # step out, and the step into it lies dt behind its heading (it has turned on by dt)
    t = np.linspace(0, np.pi, 30)
    dt = t[1] - t[0]
    circ = np.stack([np.cos(t), np.sin(t), t + np.pi / 2 + dt / 2], axis=1)
    d = path_directions(circ, np.zeros(30))
    assert np.allclose(d[:-1], 0.0, atol=1e-9) and np.isclose(d[-1], -dt)


def test_forward_share():
    pd = np.array([0.0, np.pi, np.pi / 2, np.nan])
    f = forward_share(0.0, pd, 0.05)
    assert np.allclose(f, [0.95, 0.05, 0.5, 0.5])
    assert np.allclose(forward_share(None, pd, 0.05), 0.5)
    assert np.allclose(forward_share(0.0, pd, 0.5), 0.5)


def test_colocated_frames_in_blocks_match_one_block():
    rng = np.random.default_rng(3)
    c = np.cumsum(rng.normal(0, 1, (300, 4)), axis=0)
    c = np.concatenate([c, c + rng.normal(0, 0.3, c.shape)])
    one = colocated_frames(c, block=10_000)
    many = colocated_frames(c, block=37)
    assert all(np.array_equal(a, b) for a, b in zip(one, many, strict=True))
    assert one[1].size > 0


def test_colocated_frames_find_the_second_pass():
    rng = np.random.default_rng(0)
    # a pass of 20 frames along a smooth curve in coefficient space, driven twice
    t = np.linspace(0, 4, 20)
    first = np.stack([np.cos(t), np.sin(t), 0.2 * t], axis=1) * 10
    second = first + rng.normal(0, 0.05, first.shape)
    c = np.concatenate([first, second])
    ptr, idx = colocated_frames(c, separation=3)
    assert ptr.shape == (41,) and ptr[-1] == idx.size
    for f in range(40):
        near = set(idx[ptr[f]:ptr[f + 1]].tolist())
        twin = f + 20 if f < 20 else f - 20
        assert twin in near                      # the same place on the other pass
        assert all(abs(g - f) > 3 for g in near)  # never its own neighbours in time
        assert all(abs((g % 20) - (f % 20)) <= 1 for g in near)  # nothing far away


def test_aspect_hops_keep_members_only():
    # frames 0..5; aspect members 1, 3, 4 (local 0, 1, 2); co-located: 1-4, 1-5, 3-0
    ptr = np.array([0, 1, 3, 3, 4, 5, 6])
    idx = np.array([3, 4, 5, 0, 1, 1])
    local = np.full(6, -1)
    mem = np.array([1, 3, 4])
    local[mem] = np.arange(3)
    hp, hi = aspect_hops(ptr, idx, mem, local)
    # member 1 (local 0) -> 4 (local 2); member 3 -> 0 is not a member; member 4 -> 1 (local 0)
    assert hp.tolist() == [0, 1, 1, 2] and hi.tolist() == [2, 0]


def _filter(params, hops=None, m=10):
    xy = np.stack([np.arange(m, dtype=float), np.zeros(m)], axis=1)
    xy[m // 2:, 1] = 5.0           # the second half of the frames: a parallel pass 5 units away
    pf = ParticleFilter(params)
    pf.seed_from_frames(xy, np.random.default_rng(1), spread=0.0,
                        frame_weights=np.eye(m)[1] + 1e-12, hops=hops)
    return pf, xy


def test_particles_hop_to_co_located_frames_at_the_rate():
    m = 10
    # frame f of the first pass (0..4) is co-located with frame f + 5 of the second
    ptr = np.r_[np.arange(0, 6), np.full(5, 5)].astype(np.int64)
    idx = np.arange(5, 10, dtype=np.int64)
    n = 4000
    pf, xy = _filter(ParticleParams(n_particles=n, hop_rate=0.3), (ptr, idx), m)
    assert (pf.nearest_frames == 1).all()
    pf.predict(np.zeros(3), 0.0, 1.0, NO_NOISE, np.random.default_rng(2))
    moved = pf.nearest_frames == 6
    assert set(np.unique(pf.nearest_frames)) <= {1, 6}
    # binomial(4000, 0.3): sd 29
    assert abs(moved.sum() - 0.3 * n) < 4 * np.sqrt(n * 0.3 * 0.7)
    # the offset is kept: the hopped particles sit exactly on frame 6
    assert np.allclose(pf.particles[moved], xy[6])
    # rate 0 or no hops: nobody moves, and the random stream is not touched
    for params, hops in ((ParticleParams(n_particles=50, hop_rate=0.0), (ptr, idx)),
                         (ParticleParams(n_particles=50, hop_rate=1.0), None)):
        pf2, _ = _filter(params, hops, m)
        pf2.predict(np.zeros(3), 0.0, 1.0, NO_NOISE, None)
        assert (pf2.nearest_frames == 1).all()


def test_bad_hops_and_rates_are_refused():
    with pytest.raises(HierlocError, match="hop_rate"):
        ParticleParams(hop_rate=1.5)
    with pytest.raises(HierlocError, match="off_path"):
        ParticleParams(off_path=0.0)
    with pytest.raises(HierlocError, match="hops"):
        _filter(ParticleParams(n_particles=5), (np.array([0, 1]), np.array([0])))
    with pytest.raises(HierlocError, match="hops"):
        _filter(ParticleParams(n_particles=5), (np.zeros(11, int), np.array([20])))
    ptr = np.r_[0, np.ones(10, int)]
    pf, _ = _filter(ParticleParams(n_particles=5, hop_rate=0.5), (ptr, np.array([3])))
    with pytest.raises(HierlocError, match="rng"):
        pf.predict(np.zeros(3), 0.0, 1.0, NO_NOISE, None)


def test_off_path_penalty_weights_particles_by_their_distance_to_the_frames():
    m = 10
    for off in (None, 2.0):
        pf, xy = _filter(ParticleParams(n_particles=3, off_path=off), None, m)
        # three particles at frame 2's place, one spacing and three spacings off the path
        pf._x = np.array([[2.0, 0.0], [2.0, -1.0], [2.0, -3.0]])
        pf._assign()
        pf.update(np.zeros(m), np.random.default_rng(0))
        lw = pf.log_weights
        if off is None:
            assert np.allclose(lw, lw[0])
        else:
            # Gaussian with sd 2 spacings (spacing 1): 0, -1/8, -9/8 up to the normalizer
            assert np.allclose(lw - lw[0], [0.0, -0.125, -1.125])


def test_occluded_outlier_floor_bounds_a_surprising_frame():
    rng = np.random.default_rng(0)
    A = 6
    own = rng.uniform(0.9, 1.1, 200)
    e = rng.uniform(1.5, 3.0, (200, A))
    lab = rng.integers(0, A, 200)
    e[np.arange(200), lab] = own
    lik = ErrorLikelihood.calibrate(e, lab, outlier=0.01)
    clean = np.array([1.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    occluded = 30.0 * clean                        # explained worse than every training image
    assert lik.surprise(clean) < 0.99 < lik.surprise(occluded)
    # a clean frame keeps the model's outlier floor, an occluded one gets the given floor
    assert np.allclose(lik.tempered_log_likelihood(clean, 0.2), lik.tempered_log_likelihood(clean))
    for o in (0.01, 0.2):
        ll = lik.tempered_log_likelihood(occluded, None if o == 0.01 else o)
        ratio = np.exp(ll.max() - ll.min())
        assert ratio <= 1 + (1 - o) * A / o + 1e-9
    strong = lik.tempered_log_likelihood(occluded)
    weak = lik.tempered_log_likelihood(occluded, 0.2)
    assert np.ptp(weak) < np.ptp(strong)
    assert np.argmax(weak) == np.argmax(strong) == 0
    with pytest.raises(HierlocError, match="occluded_outlier"):
        lik.tempered_log_likelihood(occluded, 1.0)
    assert lik.frame_temperature(occluded) == pytest.approx(
        lik.temperature * 30.0 / np.median(own), rel=1e-9)


def test_params_validate_the_new_options():
    for kw, word in (({"direction_floor": 0.6}, "direction_floor"),
                     ({"direction_floor": -0.1}, "direction_floor"),
                     ({"occluded_outlier": 1.0}, "occluded_outlier"),
                     ({"particle_hop": -0.1}, "particle_hop"),
                     ({"off_path": 0.0}, "off_path")):
        with pytest.raises(HierlocError, match="FilterParams." + word):
            FilterParams(**kw)
    LocalizeParams(filter=FilterParams(occluded_outlier=None, off_path=None, direction_floor=0.5))
