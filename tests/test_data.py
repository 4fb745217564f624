"""Dataset folders (DATASET.md): round trip, splits, unknown columns, errors, unwrapping."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hierloc import HierlocError
from hierloc.data import Calibration, read_dataset, read_frames, unwrap, write_dataset


def test_round_trip_identical(small_dataset):
    out, imgs, poses, odom = small_dataset
    ds = read_dataset(out, size=None)
    assert ds.images.dtype == np.float32
    np.testing.assert_array_equal(ds.images, imgs.astype(np.float32) / np.float32(255))
    np.testing.assert_array_equal(ds.poses, poses)
    np.testing.assert_array_equal(ds.odometry, odom)
    np.testing.assert_array_equal(ds.t, np.arange(6) * 0.5)
    assert ds.columns["note"] == list("abcdef")
    assert ds.splits() == {"train": 4, "test": 2}


def test_split_keeps_file_rows(small_dataset):
    out, imgs, poses, _ = small_dataset
    test = read_dataset(out, size=None, split="test")
    np.testing.assert_array_equal(test.index, [4, 5])
    np.testing.assert_array_equal(test.poses, poses[4:])
    assert test.columns["note"] == ["e", "f"]
    with pytest.raises(HierlocError, match="split"):
        read_dataset(out, split="validation")


def test_resize_to_working_size(small_dataset):
    out, imgs, _, _ = small_dataset
    ds = read_dataset(out, size=(12, 48))
    assert ds.images.shape == (6, 12, 48)
    # area averaging by 2x2 blocks
    ref = imgs[0].astype(np.float32).reshape(12, 2, 48, 2).mean(axis=(1, 3)) / 255
    np.testing.assert_allclose(ds.images[0], ref, atol=1e-6)


def test_rows_without_split_are_train(tmp_path):
    write_dataset(tmp_path / "d", np.zeros((3, 8, 16), np.uint8))
    csv = (tmp_path / "d" / "frames.csv").read_text().splitlines()
    csv = [csv[0] + ",split"] + [csv[1] + ",test", csv[2] + ",", csv[3] + ",train"]
    (tmp_path / "d" / "frames.csv").write_text("\n".join(csv) + "\n")
    assert list(read_frames(tmp_path / "d").split) == ["test", "train", "train"]


def _corrupt(out, edit):
    p = out / "frames.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(edit(lines)) + "\n")


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda L: L[:2] + [L[2] + ",extra"] + L[3:],
         r"row 1 \(line 3\) has 11 fields, the header has 10"),
        (lambda L: L[:3] + [L[3].replace("images/000002.png", "images/nope.png")] + L[4:],
         r"row 2 .*image file not found"),
        (lambda L: [L[0].replace("image", "img")] + L[1:], "no 'image' column"),
        (lambda L: [], "empty file"),
        (lambda L: L[:1], "no frames"),
    ],
)
def test_malformed_frames(small_dataset, edit, pattern):
    out = small_dataset[0]
    _corrupt(out, edit)
    with pytest.raises(HierlocError, match=pattern):
        read_dataset(out)


def test_non_numeric_pose(small_dataset):
    out = small_dataset[0]
    header = (out / "frames.csv").read_text().splitlines()[0].split(",")
    jx = header.index("x")

    def edit(L):
        f = L[4].split(",")
        f[jx] = "north"
        return L[:4] + [",".join(f)] + L[5:]

    _corrupt(out, edit)
    with pytest.raises(HierlocError, match=r"frames.csv: row 3 \(line 5\): column 'x' is not"):
        read_frames(out)


def test_unreadable_and_mismatched_images(small_dataset):
    out = small_dataset[0]
    (out / "images" / "000001.png").write_bytes(b"not a png")
    with pytest.raises(HierlocError, match=r"row 1 .*cannot read image"):
        read_dataset(out)
    cv2.imwrite(str(out / "images" / "000001.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(HierlocError, match=r"row 1 .*all must have one size"):
        read_dataset(out)


def test_bad_dataset_json(small_dataset):
    out = small_dataset[0]
    (out / "dataset.json").write_text(json.dumps({"projection": "catadioptric"}))
    with pytest.raises(HierlocError, match="calibration"):
        read_frames(out)
    (out / "dataset.json").write_text("{broken")
    with pytest.raises(HierlocError, match="not valid JSON"):
        read_frames(out)


def test_writer_is_atomic(tmp_path):
    imgs = np.zeros((3, 8, 16), np.float32)
    imgs[1, 0, 0] = np.nan
    with pytest.raises(HierlocError, match="NaN"):
        write_dataset(tmp_path / "d", imgs)
    assert list(tmp_path.iterdir()) == []


def test_sixteen_bit_and_colour_images(tmp_path):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 65535, size=(2, 8, 16)).astype(np.uint16)
    write_dataset(tmp_path / "g", grey)
    ds = read_dataset(tmp_path / "g", size=None)
    np.testing.assert_array_equal(ds.images, grey / np.float32(65535))
    colour = rng.integers(0, 255, size=(2, 8, 16, 3)).astype(np.uint8)
    write_dataset(tmp_path / "c", colour)
    ds = read_dataset(tmp_path / "c", size=None)
    ref = cv2.cvtColor(colour[0], cv2.COLOR_BGR2GRAY) / np.float32(255)
    np.testing.assert_allclose(ds.images[0], ref, atol=1e-7)


def _mirror_image(pano: np.ndarray, cal: Calibration, side: int) -> np.ndarray:
    """Forward model of a mirror image: inverse of the documented unwrap mapping."""
    h, w = pano.shape
    v, u = np.mgrid[0:side, 0:side].astype(np.float64)
    du, dv = u - cal.cx, cal.cy - v
    rho = np.hypot(du, dv)
    phi = np.arctan2(dv, du)
    a = (phi - cal.azimuth_zero) * (-1 if cal.clockwise else 1)
    col = np.mod(a, 2 * np.pi) / (2 * np.pi) * w - 0.5
    row = (cal.radius_outer - rho) / (cal.radius_outer - cal.radius_inner) * h - 0.5
    wrapped = np.concatenate([pano, pano[:, :1]], axis=1)
    return cv2.remap(wrapped, col.astype(np.float32), row.astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


@pytest.mark.parametrize("clockwise", [False, True])
def test_unwrap_inverts_mirror_model(clockwise):
    from tests.conftest import smooth_panoramas

    pano = smooth_panoramas(1, (48, 192), seed=3)[0]
    cal = Calibration(cx=200.5, cy=198.0, radius_inner=40, radius_outer=180,
                      azimuth_zero=0.7, clockwise=clockwise)
    raw = _mirror_image(pano, cal, 400)
    back = unwrap(raw, cal, (48, 192))
    corr = np.corrcoef(back.ravel(), pano.ravel())[0, 1]
    assert corr > 0.98
    # the azimuth convention: a wrong direction would correlate poorly
    wrong = unwrap(raw, Calibration(cal.cx, cal.cy, 40, 180, 0.7, not clockwise), (48, 192))
    assert np.corrcoef(wrong.ravel(), pano.ravel())[0, 1] < 0.8


def test_calibration_validation():
    with pytest.raises(HierlocError, match="radius_inner < radius_outer"):
        Calibration.from_dict({"center": [1, 2], "radius_inner": 5, "radius_outer": 3})
    with pytest.raises(HierlocError, match="lacks the key 'center'"):
        Calibration.from_dict({"radius_inner": 5, "radius_outer": 3})
