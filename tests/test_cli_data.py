"""The command line on datasets: check, import-video, errors as one line and exit 2."""

from __future__ import annotations

import json

import cv2
import numpy as np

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


def test_import_video_with_an_ocamcalib_file(tmp_path, capsys):
    """An OCamCalib calib_results.txt as --calibration: copied into the dataset, projection
    ocamcalib, and the frames read back as panoramas; a file for other image sizes is one
    error line and nothing written."""
    from hierloc.data import read_dataset
    from hierloc.sim.render import Catadioptric

    cata = Catadioptric()
    n = cata.image_size
    calib = tmp_path / "calib_results.txt"
    calib.write_text(cata.ocamcalib_model().to_text())
    video = tmp_path / "run.avi"
    _write_video(video, n=2, size=(n, n))
    rc, _, err = run_cli(capsys, "import-video", video, tmp_path / "ds", "--calibration", calib)
    assert rc == 0, err
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert meta["projection"] == "ocamcalib" and meta["calibration"] == {
        "file": "calib_results.txt"}
    assert (tmp_path / "ds" / "calib_results.txt").read_text() == calib.read_text()
    assert read_dataset(tmp_path / "ds").images.shape == (2, 48, 192)
    small = tmp_path / "small.avi"
    _write_video(small, n=2, size=(n // 2, n // 2))
    rc, _, err = run_cli(capsys, "import-video", small, tmp_path / "ds2", "--calibration", calib)
    assert rc == 2 and err.count("\n") == 1 and "calibration is for" in err
    assert not (tmp_path / "ds2").exists()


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
