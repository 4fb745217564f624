"""Trajectory files (TUM, KITTI) and the trajectory metrics (ATE after Umeyama alignment, RPE)
of :mod:`hierloc.evaluate.trajectory`, checked against computations done another way: the
closed-form planar similarity (complex numbers, no SVD), hand-computed relative poses, and,
when it is installed, the ``evo`` package itself reading our files."""

from __future__ import annotations

import copy
import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.cli import main
from hierloc.data import write_dataset
from hierloc.evaluate.trajectory import (
    Trajectory,
    align,
    ate,
    kitti_text,
    load_trajectories,
    parse_deltas,
    read_kitti,
    read_tum,
    rpe,
    rpe_pairs,
    statistics,
    umeyama,
    write_trajectory,
)

N_TRAIN, N_TEST = 60, 40


def _wrap(a):
    return np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi


def _route(n, offset):
    """A closed loop (an ellipse, about 25 m) with the heading along the path."""
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x, y = (4 + offset) * np.cos(s), (3 + offset) * np.sin(s)
    th = np.arctan2(np.gradient(y), np.gradient(x))
    return np.stack([x, y, th], axis=1)


def _odometry(poses, rng):
    """Dead reckoning: the true increments in the robot frame with noise, integrated."""
    out = np.empty_like(poses)
    out[0] = poses[0] + [0.3, -0.2, 0.1]
    for k in range(1, len(poses)):
        d = poses[k, :2] - poses[k - 1, :2]
        c, s = np.cos(poses[k - 1, 2]), np.sin(poses[k - 1, 2])
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) * (1 + rng.normal(0, .05))
        dth = _wrap(poses[k, 2] - poses[k - 1, 2]) + rng.normal(0, 0.02)
        c, s = np.cos(out[k - 1, 2]), np.sin(out[k - 1, 2])
        out[k, :2] = out[k - 1, :2] + [c * local[0] - s * local[1], s * local[0] + c * local[1]]
        out[k, 2] = out[k - 1, 2] + dth
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A dataset (train loop, test loop 0.2 m outside it, odometry, t) and a results file
    whose matched frames are the nearest training frames (every 7th one wrong) and whose
    headings are the true ones in the compass frame of the first training frame, with
    noise."""
    rng = np.random.default_rng(3)
    root = tmp_path_factory.mktemp("traj")
    poses = np.concatenate([_route(N_TRAIN, 0.0), _route(N_TEST, 0.2)])
    odo = _odometry(poses, rng)
    n = len(poses)
    imgs = np.zeros((n, 4, 16), np.uint8)
    ds = write_dataset(root / "ds", imgs, poses=poses, odometry=odo, t=10 + 0.5 * np.arange(n),
                       split=["train"] * N_TRAIN + ["test"] * N_TEST)
    frames = np.arange(N_TRAIN, n)
    d = np.hypot(*(poses[frames, None, :2] - poses[None, :N_TRAIN, :2]).transpose(2, 0, 1))
    matched = d.argmin(axis=1)
    matched[::7] = (matched[::7] + 15) % N_TRAIN
    heading = _wrap(poses[frames, 2] - poses[0, 2] + rng.normal(0, 0.05, frames.size))
    res = root / "loc.csv"
    with open(res, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "aspect", "matched_frame", "heading", "confidence"])
        for f, m, h in zip(frames, matched, heading, strict=True):
            w.writerow([f, 0, m, f"{h:.6f}", "0.9"])
    return SimpleNamespace(root=root, ds=ds, res=res, poses=poses, odo=odo, frames=frames,
                           matched=matched, heading=np.array([float(f"{h:.6f}")
                                                              for h in heading]))


def _traj(xy, theta=None, name="t"):
    n = len(xy)
    return Trajectory(name, np.asarray(xy, float), None if theta is None else
                      np.asarray(theta, float), np.arange(n), np.arange(n, dtype=float))


def _similarity_closed_form(x, y, scale: bool):
    """The planar least-squares similarity without SVD: with complex z = x - mean x and
    w = y - mean y, a = sum(conj(z) w) / sum(|z|^2) minimizes sum |w - a z|^2; the rigid
    fit takes a / |a|."""
    zx = x[:, 0] + 1j * x[:, 1]
    zy = y[:, 0] + 1j * y[:, 1]
    mx, my = zx.mean(), zy.mean()
    a = np.sum(np.conj(zx - mx) * (zy - my)) / np.sum(np.abs(zx - mx) ** 2)
    if not scale:
        a = a / abs(a)
    b = my - a * mx
    return a, b


# ---------------------------------------------------------------------------- alignment


@pytest.mark.parametrize("m", [2, 3])
def test_umeyama_recovers_a_planted_similarity_exactly(m):
    rng = np.random.default_rng(m)
    x = rng.normal(size=(50, m)) * [3, 2, 1][:m]
    q, _ = np.linalg.qr(rng.normal(size=(m, m)))
    rot = q.copy()
    rot[:, 0] *= np.sign(np.linalg.det(q))       # a rotation: det +1
    c, t = 1.7, rng.normal(size=m)
    y = c * x @ rot.T + t
    r2, t2, c2 = umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(r2, rot, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    assert c2 == pytest.approx(c, abs=1e-12)
    r3, _, c3 = umeyama(x, y, with_scale=False)  # the rotation does not depend on the scale
    np.testing.assert_allclose(r3, rot, atol=1e-12)
    assert c3 == 1.0


def test_umeyama_never_mirrors_and_refuses_degenerate_points():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 2))
    rot, _, _ = umeyama(x, x * [1, -1])            # a mirror image
    assert np.linalg.det(rot) == pytest.approx(1.0)
    with pytest.raises(HierlocError, match="do not span"):
        umeyama(np.ones((5, 2)), x[:5])
    with pytest.raises(HierlocError, match="do not span"):
        umeyama(x[:1], x[:1])


@pytest.mark.parametrize("mode", ["se2", "sim2"])
def test_ate_equals_the_closed_form_alignment_to_1e9(mode):
    """Planted similarity plus noise: the ATE equals the residual of the SVD-free complex
    least-squares fit, statistic by statistic."""
    rng = np.random.default_rng(7)
    gt = np.cumsum(rng.normal(size=(200, 2)), axis=0)
    ang, c, t = 0.8, 0.6, np.array([5.0, -3.0])
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    est = ((gt - t) @ rot) / c + rng.normal(0, 0.3, gt.shape)   # gt = c R est + t + noise
    th = rng.uniform(-np.pi, np.pi, 200)
    a_r = ate(_traj(est, th, "est"), _traj(gt, th + ang, "gt"), mode)
    a, b = _similarity_closed_form(est, gt, scale=mode == "sim2")
    fit = a * (est[:, 0] + 1j * est[:, 1]) + b
    err = np.abs(gt[:, 0] + 1j * gt[:, 1] - fit)
    np.testing.assert_allclose(a_r["errors"], err, rtol=0, atol=1e-9)
    ref = {"rmse": np.sqrt(np.mean(err ** 2)), "mean": err.mean(), "median": np.median(err),
           "std": err.std(), "min": err.min(), "max": err.max()}
    for k, v in ref.items():
        assert a_r["translation_m"][k] == pytest.approx(v, abs=1e-9), k
    al = a_r["alignment"]
    assert math.radians(al["rotation_deg"]) == pytest.approx(np.angle(a), abs=1e-9)
    assert al["scale"] == pytest.approx(abs(a) if mode == "sim2" else 1.0, abs=1e-9)
    # the headings turn with the alignment: the planted turn is recovered up to the noise
    assert a_r["heading_deg"]["max"] < 5.0


def test_alignment_without_noise_recovers_the_planted_transform_and_zero_error():
    gt = _route(80, 0.0)
    ang, c, t = -2.0, 2.5, np.array([1.0, 7.0])
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    est_xy = ((gt[:, :2] - t) @ rot) / c
    est = _traj(est_xy, gt[:, 2] - ang)
    al, info = align(est, _traj(gt[:, :2], gt[:, 2]), "sim2")
    assert info["rotation_deg"] == pytest.approx(math.degrees(ang), abs=1e-9)
    assert info["scale"] == pytest.approx(c, abs=1e-12)
    np.testing.assert_allclose(info["translation"], t, atol=1e-9)
    np.testing.assert_allclose(al.xy, gt[:, :2], atol=1e-9)
    np.testing.assert_allclose(_wrap(al.theta - gt[:, 2]), 0, atol=1e-12)
    r = ate(est, _traj(gt[:, :2], gt[:, 2]), "sim2")
    assert r["translation_m"]["max"] < 1e-9 and r["heading_deg"]["max"] < 1e-9
    # rigid alignment leaves the scale: the error is the scale's
    assert ate(est, _traj(gt[:, :2], gt[:, 2]), "se2")["translation_m"]["rmse"] > 1.0


# ---------------------------------------------------------------------------- RPE


def test_rpe_on_a_hand_computed_case():
    """Ground truth along x, 1 m apart, heading 0; an estimate with a sideways slip, a
    heading bump and a jump.  Per frame pair (delta 1 frame): translation errors 0.1, 0.1,
    2 sin(0.05), 0.5 and rotation errors 0, 0.1, 0.1, 0 rad."""
    gt = _traj([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]], [0, 0, 0, 0, 0])
    est = _traj([[0, 0], [1, 0.1], [2, 0], [3, 0], [4, 0.5]], [0, 0, 0.1, 0, 0])
    r = rpe(est, gt, 1, "f")
    assert r["pairs"] == 4 and r["relation"] == "trans_part"
    np.testing.assert_allclose(r["errors"], [0.1, 0.1, 2 * math.sin(0.05), 0.5], atol=1e-12)
    np.testing.assert_allclose(r["rotation_errors_deg"], np.degrees([0, 0.1, 0.1, 0]),
                               atol=1e-9)
    assert r["translation_m"]["max"] == pytest.approx(0.5)
    # 2 m along the ground truth: consecutive pairs (0, 2), (2, 4)
    np.testing.assert_array_equal(rpe_pairs(gt.xy, 2.0, "m"), [[0, 2], [2, 4]])
    r = rpe(est, gt, 2.0, "m")
    # (0,2): est moves (2, 0) in frame 0's axes; (2,4): (2, 0.5) turned by -0.1 rad
    e2 = np.hypot(2 * math.cos(0.1) + 0.5 * math.sin(0.1) - 2,
                  -2 * math.sin(0.1) + 0.5 * math.cos(0.1))
    np.testing.assert_allclose(r["errors"], [0.0, e2], atol=1e-12)
    # all pairs within 10% of 2 m: (0,2), (1,3), (2,4); frame 3 has no partner 2 m on
    np.testing.assert_array_equal(rpe_pairs(gt.xy, 2.0, "m", all_pairs=True),
                                  [[0, 2], [1, 3], [2, 4]])
    np.testing.assert_array_equal(rpe_pairs(gt.xy, 2, "f", all_pairs=True),
                                  [[0, 2], [1, 3], [2, 4]])
    np.testing.assert_array_equal(rpe_pairs(gt.xy, 2, "f"), [[0, 2], [2, 4]])
    # without headings: the point distance | |dq| - |dp| |
    r = rpe(_traj(est.xy), gt, 1, "f")
    assert r["relation"] == "point_distance"
    np.testing.assert_allclose(r["errors"], [math.hypot(1, .1) - 1, math.hypot(1, .1) - 1, 0,
                                             math.hypot(1, .5) - 1], atol=1e-12)


def test_rpe_is_unchanged_by_a_rigid_motion_of_the_estimate():
    rng = np.random.default_rng(1)
    gt = _route(60, 0.0)
    est_xy = gt[:, :2] + rng.normal(0, 0.1, (60, 2))
    est_th = gt[:, 2] + rng.normal(0, 0.05, 60)
    ang, t = 1.1, np.array([3.0, -4.0])
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    ref = _traj(gt[:, :2], gt[:, 2])
    a = rpe(_traj(est_xy, est_th), ref, 1.0, "m")
    b = rpe(_traj(est_xy @ rot.T + t, est_th + ang), ref, 1.0, "m")
    np.testing.assert_allclose(a["errors"], b["errors"], atol=1e-12)
    np.testing.assert_allclose(a["rotation_errors_deg"], b["rotation_errors_deg"], atol=1e-9)


def test_statistics_and_delta_parsing():
    s = statistics([3.0, 4.0])
    assert s == {"n": 2, "rmse": math.sqrt(12.5), "mean": 3.5, "median": 3.5, "std": 0.5,
                 "min": 3.0, "max": 4.0, "sse": 25.0}
    assert statistics([])["rmse"] is None
    assert parse_deltas("5, 1,2", "m") == (1.0, 2.0, 5.0)
    for bad, unit in (("1,x", "m"), ("0", "m"), ("1.5", "f"), ("1,1", "m"), ("", "m")):
        with pytest.raises(HierlocError, match="--delta"):
            parse_deltas(bad, unit)


# ---------------------------------------------------------------------------- files


def test_trajectories_of_a_results_file(run):
    ts = load_trajectories(run.res, run.ds)
    f = run.frames
    np.testing.assert_array_equal(ts.frame, f)
    np.testing.assert_array_equal(ts.stamps, 10 + 0.5 * f)
    assert ts.stamp_kind == "t" and ts.heading_known
    np.testing.assert_array_equal(ts.ground_truth.xy, run.poses[f, :2])
    np.testing.assert_array_equal(ts.estimate.xy, run.poses[run.matched, :2])
    np.testing.assert_allclose(ts.estimate.theta, _wrap(run.heading + run.poses[0, 2]),
                               atol=1e-12)
    np.testing.assert_array_equal(ts.odometry.xy, run.odo[f, :2])
    # with the map: each heading turned through its matched frame's map heading
    hmap = SimpleNamespace(frames=np.arange(N_TRAIN), headings=np.full(N_TRAIN, 0.25))
    ts2 = load_trajectories(run.res, run.ds, hmap)
    np.testing.assert_allclose(ts2.estimate.theta, _wrap(run.heading - 0.25 +
                                                         run.poses[run.matched, 2]),
                               atol=1e-12)


def test_tum_and_kitti_files_round_trip(run, tmp_path):
    ts = load_trajectories(run.res, run.ds)
    for which in ("estimate", "ground-truth", "odometry"):
        tr = ts.get(which)
        write_trajectory(tmp_path / "a.tum", tr, "tum")
        write_trajectory(tmp_path / "a.kitti", tr, "kitti")
        lines = (tmp_path / "a.tum").read_text().splitlines()
        assert len(lines) == len(tr) and all(len(ln.split(" ")) == 8 for ln in lines)
        assert all(len(ln.split(" ")) == 12 for ln in (tmp_path / "a.kitti").read_text()
                   .splitlines())
        stamps, xy, yaw = read_tum(tmp_path / "a.tum")
        np.testing.assert_array_equal(stamps, tr.stamps)       # shortest repr: exact
        np.testing.assert_array_equal(xy, tr.xy)
        np.testing.assert_allclose(_wrap(yaw - tr.theta), 0, atol=1e-12)
        xy, yaw = read_kitti(tmp_path / "a.kitti")
        np.testing.assert_array_equal(xy, tr.xy)
        np.testing.assert_allclose(_wrap(yaw - tr.theta), 0, atol=1e-12)
    # KITTI rows are [R | t] with R a turn about z
    row = np.array(kitti_text(_traj([[1.0, 2.0]], [0.5])).split(), float).reshape(3, 4)
    np.testing.assert_allclose(row[:, :3], [[math.cos(.5), -math.sin(.5), 0],
                                            [math.sin(.5), math.cos(.5), 0], [0, 0, 1]])
    np.testing.assert_array_equal(row[:, 3], [1, 2, 0])


def _without_columns(src, dest, drop):
    import shutil

    shutil.copytree(src, dest)
    rows = list(csv.reader(open(dest / "frames.csv")))
    keep = [i for i, h in enumerate(rows[0]) if h not in drop]
    with open(dest / "frames.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([[r[i] for i in keep] for r in rows])
    return dest


def test_no_time_column_and_position_only_ground_truth(run, tmp_path):
    ds = _without_columns(run.ds, tmp_path / "pos", {"t", "theta"})
    ts = load_trajectories(run.res, ds)
    assert ts.stamp_kind == "frame" and not ts.heading_known
    np.testing.assert_array_equal(ts.stamps, run.frames)
    assert ts.ground_truth.theta is None
    assert any("no theta" in n for n in ts.notes)
    r = ate(ts.estimate, ts.ground_truth, "se2")
    assert r["heading_deg"] is None
    assert rpe(ts.estimate, ts.ground_truth, 1.0)["relation"] == "point_distance"
    assert main(["evaluate", "trajectory", str(run.res), str(ds), "-o",
                 str(tmp_path / "ev")]) == 0
    md = (tmp_path / "ev" / "report.md").read_text()
    assert "not measured" in md and "point_distance" in md


# ---------------------------------------------------------------------------- command line


def test_cli_export_and_evaluate(run, tmp_path, capsys):
    out = tmp_path / "est.tum"
    assert main(["export-trajectory", str(run.res), str(run.ds), "--format", "tum",
                 "-o", str(out)]) == 0
    assert len(out.read_text().splitlines()) == N_TEST
    assert main(["export-trajectory", str(run.res), str(run.ds), "--format", "kitti",
                 "--which", "odometry", "-o", str(tmp_path / "odo.kitti")]) == 0
    ev = tmp_path / "ev"
    assert main(["evaluate", "trajectory", str(run.res), str(run.ds), "-o", str(ev),
                 "--align", "se2", "--delta", "1,3"]) == 0
    import json

    rep = json.loads((ev / "report.json").read_text())
    assert {"report.md", "report.html", "trajectory.png"} <= {p.name for p in ev.iterdir()}
    ts = load_trajectories(run.res, run.ds)
    a = ate(ts.estimate, ts.ground_truth, "se2")
    assert rep["results"]["estimate"]["ate"]["translation_m"]["rmse"] == pytest.approx(
        a["translation_m"]["rmse"], abs=1e-12)
    r = rpe(a["aligned"], ts.ground_truth, 3.0, "m")
    got = rep["results"]["estimate"]["rpe"][1]
    assert got["delta"] == 3.0 and got["pairs"] == r["pairs"]
    assert got["translation_m"]["rmse"] == pytest.approx(r["translation_m"]["rmse"], abs=1e-12)
    assert set(rep["results"]) == {"estimate", "odometry"}
    assert any(c.startswith("evo_rpe tum gt.tum est.tum -a --delta 3") for c in rep["evo"])


def _one_line_error(capsys, argv, *paths):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("hierloc: error: ") and err.count("\n") == 1, err
    for p in paths:
        assert not p.exists()
    return err


def test_cli_bad_input_is_one_line_exit_2_nothing_written(run, tmp_path, capsys):
    o, d = tmp_path / "x.tum", tmp_path / "ev"
    # a results file of a larger dataset: frames beyond this one's rows
    big = tmp_path / "big.csv"
    big.write_text(run.res.read_text().replace(f"\n{N_TRAIN + N_TEST - 1},",
                                               f"\n{N_TRAIN + N_TEST + 5},"))
    err = _one_line_error(capsys, ["export-trajectory", str(big), str(run.ds), "--format",
                                   "tum", "-o", str(o)], o)
    assert "another dataset" in err
    _one_line_error(capsys, ["evaluate", "trajectory", str(big), str(run.ds), "-o", str(d)], d)
    # frames of two splits (a results file of a dataset split differently)
    mixed = tmp_path / "mixed.csv"
    lines = run.res.read_text().splitlines()
    mixed.write_text("\n".join([lines[0], "5,0,3,0.1,0.9"] + lines[1:]) + "\n")
    assert "splits" in _one_line_error(capsys, ["evaluate", "trajectory", str(mixed),
                                                str(run.ds), "-o", str(d)], d)
    # no ground truth
    nogt = _without_columns(run.ds, tmp_path / "nogt", {"x", "y", "theta"})
    assert "no ground truth" in _one_line_error(
        capsys, ["evaluate", "trajectory", str(run.res), str(nogt), "-o", str(d)], d)
    assert "no ground truth" in _one_line_error(
        capsys, ["export-trajectory", str(run.res), str(nogt), "--format", "tum", "-o",
                 str(o)], o)
    noodo = _without_columns(run.ds, tmp_path / "noodo", {"odom_x", "odom_y", "odom_theta"})
    assert "no odometry" in _one_line_error(
        capsys, ["export-trajectory", str(run.res), str(noodo), "--format", "tum", "--which",
                 "odometry", "-o", str(o)], o)
    # unknown format, bad delta, not a results file, output onto the results file
    _one_line_error(capsys, ["export-trajectory", str(run.res), str(run.ds), "--format",
                             "g2o", "-o", str(o)], o)
    _one_line_error(capsys, ["evaluate", "trajectory", str(run.res), str(run.ds), "-o",
                             str(d), "--delta", "1.5", "--delta-unit", "f"], d)
    notres = tmp_path / "n.csv"
    notres.write_text("a,b\n1,2\n")
    _one_line_error(capsys, ["export-trajectory", str(notres), str(run.ds), "--format", "tum",
                             "-o", str(o)], o)
    before = run.res.read_text()
    _one_line_error(capsys, ["export-trajectory", str(run.res), str(run.ds), "--format", "tum",
                             "-o", str(run.res)])
    assert run.res.read_text() == before


# ---------------------------------------------------------------------------- evo itself


def test_evo_gives_our_numbers_from_our_files(run, tmp_path):
    """evo's APE and RPE on the exported TUM and KITTI files equal ours: translation to 1e-9 m,
    angles to 1e-6 degrees (evo takes the angle through arccos of the trace)."""
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.main_ape import ape as evo_ape
    from evo.main_rpe import rpe as evo_rpe
    from evo.tools import file_interface as fi

    pos_only = _without_columns(run.ds, tmp_path / "pos", {"theta"})
    PR = metrics.PoseRelation
    for ds in (run.ds, pos_only):
        ts = load_trajectories(run.res, ds)
        gt = ts.ground_truth
        for which in ("estimate", "odometry"):
            tr = ts.get(which)
            for fmt in ("tum", "kitti"):
                write_trajectory(tmp_path / f"gt.{fmt}", gt, fmt)
                write_trajectory(tmp_path / f"e.{fmt}", tr, fmt)
                if fmt == "tum":
                    ref0, est0 = sync.associate_trajectories(
                        fi.read_tum_trajectory_file(tmp_path / "gt.tum"),
                        fi.read_tum_trajectory_file(tmp_path / "e.tum"))
                else:
                    ref0 = fi.read_kitti_poses_file(tmp_path / "gt.kitti")
                    est0 = fi.read_kitti_poses_file(tmp_path / "e.kitti")
                assert est0.num_poses == len(tr)
                for mode, flags in (("none", {}), ("se2", {"align": True}),
                                    ("sim2", {"align": True, "correct_scale": True})):
                    ours = ate(tr, gt, mode)

                    def run_ape(rel, ref0=ref0, est0=est0, flags=flags):
                        return evo_ape(copy.deepcopy(ref0), copy.deepcopy(est0), rel,
                                       **flags).stats

                    theirs = run_ape(PR.translation_part)
                    for k in ("rmse", "mean", "median", "std", "min", "max"):
                        assert theirs[k] == pytest.approx(ours["translation_m"][k],
                                                          abs=1e-9), (which, fmt, mode, k)
                    if ours["heading_deg"] is not None:
                        theirs = run_ape(PR.rotation_angle_deg)
                        assert theirs["rmse"] == pytest.approx(ours["heading_deg"]["rmse"],
                                                               abs=1e-6)
                    for delta, unit, allp in ((1.0, "m", False), (3.0, "m", True),
                                              (4, "f", False)):
                        mine = rpe(ours["aligned"], gt, delta, unit, all_pairs=allp)
                        rels = ([(PR.translation_part, "translation_m", 1e-9),
                                 (PR.rotation_angle_deg, "rotation_deg", 1e-6)]
                                if mine["relation"] == "trans_part" else
                                [(PR.point_distance, "point_distance_m", 1e-9)])
                        for rel, key, tol in rels:
                            res = evo_rpe(copy.deepcopy(ref0), copy.deepcopy(est0), rel,
                                          delta=delta, delta_unit=metrics.Unit.meters
                                          if unit == "m" else metrics.Unit.frames,
                                          all_pairs=allp, pairs_from_reference=True,
                                          **flags)
                            assert res.stats["rmse"] == pytest.approx(
                                mine[key]["rmse"], abs=tol), (which, fmt, mode, delta, key)
                            assert len(res.np_arrays["error_array"]) == mine["pairs"]
