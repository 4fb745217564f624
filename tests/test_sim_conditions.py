"""Harsh conditions of a simulated run (hierloc.sim.conditions; ``hierloc simulate
--train-occluders F --relight MODE``).

The passers-by cover exactly the stated share of the training frames, in episodes of
consecutive frames, each exactly the stated fraction of its world-seeing pixels, and nothing
else; the relight is deterministic from the seed, leaves the training run alone and changes
the test run's brightness by the documented factors of the world direction of view.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.sim import paths, simulate
from hierloc.sim.catalog import get_world
from hierloc.sim.conditions import (
    OCCLUDER_SHARE,
    RELIGHTS,
    passers_by,
    relight_factors,
    view_directions,
)
from hierloc.sim.render import render_batch

KW = dict(n_train=40, n_test=12, size=(16, 64))


@pytest.fixture(scope="module")
def clean():
    return paths.simulate("rooms", 2, **KW)


def test_without_conditions_it_is_the_plain_run(clean):
    run = simulate("rooms", 2, **KW)
    np.testing.assert_array_equal(run.images, clean.images)
    assert "conditions" not in run.meta


def test_passers_by_cover_the_stated_share_exactly(clean):
    run = simulate("rooms", 2, train_occluders=0.3, **KW)
    train = np.flatnonzero(clean.split == "train")
    occ = run.meta["conditions"]["train_occluders"]
    assert occ["fraction"] == 0.3 and occ["share"] == OCCLUDER_SHARE
    frames = np.array(occ["frames"])
    assert len(frames) == round(OCCLUDER_SHARE * len(train))
    assert set(frames) <= set(train)
    changed = (run.images != clean.images).reshape(len(run.images), -1).sum(axis=1)
    P = KW["size"][0] * KW["size"][1]
    assert (changed[frames] <= round(0.3 * P)).all()
    assert (changed[frames] >= 0.95 * round(0.3 * P)).all()      # a few pixels may match
    others = np.setdiff1d(np.arange(len(run.images)), frames)
    assert (changed[others] == 0).all()                          # test frames untouched
    # episodes: runs of consecutive frames, 3-8 long (the last one may be shorter)
    runs = np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1)
    assert all(len(r) <= 8 for r in runs) and sum(len(r) < 3 for r in runs) <= 1


def test_the_mask_is_exact_and_follows_the_pixels_rays():
    rng = np.random.default_rng(0)
    imgs = rng.uniform(size=(30, 16, 64)).astype(np.float32)
    heads = rng.uniform(-np.pi, np.pi, size=30)
    d = view_directions((16, 64), {"projection": "panoramic"}, get_world("rooms").camera)
    out, frames, mask = passers_by(imgs, heads, 0.25, 0.5, np.random.default_rng(1), d)
    assert len(frames) == 15
    np.testing.assert_array_equal(mask[frames].reshape(15, -1).sum(axis=1),
                                  round(0.25 * 16 * 64))
    assert not mask[np.setdiff1d(np.arange(30), frames)].any()
    np.testing.assert_array_equal(out[~mask], imgs[~mask])
    # a passer-by stands on the floor: a covered pixel's lower neighbour is covered too,
    # except where the figures were narrowed to the exact fraction
    below = mask[:, :-1] & ~mask[:, 1:]
    assert below.sum() <= 0.05 * mask.sum()
    # on a mirror image only the annulus that sees the world is covered
    cal = {"center": [20.5, 20.5], "radius_inner": 5.0, "radius_outer": 20.0,
           "azimuth_zero": 1.57, "clockwise": False}
    az, el, valid = view_directions((42, 42), {"projection": "catadioptric",
                                               "calibration": cal}, get_world("rooms").camera)
    mirror = rng.uniform(size=(4, 42, 42)).astype(np.float32)
    _, fr, m2 = passers_by(mirror, heads[:4], 0.3, 1.0, np.random.default_rng(2),
                           (az, el, valid))
    assert len(fr) == 4 and not (m2 & ~valid[None]).any()
    np.testing.assert_array_equal(m2.reshape(4, -1).sum(axis=1), round(0.3 * valid.sum()))


def test_relight_is_deterministic_and_changes_brightness_as_documented(clean):
    dim = simulate("rooms", 2, relight="dim", **KW)
    again = simulate("rooms", 2, relight="dim", **KW)
    np.testing.assert_array_equal(dim.images, again.images)
    tr, te = clean.split == "train", clean.split == "test"
    np.testing.assert_array_equal(dim.images[tr], clean.images[tr])
    np.testing.assert_allclose(dim.images[te], np.clip(RELIGHTS["dim"].gain * clean.images[te],
                                                       0, 1), rtol=1e-6)
    rel = dim.meta["conditions"]["relight"]
    assert rel["mode"] == "dim" and rel["gain"] == 0.6
    other = simulate("rooms", 3, relight="dim", **KW).meta["conditions"]["relight"]
    assert other["light_azimuth"] != rel["light_azimuth"]


def test_side_light_is_the_factor_of_the_world_direction_on_a_world_lit_from_there():
    kw = dict(KW, noise=False)
    run = simulate("rooms", 4, relight="side", **kw)
    rel = run.meta["conditions"]["relight"]
    te = np.flatnonzero(run.split == "test")
    world = copy.copy(get_world("rooms"))
    world.light_azimuth = rel["light_azimuth"]
    base = render_batch(world, run.poses[te], KW["size"])
    d = view_directions(KW["size"], run.meta, world.camera)
    f = relight_factors(run.poses[te, 2], rel["light_azimuth"], RELIGHTS["side"], d)
    np.testing.assert_allclose(run.images[te], np.clip(base * f, 0, 1), atol=1e-6)
    # the factor: 1 - 0.35 cos(world azimuth of the ray - light azimuth); its mean over a
    # turn is the gain, its extremes gain (1 -+ 0.35), fixed in the world
    assert f.mean(axis=(1, 2)) == pytest.approx(np.ones(len(te)), abs=1e-6)
    assert f.min() == pytest.approx(0.65, abs=0.01) and f.max() == pytest.approx(1.35, abs=0.01)
    one = relight_factors([0.5], 1.0, RELIGHTS["side"], d)[0, 0]
    turned = relight_factors([0.5 + 2 * np.pi * 8 / KW["size"][1]], 1.0, RELIGHTS["side"],
                             d)[0, 0]
    np.testing.assert_allclose(np.roll(turned, 8), one, atol=1e-6)


def test_bad_values_are_refused():
    for kw, msg in ((dict(train_occluders=1.0), "train_occluders"),
                    (dict(train_occluders=-0.1), "train_occluders"),
                    (dict(train_occluders="a lot"), "train_occluders"),
                    (dict(relight="noon"), "relight"),
                    (dict(occluder_share=0.0, train_occluders=0.2), "occluder_share")):
        with pytest.raises(HierlocError, match=msg):
            simulate("rooms", 0, **KW, **kw)


def test_the_cli_writes_and_refuses(tmp_path, capsys):
    from hierloc.cli import main
    from hierloc.data import read_dataset

    out = tmp_path / "harsh"
    for bad in (["--train-occluders", "1.5"], ["--train-occluders", "x"],
                ["--relight", "noon"]):
        assert main(["simulate", "rooms", str(out), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hierloc: error:")
        assert not out.exists()
    assert main(["simulate", "rooms", str(out), "--size", "16x64", "--train-occluders", "0.2",
                 "--relight", "sunset"]) == 0
    assert "conditions" in capsys.readouterr().out
    meta = json.loads((out / "dataset.json").read_text())
    assert set(meta["conditions"]) == {"train_occluders", "relight"}
    ds = read_dataset(out, size=(16, 64))          # an ordinary dataset folder
    assert set(ds.split) == {"train", "test"} and ds.poses is not None
