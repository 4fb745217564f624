"""The command line on datasets: check, import-video, errors as one line and exit 2."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hierloc.cli import main


def run_cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_check_summary(small_dataset, capsys):
    out = small_dataset[0]
    rc, stdout, err = run_cli(capsys, "check", out)
    assert rc == 0, err
    assert "frames      6  test: 2  train: 4" in stdout
    assert "odometry    yes" in stdout
    assert "path length" in stdout
    assert "other cols  note" in stdout


@pytest.mark.parametrize("case", ["missing_image", "bad_fields", "bad_pose", "no_image_col",
                                  "empty", "not_a_folder"])
def test_check_bad_input_one_line_exit_2(small_dataset, capsys, tmp_path, case):
    out = small_dataset[0]
    csv = out / "frames.csv"
    lines = csv.read_text().splitlines()
    if case == "missing_image":
        (out / "images" / "000003.png").unlink()
    elif case == "bad_fields":
        lines[2] = lines[2] + ",x"
    elif case == "bad_pose":
        f = lines[1].split(",")
        f[2] = "abc"
        lines[1] = ",".join(f)
    elif case == "no_image_col":
        lines[0] = lines[0].replace("image", "picture")
    elif case == "empty":
        lines = []
    if case != "missing_image":
        csv.write_text("\n".join(lines) + ("\n" if lines else ""))
    target = tmp_path / "nothing" if case == "not_a_folder" else out
    rc, stdout, err = run_cli(capsys, "check", target)
    assert rc == 2
    assert err.startswith("hierloc: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    if case not in ("not_a_folder",):
        assert "frames.csv" in err or ".png" in err


def test_bad_size_option(small_dataset, capsys):
    rc, _, err = run_cli(capsys, "check", small_dataset[0], "--size", "48by192")
    assert rc == 2 and "--size" in err and err.count("\n") == 1


def _write_video(path, n=12, size=(64, 80)):
    fourcc = cv2.VideoWriter_fourcc(*"MJPG")
    vw = cv2.VideoWriter(str(path), fourcc, 10.0, (size[1], size[0]))
    assert vw.isOpened()
    for i in range(n):
        frame = np.full((size[0], size[1], 3), 10 + 15 * i, np.uint8)
        vw.write(frame)
    vw.release()


def test_import_video(tmp_path, capsys):
    video = tmp_path / "run.avi"
    _write_video(video)
    rc, stdout, err = run_cli(capsys, "import-video", video, tmp_path / "ds", "--every", "3")
    assert rc == 0, err
    rc, stdout, err = run_cli(capsys, "check", tmp_path / "ds")
    assert rc == 0, err
    assert "frames      4" in stdout
    from hierloc.data import read_dataset

    ds = read_dataset(tmp_path / "ds", size=None)
    # frames 0, 3, 6, 9 of a ramp of grey levels 10 + 15 i (JPEG-coded video: tolerance)
    np.testing.assert_allclose(ds.images.mean(axis=(1, 2)) * 255, [10, 55, 100, 145], atol=4)
    np.testing.assert_allclose(ds.t, [0.0, 0.3, 0.6, 0.9], atol=1e-6)


def test_import_video_with_calibration(tmp_path, capsys):
    video = tmp_path / "run.avi"
    _write_video(video, n=2, size=(100, 100))
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"center": [50, 50], "radius_inner": 10, "radius_outer": 45}))
    rc, _, err = run_cli(capsys, "import-video", video, tmp_path / "ds", "--calibration", cal)
    assert rc == 0, err
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert meta["projection"] == "catadioptric"
    from hierloc.data import read_dataset

    assert read_dataset(tmp_path / "ds").images.shape == (2, 48, 192)


def test_import_video_errors_write_nothing(tmp_path, capsys):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00" * 100)
    rc, _, err = run_cli(capsys, "import-video", junk, tmp_path / "ds")
    assert rc == 2 and err.count("\n") == 1
    rc, _, err = run_cli(capsys, "import-video", tmp_path / "none.avi", tmp_path / "ds")
    assert rc == 2 and "not found" in err
    video = tmp_path / "run.avi"
    _write_video(video, n=2)
    rc, _, err = run_cli(capsys, "import-video", video, tmp_path / "ds", "--every", "0")
    assert rc == 2 and "--every" in err
    bad = tmp_path / "cal.json"
    bad.write_text("{}")
    rc, _, err = run_cli(capsys, "import-video", video, tmp_path / "ds", "--calibration", bad)
    assert rc == 2 and "calibration" in err
    assert not (tmp_path / "ds").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds")]
