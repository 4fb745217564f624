"""evaluation/generalization.py: aggregation over worlds, goals, resumability, one tiny world."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hierloc._util import HierlocError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("generalization_under_test",
                                                  ROOT / "evaluation" / "generalization.py")
    mod = importlib.util.module_from_spec(spec)
    import sys

    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _world(name, family, compass_median, n_aspects, reid_hier, capture="dense", **extra):
    r = {"world": name, "family": family, "number": 0, "capture": capture,
         "compass": {"with_odometry": {"median_deg": compass_median}},
         "aspects": {"n_aspects": n_aspects},
         "reidentification": {"hierarchy": {"both": reid_hier}},
         "timing_s": {"total": 10.0}}
    r.update(extra)
    return r


def test_aggregate_mean_sem_worst_and_goals(gen):
    results = [
        _world("indoor-0", "indoor", 1.0, 3, 1.00),
        _world("indoor-1", "indoor", 2.0, 10, 0.98),
        _world("indoor-2", "indoor", 0.3, 90, 0.99),
        _world("outdoor-0", "outdoor", 1.2, 20, 0.995),
        _world("outdoor-1", "outdoor", 1.4, 40, 0.97),
        {"world": "outdoor-2", "family": "outdoor", "capture": "dense", "error": "boom"},
    ]
    agg = gen.aggregate(results)
    assert agg["families"] == ["indoor", "outdoor"]
    assert agg["errors"] == [{"task": "outdoor-2/dense", "error": "boom"}]
    med = agg["figures"]["compass.odometry.median"]
    x = np.array([1.0, 2.0, 0.3, 1.2, 1.4])
    assert med["all"]["n"] == 5
    assert med["all"]["mean"] == pytest.approx(1.18)
    # std with ddof=1 over sqrt(n), by hand
    sd = math.sqrt(sum((v - 1.18) ** 2 for v in x) / 4)
    assert med["all"]["sem"] == pytest.approx(sd / math.sqrt(5))
    assert med["all"]["worst"] == {"world": "indoor-1", "value": 2.0}   # "<=": the largest
    assert med["all"]["pass"] is True                                   # 1.18 <= 1.5
    assert med["all"]["n_pass"] == 4
    ind = med["by_family"]["indoor"]
    assert ind["mean"] == pytest.approx(1.1)
    assert ind["sem"] == pytest.approx(np.std([1.0, 2.0, 0.3], ddof=1) / math.sqrt(3))
    assert ind["worst"]["world"] == "indoor-1"
    out = med["by_family"]["outdoor"]
    assert out["mean"] == pytest.approx(1.3) and out["n"] == 2

    # a range goal: the world farthest outside 4..80 is the worst; the mean 32.6 meets it
    asp = agg["figures"]["aspects.n"]
    assert asp["all"]["worst"] == {"world": "indoor-2", "value": 90.0}
    assert asp["all"]["pass"] is True and asp["all"]["n_pass"] == 3
    # ">=": the smallest is the worst; mean 0.987 misses 0.99
    reid = agg["figures"]["reid.dense.hierarchy"]
    assert reid["all"]["worst"] == {"world": "outdoor-1", "value": 0.97}
    assert reid["all"]["mean"] == pytest.approx(0.987)
    assert reid["all"]["pass"] is False and reid["all"]["n_pass"] == 3
    assert reid["goal"] == ">= 99%"
    # figures nobody measured are left out; one world gives no standard error
    assert "online.recall" not in agg["figures"]
    one = gen.aggregate(results[:1])["figures"]["compass.odometry.median"]["all"]
    assert one["sem"] is None and one["mean"] == 1.0
    assert agg["goals"] == 3 and agg["goals_passed"] == 2


def test_captures_of_one_world_are_joined(gen):
    dense = _world("mixed-0", "mixed", 1.0, 5, 1.0)
    sparse = {"world": "mixed-0", "family": "mixed", "capture": "sparse",
              "reidentification": {"filter": {"both": 0.5}}}
    agg = gen.aggregate([dense, sparse])
    assert agg["worlds"] == ["mixed-0"]
    assert agg["figures"]["reid.sparse.filter"]["all"]["mean"] == 0.5
    assert agg["figures"]["reid.dense.hierarchy"]["all"]["mean"] == 1.0


def test_report_markdown_states_goals_and_provenance(gen):
    results = [_world("indoor-0", "indoor", 2.0, 5, 1.0)]
    rep = {"worlds_set": "tune", "quick": True, "numbers": [0], "captures": ["dense"],
           "commit": "abc123-dirty", "result_commits": ["abc123-dirty"], "seed": 0,
           "protocol": {}, "sets": [], "wall_time_s": 60.0, "n_computed": 1, "n_resumed": 0,
           "task_time_s": 60.0, "n_tasks": 1, "executor": "1 process(es)",
           "aggregate": gen.aggregate(results)}
    text = gen.report_markdown(rep)
    assert "**tune**" in text and "abc123-dirty" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| compass with odometry, median"))
    assert "FAIL (0/1)" in row and "<= 1.5 deg" in row
    row = next(ln for ln in text.splitlines() if ln.startswith("| aspects |"))
    assert "pass (1/1)" in row
    assert "Goals not met: compass with odometry, median (2.00, goal <= 1.5 deg)." in text


def test_world_sets_are_kept_apart(gen):
    assert gen.world_numbers("tune") == tuple(range(10))
    assert gen.world_numbers("report") == tuple(range(100, 110))
    assert gen.world_numbers("tune", quick=True) == (0, 1)
    assert gen.world_numbers("report", quick=True) == (100, 101)
    assert gen.world_numbers("tune", [3, 4, 3]) == (3, 4)
    with pytest.raises(HierlocError, match="not in the tune worlds"):
        gen.world_numbers("tune", [0, 100])
    with pytest.raises(HierlocError, match="not in the report worlds"):
        gen.world_numbers("report", [5])
    with pytest.raises(HierlocError, match="--worlds"):
        gen.world_numbers("all")
    tasks = gen.make_tasks(Path("/x"), "tune", ("indoor", "mixed"), quick=True)
    assert [t.name for t in tasks] == ["indoor-0/dense", "indoor-0/sparse", "indoor-1/dense",
                                       "indoor-1/sparse", "mixed-0/dense", "mixed-0/sparse",
                                       "mixed-1/dense", "mixed-1/sparse"]
    assert tasks[0].out == "/x/worlds/indoor-0/dense"
    with pytest.raises(HierlocError, match="--families"):
        gen.make_tasks(Path("/x"), "tune", ("forest",))
    with pytest.raises(HierlocError, match="--captures"):
        gen.make_tasks(Path("/x"), "tune", captures=("video",))


def test_set_overrides(gen):
    p = gen.parse_sets(["localize.filter.heading.kalman=false", "localize.filter.n_particles=50",
                        "build.aspects.assign.knn=3", "localize.filter.kidnap.level=0.25"])
    assert p["localize"].filter.heading.kalman is None
    assert p["localize"].filter.n_particles == 50
    assert p["localize"].filter.kidnap.level == 0.25
    assert p["build"].aspects.assign.knn == 3
    with pytest.raises(HierlocError, match="no field 'nonsense'"):
        gen.parse_sets(["localize.nonsense=1"])
    with pytest.raises(HierlocError, match="expected an integer"):
        gen.parse_sets(["localize.filter.n_particles=many"])
    with pytest.raises(HierlocError, match="GROUP.FIELD=VALUE"):
        gen.parse_sets(["localize.filter.n_particles"])
    # parameter objects as the base, the strings on top; both key the stored results
    from hierloc.localize import LocalizeParams
    from hierloc.localize.params import FilterParams, TeleportParams

    tasks = gen.make_tasks(Path("/x"), world_names=["office"], captures=["dense"],
                           sets=["localize.filter.n_particles=50"],
                           params={"localize": LocalizeParams(
                               filter=FilterParams(kidnap=TeleportParams(level=0.3)))})
    p = tasks[0].parameters()
    assert p["localize"].filter.kidnap.level == 0.3 and p["localize"].filter.n_particles == 50
    assert tasks[0].settings()["params"]["localize"]["filter"]["kidnap"]["level"] == 0.3
    with pytest.raises(HierlocError, match="expected one of build"):
        gen.parse_sets([], {"localize": object()})


def test_direction_bias_planted(gen):
    # a circle driven counterclockwise, then clockwise; the compass errs +1.5 deg on the first
    # lap and -1.5 deg on the second, on top of a free offset of 40 deg
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    xy = np.r_[np.c_[np.cos(t), np.sin(t)], np.c_[np.cos(-t), np.sin(-t)]] * 3 + [5, -2]
    theta = np.r_[t + np.pi / 2, -t - np.pi / 2]
    err = np.r_[np.full(200, 1.5), np.full(200, -1.5)]
    heading = theta + np.radians(err + 40.0)
    e = gen.signed_heading_errors_deg(heading, theta)
    np.testing.assert_allclose(e, err, atol=1e-9)
    fwd, two = gen.travel_ways(xy)
    assert fwd[:200].all() and not fwd[205:395].any() and two.all()
    assert gen.direction_bias(e, xy) == pytest.approx(3.0, abs=0.05)
    # one sense only: no bias to measure
    assert gen.direction_bias(e[:200], xy[:200]) is None


def test_resume_skips_stored_results(gen, tmp_path, monkeypatch):
    calls, failed = [], []

    def fake_run_world(task):
        calls.append(task.name)
        res = {"world": task.world, "family": task.family, "number": task.number,
               "capture": task.capture, "settings": task.settings(),
               "reidentification": {"global": {"both": 1.0}}, "timing_s": {"total": 1.0}}
        if task.name == "w1/sparse" and calls.count(task.name) == 1 and not failed:
            failed.append(task.name)
            res["error"] = "failed once"
        Path(task.out).mkdir(parents=True, exist_ok=True)
        (Path(task.out) / "result.json").write_text(json.dumps(res))
        return res

    monkeypatch.setattr(gen, "run_world", fake_run_world)
    kw = dict(world_names=["w1", "w2"], captures=["dense", "sparse"], progress=False)
    rep = gen.run(tmp_path, **kw)
    assert sorted(calls) == ["w1/dense", "w1/sparse", "w2/dense", "w2/sparse"]
    assert rep["n_computed"] == 4 and len(rep["aggregate"]["errors"]) == 1
    assert (tmp_path / "report.json").exists() and (tmp_path / "report.md").exists()
    calls.clear()
    rep = gen.run(tmp_path, **kw)
    # only the task whose result recorded an error is computed again
    assert calls == ["w1/sparse"]
    assert rep["n_resumed"] == 3 and rep["aggregate"]["errors"] == []
    calls.clear()
    rep = gen.run(tmp_path, **kw)
    assert calls == [] and rep["n_resumed"] == 4
    # results computed with other settings are refused, not mixed in
    with pytest.raises(HierlocError, match="other settings"):
        gen.run(tmp_path, seed=1, **kw)
    assert calls == []


def test_tiny_world_end_to_end(gen, tmp_path):
    """One small named world (16x64, 80 training and 60 test frames), dense only."""
    proto = gen.Protocol(size=(16, 64), n_train=80, n_test=60, kidnaps=1, test_limit=30)
    rep = gen.run(tmp_path, world_names=["rooms"], captures=["dense"], protocol=proto,
                  progress=False)
    res = json.loads((tmp_path / "worlds" / "rooms" / "dense" / "result.json").read_text())
    assert "error" not in res, res.get("traceback")
    assert res["n_train"] == 80 and res["n_test"] == 60
    assert (tmp_path / "worlds" / "rooms" / "dense" / "compass.png").stat().st_size > 0
    assert len(res["compass"]["with_odometry"]["errors_deg"]) == 80
    loc = res["localization"]
    assert loc["n_test"] == 30
    for method in ("hierarchy", "filter"):
        rates = [loc[method][occ]["correct_aspect_rate"] for occ in ("occ0", "occ30", "occ60")]
        # each a share of the 30 localized frames, and the clean views find their aspect
        for r in rates:
            assert r * 30 == pytest.approx(round(r * 30), abs=1e-9)
        assert rates[0] >= 0.9
        assert loc[method]["position_error_ratio"] > 0
    assert res["kidnapping"]["n_teleports"] == 1
    assert set(res["reidentification"]) == set(gen.METHODS)
    for r in res["reidentification"].values():
        assert r["n"] == 80 and 0.0 <= r["both"] <= min(r["same_frame"],
                                                         r["heading_within_column"])
    assert 0 < res["online"]["model_ratio"]
    figs = rep["aggregate"]["figures"]
    assert figs["aspects.n"]["all"]["mean"] == res["aspects"]["n_aspects"]
    assert set(res["timing_s"]) >= {"simulate", "build", "localize", "kidnap", "online",
                                    "reidentify", "total"}
    lay = res["layouts"]
    assert 0.0 <= lay["top_residual"] < 1.5 and 0.0 <= lay["bottom_residual_median"] < 1.5
    assert lay["aspects"] == res["aspects"]["n_aspects"]
    # a share of the map's aspects
    k = lay["one_piece_rate"] * lay["aspects"]
    assert k == pytest.approx(round(k), abs=1e-9) and 1 <= round(k) <= lay["aspects"]
    assert figs["layouts.bottom_median"]["all"]["mean"] == lay["bottom_residual_median"]
    # a stored result without layouts (an earlier protocol) gains them from its saved map
    # and data when resumed, the same values, nothing recomputed
    path = tmp_path / "worlds" / "rooms" / "dense" / "result.json"
    old = json.loads(path.read_text())
    del old["layouts"]
    path.write_text(json.dumps(old))
    rep2 = gen.run(tmp_path, world_names=["rooms"], captures=["dense"], protocol=proto,
                   progress=False)
    assert rep2["n_resumed"] == 1
    again = json.loads(path.read_text())
    assert again["layouts"] == lay and "layouts_commit" in again
    assert rep2["aggregate"]["figures"]["layouts.top"]["all"]["mean"] == lay["top_residual"]


def test_tiny_tour_of_a_family_world(gen, tmp_path):
    """A tour (unordered panoramas, no odometry) of a procedural tune world at 16x64."""
    rep = gen.run(tmp_path, "tune", families=["outdoor"], numbers=[2], captures=["tour"],
                  protocol=gen.Protocol(size=(16, 64)), progress=False)
    out = tmp_path / "worlds" / "outdoor-2" / "tour"
    res = json.loads((out / "result.json").read_text())
    assert "error" not in res, res.get("traceback")
    header = (out / "data" / "frames.csv").read_text().splitlines()[0].split(",")
    assert "odom_x" not in header
    assert set(res["reidentification"]) == set(gen.METHODS)
    assert res["reidentification"]["global"]["n"] == res["n_train"]
    assert "localization" not in res and "compass" not in res
    figs = rep["aggregate"]["figures"]
    assert "reid.tour.filter" in figs and "localization.filter.occ30" not in figs
    assert rep["numbers"] == [2] and rep["worlds_set"] == "tune"
