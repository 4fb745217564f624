"""Localizing under another lighting (hierloc.localize.illumination; ``hierloc build
--illumination filtered``, ``hierloc localize --illumination``).

Planted structure: a view of the eigenspace turned by some columns and multiplied by a
planted light (a strength, or a strength and a light from one side) gives back the light
and the turn from its filtered image; a view under the map's own light is left as it is; the
model records the filter bank and stays unfiltered; bad modes are refused in one line.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.localize.illumination import (
    DEFAULT_BANK,
    IlluminationCorrector,
    IlluminationParams,
    corrector_for,
    illumination_of,
    record_illumination,
)
from hierloc.subspace import fit_eigenspace
from tests.conftest import smooth_panoramas

SIZE = (16, 64)


@pytest.fixture(scope="module")
def space():
    imgs = smooth_panoramas(40, SIZE, seed=5).astype(np.float64)
    es = fit_eigenspace(imgs.reshape(40, -1), dim=8)
    return es


def _boxes(n: int, seed: int) -> np.ndarray:
    """Panoramas of sharp-edged boxes (walls and objects), whose derivatives are large where
    a smooth light's are small."""
    rng = np.random.default_rng(seed)
    out = np.full((n, *SIZE), 0.5)
    for img in out:
        for _ in range(10):
            c0, w = rng.integers(0, SIZE[1]), rng.integers(3, 12)
            r0 = rng.integers(0, SIZE[0] // 2)
            img[r0:, np.arange(c0, c0 + w) % SIZE[1]] = rng.uniform(0.1, 0.9)
    return out


def _view(es, k: int) -> np.ndarray:
    return (es.mean + es.basis @ es.coeffs[:, k]).reshape(SIZE)


def test_a_planted_strength_and_turn_come_back_exactly(space):
    cor = IlluminationCorrector(space.mean, space.basis, SIZE,
                                params=IlluminationParams(dim=8, harmonics=0))
    rng = np.random.default_rng(0)
    for k, g, s in ((3, 0.6, 0), (17, 1.3, 11), (30, 0.45, -25)):
        x = np.roll(g * _view(space, k), -s, axis=1)      # the map's view is roll(x, s)
        gain, turn = cor.fit(x, rng)
        assert turn % SIZE[1] == s % SIZE[1]
        np.testing.assert_allclose(gain, g, rtol=1e-5)
        np.testing.assert_allclose(cor.correct(x, rng), np.roll(_view(space, k), -s, axis=1),
                                   rtol=1e-5, atol=1e-6)


def test_a_light_from_one_side_comes_back(space):
    from hierloc.subspace.filtered import FilterBank

    exact = IlluminationCorrector(space.mean, space.basis, SIZE,
                                  FilterBank(derivatives=(), include_identity=True),
                                  IlluminationParams(dim=8))
    boxes = fit_eigenspace(_boxes(40, 6).reshape(40, -1), dim=8)
    cor = IlluminationCorrector(boxes.mean, boxes.basis, SIZE, params=IlluminationParams(dim=8))
    phi = 2 * np.pi * np.arange(SIZE[1]) / SIZE[1]
    rng = np.random.default_rng(1)
    for k, (g, a, la) in ((5, (0.8, 0.3, 1.0)), (22, (1.1, 0.35, -2.0))):
        light = g * (1 - a * np.cos(phi - la))
        gain, turn = exact.fit(_view(space, k) * light[None, :], rng)
        assert turn % SIZE[1] == 0                # the image channel alone: the model holds
        np.testing.assert_allclose(gain, light, rtol=1e-5)       # float32 stack
        gain, turn = cor.fit(_view(boxes, k) * light[None, :], rng)
        assert turn % SIZE[1] == 0
        # with the derivative channels, a filter applied to a slowly varying product:
        # F(w x) = w F(x) + x F(w), small beside the boxes' edges
        np.testing.assert_allclose(gain, light, rtol=0.05)


def test_a_view_under_the_maps_light_is_left_alone(space):
    cor = IlluminationCorrector(space.mean, space.basis, SIZE, params=IlluminationParams(dim=8))
    x = np.roll(_view(space, 9), 7, axis=1).astype(np.float32)
    out = cor.correct(x, np.random.default_rng(2))
    np.testing.assert_array_equal(out, x)


def test_the_model_records_the_bank_and_bad_modes_are_refused(rooms_map):
    from hierloc.hmap import HierarchicalMap

    hm = HierarchicalMap.load(rooms_map)
    assert illumination_of(hm) == ("none", None)
    assert corrector_for(hm) is None
    mean_before = hm.global_mean.copy()
    record_illumination(hm, "filtered")
    mode, bank = illumination_of(hm)
    assert mode == "filtered" and bank == DEFAULT_BANK
    assert isinstance(corrector_for(hm), IlluminationCorrector)
    assert corrector_for(hm, "none") is None
    np.testing.assert_array_equal(hm.global_mean, mean_before)     # the model is unfiltered
    with pytest.raises(HierlocError, match="illumination"):
        record_illumination(hm, "auto")
    with pytest.raises(HierlocError, match="illumination"):
        corrector_for(hm, "bright")
    hm.info["illumination"] = {"mode": "sepia"}
    with pytest.raises(HierlocError, match="unknown illumination"):
        illumination_of(hm)
    with pytest.raises(HierlocError):
        IlluminationParams(dim=0)


def test_build_and_localize_options(rooms_run, tmp_path, capsys):
    from hierloc.cli import main
    from hierloc.hmap import HierarchicalMap

    ds = str(rooms_run[0])
    assert main(["build", ds, "-o", str(tmp_path / "m.hmap"), "--illumination", "sunny"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--illumination" in err[0]
    assert not (tmp_path / "m.hmap").exists()
    assert main(["build", ds, "-o", str(tmp_path / "m.hmap"), "--illumination",
                 "filtered"]) == 0
    hm = HierarchicalMap.load(tmp_path / "m.hmap")
    info = json.loads(json.dumps(hm.info["illumination"]))
    assert info["mode"] == "filtered" and info["bank"]["derivatives"] == ["x", "y"]
    capsys.readouterr()
    for extra in ([], ["--illumination", "none"]):
        assert main(["localize", str(tmp_path / "m.hmap"), ds, "--limit", "6",
                     "-o", str(tmp_path / "o.csv"), *extra]) == 0
    assert main(["localize", str(tmp_path / "m.hmap"), ds, "--illumination", "auto",
                 "-o", str(tmp_path / "o2.csv")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_the_localizer_keeps_the_view_it_saw(rooms_train):
    """``Localizer.view``: the last view after the lighting correction (what a homing robot
    compares with its goal); the query itself when nothing corrects it."""
    from hierloc.localize import Localizer

    hm, train = rooms_train
    x = np.asarray(train.images[17], np.float32)
    plain = Localizer(hm, "global", rng=0)
    assert plain.view is None
    plain.step(x)
    np.testing.assert_array_equal(plain.view, x)
    phi = 2 * np.pi * np.arange(x.shape[1]) / x.shape[1]
    dim = (x * (0.6 * (1 - 0.2 * np.cos(phi)))[None, :]).astype(np.float32)
    loc = Localizer(hm, "global", rng=0, illumination="filtered")
    loc.step(dim)
    ref = corrector_for(hm, "filtered").correct(dim, np.random.default_rng([0, 2803]))
    np.testing.assert_array_equal(loc.view, ref)
    # the correction brings the darkened view back near the map's light
    assert np.abs(loc.view - x).mean() < 0.5 * np.abs(dim - x).mean()
    loc.reset()
    assert loc.view is None
