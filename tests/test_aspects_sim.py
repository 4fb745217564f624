"""hierloc.aspects on a simulated world (Štivec et al. Sect. 2.1-2.2): the Gram-space and
coefficient-space growth against pixel space, and aspects that respect rooms."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc.aspects import AspectParams, build_aspects

sim = pytest.importorskip("hierloc.sim")


@pytest.fixture(scope="module")
def rooms():
    run = sim.simulate("rooms", seed=0, n_test=2)
    tr = run.split == "train"
    imgs, poses = run.images[tr], run.poses[tr]
    W = imgs.shape[2]
    # align to heading 0 by the TRUE heading (stand-in for the compass; evaluation only)
    shifts = np.round(poses[:, 2] * W / (2 * np.pi)).astype(int)
    aligned = np.stack([np.roll(im, s, axis=1) for im, s in zip(imgs, shifts, strict=True)])
    return aligned, run.regions[tr]


def test_gram_space_equals_pixel_space(rooms):
    imgs = rooms[0][:150]
    a = build_aspects(imgs, AspectParams(space="gram"), rng=0)
    b = build_aspects(imgs, AspectParams(space="pixels"), rng=0)
    assert a.n_aspects >= 3
    assert [m.tolist() for m in a.mes.members] == [m.tolist() for m in b.mes.members]
    np.testing.assert_array_equal(a.aspect_of_frame, b.aspect_of_frame)
    np.testing.assert_allclose(a.mes.errors, b.mes.errors, rtol=1e-9, atol=1e-9)


def test_coefficient_space_equals_pixel_space_on_small_run(rooms):
    imgs = rooms[0][:100]
    a = build_aspects(imgs, AspectParams(space="coefficients"), rng=0)
    b = build_aspects(imgs, AspectParams(space="pixels"), rng=0)
    assert a.mes.stats["global_energy"] < 0.995 and a.n_aspects >= 3
    np.testing.assert_array_equal(a.aspect_of_frame, b.aspect_of_frame)


def test_aspects_respect_rooms(rooms):
    imgs, regions = rooms
    asp = build_aspects(imgs, AspectParams(), rng=0)
    a = asp.aspect_of_frame
    assert 4 <= asp.n_aspects <= 80
    assert np.mean(a < 0) <= 0.25
    majority = 0
    for k in range(asp.n_aspects):
        _, c = np.unique(regions[a == k], return_counts=True)
        majority += c.max()
    assert majority / np.sum(a >= 0) >= 0.9
    # every room has aspects of its own, and aspects follow the path (first appearance order)
    firsts = [m[0] for m in asp.members]
    assert firsts == sorted(firsts)
    assert len({regions[m[0]] for m in asp.members}) == 3
