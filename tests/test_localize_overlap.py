"""The filter's report where two aspects overlap in space (LocalizeParams.overlap_reach).

Štivec et al., Sect. 3.2: the ground truth of the top level is the aspect of the nearest training
frame.  Planted here: one corridor passed twice, the passes learned as two aspects whose
frames interleave (pass 2 lies 5 cm ahead of pass 1 all along).  The particles live in the
MAP aspect only; the filter must still report the aspect (and frame) of the nearer pass.
"""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.data.dataset import Dataset
from hierloc.localize import LocalizeParams, Localizer, position_errors, true_aspects
from hierloc.localize.params import FilterParams
from tests.test_localize import SHAPE, _smooth, planted_map

STEP = 0.1      # metres between the frames of one pass
PER = 24        # frames per pass
SHIFT = 0.05    # pass 2 is this far ahead of pass 1


class Corridor:
    """Images along a straight corridor: base + t V1 + t^2 V2, t in [-1, 1] over its length."""

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        self.base = 0.5 + 0.3 * _smooth(rng)
        self.v1 = 0.3 * _smooth(rng)
        self.v2 = 0.2 * _smooth(rng)

    def image(self, s, rng, noise=0.003):
        t = s / (PER * STEP) * 2 - 1
        img = self.base + t * self.v1 + t * t * self.v2
        return (img + rng.normal(0, noise, SHAPE)).astype(np.float32)


def _build(seed=0):
    cor = Corridor(seed)
    rng = np.random.default_rng(seed + 1)
    s = np.r_[np.arange(PER) * STEP, np.arange(PER) * STEP + SHIFT]      # pass 1, then pass 2
    n = s.size
    X = np.stack([cor.image(v, rng) for v in s]).reshape(n, -1).astype(np.float64)
    aof = np.repeat([0, 1], PER)
    hmap = planted_map(X, aof, s, [[0, 1]], global_dim=4, own=True)
    return cor, hmap


@pytest.fixture(scope="module")
def corridor():
    return _build()


def _run(cor, seed=5, noise=0.002):
    """A third pass: a query 5 mm past every training frame of either pass, in order, so the
    nearer pass alternates from frame to frame."""
    rng = np.random.default_rng(seed)
    s = np.arange(2 * PER) * SHIFT + 0.005
    imgs = np.stack([cor.image(v, rng, noise) for v in s])
    n = s.size
    poses = np.stack([s, np.zeros(n), np.zeros(n)], axis=1)
    ds = Dataset(root=None, header=[], columns={}, meta={}, index=np.arange(n) + 1000,
                 images=imgs, poses=poses, odometry=poses.copy(), split=np.array(["test"] * n))
    return ds, poses


def test_planted_passes_interleave(corridor):
    _, hmap = corridor
    _, poses = _run(corridor[0])
    truth = true_aspects(hmap, poses)
    assert np.array_equal(truth, np.arange(truth.size) % 2)     # the nearer pass alternates


def test_filter_reports_the_nearer_pass(corridor):
    cor, hmap = corridor
    ds, poses = _run(cor)
    truth = true_aspects(hmap, poses)
    got = {}
    for reach in (2.0, 0.0):
        loc = Localizer(hmap, "filter", rng=0,
                        params=LocalizeParams(recognize=reach > 0,
                                              filter=FilterParams(overlap_reach=reach)))
        est = loc.run(ds)
        got[reach] = (np.mean([e.aspect for e in est] == truth),
                      np.mean(position_errors(hmap, est, poses)), est)
    acc, pe, est = got[2.0]
    assert acc >= 0.9
    assert pe <= 0.01                        # the frame of the nearer pass, 5 mm away
    # the particles (one aspect at a time) alone cannot follow the alternation
    assert got[0.0][0] <= 0.75
    assert got[0.0][1] >= 0.015              # half of the frames 45 mm away
    # the report stays consistent: matched frame in the reported aspect, posterior intact
    for e in est:
        assert hmap.aspect_of(e.matched_frame) == e.aspect
        assert np.isclose(e.aspect_posterior.sum(), 1.0)
        assert np.isclose(e.confidence, e.aspect_posterior[e.aspect])


def test_overlap_match_oracle(corridor):
    """overlap_match against a brute-force search over the global projections."""
    cor, hmap = corridor
    loc = Localizer(hmap, "filter", rng=0)
    m = loc.model
    rng = np.random.default_rng(9)
    G = np.asarray(hmap.global_coeffs, float)
    for s in (0.305, 1.055, 2.005):
        x = cor.image(s, rng, 0.002).reshape(-1)
        g = (x - hmap.global_mean) @ hmap.global_basis
        d = np.linalg.norm(G - g, axis=1)
        best = int(np.argmin(d))
        for k in range(PER):                  # the particles' frame anywhere in pass 1
            got = m.overlap_match(0, k, x, 2.0)
            if best == k:
                assert got is None
            else:
                assert got == (int(hmap.aspect_of_frame[best]), best)
            # a reach of 1: only frames at most the query's distance from k
            near = np.linalg.norm(G - G[k], axis=1) <= d[k]
            cand = np.flatnonzero(near)
            j = int(cand[np.argmin(d[cand])])
            got1 = m.overlap_match(0, k, x, 1.0)
            assert got1 == (None if j == k else (int(hmap.aspect_of_frame[j]), j))
        assert m.overlap_match(0, 3, x, 0.0) is None


def test_occluded_view_keeps_the_filter_frame(corridor):
    cor, hmap = corridor
    m = Localizer(hmap, "filter", rng=0).model
    x = cor.image(1.055, np.random.default_rng(2), 0.002)
    assert m.overlap_match(0, 10, x.reshape(-1), 2.0) is not None
    x[:, : SHAPE[1] // 2] = 0.9                          # half the panorama one grey level
    assert m.overlap_match(0, 10, x.reshape(-1), 2.0) is None


def test_overlap_reach_is_checked():
    for bad in (-1.0, float("nan"), float("inf"), "x", True, None):
        with pytest.raises(HierlocError, match="overlap_reach"):
            LocalizeParams(filter=FilterParams(overlap_reach=bad))
