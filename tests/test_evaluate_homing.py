"""Tests of hierloc.evaluate.homing (Jogan et al. Sec. 4, Fig. 5): the plan over the map, the
direct comparison with the goal panorama, the goal fit of the final approach, one closed-loop
run, and the command's bad input."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.evaluate.homing import (
    ApproachParams,
    GoalView,
    HarshParams,
    HomingParams,
    fit_goal,
    frame_path,
    goal_slope,
    homing_vector,
    run_homing,
)


@pytest.fixture(scope="module")
def hmap(rooms_map):
    """The map of conftest's small rooms training run (120 frames)."""
    from hierloc.hmap import HierarchicalMap

    return HierarchicalMap.load(rooms_map)


# ---------------------------------------------------------------------------- parameters


def test_params_are_checked():
    HomingParams()
    for cls, bad, field in (
            (HomingParams, {"pairs": 0}, "pairs"), (HomingParams, {"max_steps": 0}, "max_steps"),
            (HomingParams, {"arrive": -0.1}, "arrive"),
            (HomingParams, {"modes": ("nearest",)}, "modes"),
            (HomingParams, {"min_separation": 9.0}, "max_separation"),
            (HomingParams, {"approach": True}, "approach"),
            (HomingParams, {"illumination": "auto"}, "illumination"),
            (HomingParams, {"learning": "em"}, "learning"),
            (ApproachParams, {"steps": 2}, "steps"), (ApproachParams, {"probe": 0.0}, "probe"),
            (ApproachParams, {"enabled": 1}, "enabled"),
            (ApproachParams, {"radius": 1.0, "exit": 0.8}, "exit"),
            (HarshParams, {"occlusion": 1.0}, "occlusion")):
        with pytest.raises(HierlocError, match=rf"^{cls.__name__}\.{field} must be"):
            cls(**bad)


def test_params_survive_a_round_trip_through_a_task():
    from dataclasses import asdict

    p = HomingParams(pairs=2, modes=("plain",), approach=ApproachParams(enabled=False),
                     harsh=HarshParams(occlusion=0.5))
    assert HomingParams.from_dict(asdict(p)) == p
    plain = {**asdict(p), "modes": ["plain"], "harsh": {**asdict(p.harsh), "gain": [0.85, 0.95]}}
    q = HomingParams.from_dict(plain)                         # as a JSON report stores it
    assert q.modes == ("plain",) and q.harsh.occlusion == 0.5 and not q.approach.enabled


# ---------------------------------------------------------------------------- the goal fit


def test_fit_goal_recovers_a_planted_goal():
    rng = np.random.default_rng(0)
    for _ in range(5):
        g = rng.uniform(-0.5, 0.5, 2)
        P = rng.uniform(-0.4, 0.4, (4, 2))
        c = 0.04
        r = np.sqrt(((P - g) ** 2).sum(1) + c ** 2)
        got = fit_goal(P, r, prior=g + rng.normal(0, 0.2, 2))
        assert np.hypot(*(got - g)) <= 0.03
    # collinear points: the two mirror images fit equally; the prior picks the side
    P = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]])
    g = np.array([0.4, 0.3])
    r = np.hypot(*(P - g).T)
    assert fit_goal(P, r, prior=[0.4, 0.5])[1] > 0.2
    assert fit_goal(P, r, prior=[0.4, -0.5])[1] < -0.2
    with pytest.raises(HierlocError):
        fit_goal(P, r[:2], prior=[0, 0])


def test_goal_slope_known_answer():
    # coefficients that grow 7 units per metre of odometry along a straight run
    s = np.arange(40) * 0.1
    od = np.stack([s * np.cos(0.3), s * np.sin(0.3), np.zeros_like(s)], 1)
    C = np.stack([7 * s * 0.6, 7 * s * 0.8], 1)
    fake = SimpleNamespace(global_coeffs=C, odometry=od)
    assert goal_slope(fake, 20) == pytest.approx(7.0)
    # no training frame 0.1-0.8 m from the goal: the slope of consecutive frames
    far = SimpleNamespace(global_coeffs=C * 10, odometry=od * 10)
    assert goal_slope(far, 20) == pytest.approx(7.0)


# ---------------------------------------------------------------------------- the map


def test_homing_plan(hmap):
    truth = np.asarray(hmap.truth)
    for s, g in ((5, 100), (100, 5), (30, 60)):
        path, _ = frame_path(hmap, s, g)
        assert path[0] == s and path[-1] == g and len(set(path)) == len(path)
    # the plan's metric estimate (training odometry + compass) against the truth
    for s, g in ((10, 16), (40, 47)):
        hv = homing_vector(hmap, s, g, step=10.0)
        true_d = np.hypot(*(truth[g, :2] - truth[s, :2]))
        assert hv["remaining"] == pytest.approx(true_d, rel=0.25)
        # the direction differs from the true one by the map frame's rotation only:
        # compass heading minus true heading at the start frame
        off = hmap.headings[s] - truth[s, 2]
        true_dir = np.arctan2(*(truth[g, :2] - truth[s, :2])[::-1])
        err = np.angle(np.exp(1j * (hv["direction"] - true_dir - off)))
        assert abs(err) < np.deg2rad(20)


@pytest.mark.xfail(strict=True, reason="with the loop-closing compass the rooms map has an aspect "
                   "holding two look-alike places 4.7 m apart, and the homing graph links them")
def test_appearance_links_join_look_alike_places_only(hmap):
    from hierloc.evaluate.homing import _FrameGraph

    G = _FrameGraph(hmap)
    truth = np.asarray(hmap.truth)[:, :2]
    for p, q in G.appearance:      # a kept link joins two views of one place
        assert np.hypot(*(truth[p] - truth[q])) < 0.8
    # every plan's metres stay close to the truth's path: no zero-length hop across rooms
    for s, g in ((5, 100), (60, 110), (20, 90)):
        path, _ = frame_path(hmap, s, g)
        hops = G.hops(path)
        true_len = np.hypot(*np.diff(truth[path], axis=0).T)
        assert np.all(true_len[np.hypot(*hops.T) == 0] < 0.8)


def test_direct_range_to_the_goal(hmap):
    from hierloc.localize import LocalizeParams, Localizer
    from hierloc.localize.params import AlignParams
    from hierloc.sim import get_world, render_panorama

    world = get_world("rooms")
    truth = np.asarray(hmap.truth)
    rng = np.random.default_rng(3)
    loc = Localizer(hmap, "global", rng=0,
                    params=LocalizeParams(align=AlignParams(align_robust=False)))
    g = 60
    view = GoalView(loc, g, robust=False, rng=1)
    ranges = {}
    for r in (0.0, 0.3, 0.6):
        got = []
        for a in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            xy = truth[g, :2] + r * np.array([np.cos(a), np.sin(a)])
            if world.clearance(xy[None])[0] < 0.2:
                continue
            img = render_panorama(world, *xy, rng.uniform(-np.pi, np.pi),
                                  size=tuple(hmap.image_shape), rng=rng)
            heading = loc.model.aligner.align(img)[2]
            got.append(view.metres(view.distance(img, heading)))
        ranges[r] = np.median(got)
    assert ranges[0.0] < 0.1
    assert ranges[0.0] < ranges[0.3] < ranges[0.6]
    assert ranges[0.3] == pytest.approx(0.3, abs=0.15)


# ---------------------------------------------------------------------------- closed loop


def test_a_closed_loop_run_reports_every_stop(hmap):
    p = HomingParams(pairs=1, conditions=("clean",), modes=("plain",), max_steps=6)
    rep = run_homing("rooms", p, hmap=hmap)
    (run,) = rep["runs"]
    n = run["steps"] + 1
    assert len(run["stops"]) == n == len(run["estimated"]) <= 7
    for key in ("phases", "direct_range", "matched_error", "heading_error", "matched"):
        assert len(run[key]) == n
    last = np.asarray(run["stops"][-1][:2])
    assert run["final_distance"] == pytest.approx(np.hypot(*(last - run["goal_xy"])))
    # the same seed, the same run
    assert run_homing("rooms", p, hmap=hmap)["runs"][0]["stops"] == run["stops"]


def test_a_procedural_world_runs_closed_loop(tmp_path):
    """``FAMILY-N`` worlds home like the named ones: a small map of a tune world's training
    run, one clean run, its stops rendered in that world (inside it, never in a wall)."""
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.sim import get_world, simulate

    run = simulate("indoor-3", seed=0, size=(16, 64), n_train=160, n_test=2)
    run.select("train").write(tmp_path / "d")
    m = build_map(read_dataset(tmp_path / "d", size=(16, 64)), seed=0, progress=False)
    p = HomingParams(pairs=1, conditions=("clean",), modes=("plain",), max_steps=4,
                     min_separation=1.0, max_separation=6.0)
    rep = run_homing("indoor-3", p, hmap=m)
    (r,) = rep["runs"]
    assert rep["world"] == "indoor-3" and len(r["stops"]) == r["steps"] + 1 <= 5
    stops = np.asarray(r["stops"])[:, :2]
    assert np.all(get_world("indoor-3").clearance(stops) > 0)


def test_the_final_approach_finds_a_goal_beside_the_robot(hmap):
    """0.4 m from the goal, off the training path: the plan sees the goal frame (or its
    neighbour), the approach by direct comparison goes the rest of the way."""
    from dataclasses import asdict

    from hierloc.evaluate.homing import homing_task

    g = 60
    goal = np.asarray(hmap.truth)[g, :2]
    start = goal + 0.4 * np.array([np.cos(0.5), np.sin(0.5)])
    task = {"params": asdict(HomingParams(max_steps=15)), "map": hmap, "world": "rooms",
            "condition": "clean", "mode": "plain", "pair": 0, "start": [*start, 1.0],
            "goal_pos": g}
    run = homing_task(task)
    assert run["approaches"] >= 1 and run["phases"][-1] == "approach"
    assert run["stop_reason"] == "approach" and run["arrived"]
    assert run["final_distance"] < 0.15
    no_approach = HomingParams(max_steps=15, approach=ApproachParams(enabled=False))
    off = homing_task({**task, "params": asdict(no_approach)})
    assert off["final_distance"] > run["final_distance"]


def test_without_the_approach_the_plan_stops(hmap):
    p = HomingParams(pairs=1, conditions=("clean",), modes=("plain",), max_steps=6,
                     approach=ApproachParams(enabled=False))
    (run,) = run_homing("rooms", p, hmap=hmap)["runs"]
    assert run["approaches"] == 0 and set(run["phases"]) <= {"plan"}
    assert all(d is None for d in run["direct_range"])


# ---------------------------------------------------------------------------- command line


def test_unknown_world_is_one_line(tmp_path, capsys):
    from hierloc.cli import main

    out = tmp_path / "h"
    assert main(["evaluate", "homing", "atlantis", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown world 'atlantis'" in err and len(err.splitlines()) == 1
    assert not out.exists()
