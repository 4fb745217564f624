"""The nearest training projection of clean views by plain projection (LocalizeParams.plain_match,
seed 000 Sect. 3.2) and of occluded views by the robust coefficients."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.data import read_dataset
from hierloc.hmap import HierarchicalMap
from hierloc.localize import LocalizeParams, Localizer


@pytest.fixture(scope="module")
def rooms(rooms_run, rooms_map):
    hm = HierarchicalMap.load(rooms_map)
    ds = read_dataset(rooms_run[0], split="train", size=tuple(hm.image_shape))
    return hm, ds


def test_clean_training_views_match_themselves(rooms):
    """A training image's plain coefficients are its stored ones: with plain_match every member
    whose own error is within the level matches itself (unless the query's compass rotation
    differs from the build's by a column); the robust coefficients, fitted without the pixels
    that change most with position, find the frame itself far less often."""
    hm, ds = rooms
    rows = [int(r) for r, a in zip(hm.frames, hm.aspect_of_frame, strict=True) if a >= 0]
    pick = rows[::2]
    hits = {}
    for q in (0.95, None):
        loc = Localizer(hm, "hierarchy", rng=0, params=LocalizeParams(plain_match=q))
        pos = {int(r): i for i, r in enumerate(ds.index)}
        hits[q] = np.mean([loc.step(ds.images[pos[r]]).matched_frame == r for r in pick])
    assert hits[0.95] >= 0.6                  # measured 0.76 over all members
    assert hits[0.95] >= hits[None] + 0.3     # robust alone: 0.08


def test_occluded_view_keeps_the_robust_coefficients(rooms):
    hm, ds = rooms
    loc = Localizer(hm, "hierarchy", rng=0)
    m = loc.model
    assert m.plain_level is not None and np.all(np.isfinite(m.plain_level))
    img = ds.images[10].copy()
    _, _, res, err = loc.align_and_project(img)
    a = int(np.argmin(err))
    clean = m.match_coeffs(a, res, loc.last_aligned)
    plain = m.a_basis64[a].T @ (loc.last_aligned - m.a_mean64[a])
    np.testing.assert_allclose(clean, plain)
    img[:, : img.shape[1] // 2] = 0.9                    # half the panorama one grey level
    _, _, res, err = loc.align_and_project(img)
    a = int(np.argmin(err))
    got = m.match_coeffs(a, res, loc.last_aligned)
    np.testing.assert_array_equal(got, res.coeffs[a, : m.dims[a]])


def test_plain_match_option_is_checked():
    for bad in (1.5, -0.1, "x", True):
        with pytest.raises(HierlocError, match="plain_match"):
            LocalizeParams(plain_match=bad)
