"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierloc.data import write_dataset


def train_only_copy(ds_dir, dest):
    """A copy of the dataset folder ``ds_dir`` at ``dest`` whose frames.csv keeps only the
    training rows (a dataset with an empty test split)."""
    import shutil
    from pathlib import Path

    dest = Path(dest)
    shutil.copytree(ds_dir, dest)
    lines = (dest / "frames.csv").read_text().splitlines()
    col = lines[0].split(",").index("split")
    keep = [lines[0]] + [ln for ln in lines[1:] if ln.split(",")[col] == "train"]
    (dest / "frames.csv").write_text("\n".join(keep) + "\n")
    return dest


def smooth_panoramas(n: int, size=(48, 192), seed: int = 0) -> np.ndarray:
    """Random smooth panoramas in [0, 1] (low-frequency content that wraps in azimuth)."""
    rng = np.random.default_rng(seed)
    h, w = size
    out = np.empty((n, h, w), np.float32)
    yy = np.linspace(0, 1, h)[:, None]
    xx = np.arange(w)[None, :] * 2 * np.pi / w
    for i in range(n):
        img = np.zeros((h, w))
        for _ in range(8):
            k = rng.integers(1, 7)
            img += rng.normal() * np.cos(k * xx + rng.uniform(0, 2 * np.pi)) * (
                1 + rng.normal() * yy)
        img = (img - img.min()) / (np.ptp(img) + 1e-9)
        out[i] = img
    return out


@pytest.fixture
def small_dataset(tmp_path):
    """A 6-frame panoramic dataset (uint8 images, poses, odometry, splits, an extra column)."""
    rng = np.random.default_rng(1)
    imgs = (smooth_panoramas(6, (24, 96)) * 255).round().astype(np.uint8)
    poses = rng.normal(size=(6, 3))
    odom = rng.normal(size=(6, 3))
    out = tmp_path / "ds"
    write_dataset(out, imgs, poses=poses, odometry=odom, t=np.arange(6) * 0.5,
                  split=["train"] * 4 + ["test"] * 2, extra_columns={"note": list("abcdef")})
    return out, imgs, poses, odom


@pytest.fixture(scope="session")
def rooms_run(tmp_path_factory):
    """A short simulated run of the three-room world, written as a dataset folder."""
    from hierloc.sim import simulate

    out = tmp_path_factory.mktemp("rooms") / "rooms"
    run = simulate("rooms", seed=0, n_train=120, n_test=30)
    run.write(out)
    return out, run


@pytest.fixture(scope="session")
def rooms_map(rooms_run, tmp_path_factory):
    """The map of ``rooms_run`` built through the CLI (``hierloc build``)."""
    from hierloc.cli import main

    path = tmp_path_factory.mktemp("model") / "rooms.hmap"
    assert main(["build", str(rooms_run[0]), "-o", str(path), "--seed", "0"]) == 0
    return path


@pytest.fixture(scope="module")
def rooms_train(rooms_run, rooms_map):
    """``(map, training split)`` of ``rooms_map``: the map loaded and the run's training
    frames read at the map's image size (a fresh map object per test module)."""
    from hierloc.data import read_dataset
    from hierloc.hmap import HierarchicalMap

    hm = HierarchicalMap.load(rooms_map)
    return hm, read_dataset(rooms_run[0], split="train", size=tuple(hm.image_shape))


@pytest.fixture(scope="session")
def office_map_and_run():
    """A small office map (16 x 64, 120 training frames, seed 0) and its simulated run."""
    from hierloc.build import build_map
    from hierloc.data.dataset import Dataset
    from hierloc.sim import simulate

    run = simulate("office", seed=0, size=(16, 64), n_train=120, n_test=40)
    tr = run.split == "train"
    n = int(tr.sum())
    ds = Dataset(root=Path("office"), header=["image"], columns={"image": [""] * n},
                 meta={"name": "office"}, index=np.arange(n), images=run.images[tr],
                 poses=run.poses[tr], odometry=run.odometry[tr],
                 split=np.array(["train"] * n))
    return build_map(ds, seed=0, progress=False), run
