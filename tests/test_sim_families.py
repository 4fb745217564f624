"""Tests of the generated world families (hierloc.sim.families) and the capture modes."""

from __future__ import annotations

import csv
import hashlib
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hierloc._util import HierlocError
from hierloc.data import read_dataset
from hierloc.sim import (
    FAMILIES,
    WORLD_NAMES,
    Camera,
    Wall,
    World,
    family_world,
    get_world,
    parse_world_name,
    render_batch,
    route_poses,
    simulate,
    world_names,
)
from tests.test_cli_data import run_cli

TINY = (8, 32)
TUNE = {"indoor": "indoor-0", "outdoor": "outdoor-0", "mixed": "mixed-0"}


def _angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


# ---------------------------------------------------------------------------- names


def test_parse_world_name():
    assert parse_world_name("indoor-3") == ("indoor", 3)
    assert parse_world_name("outdoor-105") == ("outdoor", 105)
    assert parse_world_name("mixed--2") == ("mixed", -2)
    assert parse_world_name("office") == ("office", None)
    assert parse_world_name("indoor-" + "9" * 40) == ("indoor", int("9" * 40))
    assert FAMILIES == ("indoor", "outdoor", "mixed")
    assert world_names() == ["office", "outdoor", "campus", "rooms"] == list(WORLD_NAMES)


@pytest.mark.parametrize("bad", ["foo-3", "indoor", "indoor-", "indoor-x", "indoor-3.5",
                                 "Indoor-3", "indoor-+3", " indoor-3", "indoor--", "", 3])
def test_bad_names_are_refused_with_one_clear_message(bad):
    with pytest.raises(HierlocError) as e:
        parse_world_name(bad)
    msg = str(e.value)
    assert "office" in msg and "rooms" in msg and "indoor-N" in msg and "mixed-N" in msg
    if isinstance(bad, str):
        with pytest.raises(HierlocError, match="families"):
            get_world(bad)


def test_family_world_refuses_a_texture_seed():
    with pytest.raises(HierlocError, match="seed=0"):
        get_world("indoor-0", seed=1)


# ---------------------------------------------------------------------------- determinism


def _fingerprint(w: World) -> str:
    h = hashlib.sha256()
    for a in (w.route, w.test_route, w._c.atlas, w._c.seg_p0, w._c.cyl_c, w.roofs):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((w.walls, w.objects, w.regions, w.name, w.indoor)).encode())
    return h.hexdigest()


def test_same_number_same_world_different_numbers_different_worlds():
    a = family_world("indoor", 7)
    b = family_world("indoor", 7)          # built afresh, not from the cache
    assert a is not b and _fingerprint(a) == _fingerprint(b)
    c = family_world("indoor", 8)
    d = family_world("indoor", -7)
    prints = {_fingerprint(a), _fingerprint(c), _fingerprint(d)}
    assert len(prints) == 3
    assert a.name == "indoor-7" and d.name == "indoor--7" and d.world_number == -7
    big = get_world("outdoor-" + "1" * 30)
    assert big.family == "outdoor" and big.world_number == int("1" * 30)


# ---------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("family", FAMILIES)
def test_family_world_content_and_clearance(family):
    w = get_world(TUNE[family])
    assert w.family == family and w.world_number == 0
    assert w.indoor == (family == "indoor")
    assert w.test_route is not None and w.route is not None
    # every route point at least 0.4 m from every surface
    assert w.clearance(w.route).min() >= 0.4
    assert w.clearance(w.test_route).min() >= 0.4
    kinds = {o.texture for o in w.objects}
    if family == "indoor":
        rooms = [k for k in w.regions if k.startswith("room-")]
        assert 3 <= len(rooms) <= 6 and "corridor" in w.regions
        # each room's walls have their own texture kind
        room_kind = {}
        for wl in w.walls:
            reg = w.region_of(np.array([[(wl.start[0] + wl.end[0]) / 2,
                                         (wl.start[1] + wl.end[1]) / 2]]))[0]
            if reg.startswith("room-") and wl.texture != "window_wall":
                room_kind.setdefault(reg, set()).add(wl.texture)
        assert len({frozenset(v) for v in room_kind.values()}) == len(rooms)
        assert {"plant"} <= kinds and kinds & {"shelf", "cabinet", "table", "box"}
    else:
        assert {"building", "tree", "crown"} <= kinds
        assert kinds & {"car", "hedge"}
    if family == "mixed":
        halls = [k for k in w.regions if k.startswith("hall-")]
        assert len(halls) >= 2 and len(w.roofs) == len(halls)
        assert any(k.startswith("yard-") for k in w.regions)
        # the route enters every building: some route point lies under each roof
        for x0, y0, x1, y1 in w.roofs:
            inside = ((w.route[:, 0] > x0) & (w.route[:, 0] < x1) & (w.route[:, 1] > y0)
                      & (w.route[:, 1] < y1))
            assert inside.sum() > 50


@pytest.mark.parametrize("family", FAMILIES)
def test_training_route_revisits_both_directions_and_offsets(family):
    w = get_world(TUNE[family])
    p, s = route_poses(w, w.spacing)          # heading = direction of motion
    pairs = cKDTree(p[:, :2]).query_pairs(0.5, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    other_pass = np.abs(s[i] - s[j]) > 5.0
    d = np.hypot(*(p[i, :2] - p[j, :2]).T)
    opposite = other_pass & (d < 0.25) & (_angle_diff(p[i, 2], p[j, 2]) > np.deg2rad(150))
    assert opposite.sum() > 100
    # the opposite-direction revisits happen in most regions, not in one spot
    regions = set(w.region_of(p[i[opposite], :2]))
    assert len(regions) >= 0.75 * len(w.regions)
    # lateral offsets: most frames have a frame of another pass 0.15-0.5 m to the side
    lateral = other_pass & (d > 0.15)
    has = np.zeros(len(p), bool)
    has[i[lateral]] = has[j[lateral]] = True
    assert has.mean() > 0.8


@pytest.mark.parametrize("family", FAMILIES)
def test_test_route_differs_but_stays_near(family):
    w = get_world(TUNE[family])
    tr, _ = route_poses(w, w.spacing)
    te, _ = route_poses(w, w.test_spacing, which="test")
    d, _ = cKDTree(tr[:, :2]).query(te[:, :2])
    assert np.mean(d <= 0.5) >= 0.98          # localization has something to find
    assert np.mean(d > 0.05) > 0.5            # ... but not on the training path itself
    assert np.hypot(*(te[0, :2] - tr[0, :2])) > 3.0   # another starting point
    # not the training route offset: the order of visits differs
    order_tr = [r for k, r in enumerate(w.region_of(tr[:, :2])) if k == 0 or
                r != w.region_of(tr[k - 1:k, :2])[0]]
    order_te = [r for k, r in enumerate(w.region_of(te[:, :2])) if k == 0 or
                r != w.region_of(te[k - 1:k, :2])[0]]
    assert order_te != order_tr and order_te[::-1] != order_tr


# ---------------------------------------------------------------------------- rendering


def test_roof_over_an_outdoor_room_looks_like_indoors():
    """From inside a closed room, an outdoor world with a roof over the room renders the
    same as the indoor world; without the roof the upper rows show the sky."""
    walls = [Wall((0, 0), (4, 0)), Wall((4, 0), (4, 4)), Wall((4, 4), (0, 4)),
             Wall((0, 4), (0, 0))]
    cam = Camera(elev_top=60.0, noise=0.0)
    kw = dict(camera=cam, ceiling_height=2.6, seed=3)
    indoor = World(walls, indoor=True, **kw)
    roofed = World(walls, indoor=False, roofs=[(-0.1, -0.1, 4.1, 4.1)], **kw)
    open_ = World(walls, indoor=False, **kw)
    poses = np.array([[2.0, 2.0, 0.3], [1.0, 2.5, -1.0]])
    a = render_batch(indoor, poses, (24, 96))
    b = render_batch(roofed, poses, (24, 96))
    c = render_batch(open_, poses, (24, 96))
    assert np.array_equal(a, b)
    assert np.abs(a[:, :3] - c[:, :3]).mean() > 0.02
    assert roofed.under_roof(np.array([2.0, 5.0]), np.array([2.0, 2.0])).tolist() == [True, False]


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_renders(family):
    w = get_world(TUNE[family])
    p, _ = route_poses(w, n=6)
    img = render_batch(w, p, (16, 64))
    assert img.shape == (6, 16, 64) and np.isfinite(img).all()
    assert 0.0 <= img.min() and img.max() <= 1.0
    assert min(float(np.std(im)) for im in img) > 0.03      # textured, not blank
    assert np.abs(np.diff(img, axis=0)).mean() > 0.02       # views change along the route


# ---------------------------------------------------------------------------- captures


def test_dense_run_follows_the_test_route_and_records_meta():
    run = simulate("indoor-0", seed=1, size=TINY, n_train=40, n_test=30)
    w = get_world("indoor-0")
    te = run.poses[run.test]
    d, _ = cKDTree(w.test_route).query(te[:, :2])
    assert d.max() < 0.03                      # sampled from the test route as it is (the
    # route is a polyline with vertices 0.05 m apart)
    assert run.meta["capture"] == "dense" and run.meta["family"] == "indoor"
    assert run.meta["world_number"] == 0 and run.odometry.shape == (70, 3)
    assert set(run.regions) <= set(w.regions) | {""}
    assert np.mean(run.regions != "") > 0.9


def test_sparse_spacing_is_about_one_metre():
    run = simulate("outdoor-0", seed=0, size=TINY, capture="sparse")
    tr = run.poses[run.train]
    step = np.hypot(*np.diff(tr[:, :2], axis=0).T)
    assert 0.9 <= np.median(step) <= 1.0 and step.max() <= 1.0 + 1e-9
    length = run.meta["path_length_train"]
    assert abs(len(tr) - length) <= 2 and run.meta["spacing_train"] == 1.0
    assert run.meta["capture"] == "sparse" and run.odometry is not None


def test_tour_is_unordered_per_region_and_without_odometry(tmp_path):
    w = get_world("mixed-0")
    run = simulate("mixed-0", seed=2, size=TINY, capture="tour")
    assert run.odometry is None and run.t is None and run.route_s is None
    tr, te = run.poses[run.train], run.poses[run.test]
    assert 15 <= len(tr) <= 60 and len(te) >= len(w.regions)
    # one to four training panoramas in every region, at least one test panorama
    for k in w.regions:
        assert 1 <= np.sum(run.regions[run.train] == k) <= 4
        assert np.sum(run.regions[run.test] == k) >= 1
    assert w.clearance(run.poses[:, :2]).min() >= 0.4
    # no particular order: consecutive panoramas are far apart, much farther than the
    # nearest other panorama
    step = np.hypot(*np.diff(tr[:, :2], axis=0).T).mean()
    nn = cKDTree(tr[:, :2]).query(tr[:, :2], k=2)[0][:, 1].mean()
    assert step > 5.0 and step > 2.5 * nn
    assert np.std(_angle_diff(tr[:, 2], 0.0)) > 0.5        # random headings
    with pytest.raises(HierlocError, match="no particular order"):
        simulate("mixed-0", size=TINY, capture="tour", kidnaps=1)
    with pytest.raises(HierlocError, match="capture"):
        simulate("mixed-0", size=TINY, capture="panorama")
    out = run.write(tmp_path / "tour")
    ds = read_dataset(out)
    assert ds.odometry is None and len(ds) == len(run)
    header = next(csv.reader(open(out / "frames.csv")))
    assert not any(c.startswith("odom_") for c in header) and "t" not in header


@pytest.mark.parametrize("capture", ["dense", "sparse"])
def test_kidnaps_and_catadioptric_with_families(capture):
    run = simulate("indoor-3", seed=4, size=TINY, kidnaps=2, capture=capture,
                   catadioptric=True, n_train=None if capture == "sparse" else 30,
                   n_test=None if capture == "sparse" else 60)
    assert run.kidnapped.sum() == 2 and run.meta["projection"] == "catadioptric"
    assert run.images.shape[1] == run.images.shape[2] > 100


# ---------------------------------------------------------------------------- CLI and named worlds


def test_cli_simulate_family_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    rc, stdout, err = run_cli(capsys, "simulate", "indoor-0", out, "--size", "16x64")
    assert rc == 0, err
    assert "world indoor-0" in stdout and "capture dense" in stdout
    meta = json.loads((out / "dataset.json").read_text())
    assert (meta["capture"], meta["family"], meta["world_number"]) == ("dense", "indoor", 0)
    ds = read_dataset(out)
    assert ds.odometry is not None and ds.poses is not None
    assert run_cli(capsys, "check", out)[0] == 0
    tour = tmp_path / "tour"
    rc, _, err = run_cli(capsys, "simulate", "outdoor--3", tour, "--size", "16x64",
                         "--capture", "tour")
    assert rc == 0, err
    rc, stdout, _ = run_cli(capsys, "check", tour)
    assert rc == 0 and "odometry    no" in stdout
    rc, _, err = run_cli(capsys, "simulate", "castle-1", tmp_path / "x")
    assert rc == 2
    assert "unknown world 'castle-1'" in err and "indoor-N" in err and "office" in err
    rc, _, err = run_cli(capsys, "simulate", "indoor-1", tmp_path / "y", "--capture", "tour",
                         "--kidnaps", "2")
    assert rc == 2 and "no particular order" in err
    assert not (tmp_path / "y").exists()


def test_named_worlds_unchanged():
    """office at seed 0 renders exactly as before the families were added (this platform)."""
    w = get_world("office")
    assert w.test_route is None and w.family is None and len(w.roofs) == 0
    run = simulate("office", seed=0, size=(16, 64))
    assert len(run) == 663 and run.meta["family"] is None and run.meta["capture"] == "dense"
    pose_hash = hashlib.sha256(np.round(np.c_[run.poses, run.odometry], 9).tobytes())
    assert pose_hash.hexdigest() == (
        "7a7fe7b9ee3dc342092ea4d182f48ca2eecd4e5b13e7ca3b6f1671c928cf7ca5")
    img_hash = hashlib.sha256(np.round(run.images, 3).tobytes())
    assert img_hash.hexdigest() == (
        "26b2c197006e7e9f18ac4cfe4791286d209f8184d107bfa4ecadbbd323631729")
