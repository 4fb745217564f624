"""The soak script (evaluation/soak.py, hierloc issue 9 item 5) on a short stream.

The filter (Jogan et al. Sect. 2 and 3.2's probabilistic positional estimate over Štivec et al.
Sect. 3.2's hierarchy) on 600 frames of the office test run with noise and teleports: no NaN,
flat memory, every teleport recovered, deterministic, plus oracles for the stream and the
recovery criterion.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from hierloc._util import HierlocError

ROOT = Path(__file__).resolve().parents[1]


def _load_soak():
    spec = importlib.util.spec_from_file_location("hierloc_eval_soak", ROOT / "evaluation" /
                                                  "soak.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


soak = _load_soak()


@pytest.fixture(scope="module")
def office():
    hmap = soak.load_map(None, "office")
    return hmap, soak.load_cycle(hmap, "office", 0)


@pytest.fixture(scope="module")
def short_run(office):
    hmap, cycle = office
    params = soak.SoakParams(frames=600, seed=0, every=150)
    return params, soak.run_soak(hmap, cycle, params, progress=False)


# ---------------------------------------------------------------------------- the soak


def test_short_soak_invariants(short_run):
    params, res = short_run
    f, fr = res["figures"], res["frames"]
    assert f["frames"] == 600 and fr["ms"].shape == (600,)
    # no NaN anywhere in the posterior / estimate
    assert f["no_nan"] and f["non_finite_frames"] == 0 and fr["finite"].all()
    # records complete
    assert np.all(np.isfinite(fr["ms"])) and np.all(fr["ms"] > 0)
    assert np.all(fr["rss"] > 0)
    # memory flat: the end within 10% of the baseline frame (600 // 3 = 200)
    assert f["baseline_frame"] == 200
    assert f["rss_within_10pct"]
    assert abs(f["rss_mb_end"] - f["rss_mb_after_baseline"]) <= 0.1 * f["rss_mb_after_baseline"]
    # teleports: gaps in [100, 250], each recovered (5 right frames within 20)
    tel = fr["teleports"]
    assert f["n_teleports"] == tel.size >= 2
    gaps = np.diff(np.r_[0, tel])
    assert gaps.min() >= 100 and gaps.max() <= 250
    assert f["all_teleports_recovered"], f["teleports"]
    for r in f["teleports"]:
        assert r["frames"] is not None and r["frames"] + params.run <= params.window
    # the localizer is right most of the time (the office filter: ~85% on the clean run)
    assert f["correct_aspect_rate"] > 0.7
    assert f["correct_aspect_rate_boundary_tolerant"] >= f["correct_aspect_rate"]
    changed = [r for r in f["teleports"] if r["true_aspect_before"] != r["true_aspect_after"]]
    assert f["teleports_changing_aspect"] == len(changed) >= 1


def test_stream_follows_the_cycle_and_teleports_far(short_run, office):
    _, cycle = office
    params, res = short_run
    fr = res["frames"]
    idx, tel = fr["cycle_index"], fr["teleports"]
    n = len(cycle)
    step = (idx[1:] - idx[:-1]) % n
    jumped = np.flatnonzero(step != 1) + 1
    # the stream leaves the cycle's order exactly at the teleports (a jump of one frame
    # forward is possible in principle but not 1 m away)
    np.testing.assert_array_equal(jumped, tel)
    succ = (idx[tel - 1] + 1) % n
    d = np.hypot(*(cycle.poses[idx[tel], :2] - cycle.poses[succ, :2]).T)
    assert d.min() >= params.min_jump
    # the true aspects recorded are those of the shown cycle frames
    np.testing.assert_array_equal(fr["true_aspect"], cycle.true_aspect[idx])
    np.testing.assert_array_equal(fr["correct"], fr["aspect"] == fr["true_aspect"])


def test_same_seed_same_stream_prefix(short_run, office):
    hmap, cycle = office
    _, res = short_run
    p = soak.SoakParams(frames=120, seed=0, every=150)
    again = soak.run_soak(hmap, cycle, p, progress=False)["frames"]
    for key in ("aspect", "kidnapped", "cycle_index", "correct"):
        np.testing.assert_array_equal(again[key], res["frames"][key][:120])
    np.testing.assert_array_equal(again["teleports"], res["frames"]["teleports"][
        res["frames"]["teleports"] < 120])


def test_write_outputs(short_run, tmp_path):
    _, res = short_run
    paths = soak.write_outputs(res, tmp_path / "out")
    data = json.loads(paths["json"].read_text())
    assert data["frames"] == 600 and data["no_nan"] is True
    assert data["n_teleports"] == len(data["frames_to_recovery"])
    with np.load(paths["frames"]) as z:
        np.testing.assert_array_equal(z["aspect"], res["frames"]["aspect"])
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        ["soak.json", "soak.png", "soak_frames.npz"]
    # the figures recomputed from the written records are the same
    again = soak.refigure(tmp_path / "out")["figures"]
    assert json.loads(json.dumps(again)) == data
    paths["frames"].unlink()
    with pytest.raises(HierlocError, match="not a soak output folder"):
        soak.refigure(tmp_path / "out")


# ---------------------------------------------------------------------------- oracles


def test_recovery_oracle():
    T, F = True, False
    ok = np.array([F, F, T, T, T, T, T, F, F, F,   # teleport 0: run from offset 2
                   F, T, T, T, T, F, T, T, T, T,   # teleport 10: runs of 4 only ...
                   F, F, F, F, F, F, F, F, F, F,
                   T, T, T, T, T, F, F, F, F, F])  # ... the first run of 5 at 30
    rec = soak.recovery(ok, [0, 10], window=20, run=5)
    assert rec[0] == {"frame": 0, "frames": 2, "recovered": True}
    assert rec[1] == {"frame": 10, "frames": 20, "recovered": False}
    # the run must end inside the window: offset 15 + 5 = 20 is in, 16 is out
    ok2 = np.r_[np.zeros(15, bool), np.ones(5, bool), np.zeros(5, bool)]
    assert soak.recovery(ok2, [0], 20, 5)[0]["recovered"]
    assert not soak.recovery(np.r_[False, ok2], [0], 20, 5)[0]["recovered"]
    # the search stops at the next teleport
    ok3 = np.r_[np.zeros(10, bool), np.ones(10, bool)]
    rec3 = soak.recovery(ok3, [0, 10], 20, 5)
    assert rec3[0]["frames"] is None and rec3[1]["frames"] == 0
    assert soak.recovery(np.ones(3, bool), [0], 20, 5)[0]["frames"] is None


def test_boundary_tolerant_oracle():
    ta = np.array([0, 0, 1, 1, 2])
    idx = np.array([0, 1, 2, 4, 3, 0])
    est = np.array([0, 1, 0, 0, 0, 2])
    # 0: exact; 1: neighbour 2 is aspect 1; 2: neighbour 1 is 0; 3: idx 4 wraps to 0;
    # 4: neighbours of idx 3 are 1 and 2, not 0; 5: idx 0 wraps to idx 4 = aspect 2
    np.testing.assert_array_equal(soak.boundary_tolerant(est, idx, ta),
                                  [True, True, True, True, False, True])


def test_teleport_schedule_and_stream_oracle():
    t = soak.teleport_schedule(10_000, 300, 1)
    gaps = np.diff(np.r_[0, t])
    assert gaps.min() >= 200 and gaps.max() <= 500 and t.max() < 10_000
    assert 10_000 - t.max() <= 500
    np.testing.assert_array_equal(t, soak.teleport_schedule(10_000, 300, 1))
    assert soak.teleport_schedule(1000, 0, 1).size == 0
    xy = np.c_[np.arange(10.0), np.zeros(10)]
    idx, succ = soak.make_stream(10, 25, [5, 17], xy, 0, min_jump=3.0)
    np.testing.assert_array_equal(idx[:5], np.arange(5))
    assert succ[5] == 5 and abs(idx[5] - 5) >= 3
    assert succ[17] == (idx[16] + 1) % 10 and abs(idx[17] - succ[17]) >= 3
    ordinary = np.setdiff1d(np.arange(1, 25), [5, 17])
    np.testing.assert_array_equal(idx[ordinary], succ[ordinary])
    np.testing.assert_array_equal(succ[1:], (idx[:-1] + 1) % 10)


@pytest.mark.parametrize("kw", [{"frames": 1}, {"frames": 10.5}, {"every": 30},
                                {"run": 30}, {"noise": -0.1}, {"noise": float("nan")},
                                {"seed": -1}, {"window": True}])
def test_bad_params(kw):
    with pytest.raises(HierlocError):
        soak.SoakParams(**kw)


def test_main_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "out"
    assert soak.main(["--out", str(out), "--model", str(tmp_path / "missing.hmap")]) == 2
    assert soak.main(["--out", str(out), "--frames", "1"]) == 2
    assert soak.main(["--out", str(out), "--world", "nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("soak: ") for line in err)
    assert not out.exists()
