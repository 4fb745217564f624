"""hierloc build --online / extend through the command line; the online map as a regular model."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from hierloc.hmap import HierarchicalMap
from tests.conftest import train_only_copy
from tests.test_cli_data import run_cli


@pytest.fixture(scope="session")
def online_map(rooms_run, tmp_path_factory):
    from hierloc.cli import main

    d = tmp_path_factory.mktemp("online")
    path, trace = d / "rooms_online.hmap", d / "trace.csv"
    assert main(["build", str(rooms_run[0]), "--online", "-o", str(path), "--trace",
                 str(trace), "--seed", "0"]) == 0
    return path, trace


def _trace(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], [[int(r[0]), int(r[1]), int(r[2]), float(r[3])] for r in rows[1:]]


def test_build_online_trace_and_info(rooms_run, online_map, capsys):
    path, trace = online_map
    _, run = rooms_run
    header, rows = _trace(trace)
    assert header == ["frame", "aspect", "revisit_of", "seconds"]
    train = np.flatnonzero(run.split == "train")
    assert [r[0] for r in rows] == train.tolist()
    rc, out, err = run_cli(capsys, "info", path, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["info"]["online"] and doc["info"]["layout"] == "online"
    # the trace's aspect column is the model's aspect of every frame
    by_frame = {f["index"]: f["aspect"] for f in doc["frames"]}
    assert all(by_frame[f] == a for f, a, _, _ in rows)
    members = sorted(m for a in doc["aspects"] for m in a["members"])
    assert members == train.tolist()
    # a claimed revisit names an earlier training frame more than revisit.gap frames back
    gap = doc["params"]["online"]["revisit"]["gap"]
    pos = {int(f): k for k, f in enumerate(train)}
    for f, _, r, s in rows:
        assert s > 0
        if r >= 0:
            assert pos[f] - pos[r] > gap
    m = HierarchicalMap.load(path)
    assert m.aspect_errors.shape == (train.size, m.n_aspects)
    # the calibration sample: every second frame once an aspect exists
    assert np.isfinite(m.aspect_errors[2::2]).all() and np.isnan(m.aspect_errors[1::2]).all()
    assert m.global_basis.shape[1] == 6 and m.odometry.shape == (train.size, 3)


def test_online_map_is_a_regular_model(rooms_run, online_map, tmp_path, capsys):
    path, _ = online_map
    rc, out, err = run_cli(capsys, "plot", path, "-o", tmp_path / "plots")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "aspects_on_path.png", "hierarchy.png", "membership.png"]
    for method in ("hierarchy", "filter"):
        out_csv = tmp_path / f"{method}.csv"
        rc, out, err = run_cli(capsys, "localize", path, rooms_run[0], "--method", method,
                               "-o", out_csv)
        assert rc == 0, err
        assert out_csv.exists()
    pytest.importorskip("gtsam")
    rc, out, err = run_cli(capsys, "check-loops", path, rooms_run[0], "--json",
                           "--inject-false", "3")
    assert rc == 0, err
    assert "closures" in json.loads(out)


def test_extend_batch_map_with_the_test_run(rooms_run, rooms_map, tmp_path, capsys):
    _, run = rooms_run
    out, trace = tmp_path / "ext.hmap", tmp_path / "ext.csv"
    rc, _, err = run_cli(capsys, "extend", rooms_map, rooms_run[0], "--split", "test", "-o",
                         out, "--trace", trace)
    assert rc == 0, err
    old, new = HierarchicalMap.load(rooms_map), HierarchicalMap.load(out)
    n0 = old.frames.size
    test = np.flatnonzero(run.split == "test")
    np.testing.assert_array_equal(new.frames, np.concatenate([old.frames, test]))
    # the old frames keep their entries: aspect, heading, and every old aspect keeps its
    # members (new frames may join it)
    np.testing.assert_array_equal(new.aspect_of_frame[:n0], old.aspect_of_frame)
    np.testing.assert_array_equal(new.headings[:n0], old.headings)
    for a in old.aspects:
        assert set(a.members) <= set(new.aspects[a.id].members)
    assert new.n_aspects >= old.n_aspects
    # one source (the same folder): frames are still unique rows
    assert len(new.info["sources"]) == 1 and len(set(new.frames.tolist())) == new.frames.size
    _, rows = _trace(trace)
    assert [r[0] for r in rows] == test.tolist()
    rc, o, err = run_cli(capsys, "info", out, "--json")
    assert rc == 0 and json.loads(o)["info"]["extended_with"] == ["rooms"]
    assert json.loads(o)["info"]["split"] == "train+test"
    # extending again with the same frames is refused, nothing written
    again = tmp_path / "again.hmap"
    rc, _, err = run_cli(capsys, "extend", out, rooms_run[0], "--split", "test", "-o", again)
    assert rc == 2 and "already in the model" in err and not again.exists()


def test_extend_with_another_dataset_records_sources(online_map, tmp_path, capsys):
    from hierloc.sim import simulate

    other = tmp_path / "rooms2"
    simulate("rooms", seed=1, n_train=40, n_test=5).write(other)
    out = tmp_path / "ext2.hmap"
    rc, _, err = run_cli(capsys, "extend", online_map[0], other, "-o", out, "--seed", "2")
    assert rc == 0, err
    m = HierarchicalMap.load(out)
    src = m.info["frame_source"]
    assert len(m.info["sources"]) == 2 and src.count(1) == 40 and len(src) == m.frames.size
    assert src == sorted(src)
    rc, o, err = run_cli(capsys, "info", out, "--json")
    assert rc == 0 and len(json.loads(o)["frames"]) == m.frames.size


def test_online_errors_write_nothing(rooms_run, online_map, tmp_path, capsys):
    ds = rooms_run[0]
    model, trace = tmp_path / "m.hmap", tmp_path / "t.csv"

    def nothing():
        return not model.exists() and not trace.exists()

    cases = [
        (["build", ds, "-o", model, "--trace", trace], "--trace needs --online"),
        (["build", ds, "--online", "-o", tmp_path / "m.model", "--trace", trace], ".hmap"),
        (["build", ds, "--online", "-o", model, "--trace", tmp_path / "t.txt"], ".csv"),
        (["extend", tmp_path / "missing.hmap", ds, "-o", model, "--trace", trace],
         "not found"),
        (["extend", online_map[0], ds, "-o", model, "--seed", "-1"], "--seed"),
    ]
    bad = tmp_path / "corrupt.hmap"
    raw = bytearray(online_map[0].read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 64] = b"\0" * 64
    bad.write_bytes(bytes(raw))
    cases.append((["extend", bad, ds, "-o", model, "--trace", trace], "model"))
    train_only = train_only_copy(ds, tmp_path / "train_only")
    cases.append((["build", train_only, "--online", "--split", "test", "-o", model, "--trace",
                   trace], "no frames in split 'test'"))
    cases.append((["extend", online_map[0], train_only, "--split", "test", "-o", model,
                   "--trace", trace], "no frames in split 'test'"))
    for argv, msg in cases:
        rc, out, err = run_cli(capsys, *argv)
        assert rc == 2, (argv, err)
        assert msg in err and err.count("\n") == 1, (argv, err)
        assert nothing(), argv
