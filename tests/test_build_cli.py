"""hierloc build / info / plot / check-loops from the command line, and their errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hierloc.hmap import HierarchicalMap
from tests.conftest import train_only_copy
from tests.test_cli_data import run_cli


def test_build_info_json(rooms_run, rooms_map, capsys):
    ds_dir, run = rooms_run
    rc, out, err = run_cli(capsys, "info", rooms_map, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    n_train = int((run.split == "train").sum())
    assert {"aspects", "transitional", "frames", "merged", "params", "timings"} <= set(doc)
    assert len(doc["frames"]) == n_train
    members = sorted(m for a in doc["aspects"] for m in a["members"])
    # every training frame (rows 0..n_train-1 of frames.csv) is in one aspect or transitional
    assert sorted(members + doc["transitional"]) == list(range(n_train))
    for a in doc["aspects"]:
        assert a["dim"] >= 0 and {"id", "members", "dim", "neighbors"} <= set(a)
        for nb in a["neighbors"]:
            assert -np.pi <= nb["heading"] <= np.pi
    for f in doc["frames"]:
        assert (f["aspect"] is None) == (f["index"] in doc["transitional"])
    rc, out, _ = run_cli(capsys, "info", rooms_map)
    assert rc == 0 and "aspects" in out


def test_own_errors_are_the_members_plain_errors(rooms_run, rooms_map):
    """The model's own_errors: each member's plain per-pixel error in its aspect's stored
    eigenspace (recomputed here from the compass-aligned training images); a transitional frame
    gets its error in the aspect that explains it best."""
    from hierloc.compass import shift_from_heading
    from hierloc.data import read_dataset

    hm = HierarchicalMap.load(rooms_map)
    ds = read_dataset(rooms_run[0], split="train", size=tuple(hm.image_shape))
    own = hm.own_errors
    assert own.shape == (hm.frames.size,)
    assert np.all(np.isfinite(own))
    w = hm.image_shape[1]
    row = {int(r): i for i, r in enumerate(ds.index)}
    X = np.stack([np.roll(ds.images[row[int(hm.frames[k])]],
                          int(round(shift_from_heading(hm.headings[k], w))) % w, axis=1)
                  .ravel() for k in range(hm.frames.size)]).astype(np.float64)
    errs = []
    for asp in hm.aspects:
        U = asp.basis.astype(np.float64)
        d = X - asp.mean.astype(np.float64)
        errs.append(((d - (d @ U) @ U.T) ** 2).mean(axis=1))
        pos = np.flatnonzero(hm.aspect_of_frame == asp.id)
        np.testing.assert_allclose(own[pos], errs[-1][pos], rtol=2e-3, atol=1e-7)
    tr = np.flatnonzero(hm.aspect_of_frame < 0)
    np.testing.assert_allclose(own[tr], np.min(errs, axis=0)[tr], rtol=2e-3, atol=1e-7)


def test_plot(rooms_map, tmp_path, capsys):
    rc, out, err = run_cli(capsys, "plot", rooms_map, "-o", tmp_path / "plots")
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert names == ["aspects_on_path.png", "hierarchy.png", "membership.png"]
    assert all((tmp_path / "plots" / n).read_bytes()[:4] == b"\x89PNG" for n in names)


def test_same_seed_same_model_byte_for_byte(rooms_run, rooms_map, tmp_path, capsys):
    # a second build, on two workers: the file is the same bytes, only the timings differ
    rc, _, err = run_cli(capsys, "build", rooms_run[0], "-o", tmp_path / "again.hmap",
                         "--seed", "0", "--workers", "2")
    assert rc == 0, err
    assert (tmp_path / "again.hmap").read_bytes() == rooms_map.read_bytes()
    a, b = HierarchicalMap.load(rooms_map), HierarchicalMap.load(tmp_path / "again.hmap")
    assert set(a.timings) == set(b.timings) and a.timings["total"] > 0
    rc, _, err = run_cli(capsys, "build", rooms_run[0], "-o", tmp_path / "other.hmap",
                         "--seed", "1")
    assert rc == 0, err
    assert (tmp_path / "other.hmap").read_bytes() != rooms_map.read_bytes()


def test_timings_sidecar_belongs_to_its_model(rooms_map, tmp_path):
    from hierloc.hmap import timings_path

    m = HierarchicalMap.load(rooms_map)
    m.save(tmp_path / "m.hmap")
    assert HierarchicalMap.load(tmp_path / "m.hmap").timings == m.timings
    # a sidecar left over from another model is not taken for this one's timings
    other = HierarchicalMap.load(rooms_map)
    other.info = {**other.info, "dataset": "another"}
    other.timings = {"total": 123.0}
    other.save(tmp_path / "o.hmap")
    timings_path(tmp_path / "o.hmap").replace(timings_path(tmp_path / "m.hmap"))
    assert HierarchicalMap.load(tmp_path / "m.hmap").timings == {}
    timings_path(tmp_path / "m.hmap").write_text("{not json")
    assert HierarchicalMap.load(tmp_path / "m.hmap").timings == {}


def test_check_loops_json(rooms_run, rooms_map, capsys):
    pytest.importorskip("gtsam")
    rc, out, err = run_cli(capsys, "check-loops", rooms_map, rooms_run[0], "--json",
                           "--inject-false", "5", "--seed", "1")
    assert rc == 0, err
    doc = json.loads(out)
    inj = [c for c in doc["closures"] if c["source"] == "injected"]
    assert len(inj) == 5
    assert all({"a", "b", "source", "accepted", "chi2", "weight"} <= set(c)
               for c in doc["closures"])
    assert "ground_truth" in doc["summary"]


def test_check_loops_without_gtsam(rooms_run, rooms_map, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "gtsam" else real(name, *a))
    rc, _, err = run_cli(capsys, "check-loops", rooms_map, rooms_run[0])
    assert rc == 2 and "pip install hierloc[posegraph]" in err and err.count("\n") == 1


def test_build_errors_write_nothing(rooms_run, rooms_map, tmp_path, capsys):
    ds_dir = rooms_run[0]
    # a split with no frames
    train_only = train_only_copy(ds_dir, tmp_path / "train_only")
    rc, _, err = run_cli(capsys, "build", train_only, "-o", tmp_path / "m.hmap", "--split",
                         "test")
    assert rc == 2 and "no frames in split 'test'" in err
    # a dataset without images
    shutil.rmtree(train_only / "images")
    rc, _, err = run_cli(capsys, "build", train_only, "-o", tmp_path / "m.hmap")
    assert rc == 2 and "image file not found" in err
    rc, _, err = run_cli(capsys, "build", ds_dir, "-o", tmp_path / "m.model")
    assert rc == 2 and ".hmap" in err
    assert not (tmp_path / "m.hmap").exists() and not (tmp_path / "m.model").exists()


def test_localize_refuses_a_dataset_from_another_camera(rooms_map, tmp_path, capsys):
    from hierloc.data import write_dataset
    from tests.conftest import smooth_panoramas

    m = HierarchicalMap.load(rooms_map)
    assert m.info["source"] == {"projection": "panoramic", "image_size": [48, 192]}
    imgs = (smooth_panoramas(4, (48, 96)) * 255).astype(np.uint8)
    write_dataset(tmp_path / "other", imgs, split=["test"] * 4)
    out = tmp_path / "loc.csv"
    rc, _, err = run_cli(capsys, "localize", rooms_map, tmp_path / "other", "-o", out)
    assert rc == 2 and "96x48" in err and "192x48" in err and not out.exists()
    # the same camera at another resolution is only a change of scale: accepted
    imgs = (smooth_panoramas(4, (24, 96)) * 255).astype(np.uint8)
    write_dataset(tmp_path / "half", imgs, split=["test"] * 4)
    rc, _, err = run_cli(capsys, "localize", rooms_map, tmp_path / "half", "-o", out)
    assert rc == 0, err


@pytest.mark.parametrize("method", ["hierarchy", "filter"])
def test_localize_is_deterministic(rooms_run, rooms_map, tmp_path, capsys, method):
    outs = []
    for k, seed in enumerate((5, 5, 6)):
        out = tmp_path / f"{k}.csv"
        rc, _, err = run_cli(capsys, "localize", rooms_map, rooms_run[0], "--method", method,
                             "--occlusion", "0.3", "--seed", str(seed), "-o", out)
        assert rc == 0, err
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    assert outs[0] != outs[2]          # the seed does reach the occlusion and the localizer


def test_plot_failure_leaves_nothing_half_written(rooms_map, tmp_path, capsys, monkeypatch):
    import hierloc.plots as plots

    def boom(*a, **k):
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(plots, "plot_hierarchy", boom)
    with pytest.raises(RuntimeError):
        plots.plot_map(HierarchicalMap.load(rooms_map), tmp_path / "plots")
    assert sorted(p.name for p in tmp_path.iterdir()) == []       # no folder, no temp left
    (tmp_path / "file").write_text("x")
    rc, _, err = run_cli(capsys, "plot", rooms_map, "-o", tmp_path / "file")
    assert rc == 2 and "not a folder" in err


def test_a_closed_output_pipe_is_not_an_error(rooms_map, capsys, monkeypatch):
    import io
    import sys

    from hierloc.cli import main

    class ClosedPipe(io.TextIOBase):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

        def fileno(self):
            raise io.UnsupportedOperation("no descriptor")

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["info", str(rooms_map)]) == 0           # `hierloc info M | head` stops early
    assert capsys.readouterr().err == ""
