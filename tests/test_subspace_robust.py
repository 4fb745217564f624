"""Robust coefficients (Leonardis & Bischof 2000): occlusion, breakdown sweep, multi-space."""

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.subspace import (
    EigenspaceStack,
    RobustParams,
    fit_eigenspace,
    pad_bases,
    project,
    robust_coefficients,
    robust_coefficients_multi,
)

H, W = 48, 192


def patterns(rng, k):
    """k smooth panoramas (low frequencies, wrapping in azimuth)."""
    r = np.arange(H)[:, None] / H
    c = np.arange(W)[None, :] / W
    out = np.empty((k, H * W))
    for i in range(k):
        img = np.full((H, W), 0.5)
        for _ in range(6):
            fx, fy = rng.integers(1, 5), rng.integers(0, 3)
            ph = rng.uniform(0, 2 * np.pi, 2)
            img = img + rng.normal(0, 0.1) * np.cos(2 * np.pi * fx * c + ph[0]) \
                * np.cos(np.pi * fy * r + ph[1])
        out[i] = img.ravel()
    return out


def model(rng, p, n=40, noise=0.01):
    E = patterns(rng, p + 1)
    X = E[0] + rng.normal(size=(n, p)) @ (E[1:] - E[0]) + rng.normal(0, noise, (n, H * W))
    return fit_eigenspace(X, dim=p), E, p


def sample(rng, E, p, noise=0.01):
    return E[0] + rng.normal(size=p) @ (E[1:] - E[0]) + rng.normal(0, noise, H * W)


def occlude(x, frac, rng):
    """Random rectangles (wrapping in azimuth), one random grey level each, until at least
    ``frac`` of the image is covered."""
    img = x.reshape(H, W).copy()
    mask = np.zeros((H, W), bool)
    while mask.mean() < frac:
        h, w = rng.integers(5, 25), rng.integers(10, 60)
        r0, c0 = rng.integers(0, H - h + 1), rng.integers(0, W)
        cols = np.arange(c0, c0 + w) % W
        img[r0:r0 + h][:, cols] = rng.uniform(0, 1)
        mask[r0:r0 + h][:, cols] = True
    return img.ravel(), mask.ravel()


def err_on(x, es, c, occluded):
    """Mean squared reconstruction error over the non-occluded pixels."""
    r = x - es.mean - es.basis @ c
    return float(np.mean(r[~occluded] ** 2))


def test_half_occluded_robust_holds_plain_breaks():
    rng = np.random.default_rng(10)
    es, E, p = model(rng, 4)
    for _ in range(4):
        x = sample(rng, E, p)
        none = np.zeros(H * W, bool)
        clean = err_on(x, es, robust_coefficients(x, es.mean, es.basis, rng).coeffs, none)
        clean_plain = err_on(x, es, project(x, es.mean, es.basis), none)
        xo, m = occlude(x, 0.5, rng)
        rob = robust_coefficients(xo, es.mean, es.basis, rng)
        e_rob = err_on(x, es, rob.coeffs, m)
        e_plain = err_on(x, es, project(xo, es.mean, es.basis), m)
        assert e_rob <= 2 * clean
        assert e_plain >= 10 * clean_plain
        # the inlier mask found the occlusion: occluded pixels that differ clearly from the
        # true image are outliers, and most visible pixels are inliers
        clear = m & (np.abs(xo - x) > 2 * rob.theta)
        assert (rob.inliers & clear).sum() < 0.01 * clear.sum()
        assert rob.inliers[~m].mean() > 0.9
        assert rob.n_inliers == rob.inliers.sum() and rob.residual.shape == (H * W,)


def test_occlusion_sweep_breakdown_points():
    rng = np.random.default_rng(11)
    es, E, p = model(rng, 4)
    fracs = np.round(np.arange(0.0, 0.81, 0.1), 1)
    reps = 3
    rob = np.zeros((fracs.size, reps))
    plain = np.zeros((fracs.size, reps))
    for j in range(reps):
        x = sample(rng, E, p)
        for i, f in enumerate(fracs):
            xo, m = occlude(x, f, rng)
            base = err_on(x, es, es.project(x), m)
            rob[i, j] = err_on(x, es, robust_coefficients(xo, es.mean, es.basis, rng).coeffs,
                               m) / base
            plain[i, j] = err_on(x, es, project(xo, es.mean, es.basis), m) / base
    worst_rob = rob.max(axis=1)
    plain_med = np.median(plain, axis=1)

    def breakdown(ratio):       # first occlusion level at which the error doubles
        bad = np.nonzero(ratio > 2.0)[0]
        return fracs[bad[0]] if bad.size else 1.0

    assert breakdown(worst_rob) > 0.5          # robust holds through 50 % occlusion
    assert breakdown(plain_med) <= 0.1         # plain projection breaks at the first level
    assert np.all(plain_med[fracs >= 0.2] > 10)
    assert np.all(worst_rob[fracs <= 0.5] < 1.5)
    assert worst_rob[fracs == 0.0][0] < 1.05


def test_multi_picks_the_right_space_and_pads():
    rng = np.random.default_rng(12)
    spaces, Es = [], []
    for p in (1, 3, 2, 5, 4):
        es, E, _ = model(rng, p, n=30)
        spaces.append(es)
        Es.append(E)
    for true in (1, 3):
        p = spaces[true].dim
        x = sample(rng, Es[true], p)
        xo, m = occlude(x, 0.3, rng)
        B, dims = pad_bases([s.basis for s in spaces])
        means = np.stack([s.mean for s in spaces]).astype(np.float32)
        res = robust_coefficients_multi(xo, means, B, dims, rng=5)
        assert res.coeffs.shape == (5, 5) and res.inliers.shape == (5, H * W)
        for a, d in enumerate(dims):
            assert np.all(res.coeffs[a, d:] == 0)
        assert int(np.argmin(res.errors)) == true
        assert res.n_inliers[true] == res.inliers[true].sum()
        c = res.coeffs[true, :p]
        assert err_on(x, spaces[true], c, m) < 2 * err_on(x, spaces[true],
                                                          spaces[true].project(x), m)
        # the prepared stack gives the same answer for the same seed
        st = EigenspaceStack.from_eigenspaces(spaces)
        res2 = st.robust(xo, rng=5)
        assert np.array_equal(res2.coeffs, res.coeffs)
        assert np.array_equal(robust_coefficients_multi(xo, st, None, None, rng=5).errors,
                              res.errors)
        assert np.allclose(st.project(x)[true, :p], spaces[true].project(x), atol=1e-3)


def test_reproducible_and_hypotheses_info():
    rng = np.random.default_rng(13)
    es, E, p = model(rng, 3)
    xo, _ = occlude(sample(rng, E, p), 0.3, rng)
    a = robust_coefficients(xo, es.mean, es.basis, 42)
    b = robust_coefficients(xo, es.mean, es.basis, np.random.default_rng(42))
    assert np.array_equal(a.coeffs, b.coeffs) and np.array_equal(a.inliers, b.inliers)
    prm = RobustParams(n_hypotheses=6, n_keep=2)
    r = robust_coefficients(xo, es.mean, es.basis, 1, prm)
    hyp = r.hypotheses
    assert hyp["coeffs"].shape == (2, 3) and hyp["savings"].shape == (2,)
    assert 0 <= hyp["selected"] < 2
    assert hyp["savings"][hyp["selected"]] == hyp["savings"].max()
    # error is the mean squared residual over the inliers
    assert np.isclose(r.error, np.mean(r.residual[r.inliers] ** 2))
    assert np.all(np.abs(r.residual[r.inliers]) < r.theta)


def test_all_pixels_mode_and_fixed_threshold():
    rng = np.random.default_rng(14)
    es, E, p = model(rng, 2)
    x = sample(rng, E, p)
    xo, m = occlude(x, 0.4, rng)
    r = robust_coefficients(xo, es.mean, es.basis, 3, RobustParams(eval_pixels=None))
    assert r.hypotheses["n_evaluated"] == H * W
    assert err_on(x, es, r.coeffs, m) < 2 * err_on(x, es, es.project(x), m)
    r2 = robust_coefficients(xo, es.mean, es.basis, 3, RobustParams(theta=0.05))
    assert r2.theta == 0.05
    r3 = robust_coefficients(xo, es.mean, es.basis, 3, residual_scale=0.01)
    assert np.isclose(r3.theta, 0.03)


def test_mean_only_space():
    rng = np.random.default_rng(15)
    mean = rng.random(100)
    x = mean + rng.normal(0, 0.01, 100)
    x[:30] = 5.0
    r = robust_coefficients(x, mean, np.zeros((100, 0)), 0)
    assert r.coeffs.shape == (0,)
    assert not r.inliers[:30].any() and r.inliers[30:].mean() > 0.9


def test_bad_input():
    es = fit_eigenspace(np.random.default_rng(0).random((5, 20)), dim=2)
    with pytest.raises(HierlocError):
        robust_coefficients(np.zeros(19), es.mean, es.basis, 0)
    with pytest.raises(HierlocError):
        robust_coefficients(np.full(20, np.nan), es.mean, es.basis, 0)
    with pytest.raises(HierlocError):
        robust_coefficients(np.zeros(20), es.mean, es.basis[:10], 0)
    with pytest.raises(HierlocError):
        robust_coefficients(np.zeros(20), es.mean, es.basis, 0, params={"alpha": 0.5})
    for kw in ({"k_factor": 1.0}, {"alpha": 1.0}, {"s_factor": 60.0}, {"n_hypotheses": 0},
               {"theta": -1.0}, {"eval_pixels": 0}, {"scale_quantile": 1.0}, {"n_keep": 0}):
        with pytest.raises(HierlocError):
            RobustParams(**kw)
    B, dims = pad_bases([es.basis])
    with pytest.raises(HierlocError):
        robust_coefficients_multi(np.zeros(20), es.mean[None], B, np.array([3]))
    with pytest.raises(HierlocError):
        robust_coefficients_multi(np.zeros(20), es.mean[None, :10], B, dims)
