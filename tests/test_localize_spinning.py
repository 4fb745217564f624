"""``localize --method spinning``: the eigenspace of spinning images in the pipeline (Jogan et
al. Sect. 3.1; hierloc.localize.spinning).

Planted structure: a training panorama turned by whole columns is found as itself at exactly
its compass shift minus the turn; the FFT distances and block distances equal the same
distances computed pixel by pixel; an occluded turned view is still found by the robust block
distance; the arrays survive the model file; a map without them says so in one line.
"""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.angles import wrap_shift
from hierloc.localize.spinning import (
    SpinningModel,
    SpinningParams,
    SpinningQuery,
    build_spinning,
)
from tests.conftest import smooth_panoramas

SIZE = (12, 48)


@pytest.fixture(scope="module")
def planted():
    imgs = smooth_panoramas(20, SIZE, seed=3).astype(np.float64)
    shifts = np.random.default_rng(0).uniform(-24, 24, size=20)
    model = build_spinning(imgs, shifts, dim=30)
    return imgs, shifts, model


def _reconstruction(model: SpinningModel, q: SpinningQuery, j: int) -> np.ndarray:
    """Training view j as the map aligns it, reconstructed in the eigenspace (less the mean)."""
    _, basis, _ = model.real_basis()
    return (q.real_coefficients(model.coeffs[j]) @ basis.T).reshape(SIZE)


def test_a_turned_training_view_is_itself_at_its_shift_minus_the_turn(planted):
    imgs, shifts, model = planted
    q = SpinningQuery(model)
    for j, turn in ((0, 0), (3, 7), (11, -13), (19, 24)):
        jj, shift, d, plain = q.localize(np.roll(imgs[j], turn, axis=1))
        assert jj == j and plain
        assert shift == pytest.approx(float(wrap_shift(shifts[j] - turn, SIZE[1])), abs=1e-9)
        assert d[j] == pytest.approx(0.0, abs=1e-9)


def test_distances_are_the_eigenspace_distances_of_every_turn(planted):
    imgs, _, model = planted
    q = SpinningQuery(model)
    mean, basis, _ = model.real_basis()
    x = smooth_panoramas(1, SIZE, seed=9)[0].astype(np.float64)
    a = basis.T @ (x.reshape(-1) - mean)
    D = model.distances(model.coefficients(x))
    for j in (0, 5):
        y = _reconstruction(model, q, j)
        for s in (0, 1, 17, 40):
            b = basis.T @ np.roll(y, s, axis=1).reshape(-1)
            assert D[j, s] == pytest.approx(float(np.sum((a - b) ** 2)), rel=1e-9, abs=1e-9)
    # the complex coefficients are those of the real eigenimages
    np.testing.assert_allclose(q.real_coefficients(model.coefficients(x)), a, atol=1e-12)


def test_block_distances_are_the_block_residuals(planted):
    _, _, model = planted
    q = SpinningQuery(model, SpinningParams(bands=3, sectors=5))
    x = smooth_panoramas(1, SIZE, seed=4)[0].astype(np.float64)
    B = q.block_distances(x)
    z = x - q._mean_image
    assert B.shape == (15, 20, SIZE[1])
    for j in (2, 13):
        y = _reconstruction(model, q, j)
        for s in (0, 9, 31):
            r = z - np.roll(y, s, axis=1)
            want = np.array([(r * r)[m].mean() for m in q._mask])
            np.testing.assert_allclose(B[:, j, s], want, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(q.match_blocks(x, j, s), want, rtol=1e-9, atol=1e-12)


def test_an_occluded_turned_view_is_found_by_the_robust_distance(planted):
    imgs, shifts, model = planted
    q = SpinningQuery(model)
    for j, turn in ((4, 10), (15, -20)):
        x = np.roll(imgs[j], turn, axis=1).copy()
        x[:, 5:17] = 0.95                      # a quarter of the columns covered
        jj, shift, _, plain = q.localize(x)
        assert not plain
        assert jj == j
        assert abs(float(wrap_shift(shift - (shifts[j] - turn), SIZE[1]))) < 0.5


def test_the_arrays_round_trip_and_bad_ones_are_refused(planted):
    _, _, model = planted
    arr = model.to_arrays()
    assert all(k.startswith("spinning/") and v.dtype != object for k, v in arr.items())
    back = SpinningModel.from_arrays(arr, SIZE, 20)
    np.testing.assert_array_equal(back.coeffs, model.coeffs)
    np.testing.assert_array_equal(back.fractions, model.fractions)
    assert SpinningModel.from_arrays({}, SIZE, 20) is None
    with pytest.raises(HierlocError, match="do not fit"):
        SpinningModel.from_arrays(arr, SIZE, 21)
    with pytest.raises(HierlocError, match="missing"):
        SpinningModel.from_arrays({k: v for k, v in arr.items() if "errors" not in k}, SIZE, 20)
    with pytest.raises(HierlocError):
        SpinningParams(bands=0)
    with pytest.raises(HierlocError):
        SpinningQuery(model, params="2x8")


def test_a_map_keeps_its_spinning_eigenspace_and_one_without_says_so(rooms_map, rooms_run,
                                                                      tmp_path):
    from dataclasses import replace

    from hierloc.data import read_dataset
    from hierloc.hmap import HierarchicalMap
    from hierloc.localize import Localizer
    from hierloc.localize.evaluate import true_aspects

    hm = HierarchicalMap.load(rooms_map)
    assert hm.spinning and SpinningModel.from_arrays(hm.spinning, hm.image_shape,
                                                     hm.frames.size) is not None
    hm.save(tmp_path / "again.hmap")
    again = HierarchicalMap.load(tmp_path / "again.hmap")
    assert set(again.spinning) == set(hm.spinning)
    te = read_dataset(rooms_run[0], split="test", size=tuple(hm.image_shape))
    loc = Localizer(hm, "spinning", rng=0)
    est = [loc.step(im) for im in te.images]
    ok = np.mean(np.array([e.aspect for e in est]) == true_aspects(hm, te.poses))
    assert ok >= 0.8
    assert all(0.0 <= e.confidence <= 1.0 and e.aspect_posterior is None for e in est)
    old = replace(hm, spinning=None)
    with pytest.raises(HierlocError, match="no eigenspace of spinning images"):
        Localizer(old, "spinning")
    old.save(tmp_path / "old.hmap")
    assert HierarchicalMap.load(tmp_path / "old.hmap").spinning is None
    Localizer(old, "hierarchy")             # the other methods do not need it


def test_the_cli_refuses_spinning_on_a_map_without_it(rooms_map, rooms_run, tmp_path, capsys):
    from dataclasses import replace

    from hierloc.cli import main
    from hierloc.hmap import HierarchicalMap

    old = replace(HierarchicalMap.load(rooms_map), spinning=None)
    old.save(tmp_path / "old.hmap")
    rc = main(["localize", str(tmp_path / "old.hmap"), str(rooms_run[0]), "--method",
               "spinning", "-o", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "spinning" in err[0]
    assert not (tmp_path / "o.csv").exists()
    rc = main(["localize", str(rooms_map), str(rooms_run[0]), "--method", "spinnin",
               "-o", str(tmp_path / "o.csv")])
    assert rc == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1
    rc = main(["localize", str(rooms_map), str(rooms_run[0]), "--method", "spinning",
               "--limit", "5", "-o", str(tmp_path / "o.csv")])
    assert rc == 0 and (tmp_path / "o.csv").is_file()
