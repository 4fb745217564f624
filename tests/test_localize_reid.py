"""Re-identification of the map's own training views (LocalizeParams.recognize,
hierloc.localize.evaluate.reidentify, hierloc.localize.align.ViewMatcher).

The most basic place-recognition case: a training panorama, turned by any whole number of
columns and localized alone, comes back as its own training frame at its own map heading plus
the turn, by every method, on a dense drive, a sparse capture (every 10th frame, about 1 m
apart), a tour (the sparse frames shuffled, no odometry) and a map of one aspect of dimension 0.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.compass import shift_from_heading
from hierloc.localize import METHODS, LocalizeParams, Localizer, reidentify, turned_heading
from hierloc.localize.tracker import colocated_frames

SIZE = (24, 96)


def _build(path):
    from hierloc.build import build_map
    from hierloc.data import read_dataset

    ds = read_dataset(path, size=SIZE)
    return build_map(ds, seed=0, progress=False), ds.images


def _aligned(hmap, images) -> np.ndarray:
    """(n, D) the training views as the map holds them: every panorama rolled by the whole
    part of its compass shift (hierloc.compass.align_sequence)."""
    w = SIZE[1]
    sh = np.round(shift_from_heading(np.asarray(hmap.headings), w)).astype(int)
    return np.stack([np.roll(im, s, axis=1).reshape(-1) for im, s in zip(images, sh,
                                                                         strict=True)])


def _single_aspect(hmap, images):
    """The map with every frame in one aspect of dimension 0 (its mean alone) and a global
    eigenspace of one dimension: the most degenerate map a sparse capture can give."""
    from hierloc.build import aspect_errors, own_errors
    from hierloc.hmap import Aspect, BottomLevel
    from hierloc.subspace import fit_eigenspace
    from hierloc.subspace.robust_fast import ProjectionParams

    X = _aligned(hmap, images).astype(np.float64)
    n = X.shape[0]
    es = fit_eigenspace(X, dim=0)
    glob = fit_eigenspace(X, dim=1)
    members = np.arange(n)
    pos = np.stack([np.arange(n, dtype=np.float64), np.zeros(n)], axis=1)
    edges = np.stack([members[:-1], members[1:]], axis=1)
    return replace(
        hmap, aspect_of_frame=np.zeros(n, dtype=np.int64),
        aspects=[Aspect(0, np.asarray(hmap.frames), np.asarray(es.mean, np.float64),
                        np.zeros((X.shape[1], 0)), np.zeros(0), np.zeros((n, 0)))],
        top_edges=np.zeros((0, 2), np.int64), top_headings=np.zeros(0),
        top_positions=np.zeros((1, 2)),
        bottom=[BottomLevel(pos, edges, np.zeros(n - 1), np.zeros((0, 2), np.int64),
                            np.zeros((0, 2), np.int64))],
        global_mean=np.asarray(glob.mean, np.float64),
        global_basis=np.asarray(glob.basis, np.float64),
        global_coeffs=np.asarray(glob.coeffs, np.float64).T,
        aspect_errors=aspect_errors(X, [es], ProjectionParams(), np.random.default_rng(0), n),
        own_errors=own_errors(X, [es], [members]))


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    """``{capture: (map, training panoramas)}``: dense (60 consecutive frames of a simulated
    ``rooms`` run, about 0.1 m apart), sparse (every 10th frame), tour (the sparse frames
    shuffled, without odometry), single (the sparse map as one aspect of dimension 0)."""
    from hierloc.data import write_dataset
    from hierloc.sim import simulate

    root = tmp_path_factory.mktemp("reid")
    run = simulate("rooms", seed=0, size=SIZE).select("train")
    run.select(np.arange(60)).write(root / "dense")
    sparse = run.select(np.arange(0, len(run), 10))
    sparse.write(root / "sparse")
    order = np.random.default_rng(0).permutation(len(sparse))
    write_dataset(root / "tour", sparse.images[order], poses=sparse.poses[order])
    out = {c: _build(root / c) for c in ("dense", "sparse", "tour")}
    out["single"] = (_single_aspect(*out["sparse"]), out["sparse"][1])
    return out


# ---------------------------------------------------------------------------- the heading


def test_turned_heading_reference():
    """DATASET.md: turning the robot by +a shifts the content by -a W / (2 pi) columns, so
    ``np.roll(image, k)`` is the turn ``-2 pi k / W``; reference values by hand."""
    w = 96
    assert turned_heading(0.3, 24, w) == pytest.approx(0.3 - np.pi / 2)       # a quarter turn
    assert turned_heading(0.0, -12, w) == pytest.approx(np.pi / 4)
    assert turned_heading(3.0, 48, w) == pytest.approx(3.0 - np.pi)           # half a turn
    assert turned_heading(np.pi - 0.01, -1, w) == pytest.approx(-np.pi - 0.01 + 2 * np.pi / w)
    got = turned_heading(np.array([0.1, 0.2]), np.array([0, w]), w)
    np.testing.assert_allclose(got, [0.1, 0.2])


def test_a_known_turn_gives_the_reference_heading(maps):
    """A training panorama rolled by a quarter turn (24 of 96 columns: the robot turned by
    -pi/2) is localized at its map heading minus pi/2, by every method, on every capture."""
    for cap in ("dense", "tour"):
        hmap, images = maps[cap]
        for meth in METHODS:
            loc = Localizer(hmap, meth, rng=0)
            for i in (0, len(images) // 2):
                loc.reset()
                est = loc.step(np.roll(images[i], 24, axis=1))
                want = np.angle(np.exp(1j * (hmap.headings[i] - np.pi / 2)))
                assert est.matched_frame == hmap.frames[i]
                assert abs(np.angle(np.exp(1j * (est.heading - want)))) < 1e-9


def test_an_unturned_training_frame_is_itself(maps):
    """Every training panorama as it was read gives exactly its own frame and its own map
    heading (sparse map, every method), and the view matcher finds it at distance zero at the
    training alignment."""
    hmap, images = maps["sparse"]
    w = SIZE[1]
    sh = np.round(shift_from_heading(np.asarray(hmap.headings), w)).astype(int) % w
    for meth in METHODS:
        loc = Localizer(hmap, meth, rng=0)
        for i in range(len(images)):
            loc.reset()
            est = loc.step(images[i])
            assert est.matched_frame == hmap.frames[i]
            assert abs(np.angle(np.exp(1j * (est.heading - hmap.headings[i])))) < 1e-9
    vm = Localizer(hmap, "global").model.views
    for i in range(0, len(images), 5):
        m = vm.match(images[i])
        assert (m.frame, m.shift) == (i, sh[i]) and m.identical and m.recognized
        assert m.distance < 1e-4 < m.gap


# ---------------------------------------------------------------------------- re-identification


@pytest.mark.parametrize("capture", ["dense", "sparse", "tour", "single"])
def test_every_method_reidentifies_every_capture(maps, capture):
    hmap, images = maps[capture]
    if capture == "single":
        assert hmap.n_aspects == 1 and hmap.aspects[0].dim == 0
    got = reidentify(hmap, images, rng=0)
    assert set(got) == set(METHODS)
    for meth, r in got.items():
        assert set(r) == {"n", "same_frame", "heading_within_column", "both",
                          "heading_error_deg_median"}
        assert r["n"] == len(images)
        assert r["both"] >= 0.99, (capture, meth, r)
        assert r["heading_error_deg_median"] < 360.0 / SIZE[1]


def test_reidentify_is_seeded_and_checks_its_input(maps):
    hmap, images = maps["tour"]
    a = reidentify(hmap, images, methods=("global",), rng=3)
    b = reidentify(hmap, images, methods="global", rng=3)
    assert a == b
    with pytest.raises(HierlocError, match="training panoramas"):
        reidentify(hmap, images[:, :, :-1])
    with pytest.raises(HierlocError, match="images for the map"):
        reidentify(hmap, images[:-1])
    with pytest.raises(HierlocError, match="unknown localization method"):
        reidentify(hmap, images, methods=("nearest",))
    with pytest.raises(HierlocError, match="no localization method"):
        reidentify(hmap, images, methods=())
    with pytest.raises(HierlocError, match="params"):
        reidentify(hmap, images, params={"recognize": True})
    with pytest.raises(HierlocError, match="recognize"):
        LocalizeParams(recognize=1)


def test_without_recognition_a_degenerate_map_loses_its_views(maps):
    """The control: with ``recognize=False`` the one-aspect map of dimension 0 leaves the
    compass a one-dimensional global eigenspace, and ``global`` misses the rotation of many
    of its own views."""
    hmap, images = maps["single"]
    off = reidentify(hmap, images, methods=("global",), rng=0,
                     params=LocalizeParams(recognize=False))["global"]
    on = reidentify(hmap, images, methods=("global",), rng=0)["global"]
    assert on["both"] == 1.0 and off["both"] <= 0.9


# ---------------------------------------------------------------------------- the view matcher


def test_view_matcher_projections_are_those_of_the_rolled_view(maps):
    """ViewMatcher.projections (all rotations at once by FFT) against the projections of
    np.roll(view, s) computed directly, in the global eigenspace and in every aspect."""
    hmap, images = maps["sparse"]
    vm = Localizer(hmap, "global").model.views
    y = images[3].astype(np.float64)
    g, cs, e = vm.projections(y)
    assert g.shape == (SIZE[1], hmap.global_basis.shape[1])
    for s in (0, 7, SIZE[1] - 1):
        x = np.roll(y, s, axis=1).reshape(-1)
        np.testing.assert_allclose(g[s], (x - hmap.global_mean) @ hmap.global_basis,
                                   atol=1e-9)
        for a, asp in enumerate(hmap.aspects):
            c = (x - asp.mean) @ asp.basis
            r = x - asp.mean - asp.basis @ c
            np.testing.assert_allclose(cs[a][s], c, atol=1e-9)
            assert e[s, a] == pytest.approx(float(r @ r), rel=1e-9, abs=1e-9)


def test_view_matcher_bounds_are_lower_bounds_of_the_image_distance(maps):
    """The bounds never exceed the true distance between the rotated query and the training
    view (computed from the aligned training images), for a view of a place the map never
    saw, and vanish at the training view itself."""
    hmap, images = maps["tour"]
    dense_map, dense_images = maps["dense"]
    X = _aligned(hmap, images).astype(np.float64)
    vm = Localizer(hmap, "global").model.views
    rng = np.random.default_rng(1)
    for q in (dense_images[5], images[2] + rng.normal(0, 0.05, SIZE).astype(np.float32)):
        d = vm.distances(q)
        rolled = np.stack([np.roll(q, s, axis=1).reshape(-1) for s in range(SIZE[1])])
        rolled = rolled.astype(np.float64)
        true = np.sqrt(np.maximum(np.sum(rolled ** 2, 1)[:, None] + np.sum(X ** 2, 1)[None]
                                  - 2 * rolled @ X.T, 0))
        assert np.all(d <= true + 1e-6)
        assert np.mean(d > 0.2 * true) > 0.5          # not vacuous
    j = 4
    k = int(np.round(shift_from_heading(hmap.headings[j], SIZE[1])))
    d = vm.distances(images[j])
    assert d[k % SIZE[1], j] < 1e-6


def test_member_distances_are_the_bounds_at_one_rotation(maps):
    hmap, images = maps["dense"]
    vm = Localizer(hmap, "global").model.views
    d = vm.distances(images[10])
    for a in range(hmap.n_aspects):
        np.testing.assert_allclose(vm.member_distances(images[10].reshape(-1), a),
                                   d[0, vm.members[a]], atol=1e-6)


# ---------------------------------------------------------------------------- the filter's prior


def test_colocated_frames_of_a_shuffled_path_stay_neighbours():
    """A tour is a path in random order: consecutive frames are far apart in appearance, yet
    co-located frames must still be the same place (neighbours on the path), as for the path
    in order."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 6, 60)
    c = np.stack([np.cos(t), np.sin(t), 0.3 * t], axis=1) * 10
    c = np.concatenate([c, c + rng.normal(0, 0.05, c.shape)])       # the path, twice
    place = np.r_[np.arange(60), np.arange(60)]
    order = rng.permutation(c.shape[0])
    ptr, idx = colocated_frames(c[order])
    assert idx.size > 0
    for f in range(c.shape[0]):
        near = order[idx[ptr[f]:ptr[f + 1]]]
        assert np.all(np.abs(place[near] - place[order[f]]) <= 1)
