"""The heading filter (hierloc.bayes.heading) and fractional rotations of a panorama."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from hierloc._util import HierlocError
from hierloc.bayes import HeadingFilter, HeadingParams, HeadingVote
from hierloc.localize.align import roll_columns

W = 192


def test_matches_filterpy_kalman_filter_without_wrapping():
    """Away from the wrap, the filter is filterpy's 1-D KalmanFilter (F = H = 1, Q = q,
    R = r per update), step by step."""
    rng = np.random.default_rng(0)
    prm = HeadingParams(process_var=0.05, gate=1e6)
    hf = HeadingFilter(W, prm)
    hf.reset(10.0, 2.0)
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.x[:] = 10.0
    kf.P[:] = 2.0
    kf.F[:] = 1.0
    kf.H[:] = 1.0
    kf.Q[:] = 0.05
    for _ in range(200):
        turn = rng.normal(0, 0.01)                 # radians: a fraction of a column
        hf.predict(turn)
        kf.predict(u=None)
        kf.x += turn * W / (2 * np.pi)
        r = float(rng.choice([0.5, 4.0]))
        z = float(kf.x[0, 0] + rng.normal(0, np.sqrt(r)))
        assert hf.update(z, r)
        kf.update(np.array([[z]]), R=np.array([[r]]))
        assert hf.mean == pytest.approx(float(kf.x[0, 0]), abs=1e-9)
        assert hf.var == pytest.approx(float(kf.P[0, 0]), rel=1e-9)


def test_innovation_is_taken_on_the_circle():
    hf = HeadingFilter(W, HeadingParams())
    hf.reset(95.5, 1.0)
    # -95.5 is one column past 95.5 around the circle of 192 columns
    # (innovation +1, gain 1/2: 96.0, kept as 96.0 by hierloc.compass.wrap_shift's (-W/2, W/2])
    assert hf.peek(-95.5, 1.0) == pytest.approx(96.0)
    assert hf.update(-95.5, 1.0)
    assert hf.mean == pytest.approx(96.0)
    hf.predict(np.pi)                          # half a turn: 96 columns on
    assert hf.mean == pytest.approx(0.0, abs=1e-9)


def test_outliers_are_refused_then_restart_the_filter():
    prm = HeadingParams(process_var=0.03, noise_var=4.0, gate=3.0, resets_after=2)
    hf = HeadingFilter(W, prm)
    hf.reset(20.0, 1.0)
    hf.predict(0.0)
    before = (hf.mean, hf.var)
    assert hf.peek(60.0, 4.0) is None
    assert not hf.update(60.0, 4.0)            # refused: the state is kept
    assert (hf.mean, hf.var) == before
    assert hf.outliers == 1
    assert hf.update(21.0, 4.0)                # an inlier clears the count
    assert hf.outliers == 0
    assert not hf.update(60.0, 4.0)
    assert not hf.update(61.0, 4.0)            # the second outlier in a row restarts
    assert hf.mean == 61.0 and hf.var == 4.0 and hf.outliers == 0


def test_peek_is_update_without_the_state_change():
    rng = np.random.default_rng(3)
    hf = HeadingFilter(W, HeadingParams())
    hf.reset(0.0, 1.0)
    for _ in range(100):
        hf.predict(rng.normal(0, 0.05))
        z = hf.mean + rng.normal(0, 3.0)
        state = (hf.mean, hf.var, hf.outliers)
        p = hf.peek(z, 4.0)
        assert (hf.mean, hf.var, hf.outliers) == state
        took = hf.update(z, 4.0)
        assert (p is not None) == took
        if took:
            assert hf.mean == pytest.approx(p, abs=1e-12)


def test_bad_settings_and_use():
    for kw in ({"process_var": 0}, {"noise_var": -1.0}, {"clean_var": float("nan")},
               {"gate": True}, {"resets_after": 0}, {"resets_after": 1.5},
               {"subcolumn": 1}):
        with pytest.raises(HierlocError):
            HeadingParams(**kw)
    with pytest.raises(HierlocError):
        HeadingFilter(1)
    hf = HeadingFilter(W)
    assert not hf.ready and hf.peek(3.0, 1.0) is None
    with pytest.raises(HierlocError, match="not been started"):
        hf.predict(0.1)
    assert not hf.update(3.0, 1.0)             # the first measurement starts it
    assert hf.ready and hf.mean == 3.0
    hf.clear()
    assert not hf.ready


def _peak(centre, width=W, sigma=2.0):
    d = (np.arange(width) - centre + width / 2) % width - width / 2
    return np.exp(-0.5 * (d / sigma) ** 2)


def test_vote_finds_the_rotation_no_single_frame_agrees_on():
    """Planted per-rotation scores: every frame has the true rotation (which moves with the
    robot's turns) as a peak of height 1 and a stronger distractor of height 1.5 at a random
    rotation of its own, plus noise.  Every frame's own best is the distractor; the vote
    along the turns finds the truth from the second frame on, and reports it in the current
    frame's columns."""
    rng = np.random.default_rng(4)
    vote = HeadingVote(W)
    true0, turns = 37.0, rng.normal(0, 0.2, 8)
    truth = true0
    for k in range(8):
        turn = 0.0 if k == 0 else float(turns[k])
        truth = (truth + turn * W / (2 * np.pi)) % W
        distractor = (truth + rng.uniform(30, W - 30)) % W
        sc = _peak(truth) + 1.5 * _peak(distractor) + rng.normal(0, 0.05, W)
        assert abs((int(np.argmax(sc)) - truth + W / 2) % W - W / 2) > 10
        vote.add(10.0 * sc + 3.0, turn)          # the scale and offset of a score do not matter
        assert vote.frames == k + 1
        if k >= 1:
            assert abs((vote.best() - truth + W / 2) % W - W / 2) <= 1.0


def test_vote_bad_use():
    with pytest.raises(HierlocError, match="width"):
        HeadingVote(0)
    v = HeadingVote(8)
    with pytest.raises(HierlocError, match="no frame"):
        v.best()
    with pytest.raises(HierlocError, match="8 finite"):
        v.add(np.ones(7))
    with pytest.raises(HierlocError, match="8 finite"):
        v.add(np.r_[np.ones(7), np.nan])
    v.add(np.ones(8))                             # a flat frame votes for nothing
    assert np.all(np.isfinite(v.total)) and v.frames == 1


def test_roll_columns_whole_and_fractional():
    rng = np.random.default_rng(1)
    img = rng.normal(size=(4, 32))
    for s in (0, 3, -5, 40):
        np.testing.assert_array_equal(roll_columns(img, float(s)), np.roll(img, s, axis=1))
    np.testing.assert_array_equal(roll_columns(img, 2.6, fractional=False),
                                  np.roll(img, 3, axis=1))
    # a smooth signal around the circle is shifted by the fraction (up to the interpolation
    # error of a line between samples)
    w = 192
    x = np.arange(w)
    sig = np.cos(2 * np.pi * 2 * x / w)[None, :]
    for s in (0.25, 0.5, 7.75, -3.4):
        want = np.cos(2 * np.pi * 2 * (x - s) / w)[None, :]
        assert np.max(np.abs(roll_columns(sig, s) - want)) < 2e-3
        assert np.max(np.abs(np.roll(sig, int(round(s)), axis=1) - want)) > 1e-2
