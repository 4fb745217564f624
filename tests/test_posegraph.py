"""Tests of hierloc.posegraph: the gtsam loop-closure check (Štivec et al., Sec. 2.3 "Loop
closing")."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.posegraph import (
    PoseGraphParams,
    build_graph,
    check_closures,
    compare_to_layout,
    initial_poses,
    inject_false_closures,
    plot_comparison,
    simulate_odometry,
)

gtsam = pytest.importorskip("gtsam")


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def square_truth(side: int = 5) -> np.ndarray:
    """4 sides x ``side`` m, 1 m steps, counterclockwise; pose 4*side == pose 0."""
    dirs = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    th = np.repeat(dirs, side)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(np.c_[np.cos(th), np.sin(th)], axis=0)])
    heading = np.concatenate([th, [th[0]]])  # heading of travel out of each pose
    return np.c_[np.round(xy, 12), wrap(heading)]


def circle_truth(radius=5.0, step=0.3, passes=3, drift=0.1):
    """A circle driven ``passes`` times, the radius growing ``drift`` m per pass."""
    n_per = int(round(2 * np.pi * radius / step))
    t = np.arange(passes * n_per) / n_per
    r = radius + drift * t
    ang = 2 * np.pi * t
    return np.c_[r * np.cos(ang), r * np.sin(ang), wrap(ang + np.pi / 2)]


def pose2_log(p):
    """Pose2 Logmap (x, y, theta) -> tangent vector (the hand oracle)."""
    x, y, w = p
    if abs(w) < 1e-12:
        return np.array([x, y, w])
    # V = [[sin w, -(1 - cos w)], [1 - cos w, sin w]] / w ; v = V^-1 t
    V = np.array([[np.sin(w), -(1 - np.cos(w))], [1 - np.cos(w), np.sin(w)]]) / w
    v = np.linalg.solve(V, [x, y])
    return np.array([v[0], v[1], w])


def pose2_between(p, q):
    """p^-1 q for poses (x, y, theta)."""
    c, s = np.cos(p[2]), np.sin(p[2])
    d = np.asarray(q[:2]) - p[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap(q[2] - p[2])])


# ----------------------------------------------------------------------------- planted square

@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_square_true_closure_accepted_false_rejected(seed):
    truth = square_truth()
    n = len(truth)
    odo, head = simulate_odometry(truth, seed, trans_sigma_per_m=0.01, rot_sigma=0.02,
                                  compass_sigma=0.01)
    params = PoseGraphParams(odom_sigma_per_m=0.01, heading_sigma=0.01, closure_sigma_xy=0.1)
    closures = np.array([[0, n - 1], [5, 15]])  # end == start (true); corners 7 m apart (false)
    chk = check_closures(odo, head, closures, ["true", "false"], params)
    v_true, v_false = chk.verdicts
    assert (v_true["a"], v_true["b"], v_true["source"]) == (0, n - 1, "true")
    assert v_true["accepted"] and v_true["weight"] > 0.99 and v_true["chi2"] < 7.81
    assert not v_false["accepted"] and v_false["weight"] < 0.01 and v_false["chi2"] > 100
    err = np.linalg.norm(chk.poses[:, :2] - truth[:, :2], axis=1)
    assert err.max() < 0.1
    assert np.abs(wrap(chk.poses[:, 2] - truth[:, 2])).max() < 0.05
    assert chk.summary["by_source"] == {"true": {"n": 1, "accepted": 1},
                                        "false": {"n": 1, "accepted": 0}}
    # the GNC solution equals the least-squares solution of the graph without the outlier
    graph, values = build_graph(odo, head, closures[:1], params=params)
    ref = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    ref = np.array([[ref.atPose2(i).x(), ref.atPose2(i).y()] for i in range(n)])
    np.testing.assert_allclose(chk.poses[:, :2], ref, atol=1e-4)


@pytest.mark.parametrize("kernel", ["cauchy", "dcs"])
def test_square_other_kernels(kernel):
    truth = square_truth()
    odo, head = simulate_odometry(truth, 5, trans_sigma_per_m=0.01, compass_sigma=0.01)
    params = PoseGraphParams(odom_sigma_per_m=0.01, heading_sigma=0.01, closure_sigma_xy=0.1,
                             kernel=kernel)
    chk = check_closures(odo, head, [[0, 20], [5, 15]], ["t", "f"], params)
    assert chk.accepted.tolist() == [True, False]
    assert chk.summary["kernel"] == kernel


def test_lm_alone_is_pulled_by_the_false_closure():
    """Why the GNC stage: a least-squares (no kernel, no GNC) solve is bent by the false
    closure, the check is not."""
    truth = square_truth()
    odo, head = simulate_odometry(truth, 0, trans_sigma_per_m=0.01, compass_sigma=0.01)
    params = PoseGraphParams(odom_sigma_per_m=0.01, heading_sigma=0.01, closure_sigma_xy=0.1)
    graph, values = build_graph(odo, head, [[0, 20], [5, 15]], params=params)
    plain = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if i < 21:
            plain.add(f)
    sig = params.closure_sigmas
    for a, b in [(0, 20), (5, 15)]:
        plain.add(gtsam.BetweenFactorPose2(a, b, gtsam.Pose2(0, 0, wrap(head[b] - head[a])),
                                           gtsam.noiseModel.Diagonal.Sigmas(sig)))
    ls = gtsam.LevenbergMarquardtOptimizer(plain, values).optimize()
    ls = np.array([[ls.atPose2(i).x(), ls.atPose2(i).y()] for i in range(21)])
    chk = check_closures(odo, head, [[0, 20], [5, 15]], None, params)
    assert np.linalg.norm(ls - truth[:, :2], axis=1).max() > 1.0
    assert np.linalg.norm(chk.poses[:, :2] - truth[:, :2], axis=1).max() < 0.1


# ----------------------------------------------------------------------------- chi2 oracle

def test_chi2_is_hand_computed_mahalanobis_distance():
    # three poses, odometry along x with a turn, one closure with a planted relative pose
    odo = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.3], [1.5, 0.8, 0.9]])
    head = np.array([0.1, 0.45, 1.1])
    closure_pose = np.array([[1.2, 1.1, 0.7]])
    params = PoseGraphParams(odom_sigma_per_m=0.05, odom_sigma_floor=0.02, heading_sigma=0.03,
                             closure_sigma_xy=0.4, closure_sigma_theta=0.2)
    chk = check_closures(odo, head, [[0, 2]], ["c"], params, closure_poses=closure_pose)
    p = chk.poses
    # error = Logmap(measured^-1 * (x_0^-1 x_2)); chi2 = sum (e / sigma)^2
    hx = pose2_between(p[0], p[2])
    e = pose2_log(pose2_between(closure_pose[0], hx))
    expect = float(np.sum((e / np.array([0.4, 0.4, 0.2])) ** 2))
    assert chk.verdicts[0]["chi2"] == pytest.approx(expect, rel=1e-9, abs=1e-12)
    assert expect > 1e-3  # the closure disagrees with the odometry: a real, non-zero residual


def test_chi2_at_the_initial_values_of_a_tree():
    """No closures: the graph is a tree, so the solution is the initial values; a
    closure with zero GNC influence then has the chi2 of the initial poses."""
    odo = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    head = np.array([0.0, 0.0, np.pi / 2])
    init = initial_poses(odo, head)
    np.testing.assert_allclose(init, [[0, 0, 0], [2, 0, 0], [2, 2, np.pi / 2]], atol=1e-12)
    chk = check_closures(odo, head, np.zeros((0, 2), int), None, PoseGraphParams())
    np.testing.assert_allclose(chk.poses, init, atol=1e-6)
    assert chk.verdicts == [] and chk.summary["n_closures"] == 0
    # far closure (0, 2) claimed at zero translation: chi2 = (2^2 + 2^2)/0.5^2 = 32 at the
    # initial poses; at the GNC solution it is an outlier with weight 0 -> same poses
    chk2 = check_closures(odo, head, [[0, 2]], None, PoseGraphParams(closure_sigma_xy=0.5))
    v = chk2.verdicts[0]
    assert not v["accepted"] and v["weight"] < 0.01
    e = pose2_log(pose2_between(np.array([0, 0, np.pi / 2]),
                                pose2_between(chk2.poses[0], chk2.poses[2])))
    s = PoseGraphParams(closure_sigma_xy=0.5).closure_sigmas
    assert v["chi2"] == pytest.approx(np.sum((e / s) ** 2), rel=1e-9)
    assert v["chi2"] == pytest.approx(32.0, rel=1e-3)


# ----------------------------------------------------------------------------- many closures

def test_injected_false_closures_rejected_on_long_looped_path():
    truth = circle_truth()
    n = len(truth)
    odo, head = simulate_odometry(truth, 7, trans_sigma_per_m=0.03, rot_sigma=0.01,
                                  compass_sigma=0.03)
    # true closures: for each frame of passes 2 and 3, the nearest frame >= 60 frames earlier
    xy = truth[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    d[np.arange(n)[None, :] > np.arange(n)[:, None] - 60] = np.inf
    a = d.argmin(axis=1)
    b = np.flatnonzero(d[np.arange(n), a] <= 0.5)[::3]
    good = np.c_[a[b], b]
    assert len(good) >= 40
    bad = inject_false_closures(30, xy, 3, min_sep_frames=20, min_dist=2.0)
    closures = np.concatenate([good, bad])
    src = ["true"] * len(good) + ["injected"] * len(bad)
    params = PoseGraphParams(odom_sigma_per_m=0.05, heading_sigma=0.03)
    chk = check_closures(odo, head, closures, src, params)
    acc = chk.accepted
    is_true = np.array(src) == "true"
    assert (~acc[~is_true]).mean() >= 0.9
    assert acc[is_true].mean() >= 0.9
    assert acc[is_true].sum() / acc.sum() >= 0.95
    # optimized trajectory is closer to the truth than dead reckoning
    assert compare_to_layout(chk.poses, truth) < compare_to_layout(odo, truth)


# ----------------------------------------------------------------------------- false closures

# ----------------------------------------------------------------------------- similarity

def test_plot_comparison_writes_png(tmp_path):
    truth = square_truth()
    odo, head = simulate_odometry(truth, 0)
    chk = check_closures(odo, head, [[0, 20], [5, 15]], None, PoseGraphParams())
    out = tmp_path / "sub" / "cmp.png"
    assert plot_comparison(chk.poses, truth, out, check=chk, truth=truth) == out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["cmp.png"]


# ----------------------------------------------------------------------------- graph, errors

def test_build_graph_structure_and_initial_values():
    truth = square_truth()
    odo, head = simulate_odometry(truth, 1, trans_sigma_per_m=0.0, rot_sigma=0.1,
                                  compass_sigma=0.0)
    # exact increments + exact compass: the initial values are the truth even though the
    # odometry heading drifts
    np.testing.assert_allclose(initial_poses(odo, head), truth, atol=1e-9)
    assert np.abs(wrap(odo[:, 2] - truth[:, 2])).max() > 0.05
    graph, values = build_graph(odo, head, [[0, 20], [3, 9]])
    # prior, 20 odometry factors, 2 closures, then a heading prior on poses 1..20
    assert graph.size() == 21 + 2 + 20 and values.size() == 21
    # prior, odometry and heading-prior factors are satisfied exactly at the initial values
    assert sum(graph.at(i).error(values) for i in [*range(21), *range(23, 43)]) < 1e-12
    assert graph.at(22).error(values) > 1.0
    assert graph.at(23).keys() == [1]
    no_prior, _ = build_graph(odo, head, [[0, 20]], params=PoseGraphParams(heading_prior=False))
    assert no_prior.size() == 21 + 1


@pytest.mark.parametrize("kwargs, match", [
    (dict(closures=[[0, 5]]), r"closures row 0: frame indices must be in \[0, 2\]"),
    (dict(closures=[[1, 1]]), "needs two different frames"),
    (dict(closures=[[0, 1, 2]]), r"closures must be a \(k, 2\)"),
    (dict(closures=[[0.5, 1]]), "integer frame indices"),
    (dict(headings=np.zeros(4)), r"headings must be an \(3,\)"),
    (dict(odometry=np.zeros((3, 2))), r"odometry must be an \(n, 3\)"),
    (dict(sources=["a", "b"]), r"one string per closure \(1\), got 2"),
    (dict(closure_poses=np.zeros((2, 3))), r"closure_poses must be a \(1, 3\)"),
])
def test_check_closures_bad_input(kwargs, match):
    args = dict(odometry=np.c_[np.arange(3.0), np.zeros(3), np.zeros(3)], headings=np.zeros(3),
                closures=[[0, 2]], sources=None)
    args.update(kwargs)
    with pytest.raises(HierlocError, match=match):
        check_closures(**args)
