"""Tests of hierloc.sim.perturb: occlusion area, fill, masks, illumination."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from hierloc._util import HierlocError
from hierloc.sim import illuminate, occlude


def _img(seed=0, shape=(48, 192)):
    return np.random.default_rng(seed).random(shape).astype(np.float32) * 0.6 + 0.2


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.15, 0.3, 0.45, 0.6, 0.75, 0.95])
@pytest.mark.parametrize("fill", ["const", "noise"])
def test_occlusion_covers_requested_fraction(fraction, fill):
    img = _img()
    out, mask = occlude(img, fraction, np.random.default_rng(1), fill=fill)
    assert out.shape == img.shape and mask.shape == img.shape and mask.dtype == bool
    assert abs(mask.mean() - fraction) <= 0.01
    # outside the mask nothing changed
    np.testing.assert_array_equal(out[~mask], img[~mask])
    assert out is not img


def test_occlusion_rectangles_and_fills():
    img = np.full((40, 100), 0.5, np.float32)
    out, mask = occlude(img, 0.3, 3, fill="const", n_rects=1)
    # essentially one rectangle (topped up or trimmed by a few pixels)
    lab, n = ndimage.label(mask)
    sizes = np.bincount(lab.ravel())[1:]
    big = lab == (np.argmax(sizes) + 1)
    r, c = np.nonzero(big)
    box = (r.max() - r.min() + 1) * (c.max() - c.min() + 1)
    assert big.sum() >= 0.95 * mask.sum() and big.sum() / box > 0.95
    vals = np.unique(out[mask])
    assert len(vals) <= 3  # one grey per rectangle
    out2, mask2 = occlude(img, 0.3, 3, fill="noise")
    assert len(np.unique(out2[mask2])) > 100  # random pixel values


def test_occlusion_batch_and_seed():
    imgs = np.stack([_img(i) for i in range(4)])
    a, ma = occlude(imgs, 0.4, 7)
    b, mb = occlude(imgs, 0.4, 7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ma, mb)
    assert a.shape == imgs.shape and ma.shape == imgs.shape
    for m in ma:
        assert abs(m.mean() - 0.4) <= 0.01
    assert not np.array_equal(ma[0], ma[1])  # independent rectangles per image


@pytest.mark.parametrize("bad", [1.0, -0.1, 1.5, float("nan"), "half"])
def test_occlusion_rejects_bad_fraction(bad):
    with pytest.raises(HierlocError):
        occlude(_img(), bad, 0)


def test_occlusion_rejects_bad_input():
    with pytest.raises(HierlocError):
        occlude(np.zeros(5), 0.2, 0)
    with pytest.raises(HierlocError):
        occlude(_img(), 0.2, 0, fill="paint")


def test_illuminate_gain_is_a_pure_multiplication():
    img = _img()
    out = illuminate(img, 0, gain=0.5, gradient=0.0, shadows=0)
    np.testing.assert_allclose(out, img * 0.5, rtol=1e-6)
    assert out is not img and img.max() > 0.5  # input untouched


def test_illuminate_gradient_and_shadows_change_smoothly():
    img = np.full((48, 192), 0.5, np.float32)
    out = illuminate(img, 2, gain=1.0, gradient=0.4, shadows=0)
    f = out / img
    assert 0.55 <= f.min() < 1.0 < f.max() <= 1.45
    # a linear ramp: second differences vanish
    assert np.abs(np.diff(f, 2, axis=1)).max() < 1e-4
    sh = illuminate(img, 3, gain=1.0, gradient=0.0, shadows=3, shadow_depth=0.5)
    assert sh.max() <= 0.5 + 1e-6 and sh.min() < 0.45
    # shadows wrap around the panorama seam smoothly
    assert np.abs(sh[:, 0] - sh[:, -1]).max() < 0.02


def test_illuminate_batch_seed_and_errors():
    imgs = np.stack([_img(i) for i in range(3)])
    a = illuminate(imgs, 5)
    np.testing.assert_array_equal(a, illuminate(imgs, 5))
    assert a.shape == imgs.shape and a.dtype == np.float32
    assert 0.0 <= a.min() and a.max() <= 1.0
    for kw in ({"gain": -1.0}, {"gain": (1.2, 0.8)}, {"gradient": 1.5}, {"shadows": -1},
               {"shadow_depth": 2.0}):
        with pytest.raises(HierlocError):
            illuminate(imgs, 0, **kw)
