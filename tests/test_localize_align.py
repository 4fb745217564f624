"""The query alignment under occlusion: hierloc.localize.align.MatchCompass against brute force,
the joint choice of rotation and aspect of QueryProjector.align_and_project (gate, evidence),
the common-pixel-set errors and the tempered likelihood."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import ErrorLikelihood
from hierloc.localize import LocalizeParams, Localizer
from hierloc.localize.align import MatchCompass
from hierloc.localize.params import AlignParams, FilterParams, HeadingTrackParams
from hierloc.subspace.robust_fast import common_inlier_errors, truncated_errors
from tests.test_localize import SHAPE, _build_planted, _queries


@pytest.fixture(scope="module")
def planted():
    return _build_planted()


def _occlude_const(img, rng, frac):
    """Grey rectangles over ~frac of the image (a test-local occluder)."""
    out = img.copy()
    h, w = img.shape
    covered = np.zeros(img.shape, bool)
    while covered.mean() < frac:
        rh, rw = int(rng.integers(h // 3, h)), int(rng.integers(w // 8, w // 3))
        r0, c0 = int(rng.integers(0, h - rh + 1)), int(rng.integers(0, w))
        cols = (c0 + np.arange(rw)) % w
        out[r0:r0 + rh][:, cols] = rng.uniform(0, 1)
        covered[r0:r0 + rh][:, cols] = True
    return out


def test_match_compass_scores_equal_brute_force_counts():
    rng = np.random.default_rng(0)
    T = rng.random((3, 8, 24))
    for spread in (0, 1):
        mc = MatchCompass(T, n_bins=8, spread=spread, row_step=1)
        y = rng.random((8, 24))
        S = mc.scores(y)
        b = mc._bins
        ref = np.array([[(np.abs(b(np.roll(y, s, axis=1)) - b(T[a])) <= spread).sum()
                         for s in range(24)] for a in range(3)])
        assert np.allclose(S, ref, atol=1e-9)


def test_match_compass_single_precision_counts_are_exact_at_full_size():
    """single=True: the counts of a 48 x 192 panorama (16 bins, every other row) against many
    templates are still the exact integers of a brute-force count, and the double-precision
    scores round to them."""
    rng = np.random.default_rng(3)
    T = rng.random((40, 48, 192))
    mc = MatchCompass(T, n_bins=16, single=True)
    assert mc._G.dtype == np.complex64
    y = rng.random((48, 192))
    S = mc.scores(y)
    b, rows = mc._bins, mc._rows
    ref = np.array([[(b(np.roll(y, s, axis=1)[rows]) == b(T[a][rows])).sum() for s in range(192)]
                    for a in range(40)])
    np.testing.assert_array_equal(S, ref)
    np.testing.assert_array_equal(np.rint(MatchCompass(T, n_bins=16).scores(y)), ref)


def test_match_compass_finds_rotation_under_heavy_occlusion():
    rng = np.random.default_rng(1)
    T = np.stack([rng.random((12, 48)) for _ in range(4)])
    mc = MatchCompass(T, n_bins=16)
    hits = 0
    for _ in range(20):
        a, s = int(rng.integers(4)), int(rng.integers(48))
        q = _occlude_const(np.roll(T[a], -s, axis=1), rng, 0.6)
        sc = mc.scores(q)
        hits += int(np.argmax(sc.max(axis=0)) == s) * int(np.argmax(sc[:, s]) == a)
        assert s in mc.candidates(q, 4)
    assert hits >= 18


def test_match_compass_bad_input():
    with pytest.raises(HierlocError):
        MatchCompass(np.zeros((4, 4)))
    with pytest.raises(HierlocError):
        MatchCompass(np.zeros((1, 4, 4)), n_bins=1)
    with pytest.raises(HierlocError):
        MatchCompass(np.zeros((1, 4, 4))).scores(np.zeros((4, 5)))


def test_common_inlier_errors_oracle_and_fallback():
    rng = np.random.default_rng(2)
    R = rng.normal(0, 0.1, size=(3, 500)).astype(np.float32)
    th = np.array([0.15, 0.2, 0.1])
    e = common_inlier_errors(R, th)
    ref = []
    common = [i for i in range(500) if all(abs(R[a, i]) < th[a] for a in range(3))]
    for a in range(3):
        ref.append(sum(float(R[a, i]) ** 2 for i in common) / len(common))
    assert np.allclose(e, ref, rtol=1e-5)
    # no common inlier: the truncated quadratic with the smallest threshold
    R2 = np.array([[0.0, 5.0], [5.0, 0.0]], np.float32)
    assert np.allclose(common_inlier_errors(R2, np.array([1.0, 1.0])),
                       truncated_errors(R2, 1.0))


def test_common_pixel_set_ignores_pixels_one_aspect_rejects():
    """An aspect that rejects the hard pixels is not rewarded for it (inlier errors are)."""
    r_good = np.full(100, 0.01, np.float32)
    r_bad = np.full(100, 0.05, np.float32)
    r_bad[:50] = 0.001          # fits half the image very well, the other half rejected
    r_bad[50:] = 0.5
    R = np.stack([r_good, r_bad])
    th = np.array([0.1, 0.1])
    e_common = common_inlier_errors(R, th, min_pixels=1)
    assert e_common[1] < e_common[0]         # on the common pixels the bad one fits better ...
    # ... and that is the honest comparison: both judged on the same 50 pixels
    assert np.isclose(e_common[0], 0.01 ** 2, rtol=1e-4)


def test_tempered_likelihood_is_scale_invariant_above_training_level():
    rng = np.random.default_rng(3)
    n, a = 60, 3
    lab = rng.integers(0, a, n)
    e = rng.uniform(1.0, 2.0, (n, a))
    e[np.arange(n), lab] = rng.uniform(0.2, 0.6, n)
    lik = ErrorLikelihood.calibrate(e, lab)
    ref = float(np.median(lik.own_errors))
    clean = np.array([0.5 * ref, 1.5, 2.0])           # as good as a training image: unchanged
    assert np.allclose(lik.tempered_log_likelihood(clean), lik.log_likelihood(clean))
    x = np.array([0.3, 0.5, 0.9])
    for c in (10.0, 100.0):
        big = c * x
        f = big.min() / ref
        assert np.allclose(lik.tempered_log_likelihood(big), lik.log_likelihood(big / f))
    # heavily degraded frames are judged less confidently than the raw calibration would
    p_t = np.exp(lik.tempered_log_likelihood(100 * x))
    p_r = np.exp(lik.log_likelihood(100 * x))
    assert p_t.max() < p_r.max()
    assert np.all(np.isfinite(lik.tempered_log_likelihood(np.array([np.inf, 1.0, np.inf]))))
    assert np.all(np.isfinite(lik.tempered_log_likelihood(np.full(3, np.inf))))


@pytest.mark.ablation("match_candidates")
def test_hierarchy_with_match_candidates_beats_compass_alone_under_occlusion(planted):
    pl, hmap = planted
    imgs, asp, shifts, _ = _queries(pl, n=30, seed=11)
    rng = np.random.default_rng(12)
    occ = np.stack([_occlude_const(im, rng, 0.55) for im in imgs])
    res = {}
    for n in (0, 3):
        loc = Localizer(hmap, "hierarchy", rng=0,
                        params=LocalizeParams(align=AlignParams(match_candidates=n)))
        est = [loc.step(im) for im in occ]
        w = SHAPE[1]
        got = np.array([e.heading for e in est]) * w / (2 * np.pi)
        d = np.abs((got - shifts + w / 2) % w - w / 2)
        res[n] = (np.mean(d <= 1.5), np.mean([e.aspect for e in est] == asp))
    assert res[3][0] >= res[0][0]
    assert res[3][1] >= res[0][1]
    assert res[3][1] >= 0.6


def test_new_params_validated():
    for bad in (dict(match_candidates=-1), dict(match_bins=1), dict(match_accept=1.5)):
        with pytest.raises(HierlocError, match="AlignParams." + next(iter(bad))):
            AlignParams(**bad)


@pytest.mark.ablation("match_outside_gate")
def test_a_clearly_better_rotation_outside_the_gate_frees_a_wrong_prediction(planted):
    pl, hmap = planted
    imgs, _, shifts, _ = _queries(pl, n=12, seed=21)
    w = SHAPE[1]
    found = {}
    for need in (0.0, 0.6):
        loc = Localizer(hmap, "filter", rng=0, params=LocalizeParams(filter=FilterParams(
            heading=HeadingTrackParams(match_outside_gate=need))))
        ok = []
        for im, s in zip(imgs, shifts, strict=True):
            wrong = (float(s) + w / 2) % w                  # the prediction is half a turn off
            shift, *_ = loc.projector.align_and_project(im, predicted=wrong, window=2, gate=6.0,
                                              gate_margin=0.0)
            ok.append(abs((shift - s + w / 2) % w - w / 2) <= 1.5)
        found[need] = np.mean(ok)
    assert found[0.0] <= 0.2            # a hard gate keeps the wrong heading
    assert found[0.6] >= 0.8            # the true rotation is clearly better: it wins
    with pytest.raises(HierlocError):
        LocalizeParams(filter=FilterParams(heading=HeadingTrackParams(match_outside_gate=1.5)))


def test_rotations_compete_by_the_given_evidence(planted):
    """With ``select`` the candidate rotations (the compass's, the best one inside the gate
    when the compass's lies outside it, the MatchCompass ones) compete by the score it gives
    their errors."""
    pl, hmap = planted
    imgs, _, shifts, _ = _queries(pl, n=8, seed=22)
    w = SHAPE[1]
    loc = Localizer(hmap, "filter", rng=0)

    def near(shift, s):
        return abs((shift - s + w / 2) % w - w / 2) <= 1.5

    for im, s in zip(imgs, shifts, strict=True):
        wrong = (float(s) + w / 2) % w           # the prediction is half a turn off
        seen = []

        def least_error(res, err, seen=seen):
            seen.append((float(np.min(err)), err))
            return -float(np.min(err))

        shift, _, _, err = loc.projector.align_and_project(im, wrong, 2, 6.0, 0.65,
                                                           select=least_error)
        # the true rotation is far better than anything half a turn away and wins; the best
        # rotation inside the gate was scored too
        assert near(shift, s) and len(seen) >= 2
        assert np.isclose(float(np.min(err)), min(v for v, _ in seen))
        # a score that ranks the later candidates higher takes the last one scored, which is
        # not the compass's rotation
        last = []

        def later(res, err, last=last):
            last.append(err)
            return float(len(last))

        shift2, _, _, err2 = loc.projector.align_and_project(im, wrong, 2, 6.0, 0.65, select=later)
        assert np.array_equal(err2, last[-1]) and not near(shift2, s)


def test_rotation_evidence_is_the_predicted_belief_times_the_fit(planted):
    """``log sum_a p'_a exp(-e_a / T)`` with one temperature per frame, the first
    candidate's, against the formula evaluated directly."""
    pl, hmap = planted
    imgs, _, _, _ = _queries(pl, n=6, seed=23)
    loc = Localizer(hmap, "filter", rng=0)
    for k in range(3):
        loc.step(imgs[k], None)
    tr = loc._tracker
    p = tr.af.posterior
    lik = tr.m.lik
    rng = np.random.default_rng(0)
    errs = [rng.uniform(0.5, 30.0, p.size) * np.median(lik.own_errors) for _ in range(4)]
    score = tr._rotation_evidence()
    t0 = lik.frame_temperature(errs[0])
    for e in errs:
        want = np.log(np.sum(p * np.exp(-e / t0)))
        assert score(SimpleNamespace(inlier_errors=e), None) == pytest.approx(want, rel=1e-9,
                                                                              abs=1e-9)
    assert score(SimpleNamespace(inlier_errors=np.full(p.size, np.inf)), None) == -np.inf


def test_aligner_residuals_kept_for_the_last_image_only(office_map_and_run):
    """QueryAligner.residuals keeps the last image's FFT residuals: the same image (or an
    equal copy) gets them back, an image changed in place or another image gets its own."""
    hmap, run = office_map_and_run
    al = Localizer(hmap, "hierarchy").model.aligner
    q = run.images[np.flatnonzero(run.split == "test")[3]].astype(np.float32)
    want = al.scorer.residuals(q)
    np.testing.assert_array_equal(al.residuals(q), want)
    got = al.residuals(q.copy())
    np.testing.assert_array_equal(got, want)
    got[:] = 0.0                                       # the caller's copy, not the kept one
    np.testing.assert_array_equal(al.residuals(q), want)
    q[5, 7] += 0.5                                     # changed in place
    np.testing.assert_array_equal(al.residuals(q), al.scorer.residuals(q))
    assert not np.array_equal(al.residuals(q), want)
