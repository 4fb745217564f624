"""Tests of the visual compass (hierloc.compass; Štivec et al., Appendix A)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from hierloc._util import HierlocError
from hierloc.compass import (
    CompassParams,
    CompassTrackingParams,
    RotationScorer,
    align_sequence,
    align_to,
    column_weights,
    frame_increment,
    heading_from_shift,
    odometry_motion,
    refine_shifts,
    rotation_residuals,
    rotation_residuals_batch,
    shift_from_heading,
    wrap_angle,
    write_headings_csv,
)

H, W = 24, 96
NO_TRACKING = CompassTrackingParams(enabled=False)  # the plain A.1 argmin of every image


# ----------------------------------------------------------------------------- helpers


def smooth(rng, h=H, w=W, sig=(1.5, 3.0)):
    """A random smooth panorama (wraps in azimuth), zero mean, unit variance."""
    z = gaussian_filter(rng.standard_normal((h, w)), sig, mode=("nearest", "wrap"))
    return (z - z.mean()) / z.std()


def fourier_roll(img, c):
    """Band-limited np.roll by a real number of columns ``c``."""
    f = np.fft.rfft(img, axis=1)
    k = np.arange(f.shape[1])
    return np.fft.irfft(f * np.exp(-2j * np.pi * k * c / img.shape[1]), n=img.shape[1], axis=1)


def oracle(image, mean, basis):
    """Rotate and project W times: the slow, obviously right residuals."""
    out = []
    for s in range(image.shape[1]):
        d = np.roll(image, s, axis=1).ravel() - mean
        c = basis.T @ d
        out.append(d @ d - c @ c)
    return np.array(out)


def planted_sequence(rng, n, h=H, w=W):
    """A path-like sequence from a 3-parameter family of smooth panoramas (aligned)."""
    base = [smooth(rng, h, w) for _ in range(4)]
    t = np.linspace(0.0, 3.0, n)
    return np.stack(
        [
            0.5
            + 0.15 * base[0]
            + 0.1 * np.sin(ti) * base[1]
            + 0.1 * np.cos(2 * ti) * base[2]
            + 0.05 * ti * base[3]
            for ti in t
        ]
    )


def eigenspace_of(vectors, p):
    mean = vectors.mean(axis=0)
    u, _, _ = np.linalg.svd((vectors - mean).T, full_matrices=False)
    return mean, u[:, :p]


def circ_diff(a, b, w):
    """Signed circular difference a - b of shifts, in (-w/2, w/2]."""
    return (np.asarray(a) - np.asarray(b) + w / 2) % w - w / 2


# ----------------------------------------------------------------------------- FFT core


@pytest.mark.parametrize("p", [0, 1, 6])
@pytest.mark.parametrize("shape", [(5, 17), (H, W)])
def test_fft_residuals_equal_rotate_and_project_oracle(p, shape):
    rng = np.random.default_rng(p + shape[1])
    h, w = shape
    mean = rng.random(h * w)
    basis = np.linalg.qr(rng.standard_normal((h * w, max(p, 1))))[0][:, :p]
    image = rng.random((h, w))
    fast = rotation_residuals(image, mean, basis)
    slow = oracle(image, mean, basis)
    assert fast.shape == (w,)
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-9)


def test_batch_equals_single_and_oracle():
    rng = np.random.default_rng(3)
    mean = rng.random(H * W)
    basis = np.linalg.qr(rng.standard_normal((H * W, 4)))[0]
    images = rng.random((7, H, W))
    batch = rotation_residuals_batch(images, mean, basis)
    assert batch.shape == (7, W)
    scorer = RotationScorer(mean, basis, (H, W))
    for k in range(7):
        np.testing.assert_allclose(batch[k], scorer.residuals(images[k]), rtol=1e-12)
        np.testing.assert_allclose(batch[k], oracle(images[k], mean, basis), rtol=1e-10)
    # chunking does not change the answer
    np.testing.assert_allclose(scorer.residuals_batch(images, chunk=2), batch, rtol=1e-12)


def test_refine_shifts_parabola_vertex():
    s = np.arange(W, dtype=float)
    r = (s - 40.3) ** 2 + 2.0
    np.testing.assert_allclose(refine_shifts(r), [0.3], atol=1e-12)
    # around the wrap-around: minimum at -0.25 == W - 0.25
    d = (s + 0.25 + W / 2) % W - W / 2
    np.testing.assert_allclose(refine_shifts(d**2), [-0.25], atol=1e-12)
    # a flat triple gives no offset; batch form
    flat = np.ones((2, W))
    np.testing.assert_array_equal(refine_shifts(flat, [3, 5]), [0.0, 0.0])


# ----------------------------------------------------------------------------- conventions


def test_heading_convention_turn_by_plus_a():
    """Turning by +a shifts content by -a*W/(2 pi) columns; the compass says heading +a."""
    rng = np.random.default_rng(5)
    ref = 0.5 + 0.1 * smooth(rng)
    mean, basis = ref.ravel(), np.zeros((H * W, 0))
    for a_cols in (-30, -7, 1, 12, 47):
        a = 2 * np.pi * a_cols / W
        image = np.roll(ref, -a_cols, axis=1)  # content shifted by -a W / (2 pi)
        shift, heading, residual = align_to(image, (mean, basis))
        assert round(shift) == a_cols
        assert abs(wrap_angle(heading - a)) < 0.02 * 2 * np.pi / W  # parabola, weighted
        uni = align_to(image, (mean, basis), params=CompassParams(weighting="uniform"))
        assert uni[1] == pytest.approx(wrap_angle(a), abs=1e-9)
        assert uni[0] == pytest.approx(a_cols, abs=1e-9)
        np.testing.assert_allclose(np.roll(image, round(shift), axis=1), ref)
        assert residual == pytest.approx(0.0, abs=1e-8)
    # fractional turn (band-limited shift): refined below one column
    for a in (0.3, -1.1, 2.9):
        image = fourier_roll(ref, -a * W / (2 * np.pi))
        _, heading, _ = align_to(image, (mean, basis))
        assert abs(wrap_angle(heading - a)) < 0.15 * 2 * np.pi / W


def test_heading_shift_round_trip_and_wrap():
    s = np.array([0.0, 10.5, -20.25, W / 2, -W / 2 + 0.5])
    h = heading_from_shift(s, W)
    assert np.all(h >= -np.pi) and np.all(h < np.pi)
    assert h[3] == -np.pi                       # the half turn: heading -pi, shift -W/2
    back = s.copy()
    back[3] = -W / 2
    np.testing.assert_allclose(shift_from_heading(h, W), back, atol=1e-12)
    assert wrap_angle(np.pi) == -np.pi
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi)


# ----------------------------------------------------------------------------- planted rotations


def test_planted_rotations_recovered_exactly_against_eigenspace():
    rng = np.random.default_rng(7)
    train = planted_sequence(rng, 30).reshape(30, -1)
    mean, basis = eigenspace_of(train, 3)
    for k in range(12):
        true = int(rng.integers(W))
        image = np.roll(train[2 * k].reshape(H, W), -true, axis=1)
        shift, heading, residual = align_to(image, (mean, basis))
        assert circ_diff(round(shift), true, W) == 0  # exact integer rotation
        assert abs(circ_diff(shift, true, W)) < 0.05  # the parabola barely moves it
        assert abs(wrap_angle(heading - heading_from_shift(true, W))) < 0.05 * 2 * np.pi / W
        assert residual == pytest.approx(0.0, abs=1e-8)


@pytest.mark.parametrize("init", ["sequential", "zero"])
def test_procedure1_converges_on_planted_rotations(init):
    rng = np.random.default_rng(11)
    aligned = planted_sequence(rng, 15)
    true = rng.integers(0, W, 15)
    images = np.stack([np.roll(aligned[i], -true[i], axis=1) for i in range(15)])
    res = align_sequence(images, CompassParams(m_initial=15, init=init))
    assert res.converged
    assert res.n_iter_initial in range(1, 31)
    # shifts relative to frame 0 are the planted ones, exactly (integers)
    rel = circ_diff(np.round(res.shifts), np.round(res.shifts[0]) + true - true[0], W)
    np.testing.assert_array_equal(rel, 0)
    # the aligned images agree with the planted aligned set up to one common roll
    np.testing.assert_allclose(
        res.aligned, np.roll(aligned, int(np.round(res.shifts[0])) - true[0], axis=2), atol=1e-6
    )


def test_align_sequence_planted_long_run_and_outputs():
    rng = np.random.default_rng(13)
    n = 40
    aligned = planted_sequence(rng, n)
    true = rng.integers(0, W, n)
    images = np.stack([np.roll(aligned[i], -true[i], axis=1) for i in range(n)])
    params = CompassParams(m_initial=10, max_dim=5, tracking=NO_TRACKING)  # random turns
    res = align_sequence(images.astype(np.float32), params)
    rel = circ_diff(np.round(res.shifts) - np.round(res.shifts[0]), true - true[0], W)
    np.testing.assert_array_equal(rel, 0)
    assert res.shifts.shape == res.headings.shape == res.residuals.shape == (n,)
    assert res.aligned.shape == (n, H, W) and res.aligned.dtype == np.float32
    np.testing.assert_allclose(res.headings, heading_from_shift(res.shifts, W))
    assert np.all(res.headings >= -np.pi) and np.all(res.headings < np.pi)
    assert abs(res.shifts[0]) <= 0.5  # frame 0 is the reference
    assert res.eigenspace.dim <= 5 and res.eigenspace.n_seen_ == n
    assert np.all(res.residuals >= -1e-9)
    for i in (0, 17, n - 1):
        np.testing.assert_allclose(
            res.aligned[i], np.roll(images[i], int(np.round(res.shifts[i])), axis=1), rtol=1e-6
        )


def test_float32_stack_read_row_by_row_gives_the_float64_results(monkeypatch):
    """align_sequence reads a float32 stack as float64 one image at a time (no float64
    copy of the stack): the tracked shifts and residuals equal those of the float64 copy,
    and a NaN in any chunk of the finiteness check is refused."""
    import hierloc.compass.score as score

    rng = np.random.default_rng(21)
    n = 30
    aligned = planted_sequence(rng, n)
    turns = np.cumsum(rng.integers(-3, 4, n))
    images = np.stack([np.roll(aligned[i], -turns[i], axis=1) for i in range(n)])
    images = images.astype(np.float32)
    params = CompassParams(m_initial=10, max_dim=5)
    a = align_sequence(images, params)
    b = align_sequence(images.astype(np.float64), params)
    np.testing.assert_array_equal(a.shifts, b.shifts)
    np.testing.assert_array_equal(a.residuals, b.residuals)
    monkeypatch.setattr(score, "_FINITE_CHUNK", 4)
    bad = images.copy()
    bad[n - 2, 3, 5] = np.inf
    with pytest.raises(HierlocError, match="NaN or infinite"):
        align_sequence(bad, params)


def test_subcolumn_headings_on_fractional_rotations():
    rng = np.random.default_rng(17)
    n = 25
    aligned = planted_sequence(rng, n)
    true_h = rng.uniform(-np.pi, np.pi, n)
    images = np.stack([fourier_roll(aligned[i], -true_h[i] * W / (2 * np.pi)) for i in range(n)])
    res = align_sequence(images, CompassParams(m_initial=10, tracking=NO_TRACKING))
    d = wrap_angle(res.headings - true_h)
    err = np.abs(wrap_angle(d - np.angle(np.mean(np.exp(1j * d)))))
    col = 2 * np.pi / W
    assert np.median(err) < 0.5 * col
    coarse = align_sequence(images, CompassParams(m_initial=10, refine=False, tracking=NO_TRACKING))
    d0 = wrap_angle(coarse.headings - true_h)
    err0 = np.abs(wrap_angle(d0 - np.angle(np.mean(np.exp(1j * d0)))))
    assert np.mean(err) < np.mean(err0)


# ----------------------------------------------------------------------------- robust variant


def _occluded_queries(seed, n, frac=0.4):
    rng = np.random.default_rng(seed)
    train = np.stack([0.5 + 0.15 * smooth(rng) for _ in range(20)]).reshape(20, -1)
    mean, basis = eigenspace_of(train, 6)
    spread = ((train - mean) @ basis).std(axis=0)
    queries, truth = [], []
    for _ in range(n):
        clean = (mean + basis @ (rng.standard_normal(6) * spread)).reshape(H, W)
        true = int(rng.integers(W))
        q = np.roll(clean, -true, axis=1) + 0.01 * rng.standard_normal((H, W))
        cols = (int(rng.integers(W)) + np.arange(int(frac * W))) % W
        q[:, cols] = (0.5 + 0.3 * smooth(rng, sig=(2.0, 4.0)))[:, cols]  # an occluding object
        queries.append(q)
        truth.append(true)
    return mean, basis, queries, np.array(truth)


def test_robust_finds_rotation_under_40_percent_occlusion():
    mean, basis, queries, truth = _occluded_queries(19, 12)
    plain = np.array([align_to(q, (mean, basis))[0] for q in queries])
    robust = np.array(
        [align_to(q, (mean, basis), robust=True, rng=k)[0] for k, q in enumerate(queries)]
    )
    ok_plain = np.abs(circ_diff(plain, truth, W)) < 1.0
    ok_robust = np.abs(circ_diff(robust, truth, W)) < 1.0
    # measured: plain 5 of 12, robust 11 of 12 (other seeds: plain 2-6, robust 10-11)
    assert ok_plain.sum() <= 7  # plain projection is misled by the occluder
    assert ok_robust.sum() >= 10
    assert np.any(ok_robust & ~ok_plain)


def test_robust_is_deterministic_given_seed_and_sequence_robust_runs():
    mean, basis, queries, _ = _occluded_queries(23, 2)
    a = align_to(queries[0], (mean, basis), robust=True, rng=5)
    b = align_to(queries[0], (mean, basis), robust=True, rng=5)
    assert a == b
    rng = np.random.default_rng(29)
    aligned = planted_sequence(rng, 8)
    true = rng.integers(0, W, 8)
    images = np.stack([np.roll(aligned[i], -true[i], axis=1) for i in range(8)])
    params = CompassParams(m_initial=4, robust=True, n_candidates=3, tracking=NO_TRACKING)
    r1 = align_sequence(images, params, rng=3)
    r2 = align_sequence(images, params, rng=3)
    np.testing.assert_array_equal(r1.shifts, r2.shifts)
    rel = circ_diff(np.round(r1.shifts) - np.round(r1.shifts[0]), true - true[0], W)
    np.testing.assert_array_equal(rel, 0)


# ----------------------------------------------------------------------------- outputs


def test_write_headings_csv(tmp_path):
    path = tmp_path / "out" / "headings.csv"
    write_headings_csv(path, np.array([0, 1, 5]), np.array([0.0, 0.5, -3.0]), [1.0, 2.5, 0.0])
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["frame", "heading", "residual"]
    assert [int(r[0]) for r in rows[1:]] == [0, 1, 5]
    np.testing.assert_allclose([float(r[1]) for r in rows[1:]], [0.0, 0.5, -3.0])
    np.testing.assert_allclose([float(r[2]) for r in rows[1:]], [1.0, 2.5, 0.0])
    with pytest.raises(HierlocError):
        write_headings_csv(path, [0, 1], [0.0], [1.0])
    with pytest.raises(HierlocError):
        write_headings_csv(path, [0], [np.nan], [1.0])
    with pytest.raises(HierlocError):
        write_headings_csv(path, [0.5], [0.0], [1.0])


# ----------------------------------------------------------------------------- bad input


def test_bad_input_raises_hierloc_error():
    rng = np.random.default_rng(0)
    mean = rng.random(H * W)
    basis = np.linalg.qr(rng.standard_normal((H * W, 2)))[0]
    img = rng.random((H, W))
    with pytest.raises(HierlocError, match="2-D"):
        rotation_residuals(img.ravel(), mean, basis)
    with pytest.raises(HierlocError, match="NaN"):
        rotation_residuals(np.where(img > 0.5, np.nan, img), mean, basis)
    with pytest.raises(HierlocError, match="mean"):
        rotation_residuals(img, mean[:-1], basis)
    with pytest.raises(HierlocError, match="basis"):
        rotation_residuals(img, mean, basis[:-1])
    with pytest.raises(HierlocError, match="orthonormal"):
        rotation_residuals(img, mean, 2 * basis)
    with pytest.raises(HierlocError, match="NaN"):
        rotation_residuals(img, np.full(H * W, np.inf), basis)
    with pytest.raises(HierlocError, match="empty"):
        rotation_residuals_batch(np.zeros((0, H, W)), mean, basis)
    with pytest.raises(HierlocError, match="shape"):
        RotationScorer(mean, basis, (H, W)).residuals(rng.random((H, W + 1)))
    with pytest.raises(HierlocError):
        align_sequence(np.zeros((0, H, W)))
    with pytest.raises(HierlocError):
        align_sequence(rng.random((H, W)))
    with pytest.raises(HierlocError, match="NaN"):
        align_sequence(np.full((3, H, W), np.nan))
    with pytest.raises(HierlocError):
        align_sequence(rng.random((3, H, W)), params={"m_initial": 3})
    with pytest.raises(HierlocError):
        align_to(img, object())
    with pytest.raises(HierlocError):
        align_to(rng.random((H, 2)), (mean, basis))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"m_initial": 0},
        {"m_initial": 2.5},
        {"max_dim": 0},
        {"max_iter": 0},
        {"init": "random"},
        {"robust": "yes"},
        {"n_candidates": 0},
        {"initial_dim": -1},
        {"robust_params": {"theta": 1.0}},
        {"weight_power": 0},
        {"travel_weight_power": 1.5},
        {"weighting": "cosine"},
        {"weight_floor": 0.0},
        {"tracking": {"enabled": False}},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(HierlocError, match=r"CompassParams\.\w+ must be"):
        CompassParams(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"enabled": "yes"},
        {"increment_weight_power": 0},
        {"max_turn_deg": 0.0},
        {"max_turn_deg": 200.0},
        {"step_sigma_deg": -0.1},
        {"measurement_sigma_deg": float("nan")},
        {"loop_distance": 0.0},
        {"loop_distance": float("inf")},
        {"loop_neighbours": 0},
    ],
)
def test_bad_tracking_params_raise(kwargs):
    with pytest.raises(HierlocError, match=r"CompassTrackingParams\.\w+ must be"):
        CompassTrackingParams(**kwargs)


def test_old_flat_compass_record_is_upgraded():
    """A stored record with the tracking fields at the top level (the shipped model's) reads as
    the current nested layout, and a current record is left as it is."""
    from dataclasses import asdict

    from hierloc.compass import upgrade_compass_dict

    cur = asdict(CompassParams())
    flat = {k: v for k, v in cur.items() if k != "tracking"}
    flat.update({"motion_prior": True, "smooth": True, "adapt_noise": True,
                 "loop_closures": False, **{k: v for k, v in cur["tracking"].items()
                                            if k != "enabled"}})
    up = upgrade_compass_dict(flat)
    assert up == {**cur, "loop_closures": False}  # a False of a removed switch is kept
    assert upgrade_compass_dict(cur) == cur


def test_single_image_and_short_sequences():
    rng = np.random.default_rng(31)
    img = 0.5 + 0.1 * smooth(rng)
    one = align_sequence(img[None])
    assert one.shifts.tolist() == [0.0] and one.n_iter_initial == 0
    two = align_sequence(np.stack([img, np.roll(img, -9, axis=1)]))
    assert circ_diff(np.round(two.shifts[1]) - np.round(two.shifts[0]), 9, W) == 0


# ----------------------------------------------------------------------------- weighted residual


@pytest.mark.parametrize("p", [0, 4])
def test_weighted_fft_residuals_equal_weighted_least_squares_oracle(p):
    rng = np.random.default_rng(41 + p)
    h, w = 6, 21
    mean = rng.random(h * w)
    basis = np.linalg.qr(rng.standard_normal((h * w, max(p, 1))))[0][:, :p]
    image = rng.random((h, w))
    wt = rng.uniform(0.05, 1.0, w)  # one weight per column of the input image
    fast = RotationScorer(mean, basis, (h, w), weights=wt).residuals(image)
    slow = []
    for s in range(w):
        d = np.roll(image, s, axis=1).ravel() - mean
        ws = np.roll(np.tile(wt, (h, 1)), s, axis=1).ravel()  # pixels keep their weight
        c = np.linalg.lstsq(basis * np.sqrt(ws)[:, None], d * np.sqrt(ws), rcond=None)[0]
        e = d - basis @ c
        slow.append(np.sum(ws * e * e))
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-10)
    # all-ones weights reproduce eq. A.1
    np.testing.assert_allclose(
        RotationScorer(mean, basis, (h, w), weights=np.ones(w)).residuals(image),
        rotation_residuals(image, mean, basis),
        rtol=1e-9,
    )


def test_column_weights():
    assert column_weights(W, "uniform") is None
    wt = column_weights(W, "travel", floor=0.1)
    assert wt.shape == (W,)
    assert wt[0] == pytest.approx(1.0) and wt[W // 2] == pytest.approx(1.0)
    assert wt[W // 4] == pytest.approx(0.1)
    with pytest.raises(HierlocError):
        column_weights(W, "sideways")
    with pytest.raises(HierlocError):
        RotationScorer(np.zeros(H * W), np.zeros((H * W, 0)), (H, W), weights=-np.ones(W))


def test_uniform_weighting_is_plain_eq_a1():
    rng = np.random.default_rng(43)
    aligned = planted_sequence(rng, 12)
    true = rng.integers(0, W, 12)
    images = np.stack([np.roll(aligned[i], -true[i], axis=1) for i in range(12)])
    for weighting in ("uniform", "travel"):
        res = align_sequence(
            images, CompassParams(m_initial=6, weighting=weighting, tracking=NO_TRACKING)
        )
        rel = circ_diff(np.round(res.shifts) - np.round(res.shifts[0]), true - true[0], W)
        np.testing.assert_array_equal(rel, 0)


# ----------------------------------------------------------------------------- simulated run


def test_short_simulated_run_heading_error():
    sim = pytest.importorskip("hierloc.sim")
    if not hasattr(sim, "simulate"):
        pytest.skip("hierloc.sim.simulate not available")
    run = sim.simulate("outdoor", seed=0)
    train = np.asarray(run.split) == "train"
    images, theta = run.images[train][:50], run.poses[train][:50, 2]
    res = align_sequence(images)
    d = wrap_angle(res.headings - theta)
    err = np.degrees(np.abs(wrap_angle(d - np.angle(np.mean(np.exp(1j * d))))))
    assert np.median(err) <= 3.0  # measured 0.2 deg on the first 60 frames


# ----------------------------------------------------------------------------- motion prior


def smooth_turning_sequence(rng, n, w=W, noise=0.01, turn_deg=2.0):
    """Planted path-like sequence turned by a smooth heading (band-limited rolls)."""
    aligned = planted_sequence(rng, n, w=w)
    t = np.arange(n)
    heading = np.radians(turn_deg) * t + 0.4 * np.sin(t / 7.0)  # at most ~5 deg per frame
    images = np.stack(
        [fourier_roll(aligned[i], -heading[i] * w / (2 * np.pi)) for i in range(n)]
    )
    return images + noise * rng.standard_normal(images.shape), heading


def heading_err(headings, truth):
    d = wrap_angle(np.asarray(headings) - truth)
    return np.abs(wrap_angle(d - np.angle(np.mean(np.exp(1j * d)))))


def test_rolled_weights_equal_explicitly_rolled_weights():
    rng = np.random.default_rng(47)
    h, w = 5, 24
    mean = rng.random(h * w)
    basis = np.linalg.qr(rng.standard_normal((h * w, 3)))[0]
    image = rng.random((h, w))
    w0 = column_weights(w, "travel", 0.1, power=2)
    sc = RotationScorer(mean, basis, (h, w), weights=w0)
    for c in (0, 5, -7, 23):
        expect = RotationScorer(mean, basis, (h, w), weights=np.roll(w0, c)).residuals(image)
        np.testing.assert_allclose(sc.residuals_rolled_weights(image, c), expect, rtol=1e-10)
    with pytest.raises(HierlocError):
        RotationScorer(mean, basis, (h, w)).residuals_rolled_weights(image, 3)


def test_column_weights_power_and_center():
    c = 2 * np.pi * 10 / W
    wt1 = column_weights(W, "travel", 0.05, power=1, center=c)
    wt8 = column_weights(W, "travel", 0.05, power=8, center=c)
    assert int(np.argmax(wt8)) in (10, 10 + W // 2)
    assert wt8[10] == pytest.approx(1.0) and wt8[(10 + W // 2) % W] == pytest.approx(1.0)
    assert wt8[(10 + W // 8) % W] < wt1[(10 + W // 8) % W]  # narrower lobes at 45 deg
    np.testing.assert_allclose(column_weights(W, "travel", 0.05, 1, 0.0), np.roll(wt1, -10))
    with pytest.raises(HierlocError):
        column_weights(W, "travel", 0.05, power=0)


def test_odometry_motion_planted():
    # robot drives along the world direction 0.3 rad while heading 0.3 - 0.5 rad (crabbing)
    n = 6
    theta = np.full(n, -0.2) + np.linspace(0.0, 0.05, n)
    pos = np.c_[np.arange(n) * np.cos(0.3), np.arange(n) * np.sin(0.3)] * 0.1
    dth, az = odometry_motion(np.c_[pos, theta])
    np.testing.assert_allclose(dth, np.diff(theta))
    np.testing.assert_allclose(az, wrap_angle(0.3 - theta))
    dth1, az1 = odometry_motion(np.array([[1.0, 2.0, 0.5]]))
    assert dth1.shape == (0,) and az1.tolist() == [0.0]  # no motion: straight ahead
    with pytest.raises(HierlocError, match="odometry"):
        odometry_motion(np.zeros((4, 2)))


def test_motion_prior_tracks_smooth_headings_sub_column():
    rng = np.random.default_rng(53)
    images, heading = smooth_turning_sequence(rng, 60)
    m = 8
    res = align_sequence(images, CompassParams(m_initial=m))
    # after Procedure 1 (whose sub-column offsets drift by ~0.2 column per frame here); the
    # increments' parallax step adds ~0.05 column of noise per frame on these pure rotations
    # (the planted family's changes from frame to frame look like slight vertical scalings)
    err = heading_err(res.headings[m:], heading[m:])
    col = 2 * np.pi / W
    assert np.max(err) < 0.6 * col  # measured 0.45 column
    # given exact odometry increments the filter is at least as good
    odo = align_sequence(images, CompassParams(m_initial=m), odometry_dtheta=np.diff(heading))
    assert np.max(heading_err(odo.headings[m:], heading[m:])) <= np.max(err) + 0.05 * col
    # aligned images are the inputs rolled by the (smoothed) integer shifts
    for i in (0, 30, 59):
        np.testing.assert_allclose(
            res.aligned[i], np.roll(images[i], int(np.round(res.shifts[i])), axis=1), rtol=1e-6
        )


def test_motion_prior_removes_half_turn_jumps():
    """Frames dominated by a half-turned copy: plain A.1 jumps by W/2, the tracked compass not."""
    rng = np.random.default_rng(59)
    images, heading = smooth_turning_sequence(rng, 50)
    bad = [20, 30, 40]
    for k in bad:  # a strong half-turned ghost (e.g. a reflection) over a weak true image
        images[k] = 0.3 * images[k] + 0.7 * np.roll(images[k], W // 2, axis=1)
    col = 2 * np.pi / W
    plain = align_sequence(images, CompassParams(m_initial=8, tracking=NO_TRACKING))
    tracked = align_sequence(images, CompassParams(m_initial=8))
    e_plain = heading_err(plain.headings, heading)
    e_tracked = heading_err(tracked.headings, heading)
    assert np.all(e_plain[bad] > 0.8 * np.pi)  # the plain argmin takes the ghost
    assert np.max(e_tracked[8:]) < 1.0 * col  # measured 0.3 column


def test_motion_inputs_validated():
    rng = np.random.default_rng(61)
    images, heading = smooth_turning_sequence(rng, 10)
    with pytest.raises(HierlocError, match="odometry_dtheta"):
        align_sequence(images, odometry_dtheta=np.zeros(10))
    with pytest.raises(HierlocError, match="odometry_dtheta"):
        align_sequence(images, odometry_dtheta=np.full(9, np.nan))
    with pytest.raises(HierlocError, match="travel_azimuth"):
        align_sequence(images, travel_azimuth=np.zeros(9))


def test_short_simulated_run_with_odometry():
    sim = pytest.importorskip("hierloc.sim")
    if not hasattr(sim, "simulate"):
        pytest.skip("hierloc.sim.simulate not available")
    run = sim.simulate("office", seed=0)
    train = np.asarray(run.split) == "train"
    images, theta, odo = run.images[train][:80], run.poses[train][:80, 2], run.odometry[train][:80]
    dth, az = odometry_motion(odo)
    res = align_sequence(images, odometry_dtheta=dth, travel_azimuth=az)
    err = np.degrees(heading_err(res.headings, theta))
    assert np.median(err) <= 1.5 and np.percentile(err, 95) <= 5.0  # measured 0.3 / 1.1


# ----------------------------------------------------------------------------- the Kalman filter


def test_shift_kalman_is_filterpys_filter_unwrapped_and_wraps_on_the_circle():
    """Unwrapped, ShiftKalman is filterpy's 1-D KalmanFilter (F = H = 1) step by step, also
    when the shift drifts over several turns; circular, it is the same state wrapped to
    (-W/2, W/2] (innovations taken on the circle)."""
    from filterpy.kalman import KalmanFilter

    from hierloc.compass import ShiftKalman, wrap_shift

    rng = np.random.default_rng(4)
    flat, circ = ShiftKalman(W, circular=False), ShiftKalman(W, circular=True)
    flat.reset(10.0, 2.0)
    circ.reset(10.0, 2.0)
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.x[:], kf.P[:], kf.F[:], kf.H[:] = 10.0, 2.0, 1.0, 1.0
    for _ in range(300):
        d, q, r = 1.7, float(rng.choice([0.02, 0.5])), float(rng.choice([0.5, 4.0]))
        flat.predict(d, q)
        circ.predict(d, q)
        kf.Q[:] = q
        kf.predict()
        kf.x += d
        z = float(kf.x[0, 0] + rng.normal(0, np.sqrt(r)))
        flat.update(z - flat.mean, r)
        circ.update(circ.innovation(z + W * int(rng.integers(-3, 4))), r)
        kf.update(np.array([[z]]), R=np.array([[r]]))
        assert flat.mean == pytest.approx(float(kf.x[0, 0]), abs=1e-8)
        assert flat.var == pytest.approx(float(kf.P[0, 0]), rel=1e-9)
        assert circ.var == pytest.approx(flat.var, rel=1e-12)
        assert abs(wrap_shift(circ.mean - flat.mean, W)) < 1e-8
        assert -W / 2 < circ.mean <= W / 2
    assert flat.mean > 2 * W  # 300 steps of 1.7 columns: more than five turns, unwrapped


def test_shift_kalman_edge_cases():
    from hierloc.compass import ShiftKalman

    kf = ShiftKalman(W)
    with pytest.raises(HierlocError):
        kf.predict(1.0, 0.1)
    with pytest.raises(HierlocError):
        ShiftKalman(1)
    kf.reset(5.0, 0.0)
    assert kf.updated(3.0, 0.0) == (5.0, 0.0)  # P + r = 0: no gain
    assert kf.update(2.0, 1e300) == pytest.approx((5.0, 0.0))
    kf.reset(W / 2 - 0.25, 1.0)
    assert kf.innovation(-W / 2 + 0.25) == pytest.approx(0.5)  # across the wrap
    kf.clear()
    assert kf.mean is None


# ----------------------------------------------------------------------------- batch fusion


def test_pure_rotation_sequence_recovered_exactly():
    """One place, turned on the spot by planted integer shifts (steps up to 60 deg and a
    half turn): the defaults, with and without odometry, recover every rotation to within a
    tenth of a column (the travel-weighted increments' sub-column refinement is off by up to
    0.01 column per frame here, and A.1, exact on these images, is weighted as the
    structure function of its disagreement with the increments says)."""
    rng = np.random.default_rng(71)
    base = 0.5 + 0.2 * smooth(rng)
    steps = rng.integers(-16, 17, 39)
    steps[20] = W // 2  # a half turn between two frames
    true = np.concatenate([[0], np.cumsum(steps)]) % W
    images = np.stack([np.roll(base, -t, axis=1) for t in true])
    dtheta = np.array([wrap_angle(2 * np.pi * s / W) for s in steps])
    for kw in ({}, {"odometry_dtheta": dtheta}):
        res = align_sequence(images, CompassParams(m_initial=8), **kw)
        rel = circ_diff(res.shifts - res.shifts[0], true - true[0], W)
        np.testing.assert_allclose(rel, 0.0, atol=0.1)  # measured 0.06 column
        np.testing.assert_allclose(res.aligned, np.broadcast_to(res.aligned[0], images.shape))


def corridor_run(rng, n_way=60, h=6, w=W, step=0.1, near=1.0, back_offset=0.1, post=0.8):
    """A straight run along x and back, with posts beside the path (planted parallax).

    The robot drives ``n_way`` frames ``step`` m apart along y = 0, turns on the spot and
    drives back along y = -``back_offset``; its heading is the direction of travel plus a
    6 deg wander.  A panorama is a far background (a smooth function of the world azimuth
    per row: no parallax) plus posts at y = ``near`` (one per 0.45 m at random x), each a
    Gaussian in
    azimuth of width ``0.06 / distance`` rad at its true bearing ``atan2(near - y, x_p - x)``,
    so that near content moves across the image by the exact parallax of the motion: on one
    side of the robot going out and on the other coming back.  Returns images, poses (x, y,
    theta).
    """
    length = step * (n_way - 1)
    x = np.concatenate([np.linspace(0, length, n_way), np.linspace(length, 0, n_way)])
    y = np.concatenate([np.zeros(n_way), np.full(n_way, -back_offset)])
    t = np.arange(2 * n_way)
    heading = np.concatenate([np.zeros(n_way), np.full(n_way, np.pi)])
    heading = heading + np.radians(6.0) * np.sin(t / 9.0)
    k = np.arange(1, 9)
    amp = rng.standard_normal((h, k.size, 2)) / k[None, :, None]
    posts_x = np.sort(rng.uniform(-0.5, length + 0.8, int((length + 1.3) / 0.45)))
    posts_a = rng.choice([-post, post], posts_x.size)
    az = 2 * np.pi * np.arange(w) / w
    images = np.empty((len(x), h, w))
    for i in range(len(x)):
        world = az + heading[i]
        harm = np.stack([np.cos(k[:, None] * world), np.sin(k[:, None] * world)], -1)
        background = np.einsum("hkc,kwc->hw", amp, harm)
        dx, dy = posts_x - x[i], near - y[i]
        dist = np.hypot(dx, dy)
        d = wrap_angle(world[None, :] - np.arctan2(dy, dx)[:, None])
        posts = np.sum(posts_a[:, None] * np.exp(-0.5 * (d * dist[:, None] / 0.06) ** 2), 0)
        images[i] = background + posts[None, :] * np.linspace(1.0, 0.3, h)[:, None]
    return images + 0.01 * rng.standard_normal(images.shape), np.c_[x, y, heading]


def test_translating_corridor_has_no_direction_bias():
    """Planted parallax: the mean signed heading error going out and coming back agree."""
    images, poses = corridor_run(np.random.default_rng(1))
    out = np.arange(len(images)) < len(images) // 2
    dtheta, travel = odometry_motion(poses)
    col_deg = 360.0 / W

    def signed_deg(headings):
        d = wrap_angle(headings - poses[:, 2])
        return np.degrees(wrap_angle(d - np.angle(np.mean(np.exp(1j * d)))))

    with_odo = signed_deg(
        align_sequence(images, CompassParams(m_initial=8), odometry_dtheta=dtheta,
                       travel_azimuth=travel).headings
    )
    bias = with_odo[out].mean() - with_odo[~out].mean()
    assert abs(bias) < 0.3  # measured -0.11 deg (a column is 3.75 deg)
    assert np.max(np.abs(with_odo)) < 0.7 * col_deg  # measured 1.24 deg
    alone = signed_deg(align_sequence(images, CompassParams(m_initial=8)).headings)
    assert abs(alone[out].mean() - alone[~out].mean()) < 0.5  # measured -0.03 deg


def test_loop_pairs_are_revisits_of_one_place():
    """The return pass is matched to the outward pass at the same place (within 0.3 m),
    never to frames of its own pass; a rotated copy of the run does not change the pairs."""
    from hierloc.compass.tracking import _loop_pairs

    images, poses = corridor_run(np.random.default_rng(2))
    i, j = _loop_pairs(images, CompassParams())
    n_way = len(images) // 2
    assert i.size >= n_way // 2
    assert np.all((i >= n_way) & (j < n_way))  # one pass against the other
    assert np.max(np.hypot(*(poses[i, :2] - poses[j, :2]).T)) < 0.3
    turns = np.random.default_rng(3).integers(0, W, len(images))
    turned = np.stack([np.roll(im, int(s), axis=1) for im, s in zip(images, turns, strict=True)])
    i2, j2 = _loop_pairs(turned, CompassParams())
    np.testing.assert_array_equal(np.sort(i * 1000 + j), np.sort(i2 * 1000 + j2))


# ----------------------------------------------------------------------------- parallax


def looming(img, v, f):
    """Column ``j`` of the result: ``img``'s column ``j - f[j]`` (columns, circular) with its
    rows scaled about the middle row by ``1 + v[j]`` (cubic interpolation)."""
    from scipy.ndimage import map_coordinates

    h, w = img.shape
    y = np.arange(h) - 0.5 * (h - 1)
    rows = 0.5 * (h - 1) + y[:, None] / (1.0 + v[None, :])
    cols = np.arange(w)[None, :] - f[None, :] + 0.0 * rows
    wide = np.concatenate([img, img, img], axis=1)
    return map_coordinates(wide, [rows, cols + w], order=3, mode="nearest")


def test_vertical_scale_recovers_planted_looming():
    from hierloc.compass import vertical_scale

    rng = np.random.default_rng(7)
    a = smooth(rng, H, W, sig=(1.5, 2.0))
    phi = 2 * np.pi * np.arange(W) / W
    v_true = 0.05 * np.cos(phi)  # looming ahead, receding behind
    v = vertical_scale(a, looming(a, v_true, np.zeros(W)))
    assert np.max(np.abs(v - v_true)) <= 0.011  # the grid's step is 0.01; measured 0.008
    np.testing.assert_array_equal(vertical_scale(a, a), 0.0)  # nothing looms


def test_parallax_flow_of_a_planted_translation():
    """Uniform inverse depth ``k``, travel towards 20 deg: ``v = k cos(phi - 20 deg)`` gives
    the azimuthal flow ``k sin(phi - 20 deg)`` (columns) wherever |cos| >= 0.3."""
    from hierloc.compass import parallax_flow

    rng = np.random.default_rng(7)
    a = smooth(rng, H, W, sig=(1.5, 2.0))
    phi = 2 * np.pi * np.arange(W) / W
    rel = phi - np.radians(20.0)
    flow = parallax_flow(a, looming(a, 0.05 * np.cos(rel), np.zeros(W)))
    expect = np.where(np.abs(np.cos(rel)) >= 0.3, 0.05 * np.sin(rel), 0.0) * W / (2 * np.pi)
    assert np.median(np.abs(flow - expect)) < 0.03  # columns; measured 0.014
    assert np.mean(np.abs(flow - expect) <= 0.1) >= 0.85  # measured 0.90 of the columns


def test_parallax_taken_out_of_a_planted_translation():
    """Near content on the left, far on the right, travel within 20 deg of straight ahead,
    turned by up to 2 columns: the plain increment is biased by the parallax (the images
    are the planted looming and azimuthal flow of one inverse depth per side), the default
    one not."""
    phi = 2 * np.pi * np.arange(W) / W
    params, half = CompassParams(), 25.0 * W / 360.0
    plain, corrected = [], []
    for trial in range(10):
        rng = np.random.default_rng(100 + trial)
        a = smooth(rng, H, W, sig=(1.5, 2.0))
        rel = phi - np.radians(rng.uniform(-20.0, 20.0))
        inv_depth = np.where(np.sin(phi) > 0, 0.08, 0.02)
        flow = np.sin(rel) * inv_depth * W / (2 * np.pi)
        turn = rng.uniform(-2.0, 2.0)
        b = fourier_roll(looming(a, np.cos(rel) * inv_depth, flow), -turn)
        plain.append(frame_increment(a, b, params, 0, half, parallax=False)[0] - turn)
        corrected.append(frame_increment(a, b, params, 0, half)[0] - turn)
    assert np.mean(plain) < -0.08  # columns; measured -0.13
    assert abs(np.mean(corrected)) < 0.3 * abs(np.mean(plain))  # measured +0.006


def test_noise_levels_planted():
    """White increments and an AR(1) A.1 error: ``r`` is the white-equivalent variance
    ``s2 (1 + rho) / (1 - rho)``; ``q`` never exceeds a third of the lag-one structure."""
    from hierloc.compass.tracking import _noise_levels

    rng = np.random.default_rng(3)
    n = 1500

    def ar1(sd, rho, size):
        e = np.zeros(size)
        e[0] = rng.normal(0.0, sd)
        for i in range(1, size):
            e[i] = rho * e[i - 1] + rng.normal(0.0, sd * np.sqrt(1.0 - rho * rho))
        return e

    truth = np.cumsum(rng.normal(0.0, 1.0, n))
    d = np.diff(truth) + rng.normal(0.0, 0.05, n - 1)
    z = truth + ar1(2.0, 0.95, n)
    q, r = _noise_levels(d, z)
    assert 0.7 * 156.0 < r < 1.3 * 156.0  # 4 * 1.95 / 0.05; measured 144
    d2 = np.diff(truth) + np.cumsum(rng.normal(0.0, 0.05, n - 1))  # drifting increments
    z2 = truth + rng.normal(0.0, 0.3, n)
    u = z2 - np.concatenate([[0.0], np.cumsum(d2)])
    du = np.diff(u)
    v1 = (1.4826 * np.median(np.abs(du - np.median(du)))) ** 2
    q2, _ = _noise_levels(d2, z2)
    assert q2 <= v1 / 3.0 * (1 + 1e-9)
