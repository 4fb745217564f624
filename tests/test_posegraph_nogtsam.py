"""Tests of hierloc.posegraph that need no gtsam: false-closure injection, the
Umeyama similarity, parameter validation, and the clear error when gtsam is missing."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.posegraph import (
    PoseGraphParams,
    align_similarity,
    build_graph,
    check_closures,
    compare_to_layout,
    initial_poses,
    inject_false_closures,
    simulate_odometry,
)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def circle_truth(radius=5.0, step=0.3, passes=3, drift=0.1):
    n_per = int(round(2 * np.pi * radius / step))
    t = np.arange(passes * n_per) / n_per
    r = radius + drift * t
    ang = 2 * np.pi * t
    return np.c_[r * np.cos(ang), r * np.sin(ang), wrap(ang + np.pi / 2)]


def test_initial_poses_use_compass_not_odometry_heading():
    truth = circle_truth(passes=1)
    odo, head = simulate_odometry(truth, 1, trans_sigma_per_m=0.0, rot_sigma=0.1,
                                  compass_sigma=0.0)
    assert np.abs(wrap(odo[:, 2] - truth[:, 2])).max() > 0.05  # odometry heading drifts
    np.testing.assert_allclose(initial_poses(odo, head), truth, atol=1e-9)


def test_inject_false_closures_properties():
    truth = circle_truth(passes=2)
    xy = truth[:, :2]
    pairs = inject_false_closures(50, xy, 11, min_sep_frames=15, min_dist=3.0)
    assert pairs.shape == (50, 2) and pairs.dtype == np.int64
    assert np.all(pairs[:, 0] < pairs[:, 1])
    assert np.all(pairs[:, 1] - pairs[:, 0] >= 15)
    assert np.all(np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1) >= 3.0)
    assert len({tuple(p) for p in pairs.tolist()}) == 50
    np.testing.assert_array_equal(pairs, inject_false_closures(50, xy, 11, 15, 3.0))
    assert not np.array_equal(pairs, inject_false_closures(50, xy, 12, 15, 3.0))
    assert inject_false_closures(0, xy, 1).shape == (0, 2)


def test_inject_false_closures_impossible():
    xy = np.c_[np.arange(10) * 0.1, np.zeros(10)]  # 0.9 m long in all
    with pytest.raises(HierlocError, match="could not find 5 frame pairs"):
        inject_false_closures(5, xy, 0, min_sep_frames=2, min_dist=2.0)
    with pytest.raises(HierlocError, match="positions must be an"):
        inject_false_closures(5, np.zeros(10), 0)


def test_umeyama_recovers_planted_similarity():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(40, 2)) * 3
    ang = 2.1
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    t = np.array([4.0, -1.5])
    B = 0.37 * A @ R.T + t
    s, R_, t_, rmse = align_similarity(A, B)
    assert s == pytest.approx(0.37, rel=1e-12)
    np.testing.assert_allclose(R_, R, atol=1e-12)
    np.testing.assert_allclose(t_, t, atol=1e-12)
    assert rmse < 1e-12
    # inverse direction: B -> A gives the inverse similarity
    s2, R2, _, _ = align_similarity(B, A)
    assert s2 == pytest.approx(1 / 0.37, rel=1e-12)
    np.testing.assert_allclose(R2, R.T, atol=1e-12)
    # noise: rmse in B's units equals the rms of the residual noise (approximately)
    noise = rng.normal(size=B.shape) * 0.01
    assert align_similarity(A, B + noise)[3] == pytest.approx(
        np.sqrt(np.mean(np.sum(noise**2, axis=1))), rel=0.2)


def test_umeyama_reflection():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(30, 2))
    B = A * np.array([1.0, -1.0]) * 2.0
    assert align_similarity(A, B)[3] > 0.5  # a rotation cannot mirror
    s, R, _, rmse = align_similarity(A, B, allow_reflection=True)
    assert rmse < 1e-12 and s == pytest.approx(2.0) and np.linalg.det(R) == pytest.approx(-1)


def test_compare_to_layout_units():
    rng = np.random.default_rng(6)
    opt = np.cumsum(rng.normal(size=(50, 2)), axis=0)
    noise = rng.normal(size=opt.shape) * 0.05
    layout = 10.0 * (opt + noise) @ np.array([[0.0, -1.0], [1.0, 0.0]]).T + 3
    r = compare_to_layout(opt, layout)
    # RMSE is in the optimized trajectory's units (the noise is 0.05 there, not 0.5)
    assert 0.02 < r < 0.1
    with pytest.raises(HierlocError, match="layout must have the shape"):
        compare_to_layout(opt, layout[:-1])
    with pytest.raises(HierlocError, match="optimized must be an"):
        compare_to_layout(opt[:, 0], layout)


def test_without_gtsam_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "gtsam", None)  # makes `import gtsam` raise ImportError
    odo = np.zeros((3, 3))
    for call in (lambda: check_closures(odo, np.zeros(3), [[0, 2]]),
                 lambda: build_graph(odo, np.zeros(3))):
        with pytest.raises(HierlocError) as ei:
            call()
        msg = str(ei.value)
        assert "\n" not in msg and "pip install hierloc[posegraph]" in msg
    # the numpy parts still work
    assert align_similarity(np.eye(2), np.eye(2))[3] < 1e-12


@pytest.mark.parametrize("kwargs", [
    dict(kernel="tukey"), dict(heading_sigma=0.0), dict(chi2_threshold=-1.0),
    dict(weight_threshold=1.0), dict(gnc_mu_step=1.0), dict(gnc_max_iterations=0),
    dict(kernel_param=-2.0), dict(closure_sigma_theta=0.0), dict(odom_sigma_per_m=-0.1),
])
def test_params_validated(kwargs):
    with pytest.raises(HierlocError, match="PoseGraphParams"):
        PoseGraphParams(**kwargs)


def test_closure_sigma_theta_default_and_kernel_defaults():
    p = PoseGraphParams(heading_sigma=0.02)
    assert p.closure_sigmas[2] == pytest.approx(np.sqrt(2) * 0.02)
    assert PoseGraphParams(kernel="dcs").kernel_value == 1.0
    assert PoseGraphParams(kernel="cauchy", kernel_param=0.5).kernel_value == 0.5
