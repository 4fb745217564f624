"""Ground truth of position only (frames.csv with x, y and no theta): every command works,
reports the same position figures as with theta, and marks the heading as not measured."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.data import read_frames, write_dataset
from hierloc.data.dataset import HEADING_NOT_MEASURED, has_heading
from hierloc.hmap import HierarchicalMap
from tests.test_cli_data import run_cli

NOT_MEASURED = HEADING_NOT_MEASURED.split(": ", 1)[1]


def _drop_columns(src, dest, drop):
    shutil.copytree(src, dest)
    with open(dest / "frames.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [j for j, h in enumerate(rows[0]) if h not in drop]
    with open(dest / "frames.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([[r[j] for j in keep] for r in rows])
    return dest


@pytest.fixture(scope="module")
def pos_run(rooms_run, tmp_path_factory):
    """The rooms run of the shared fixture with its theta column removed."""
    return _drop_columns(rooms_run[0], tmp_path_factory.mktemp("posonly") / "rooms",
                         {"theta"})


@pytest.fixture(scope="module")
def pos_map(pos_run, tmp_path_factory):
    from hierloc.cli import main

    path = tmp_path_factory.mktemp("posmodel") / "rooms.hmap"
    assert main(["build", str(pos_run), "-o", str(path), "--seed", "0"]) == 0
    return path


def _same_except(a: dict, b: dict, skip=()):
    assert {k for k in a if k not in skip} == {k for k in b if k not in skip}
    for k in a:
        if k not in skip:
            np.testing.assert_equal(a[k], b[k], err_msg=k)      # NaN equals NaN


# ---------------------------------------------------------------------------- reading


def test_read_position_only(rooms_run, pos_run, tmp_path):
    full, pos = read_frames(rooms_run[0]), read_frames(pos_run)
    np.testing.assert_array_equal(pos.poses[:, :2], full.poses[:, :2])
    assert np.isnan(pos.poses[:, 2]).all()
    assert not pos.heading_known and full.heading_known and not has_heading(None)
    assert pos.path_length() == pytest.approx(full.path_length())
    # a heading without a position, or half a position, is still refused
    for drop, missing in (({"x", "y"}, "lacks \\['x', 'y'\\]"), ({"y", "theta"}, "lacks")):
        d = _drop_columns(rooms_run[0], tmp_path / "-".join(sorted(drop)), drop)
        with pytest.raises(HierlocError, match=missing):
            read_frames(d)
    # writing a position-only ground truth writes x, y and no theta column
    imgs = np.zeros((3, 8, 32), np.float32)
    p = np.c_[np.arange(3.0), np.ones(3), np.full(3, np.nan)]
    out = write_dataset(tmp_path / "w", imgs, poses=p)
    back = read_frames(out)
    assert "theta" not in back.header and not back.heading_known
    np.testing.assert_array_equal(back.poses[:, :2], p[:, :2])
    out2 = write_dataset(tmp_path / "w2", imgs, poses=p[:, :2])
    assert read_frames(out2).header == back.header


def test_check_says_position_only(pos_run, rooms_run, capsys):
    rc, out, err = run_cli(capsys, "check", pos_run)
    assert rc == 0, err
    assert "ground truth: position only" in out
    rc, out, _ = run_cli(capsys, "check", rooms_run[0])
    assert "ground truth yes" in out and "position only" not in out


# ---------------------------------------------------------------------------- build, localize


def test_build_is_the_same_without_theta(rooms_map, pos_map):
    a, b = HierarchicalMap.load(rooms_map), HierarchicalMap.load(pos_map)
    assert a.n_aspects == b.n_aspects and a.warnings == b.warnings
    for name in ("frames", "headings", "aspect_of_frame", "top_edges", "global_coeffs",
                 "aspect_errors"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for x, y in zip(a.bottom, b.bottom, strict=True):
        np.testing.assert_array_equal(x.positions, y.positions)
    np.testing.assert_array_equal(a.truth[:, :2], b.truth[:, :2])
    assert np.isnan(b.truth[:, 2]).all()


def test_build_online_without_theta(pos_run, tmp_path, capsys):
    rc, out, err = run_cli(capsys, "build", pos_run, "--online", "-o", tmp_path / "on.hmap")
    assert rc == 0, err
    m = HierarchicalMap.load(tmp_path / "on.hmap")
    assert m.truth is not None and np.isnan(m.truth[:, 2]).all()
    rc, out, err = run_cli(capsys, "localize", tmp_path / "on.hmap", pos_run, "--limit", "5",
                           "-o", tmp_path / "on.csv")
    assert rc == 0, err
    assert NOT_MEASURED in out


@pytest.mark.parametrize("method", ["hierarchy", "filter"])
def test_localize_same_positions_heading_not_measured(rooms_run, rooms_map, pos_run, pos_map,
                                                      method, tmp_path, capsys):
    outs = {}
    for name, model, data in (("full", rooms_map, rooms_run[0]), ("pos", pos_map, pos_run)):
        rc, out, err = run_cli(capsys, "localize", model, data, "--method", method,
                               "--limit", "12", "-o", tmp_path / f"{name}.csv")
        assert rc == 0, err
        outs[name] = out.replace(str(tmp_path / f"{name}.csv"), "CSV").splitlines()
    # the CSV holds no heading error: byte for byte the same
    assert (tmp_path / "full.csv").read_bytes() == (tmp_path / "pos.csv").read_bytes()
    full = [ln for ln in outs["full"] if not ln.startswith("heading")]
    pos = [ln for ln in outs["pos"] if not ln.startswith("heading")]
    assert full == pos and any(ln.startswith("position") for ln in pos)
    assert any(ln.startswith("heading") and "median error" in ln for ln in outs["full"])
    assert any(ln.startswith("heading") and NOT_MEASURED in ln for ln in outs["pos"])
    assert not any("nan" in ln for ln in outs["pos"])


def test_scores_without_theta(rooms_run, rooms_map, pos_run, pos_map):
    from hierloc.data import read_dataset
    from hierloc.localize import Localizer, score
    from hierloc.localize.evaluate import heading_errors

    full_map, pmap = HierarchicalMap.load(rooms_map), HierarchicalMap.load(pos_map)
    ds = read_dataset(pos_run, size=tuple(pmap.image_shape), split="test")
    full_ds = read_frames(rooms_run[0]).select("test")
    est = Localizer(pmap, "hierarchy", rng=0).run(ds, limit=8)
    s_pos = score(pmap, est, ds.poses[:8])
    s_full = score(full_map, est, full_ds.poses[:8])
    assert s_full["heading_measured"] and not s_pos["heading_measured"]
    _same_except(s_full, s_pos, {"heading_measured", "median_heading_error_deg",
                                 "heading_within_10deg_rate"})
    # a full test run against a position-only map is not measured either
    assert not score(pmap, est, full_ds.poses[:8])["heading_measured"]
    with pytest.raises(HierlocError, match="theta"):
        heading_errors(pmap, est, ds.poses[:8])


# ---------------------------------------------------------------------------- evaluations


def _report(path):
    doc = json.loads((path / "report.json").read_text())
    for k in ("model", "dataset"):
        doc.pop(k, None)
    return doc


def test_evaluate_occlusion_and_kidnapped(rooms_run, rooms_map, pos_run, pos_map, tmp_path,
                                          capsys):
    docs = {}
    for name, model, data in (("full", rooms_map, rooms_run[0]), ("pos", pos_map, pos_run)):
        rc, out, err = run_cli(capsys, "evaluate", "occlusion", model, data, "-o",
                               tmp_path / f"occ-{name}", "--levels", "0.3", "--limit", "10",
                               "--methods", "global,hierarchy,filter")
        assert rc == 0, err
        assert "nan" not in out
        docs[f"occ-{name}"] = _report(tmp_path / f"occ-{name}")
        rc, out, err = run_cli(capsys, "evaluate", "kidnapped", model, data, "-o",
                               tmp_path / f"kid-{name}", "--trials", "1", "--teleports", "1",
                               "--min-piece", "12")
        assert rc == 0, err
        docs[f"kid-{name}"] = _report(tmp_path / f"kid-{name}")
    assert docs["occ-full"] == docs["occ-pos"]
    assert docs["kid-full"] == docs["kid-pos"]
    pr = docs["occ-pos"]["place_recognition"]
    assert set(pr["recall@1"]) == {"global", "hierarchy", "filter"}
    assert "Place recognition" in (tmp_path / "occ-pos" / "report.md").read_text()
    assert (tmp_path / "occ-pos" / "pr_curves.png").is_file()


def test_evaluate_layout_and_check_loops(rooms_run, rooms_map, pos_run, pos_map, tmp_path,
                                         capsys):
    rc, out, err = run_cli(capsys, "evaluate", "layout", pos_run, "-o", tmp_path / "lay",
                           "--time-limit", "2", "--workers", "1")
    assert rc == 0, err
    assert _report(tmp_path / "lay")["n_frames"] == int((rooms_run[1].split == "train").sum())
    pytest.importorskip("gtsam")
    docs = {}
    for name, model, data in (("full", rooms_map, rooms_run[0]), ("pos", pos_map, pos_run)):
        rc, out, err = run_cli(capsys, "check-loops", model, data, "-o", tmp_path / name)
        assert rc == 0, err
        assert "place recog." in out
        docs[name] = _report(tmp_path / name)
    assert docs["full"] == docs["pos"]
    assert docs["pos"]["summary"]["place_recognition"]["n_closures"] > 0


def test_homing_with_a_position_only_map(rooms_map, pos_map):
    from hierloc.evaluate.homing import HomingParams, run_homing
    from hierloc.evaluate.report import homing_sections

    p = HomingParams(pairs=1, conditions=("clean",), modes=("plain",), max_steps=3)
    full = run_homing("rooms", p, hmap=HierarchicalMap.load(rooms_map))
    pos = run_homing("rooms", p, hmap=HierarchicalMap.load(pos_map))
    (a,), (b,) = full["runs"], pos["runs"]
    _same_except(a, b, {"heading_error"})
    assert all(v is None for v in b["heading_error"])
    assert all(v is not None for v in a["heading_error"])
    assert full["heading_measured"] and not pos["heading_measured"]
    text = " ".join(homing_sections(pos)[0].paragraphs)
    assert NOT_MEASURED in text
