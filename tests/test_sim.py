"""Tests of hierloc.sim: rendering convention, catadioptric mapping, runs, odometry, kidnaps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.sim import (
    WORLD_NAMES,
    Box,
    Camera,
    Catadioptric,
    Cylinder,
    Wall,
    World,
    dead_reckon,
    get_world,
    render_batch,
    render_catadioptric,
    render_panorama,
    route_poses,
    simulate,
    world_names,
)

SIZE = (24, 96)


def _room_world(**kw) -> World:
    walls = [Wall((0, 0), (6, 0)), Wall((6, 0), (6, 5)), Wall((6, 5), (0, 5)),
             Wall((0, 5), (0, 0))]
    objects = [Box((3, 2.5), (1.2, 0.8), 0.75, 0.0, "table"), Cylinder((5, 4), 0.2, 1.8)]
    route = [(1.2, 1.2), (4.8, 1.2), (4.8, 3.6), (1.2, 3.6)]
    return World(walls, objects, route=route, closed_route=True, **kw)


def test_heading_change_is_exact_circular_shift():
    w = get_world("office")
    h, wd = 48, 192
    for k in (1, 7, 48, -30):
        a = render_panorama(w, 4.5, 1.8, 0.4, size=(h, wd))
        b = render_panorama(w, 4.5, 1.8, 0.4 + 2 * np.pi * k / wd, size=(h, wd))
        # turning by +a shifts content by -a*W/(2*pi) columns
        expect = np.roll(a, -k, axis=1)
        assert np.mean(np.abs(b - expect)) < 1e-4
        errs = [np.mean(np.abs(b - np.roll(a, s, axis=1))) for s in range(wd)]
        assert int(np.argmin(errs)) == (-k) % wd


def test_azimuth_convention_counterclockwise():
    # one dark pillar straight to the robot's left (+90 deg CCW) in a bright open world
    pillar = Cylinder((0.0, 3.0), 0.3, 3.0, "hedge")
    far = Wall((-40, -40), (40, -40), 0.2, "plain_wall")
    w = World([far], [pillar], indoor=False, camera=Camera(noise=0.0))
    pano = render_panorama(w, 0.0, 0.0, 0.0, size=(32, 128))
    horizon = pano[14:18].mean(axis=0)
    j = int(np.argmin(horizon))
    assert abs(j - 32) <= 1  # column W/4 looks at azimuth pi/2
    # the same pillar when the robot faces +y lies straight ahead (column 0)
    pano2 = render_panorama(w, 0.0, 0.0, np.pi / 2, size=(32, 128))
    j2 = int(np.argmin(pano2[14:18].mean(axis=0)))
    assert min(j2, 128 - j2) <= 1


@pytest.mark.parametrize("dist", [2.0, 4.0])
def test_object_top_edge_at_predicted_elevation(dist):
    # a 2 m dark pillar of radius 0.3 straight ahead; camera at 1 m, rows evenly spaced
    # in elevation from +35 (row 0) to -35 deg: its top edge is at atan(1 / (dist - r))
    r = 0.3
    w = World([], [Cylinder((dist, 0.0), r, 2.0, "hedge")], indoor=False,
              camera=Camera(height=1.0, noise=0.0))
    h = 48
    pano = render_panorama(w, 0.0, 0.0, 0.0, size=(h, 192))
    col = pano[:, [0, 1, -1]].mean(axis=1)
    elev = 35.0 - (np.arange(h) + 0.5) / h * 70.0
    top = np.rad2deg(np.arctan(1.0 / (dist - r)))
    assert np.all(col[elev > top + 1.5] > 0.7)       # sky above the pillar
    assert np.all(col[(elev < top - 1.5) & (elev > 10)] < 0.6)  # the pillar below its top
    # the pillar's angular width shrinks with distance: 2*asin(r/dist)
    row = int(np.argmin(np.abs(elev - (10 + top) / 2)))  # above the skyline
    dark = np.flatnonzero(pano[row] < 0.6)
    width = min(len(dark), 192) * 360 / 192
    assert abs(width - 2 * np.rad2deg(np.arcsin(r / dist))) < 2 * 360 / 192


def _reference_unwrap(raw, cal: dict, size):
    h, w = size
    rows = (np.arange(h) + 0.5) / h
    rho = cal["radius_outer"] - rows * (cal["radius_outer"] - cal["radius_inner"])
    a = 2 * np.pi * np.arange(w) / w
    phi = cal["azimuth_zero"] + (-a if cal["clockwise"] else a)
    cx, cy = cal["center"]
    mx = (cx + rho[:, None] * np.cos(phi)[None]).astype(np.float32)
    my = (cy - rho[:, None] * np.sin(phi)[None]).astype(np.float32)
    return cv2.remap(raw.astype(np.float32), mx, my, cv2.INTER_LINEAR)


@pytest.mark.parametrize("clockwise", [False, True])
def test_catadioptric_unwraps_to_direct_panorama(clockwise):
    w = get_world("office")
    cata = Catadioptric(radius_inner=15, radius_outer=90, azimuth_zero=0.8,
                        clockwise=clockwise)
    raw = render_catadioptric(w, 3.0, 2.5, -0.6, cata)
    n = cata.image_size
    assert raw.shape == (n, n)
    cal = cata.to_dict()
    hi = _reference_unwrap(raw, cal, (75, 576))
    pano = cv2.resize(hi, (192, 48), interpolation=cv2.INTER_AREA)
    direct = render_panorama(w, 3.0, 2.5, -0.6, size=(48, 192))
    r = np.corrcoef(pano.ravel(), direct.ravel())[0, 1]
    assert r >= 0.9
    # a wrong rotation sense would not match
    wrong = _reference_unwrap(raw, {**cal, "clockwise": not clockwise}, (75, 576))
    wrong = cv2.resize(wrong, (192, 48), interpolation=cv2.INTER_AREA)
    assert np.corrcoef(wrong.ravel(), direct.ravel())[0, 1] < r - 0.2


def test_catadioptric_with_hierloc_data_unwrap():
    data = pytest.importorskip("hierloc.data")
    if not hasattr(data, "unwrap"):
        pytest.skip("hierloc.data.unwrap not available")
    w = get_world("rooms")
    cata = Catadioptric()
    raw = render_catadioptric(w, 2.0, 3.0, 0.3, cata)
    pano = data.unwrap(raw, data.Calibration.from_dict(cata.to_dict()), (48, 192))
    direct = render_panorama(w, 2.0, 3.0, 0.3)
    assert np.corrcoef(pano.ravel(), direct.ravel())[0, 1] >= 0.9


def test_same_seed_same_images_and_different_seed_differs():
    a = simulate("rooms", seed=3, size=SIZE, n_train=12, n_test=20, kidnaps=1)
    b = simulate("rooms", seed=3, size=SIZE, n_train=12, n_test=20, kidnaps=1)
    c = simulate("rooms", seed=4, size=SIZE, n_train=12, n_test=20, kidnaps=1)
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.odometry, b.odometry)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.images, c.images)
    assert not np.array_equal(a.poses[a.test], c.poses[c.test])


def test_unknown_world_lists_known_ones():
    with pytest.raises(HierlocError) as ei:
        simulate("mars")
    for name in ("office", "outdoor", "campus", "rooms"):
        assert name in str(ei.value)
    assert set(WORLD_NAMES) == set(world_names()) == {"office", "outdoor", "campus", "rooms"}


def test_run_fields_and_layout():
    r = simulate("office", seed=1, size=SIZE, n_train=30, n_test=20)
    n = len(r)
    assert r.images.shape == (n, *SIZE) and r.images.dtype == np.float32
    assert r.poses.shape == r.odometry.shape == (n, 3)
    assert list(r.split[:30]) == ["train"] * 30 and list(r.split[30:]) == ["test"] * 20
    assert not r.kidnapped.any()
    assert np.all(np.diff(r.t) > 0)
    assert r.world == "office" and r.meta["projection"] == "panoramic"
    assert float(r.images.min()) >= 0 and float(r.images.max()) <= 1
    te = r.select("test")
    assert len(te) == 20 and np.array_equal(te.images, r.images[30:])
    assert np.array_equal(r.select(r.poses[:, 0] > 4.5).poses, r.poses[r.poses[:, 0] > 4.5])


def test_builtin_route_lengths_and_frame_counts():
    office = get_world("office")
    p, s = route_poses(office, office.spacing)
    assert 350 <= len(p) <= 450  # three loops around the table
    for name, lo, hi in (("outdoor", 60, 80), ("campus", 150, 190), ("office", 33, 45)):
        w = get_world(name)
        L = np.sum(np.hypot(*np.diff(w.route, axis=0).T))
        assert lo <= L <= hi, (name, L)
        assert w.clearance(w.route[::10]).min() > 0.3


def test_test_path_offsets_and_heading_wander():
    r = simulate("office", seed=2, size=(8, 32), noise=False)
    tr, te = r.poses[r.train], r.poses[r.test]
    route = get_world("office").route
    # lateral distance of the test run from its route point: 0.05..0.2 m
    sr = np.r_[0.0, np.cumsum(np.hypot(*np.diff(route, axis=0).T))]
    s_te = r.route_s[r.test]
    ref = np.c_[np.interp(s_te, sr, route[:, 0]), np.interp(s_te, sr, route[:, 1])]
    d = np.hypot(*(te[:, :2] - ref).T)
    assert d.min() > 0.045 and d.max() < 0.205
    # the heading is not always along the motion
    step = np.diff(tr[:, :2], axis=0)
    motion = np.arctan2(step[:, 1], step[:, 0])
    dev = np.abs((tr[:-1, 2] - motion + np.pi) % (2 * np.pi) - np.pi)
    assert np.percentile(dev, 90) > np.deg2rad(10)
    assert len(te) != len(tr)  # a different sampling step


def test_odometry_drift_grows_with_distance():
    s = np.arange(0, 60.0, 0.1)
    poses = np.c_[s, 0.5 * np.sin(s / 3), 0.3 * np.cos(s / 5)]
    errs = []
    for seed in range(20):
        odo = dead_reckon(poses, seed)
        errs.append(np.hypot(*(odo[:, :2] - poses[:, :2]).T))
    e = np.mean(errs, axis=0)
    assert e[0] == 0
    assert e[50] < e[200] < e[-1]
    # odometry differences follow the true motion at short range
    odo = dead_reckon(poses, 0)
    assert np.allclose(np.diff(odo[:, :2], axis=0), np.diff(poses[:, :2], axis=0), atol=0.02)


@pytest.mark.parametrize("k", [1, 3])
def test_kidnapped_flags_count_and_zero_odometry_jump(k):
    r0 = simulate("rooms", seed=5, size=(8, 32), n_train=10, n_test=60, noise=False)
    r = simulate("rooms", seed=5, size=(8, 32), n_train=10, n_test=60, kidnaps=k, noise=False)
    assert int(r.kidnapped.sum()) == k
    assert not r.kidnapped[r.train].any()
    te0, te = r0.poses[r0.test], r.poses[r.test]
    # the same test poses, in another order
    np.testing.assert_allclose(np.sort(te0, axis=0), np.sort(te, axis=0))
    idx = np.flatnonzero(r.kidnapped)
    assert np.all(np.hypot(*(r.poses[idx, :2] - r.poses[idx - 1, :2]).T) > 0.5)
    np.testing.assert_array_equal(r.odometry[idx], r.odometry[idx - 1])


def test_kidnaps_need_enough_frames():
    with pytest.raises(HierlocError):
        simulate("rooms", size=(8, 32), n_train=10, n_test=10, kidnaps=4)
    with pytest.raises(HierlocError):
        simulate("rooms", size=(8, 32), kidnaps=-1)


def test_custom_world_and_blocked_route():
    w = _room_world(name="lab")
    r = simulate(w, size=SIZE, n_train=15, n_test=12)
    assert r.world == "lab" and len(r) == 27
    with pytest.raises(HierlocError, match="route"):
        bad = World([Wall((0, 0), (6, 0))], [Box((3, 1), (1, 1), 1.0)],
                    route=[(1, 1), (5, 1)])
        simulate(bad, size=SIZE, n_train=5, n_test=5)
    with pytest.raises(HierlocError):
        World([], [])
    with pytest.raises(HierlocError):
        Wall((0, 0), (0, 0))
    with pytest.raises(HierlocError):
        Box((0, 0), (1, 1), 1.0, texture="marble")


def test_render_batch_matches_single_and_checks_input():
    w = get_world("outdoor")
    poses = np.array([[0.0, -4.5, 0.1], [3.0, -3.0, 2.0], [-5.0, 1.0, -1.0]])
    batch = render_batch(w, poses, SIZE)
    for i, p in enumerate(poses):
        np.testing.assert_allclose(batch[i], render_panorama(w, *p, size=SIZE), atol=1e-6)
    with pytest.raises(HierlocError):
        render_batch(w, np.zeros((3, 2)))
    with pytest.raises(HierlocError):
        render_panorama(w, 0, 0, 0, size=(1, 5))
    noisy = render_batch(w, poses, SIZE, rng=0)
    assert 0.003 < np.std(noisy - batch) < 0.02


def test_rooms_world_regions_are_visited_and_distinct():
    r = simulate("rooms", size=SIZE, n_train=90, n_test=60, noise=False)
    assert set(r.regions[r.train]) == {"A", "B", "C"}
    wd = SIZE[1]

    def aligned(mask):  # undo the true heading: column 0 then looks along +x
        return np.stack([np.roll(im, int(round(th * wd / (2 * np.pi))), axis=1).ravel()
                         for im, th in zip(r.images[mask], r.poses[mask, 2], strict=True)])

    xa, xt = aligned(r.train), aligned(r.test)
    ra, rt = r.regions[r.train], r.regions[r.test]
    cent = np.stack([xa[ra == k].mean(axis=0) for k in "ABC"])
    pred = np.array(list("ABC"))[np.argmin(((xt[:, None] - cent[None]) ** 2).sum(-1), axis=1)]
    # the test run's room is recognised from the training rooms' mean appearance
    assert np.mean(pred == rt) >= 0.9


def test_write_roundtrip(tmp_path):
    data = pytest.importorskip("hierloc.data")
    r = simulate("rooms", seed=1, size=SIZE, n_train=12, n_test=16, kidnaps=1)
    out = r.write(tmp_path / "ds")
    ds = data.read_dataset(out, size=SIZE)
    assert len(ds) == len(r)
    np.testing.assert_allclose(ds.images, r.images, atol=1 / 255 + 1e-6)
    assert list(ds.column("kidnapped")).count("1") == 1
    rc = simulate("rooms", seed=1, size=SIZE, n_train=4, n_test=4, catadioptric=True)
    assert rc.meta["projection"] == "catadioptric"
    assert set(rc.meta["calibration"]) == {"center", "radius_inner", "radius_outer",
                                          "azimuth_zero", "clockwise"}
    ds = data.read_dataset(rc.write(tmp_path / "cata"), size=SIZE)
    assert ds.images.shape == (8, *SIZE)
    corr = [np.corrcoef(a.ravel(), b.ravel())[0, 1]
            for a, b in zip(ds.images, rc.panoramas, strict=True)]
    assert min(corr) > 0.85


def test_crown_seen_from_below_through_its_underside():
    # a crown (radius 2, from 2.5 m to 7 m) on a thin trunk; robot 3 m from its centre
    # looking at it; a ray at azimuth a enters the crown's circle at t_near and leaves it
    # at t_far; it sees foliage iff its height at t_far is >= 2.5 m (it entered through
    # the underside or the side), i.e. elevation >= atan((2.5 - 1) / t_far)
    hc, base, R = 1.0, 2.5, 2.0
    w = World([], [Cylinder((0, 0), 0.1, 3.1, "tree"), Cylinder((0, 0), R, 7.0, "crown", base)],
              indoor=False, camera=Camera(height=hc, noise=0.0))
    h, wd = 48, 192
    pano = render_panorama(w, 3.0, 0.0, np.pi, size=(h, wd))  # facing the tree
    elev = 35.0 - (np.arange(h) + 0.5) / h * 70.0
    for j in (6, 10, -10):
        a = np.pi + 2 * np.pi * j / wd
        d = np.array([np.cos(a), np.sin(a)])
        o = np.array([3.0, 0.0])
        bq = d @ o
        t_far = -bq + np.sqrt(bq * bq - (o @ o - R * R))
        lo = np.rad2deg(np.arctan((base - hc) / t_far))
        col = pano[:, j]
        assert np.all(col[elev > lo + 1.5] < 0.7)                    # foliage
        assert np.all(col[(elev < lo - 1.5) & (elev > 9.0)] > 0.7)   # sky below the crown


@pytest.mark.parametrize("name", ["office", "outdoor", "campus", "rooms"])
def test_every_builtin_world_simulates_with_loops(name):
    r = simulate(name, size=(8, 32), kidnaps=2, noise=False)
    tr = r.poses[r.train]
    assert int(r.kidnapped.sum()) == 2
    assert np.isfinite(r.images).all() and r.images.std() > 0.05
    # steps of 0.1-0.2 m along the route
    step = np.hypot(*np.diff(tr[:, :2], axis=0).T)
    assert 0.08 <= np.median(step) <= 0.21
    if name != "rooms":
        # loops: some training frames revisit a place passed >= 5 m of path earlier
        s = r.route_s[r.train]
        d = np.hypot(tr[:, None, 0] - tr[None, :, 0], tr[:, None, 1] - tr[None, :, 1])
        revisit = (d < 0.5) & (np.abs(s[:, None] - s[None, :]) > 5.0)
        assert revisit.any(axis=1).mean() > 0.1
