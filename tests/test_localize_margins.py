"""Sharpness of the top-level ground truth (hierloc.localize.evaluate, Štivec et al. Sect. 3.2).

The true aspect of a test pose is that of the nearest non-transitional training frame; the
aspect margin says by how many metres that decision is made.  Checked against a brute-force
loop on a planted layout: two aspects along a line, their boundary at x = 1, and a second pass
of aspect 1 lying 2 cm beside the first half of aspect 0 (the overlap of two passes).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.localize import Estimate, aspect_margins, score


def _planted():
    xa = np.arange(0.0, 1.0, 0.1)                 # aspect 0 on y = 0
    xb = np.arange(1.05, 2.0, 0.1)                # aspect 1 continues the line
    xc = np.arange(0.0, 0.5, 0.1) + 0.03          # aspect 1, a second pass at y = 0.02
    xs = np.r_[xa, xb, xc]
    ys = np.r_[np.zeros(xa.size + xb.size), np.full(xc.size, 0.02)]
    aof = np.r_[np.zeros(xa.size), np.ones(xb.size + xc.size)].astype(np.int64)
    aof[3] = -1                                    # a transitional frame counts for no aspect
    truth = np.stack([xs, ys, np.zeros(xs.size)], axis=1)
    return SimpleNamespace(truth=truth, aspect_of_frame=aof,
                           frames=np.arange(xs.size, dtype=np.int64) + 100)


def _brute(hmap, poses):
    aof = hmap.aspect_of_frame
    marg, true = [], []
    for p in poses:
        d = np.linalg.norm(hmap.truth[:, :2] - p[:2], axis=1)
        per = [d[aof == a].min() for a in range(aof.max() + 1)]
        true.append(int(np.argmin(per)))
        marg.append(sorted(per)[1] - sorted(per)[0])
    return np.array(marg), np.array(true), np.array(
        [[np.linalg.norm(hmap.truth[aof == a, :2] - p[:2], axis=1).min() for a in (0, 1)]
         for p in poses])


def _est(aspect, frame):
    return Estimate(int(aspect), None, int(frame), 0.0, np.zeros(2), False, 1.0)


def test_margins_equal_brute_force():
    hmap = _planted()
    rng = np.random.default_rng(0)
    poses = np.stack([rng.uniform(-0.1, 2.1, 200), rng.uniform(-0.05, 0.05, 200)], axis=1)
    got = aspect_margins(hmap, poses)
    want, _, _ = _brute(hmap, poses)
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert np.all(got >= 0)
    # where the passes overlap the decision is a matter of centimetres, far from it it is not
    assert aspect_margins(hmap, np.array([[0.2, 0.01]]))[0] < 0.05
    assert aspect_margins(hmap, np.array([[1.8, 0.0]]))[0] > 0.5


def test_score_splits_off_the_ambiguous_poses():
    hmap = _planted()
    poses = np.array([[0.21, 0.01], [0.71, 0.0], [0.98, 0.0], [1.5, 0.0], [1.9, 0.0],
                      [0.12, 0.015]])
    marg, true, dist = _brute(hmap, poses)
    reported = np.array([1 - true[0], true[1], 1 - true[2], true[3], 1 - true[4], true[5]])
    est = [_est(a, 100) for a in reported]
    s = score(hmap, est, poses, ambiguity=0.1)
    clear = marg >= 0.1
    ok = reported == true
    assert s["correct_aspect_rate"] == pytest.approx(ok.mean())
    assert s["ambiguous_rate"] == pytest.approx((~clear).mean())
    assert s["correct_aspect_rate_clear"] == pytest.approx(ok[clear].mean())
    wrong = ~ok
    near = dist[np.arange(len(poses)), reported] - dist.min(axis=1) < 0.1
    assert s["wrong_within_ambiguity"] == pytest.approx(near[wrong].mean())
    assert 0 < s["wrong_within_ambiguity"] < 1     # one near miss, one far miss planted
    # no ambiguity: every pose is clear, the clear rate is the plain rate
    s0 = score(hmap, est, poses, ambiguity=0.0)
    assert s0["ambiguous_rate"] == 0.0
    assert s0["correct_aspect_rate_clear"] == pytest.approx(s0["correct_aspect_rate"])


def test_single_aspect_and_bad_ambiguity():
    hmap = _planted()
    one = SimpleNamespace(truth=hmap.truth, aspect_of_frame=np.zeros_like(hmap.aspect_of_frame),
                          frames=hmap.frames)
    assert np.all(np.isinf(aspect_margins(one, np.array([[0.5, 0.0], [1.0, 0.0]]))))
    s = score(one, [_est(0, 100)], np.array([[0.5, 0.0]]))
    assert s["ambiguous_rate"] == 0.0 and np.isnan(s["wrong_within_ambiguity"])
    for bad in (-0.1, float("nan")):
        with pytest.raises(HierlocError, match="ambiguity"):
            score(hmap, [_est(0, 100)], np.array([[0.5, 0.0]]), ambiguity=bad)
    none = SimpleNamespace(truth=hmap.truth, aspect_of_frame=np.full(hmap.frames.size, -1),
                           frames=hmap.frames)
    with pytest.raises(HierlocError):
        aspect_margins(none, np.array([[0.5, 0.0]]))
