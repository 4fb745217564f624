"""Tests of hierloc.evaluate: the occlusion sweep, the kidnapped-robot protocol, the executor
(local against Dask), layout timing and the command line's error handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.evaluate.common import check_levels, parse_levels, parse_methods
from hierloc.evaluate.executor import LocalExecutor, make_executor, task_seed
from hierloc.evaluate.kidnapped import (
    KidnapParams,
    cut_and_shuffle,
    run_kidnapped,
    shuffled_increments,
    teleport_outcomes,
    write_kidnap_figures,
)
from hierloc.evaluate.sweep import SweepParams, run_sweep, write_sweep_figures


@pytest.fixture(scope="module")
def tiny(rooms_run, rooms_map):
    """The small rooms run of conftest (120 train, 30 test frames), its folder and its map."""
    from hierloc.hmap import HierarchicalMap

    return {"root": rooms_map.parent, "dataset": rooms_run[0], "model": rooms_map,
            "map": HierarchicalMap.load(rooms_map)}


# ---------------------------------------------------------------------------- inputs


def test_levels_and_methods_are_checked():
    assert parse_levels("0.3, 0,0.15") == (0.0, 0.15, 0.3)
    for bad in ("", ",", "0,1", "0,-0.1", "0.2,0.2", "x"):
        with pytest.raises(HierlocError):
            parse_levels(bad)
    with pytest.raises(HierlocError):
        check_levels([])
    with pytest.raises(HierlocError, match="unknown method"):
        parse_methods("global,nearest")
    with pytest.raises(HierlocError):
        SweepParams(trials=0)


def test_task_seed_depends_only_on_its_keys():
    a = np.random.default_rng(task_seed(3, 0, 300000, 1)).random(4)
    b = np.random.default_rng(task_seed(3, 0, 300000, 1)).random(4)
    c = np.random.default_rng(task_seed(3, 0, 300000, 2)).random(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(HierlocError):
        task_seed(-1, 0)


def test_local_executor_keeps_task_order():
    with LocalExecutor(2) as ex:
        assert ex.map(abs, [-3, 1, -2, 5]) == [3, 1, 2, 5]
    with LocalExecutor(1) as ex:
        assert ex.map(abs, []) == []


def _slow_neg(x):
    import time

    time.sleep(0.01 * (x % 3))      # finishes out of order on two workers
    return -x


def test_executors_show_finished_tasks_and_keep_the_order(capsys):
    """``map(..., desc=...)``: a bar of the tasks on stderr, results in task order
    however the tasks finish; no bar without ``desc``."""
    tasks = list(range(7))
    want = [-t for t in tasks]
    with LocalExecutor(1) as one, LocalExecutor(2) as two:
        for ex in (one, two):
            assert ex.map(_slow_neg, tasks) == want
            assert capsys.readouterr().err == ""
            assert ex.map(_slow_neg, tasks, desc="sweep") == want
            err = capsys.readouterr().err
            assert "sweep" in err and "/7 " in err        # the bar, with the task count
    pytest.importorskip("distributed")
    with make_executor(1, dask="local", processes=False) as ex:
        capsys.readouterr()
        assert ex.map(_slow_neg, tasks, desc="on dask") == want
        assert "/7 " in capsys.readouterr().err


def test_unreachable_dask_address_is_one_clear_error():
    with pytest.raises(HierlocError, match="cannot reach a Dask scheduler"):
        make_executor(dask="tcp://127.0.0.1:9", timeout=1)


# ---------------------------------------------------------------------------- sweep


def _small(levels, methods, **kw):
    return SweepParams(levels=levels, methods=methods, limit=6, stride=4, seed=5, **kw)


def test_sweep_numbers_and_figures_agree(tiny, tmp_path):
    rep = run_sweep(tiny["model"], tiny["dataset"],
                    _small((0.0, 0.5), ("global", "global-robust", "hierarchy", "filter"),
                           trials=2))
    assert rep["levels"] == [0.0, 0.5] and rep["n_frames"] == 6
    for m in rep["methods"]:
        for key in ("correct_aspect", "position_error_m"):
            assert len(rep["curves"][key][m]) == 2
        # curves are the trial means of the per-trial numbers
        for i, lv in enumerate(rep["levels"]):
            rs = [r for r in rep["per_trial"] if r["method"] == m and r["level"] == lv]
            assert len(rs) == 2
            assert rep["curves"]["correct_aspect"][m][i] == pytest.approx(
                np.mean([r["correct_aspect_rate"] for r in rs]))
            assert rep["curves"]["position_error_m"][m][i] == pytest.approx(
                np.mean([r["mean_position_error"] for r in rs]))
        assert all(0 <= v <= 1 for v in rep["curves"]["correct_aspect"][m])
        assert all(v >= 0 for v in rep["curves"]["position_error_m"][m])
    # unoccluded frames of the training path are localized well by the plain method
    assert rep["curves"]["correct_aspect"]["global"][0] >= 0.5
    write_sweep_figures(rep, tmp_path)
    for f in ("fig15_correct_aspect.png", "fig16_position_error.png",
              "fig17_distance_profiles.png"):
        assert (tmp_path / f).stat().st_size > 1000
    # report.json, read back, holds exactly what the figures drew
    (tmp_path / "report.json").write_text(json.dumps(rep))
    back = json.loads((tmp_path / "report.json").read_text())
    f15 = back["plotted"]["fig15_correct_aspect.png"]
    f16 = back["plotted"]["fig16_position_error.png"]
    (lines15,), (lines16,) = f15.values(), f16.values()
    for m in back["methods"]:
        assert lines15[m]["x"] == [0.0, 50.0]
        assert lines15[m]["y"] == back["curves"]["correct_aspect"][m]
        assert lines16[m]["y"] == back["curves"]["position_error_m"][m]
    prof = back["profiles"]
    f17 = back["plotted"]["fig17_distance_profiles.png"]
    assert f17["50% occlusion"]["global"]["y"] == prof["distances"]["0.5"]["global"]
    # the profile of the plain projection at 0 % has its minimum near the true place
    d0 = np.array(prof["distances"]["0.0"]["global"])
    truth = np.asarray(tiny["map"].truth)[:, :2]
    assert np.hypot(*(truth[np.argmin(d0)] - truth[prof["nearest_training"]])) < 1.0


def test_sweep_seeding_does_not_depend_on_the_other_levels_or_the_executor(tiny):
    one = run_sweep(tiny["model"], tiny["dataset"], _small((0.3,), ("global", "hierarchy")))
    two = run_sweep(tiny["model"], tiny["dataset"], _small((0.0, 0.3), ("global", "hierarchy")))
    for m in ("global", "hierarchy"):
        assert one["curves"]["position_error_m"][m][0] == two["curves"]["position_error_m"][m][1]
    pytest.importorskip("distributed")
    with make_executor(1, dask="local", processes=False) as ex:
        dk = run_sweep(tiny["model"], tiny["dataset"], _small((0.3,), ("global", "hierarchy")),
                       executor=ex)
    assert dk["curves"] == one["curves"]
    assert dk["per_trial"] == one["per_trial"]
    assert dk["profiles"] == one["profiles"]
    # and on two local worker processes
    with make_executor(2) as ex:
        lp = run_sweep(tiny["model"], tiny["dataset"], _small((0.3,), ("global", "hierarchy")),
                       executor=ex)
    assert lp["curves"] == one["curves"] and lp["per_trial"] == one["per_trial"]


# ---------------------------------------------------------------------------- kidnapped


def test_cut_and_shuffle_makes_real_teleports():
    rng = np.random.default_rng(0)
    xy = np.c_[np.linspace(0, 30, 100), np.zeros(100)]
    order, tele = cut_and_shuffle(100, 3, rng, xy, min_piece=10, min_jump=1.0)
    assert sorted(order.tolist()) == list(range(100))
    starts = np.flatnonzero(tele)
    assert starts.size == 3 and not tele[0]
    bounds = np.r_[0, starts, 100]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        assert b - a >= 10
        assert np.all(np.diff(order[a:b]) == 1)            # a piece is a contiguous run
    for t in starts:                                       # no cut joins consecutive frames
        assert order[t] != order[t - 1] + 1
        assert abs(xy[order[t], 0] - xy[order[t - 1], 0]) >= 1.0
    with pytest.raises(HierlocError):
        cut_and_shuffle(20, 3, rng, xy[:20], min_piece=10)


def test_odometry_is_zero_across_a_cut():
    inc = np.arange(1, 31, dtype=float).reshape(10, 3)
    order = np.array([5, 6, 7, 8, 9, 0, 1, 2, 3, 4])
    out = shuffled_increments(inc, order)
    assert np.all(out[0] == 0) and np.all(out[5] == 0)
    assert np.array_equal(out[1:5], inc[6:10])
    assert np.array_equal(out[6:], inc[1:5])


def test_teleport_outcomes_known_answer():
    ok = np.array([1, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0], bool)
    tele = np.zeros(20, bool)
    tele[[4, 15]] = True
    xy = np.c_[np.arange(20) * 0.5, np.zeros(20)]
    a, b = teleport_outcomes(ok, tele, xy, run=3)
    assert a["recovered"] and a["frames"] == 2 and a["metres"] == pytest.approx(1.0)
    assert not a["stays_right"] and not a["success"]      # 3 wrong frames at 11..13
    assert not b["recovered"] and b["frames"] is None


def test_kidnapped_run_reports_and_figure(tiny, tmp_path):
    p = KidnapParams(trials=1, teleports=1, min_piece=10, seed=1)
    rep = run_kidnapped(tiny["model"], tiny["dataset"], p)
    s = rep["summary"]["filter"]
    assert s["trials"] == 1 and s["teleports"] == 1
    tr = rep["trials"][0]
    assert sorted(tr["order"]) == sorted(set(tr["order"])) and len(tr["order"]) == 30
    assert len(tr["series"]) == 1
    ser = tr["series"][0]
    assert all(v is None or 0 <= v <= 1 + 1e-9 for v in ser["belief"])
    files = write_kidnap_figures(rep, tmp_path)
    assert (tmp_path / next(iter(files))).is_file()
    drawn = next(iter(rep["plotted"][next(iter(files))].values()))
    assert drawn["P(true aspect) / max P"]["y"] == ser["belief"]


# ---------------------------------------------------------------------------- layout, homing


def test_layout_timing_caps_the_flat_layout(tiny, tmp_path):
    from hierloc.evaluate.layout import LayoutParams, run_layout, write_layout_figure

    rep = run_layout(tiny["dataset"], LayoutParams(time_limit=0.5))
    s = rep["summary"]
    assert s["time_limit"] == 0.5
    assert s["flat_capped"] == (s["flat_stopped"] == "time_limit")
    if s["flat_capped"]:
        assert s["flat_layout_seconds"] >= 0.5
    stages = {(st["layout"], st["stage"]) for st in rep["stages"]}
    assert ("hierarchical", "bottom-level layouts (wall)") in stages
    assert ("flat", "flat layout") in stages
    assert write_layout_figure(rep, tmp_path).is_file()


# ---------------------------------------------------------------------------- command line


def _main(argv):
    from hierloc.cli import main

    return main(argv)


@pytest.mark.parametrize("extra", [["--levels", ""], ["--levels", "0,1"],
                                   ["--levels", "0.5,-0.1"], ["--methods", "magic"],
                                   ["--dask", "tcp://127.0.0.1:9", "--dask-timeout", "1"]])
def test_bad_input_is_one_line_and_writes_nothing(tiny, tmp_path, capsys, extra):
    out = tmp_path / "out"
    rc = _main(["evaluate", "occlusion", str(tiny["model"]), str(tiny["dataset"]), "-o",
                str(out), "--limit", "2"] + extra)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("hierloc: error:")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_occlusion_command_writes_its_folder(tiny, tmp_path, capsys):
    out = tmp_path / "sweep"
    rc = _main(["evaluate", "occlusion", str(tiny["model"]), str(tiny["dataset"]), "-o",
                str(out), "--levels", "0,0.6", "--methods", "global,hierarchy", "--limit", "3"])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"report.json", "report.md", "report.html", "fig15_correct_aspect.png"} <= names
    rep = json.loads((out / "report.json").read_text())
    assert rep["levels"] == [0.0, 0.6] and rep["methods"] == ["global", "hierarchy"]
    assert "Fig. 15" in (out / "report.md").read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["sweep"]   # no temporary folder left


def test_commands_are_registered_without_conflict():
    import argparse

    from hierloc.cli import _Parser, build_parser
    from hierloc.cli.evaluate import register, register_demo

    args = build_parser().parse_args(["evaluate", "layout", "ds", "-o", "out"])
    assert args.func.__name__ == "cmd_layout" and args.time_limit is None
    assert build_parser().parse_args(["demo"]).func is not None
    # on a command line without the placeholder, this module's demo is the one registered
    p = _Parser(prog="x")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    register(sub)
    if "demo" not in sub.choices:
        register_demo(sub)
    a = p.parse_args(["demo", "-o", "d", "--workers", "1"])
    assert a.func.__name__ == "cmd_demo" and a.workers == 1
    with pytest.raises((HierlocError, argparse.ArgumentError)):
        p.parse_args(["evaluate", "homing", "rooms", "-o", "h", "--pairs", "0"])


def test_kidnap_table_counts_teleports():
    from hierloc.evaluate.report import kidnap_sections

    rep = {"summary": {"filter": {
        "trials": 3, "success_rate": 2 / 3, "teleport_success_rate": 7 / 9, "teleports": 9,
        "frames_to_relocalize_median": 1.0, "metres_to_relocalize_median": 0.3,
        "false_alarms": 1, "false_alarms_per_100_frames": 0.2}},
        "params": {"trials": 3, "teleports": 3, "min_piece": 25, "radius": 0.5, "run": 3},
        "n_frames": 144}
    (sec,) = kidnap_sections(rep)
    head, rows = sec.table
    assert rows[0][head.index("teleports re-localized and kept")] == "7 of 9"
