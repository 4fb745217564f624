"""Robust learning from occluded training images (Jogan et al., Sect. 3.1):
:mod:`hierloc.subspace.learning` and ``hierloc build --learning``."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.cli import main
from hierloc.subspace import fit_eigenspace
from hierloc.subspace.learning import LEARNING_MODES, LearningParams, robust_fill
from tests.conftest import smooth_panoramas

N, H, W = 90, 16, 64
EPISODES = (6, 21, 37, 52, 70)        # first frames of the passers-by, 3 frames each


def _sequence(seed: int = 0) -> np.ndarray:
    """A drive through a rank-3 world: mean + 3 smooth eigenimages whose coefficients change
    slowly along the sequence (neighbouring frames alike), in [0.1, 0.7], plus a little
    noise."""
    rng = np.random.default_rng(seed)
    base = smooth_panoramas(4, (H, W), seed=seed).reshape(4, -1).astype(np.float64)
    t = np.arange(N) / N
    coef = np.stack([np.sin(2 * np.pi * (f * t + rng.uniform())) for f in (0.3, 0.5, 0.8)], 1)
    imgs = base[0] + 0.35 * coef @ (base[1:] - base[1:].mean(axis=1, keepdims=True))
    imgs = 0.1 + 0.6 * (imgs - imgs.min()) / np.ptp(imgs)
    imgs += rng.normal(0.0, 0.01, imgs.shape)
    return imgs.reshape(N, H, W).astype(np.float32)


def _occlude(clean: np.ndarray, seed: int = 1):
    """Passers-by: in each episode a bright band of 11 columns (rows 3 to the bottom) walks
    one column a frame across 3 consecutive frames.  Returns the images and the true mask."""
    rng = np.random.default_rng(seed)
    occ = clean.copy()
    truth = np.zeros(clean.shape, bool)
    for f0 in EPISODES:
        c0 = int(rng.integers(0, W))
        for k in range(3):
            cols = (c0 + k + np.arange(11)) % W
            truth[f0 + k, 3:, cols] = True
    occ[truth] = 0.95
    return occ, truth


@pytest.fixture(scope="module")
def planted():
    clean = _sequence()
    occ, truth = _occlude(clean)
    return clean, occ, truth, robust_fill(occ, return_mask=True)


def test_planted_blobs_are_found(planted):
    _, _, truth, res = planted
    flagged = res.mask
    precision = (flagged & truth).sum() / flagged.sum()
    recall = (flagged & truth).sum() / truth.sum()
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    np.testing.assert_allclose(res.replaced, flagged.reshape(N, -1).mean(axis=1))
    assert res.share == pytest.approx(flagged.mean())


def test_fill_recovers_the_clean_images_better_than_plain_pca(planted):
    clean, occ, truth, res = planted
    es = fit_eigenspace(occ.reshape(N, -1), dim=3)      # the world's rank, occluders and all
    C = occ.reshape(N, -1) - es.mean
    plain = (es.mean + C @ es.basis @ es.basis.T).reshape(N, H, W)
    err_plain = np.mean((plain - clean) ** 2)
    err_fill = np.mean((res.images - clean) ** 2)
    assert err_fill < 0.1 * err_plain, (err_fill, err_plain)
    # the pixels no passer-by covered are the input's
    keep = ~res.mask
    np.testing.assert_array_equal(res.images[keep], occ[keep])


def test_clean_sequence_is_left_almost_alone():
    clean = _sequence(seed=3)
    res = robust_fill(clean)
    assert res.share < 0.002, res.share
    assert np.max(np.abs(res.images - clean)) < 0.1


def test_fill_in_place_and_copy():
    clean = _sequence(seed=4)
    occ, _ = _occlude(clean, seed=5)
    kept = occ.copy()
    a = robust_fill(occ)
    np.testing.assert_array_equal(occ, kept)               # copy=True leaves the input
    b = robust_fill(occ, copy=False)
    assert b.images is occ
    np.testing.assert_array_equal(a.images, occ)           # deterministic, filled in place


@pytest.mark.parametrize("kw, what", [
    ({"mode": "fancy"}, "mode must be one of plain, robust"),
    ({"box": 6}, "box must be odd"),
    ({"neighbours": 0}, "neighbours must be an integer >= 1"),
    ({"seed_z": 2.0, "grow_z": 3.0}, "seed_z (2.0) must be at least grow_z"),
    ({"dim": True}, "dim must be an integer >= 1"),
])
def test_params_refuse_bad_values(kw, what):
    with pytest.raises(HierlocError, match=r"LearningParams: " + what.replace("(", r"\(")
                       .replace(")", r"\)")):
        LearningParams(**kw)


def test_fill_refuses_bad_images():
    with pytest.raises(HierlocError, match="at least 2 images"):
        robust_fill(np.zeros((1, 4, 4)))
    bad = np.zeros((3, 4, 4))
    bad[1, 2, 2] = np.nan
    with pytest.raises(HierlocError, match="finite"):
        robust_fill(bad)


def test_cli_choices_are_the_library_modes():
    from hierloc.cli.mapping import LEARNING_MODES as cli_modes

    assert cli_modes == LEARNING_MODES


def test_cli_refuses_bad_learning(rooms_run, tmp_path, capsys):
    out = tmp_path / "m.hmap"
    assert main(["build", str(rooms_run[0]), "-o", str(out), "--learning", "fancy"]) == 2
    assert "invalid choice: 'fancy'" in capsys.readouterr().err
    assert not out.exists()


def test_built_map_records_the_mode(rooms_run, rooms_map, tmp_path, capsys):
    from hierloc.hmap import HierarchicalMap

    plain = HierarchicalMap.load(rooms_map)
    assert plain.info["learning"] == "plain" and "learning_replaced" not in plain.info
    assert plain.params["learning"]["mode"] == "plain"
    out = tmp_path / "robust.hmap"
    assert main(["build", str(rooms_run[0]), "-o", str(out), "--learning", "robust"]) == 0
    m = HierarchicalMap.load(out)
    assert m.info["learning"] == "robust" and m.params["learning"]["mode"] == "robust"
    share = m.info["learning_replaced"]
    assert 0.0 <= share < 0.05                       # a clean simulated run: little replaced
    assert "robust learning" in m.timings
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert f"learning     robust, {100 * share:.1f}% of the training pixels" in \
        capsys.readouterr().out
    ext = tmp_path / "x.hmap"
    assert main(["extend", str(out), str(rooms_run[0]), "--split", "test", "-o", str(ext),
                 "--learning", "robust"]) == 0
    assert "new frames   robust, " in capsys.readouterr().out
    e = HierarchicalMap.load(ext)
    assert e.info["learning"] == "robust"                 # the base map's frames
    (new,) = e.info["extended_learning"]                  # the new frames'
    assert new["learning"] == "robust" and 0.0 <= new["learning_replaced"] < 0.05
    online = tmp_path / "online.hmap"
    assert main(["build", str(rooms_run[0]), "-o", str(online), "--online", "--learning",
                 "robust"]) == 0
    o = HierarchicalMap.load(online)
    assert o.info["learning"] == "robust" and "robust learning" in o.timings
    assert "learning     robust, " in capsys.readouterr().out


def test_online_input_filled_at_the_frames_own_headings(planted):
    """robust_frames: a run whose frames are turned (a random walk of headings, in its
    odometry) is aligned, filled and turned back: at the passers-by the frames come near
    the clean ones, and most pixels filled are the passers-by's."""
    from hierloc.data.dataset import Dataset
    from hierloc.online.build import robust_frames

    clean, occ, truth, _ = planted
    turns = np.cumsum(np.random.default_rng(9).integers(-2, 3, N)) % W
    turned = np.stack([np.roll(o, -t, axis=1) for o, t in zip(occ, turns, strict=True)])
    want = np.stack([np.roll(c, -t, axis=1) for c, t in zip(clean, turns, strict=True)])
    mask = np.stack([np.roll(m, -t, axis=1) for m, t in zip(truth, turns, strict=True)])
    th = np.unwrap(turns * 2 * np.pi / W)             # a turn of t columns: t 2 pi / W rad
    odo = np.c_[np.cumsum(0.1 * np.cos(th)), np.cumsum(0.1 * np.sin(th)), th]
    ds = Dataset(root=__import__("pathlib").Path("run"), header=["image"],
                 columns={"image": [""] * N}, meta={}, index=np.arange(N), images=turned,
                 odometry=odo, split=np.array(["train"] * N))
    out, share = robust_frames(ds, seed=0)
    assert out is not ds and out.images is not turned and ds.images is turned
    err_occ = np.mean((turned[mask] - want[mask]) ** 2)
    err_fill = np.mean((out.images[mask] - want[mask]) ** 2)
    assert err_fill < 0.1 * err_occ, (err_fill, err_occ)
    changed = out.images != turned
    assert (changed & mask).sum() > 0.9 * changed.sum()
    assert share == pytest.approx(changed.mean(), rel=0.05)
    with pytest.raises(HierlocError, match="at least 2 frames"):
        robust_frames(Dataset(root=ds.root, header=["image"], columns={"image": [""]},
                              meta={}, index=np.arange(1), images=turned[:1],
                              split=np.array(["train"])))
