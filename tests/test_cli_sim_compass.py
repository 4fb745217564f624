"""simulate and compass from the command line: outputs, and bad input as one line, exit 2."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from hierloc.data import read_dataset
from tests.test_cli_data import run_cli


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "mars", "{out}"], "unknown world 'mars'; known worlds: "),
    (["simulate", "office", "{out}", "--size", "48x"], "--size"),
    (["simulate", "office", "{out}", "--size", "2x192"], "--size"),
    (["simulate", "office", "{out}", "--seed", "-3"], "--seed"),
    (["simulate", "office", "{out}", "--kidnaps", "x"], "--kidnaps"),
])
def test_simulate_bad_input(tmp_path, capsys, argv, needle):
    out = tmp_path / "ds"
    rc, _, err = run_cli(capsys, *[a.format(out=out) for a in argv])
    assert rc == 2 and needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_simulate_kidnaps_and_catadioptric(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "simulate", "rooms", tmp_path / "k", "--kidnaps", "3",
                           "--size", "24x96")
    assert rc == 0, err
    ds = read_dataset(tmp_path / "k", size=None)
    assert ds.images.shape[1:] == (24, 96)
    assert int(ds.kidnapped.sum()) == 3
    assert set(np.flatnonzero(ds.kidnapped)) <= set(np.flatnonzero(ds.split == "test"))
    rc, out, err = run_cli(capsys, "simulate", "rooms", tmp_path / "c", "--catadioptric")
    assert rc == 0, err
    rc, out, err = run_cli(capsys, "check", tmp_path / "c")
    assert rc == 0 and "projection: catadioptric" in out
    cat = read_dataset(tmp_path / "c", split="train")
    direct = read_dataset(tmp_path / "k", size=(24, 96), split="train")
    assert cat.images.shape[1:] == (48, 192)
    # same world, same seed: the unwrapped mirror images match the direct panoramas
    small = cat.images.reshape(len(cat), 24, 2, 96, 2).mean(axis=(2, 4))
    corr = [np.corrcoef(a.ravel(), b.ravel())[0, 1] for a, b in zip(small[:20], direct.images[:20],
                                                                   strict=True)]
    assert np.median(corr) > 0.9


def test_compass_command(rooms_run, tmp_path, capsys):
    ds_dir, run = rooms_run
    rc, out, err = run_cli(capsys, "compass", ds_dir, "--split", "train", "-o",
                           tmp_path / "h.csv", "--aligned", tmp_path / "al")
    assert rc == 0, err
    rows = list(csv.DictReader(open(tmp_path / "h.csv")))
    tr = np.flatnonzero(run.split == "train")
    assert [int(r["frame"]) for r in rows] == list(tr)
    head = np.array([float(r["heading"]) for r in rows])
    # differences of heading equal differences of true heading (free offset removed)
    d = np.angle(np.exp(1j * (head - run.poses[tr, 2])))
    off = np.angle(np.mean(np.exp(1j * d)))
    err_deg = np.degrees(np.abs(np.angle(np.exp(1j * (d - off)))))
    assert np.median(err_deg) < 3.0
    al = read_dataset(tmp_path / "al", size=None)
    assert len(al) == len(tr) and al.columns["source_frame"] == [str(i) for i in tr]


def test_compass_bad_input(small_dataset, tmp_path, capsys):
    out = small_dataset[0]
    (out / "images" / "000002.png").write_bytes(b"broken")
    rc, _, err = run_cli(capsys, "compass", out, "-o", tmp_path / "h.csv")
    assert rc == 2 and "row 2" in err and err.count("\n") == 1
    assert not (tmp_path / "h.csv").exists()
