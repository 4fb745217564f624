"""Camera models ``ocamcalib`` and ``equirectangular`` (hierloc.data.cameras, DATASET.md).

The OCamCalib reader is checked against an independent implementation: ``pyomniunwarp``
(MIT licence, installed with ``pip install --no-deps pyomniunwarp==0.2.5``) ships a real
catadioptric image and its OCamCalib ``calib_results.txt``; both are read from the installed
package and never copied into the repository.  pyomniunwarp's own panoramic unwarp
(``ScaramuzzaOcamModel.create_LUT_cylinder``) is a polar sampling of the image, radius
linear in its row from ``Rmax`` down to ``Rmin`` and angle ``-2*pi*j/W`` in its column; ours
samples evenly spaced elevations through ``invpol``.  Both are brought onto one grid of
azimuth and elevation: each of its row's radius gets its elevation from the file's ``pol``
(evaluated here with plain numpy, not through our reader), its column its azimuth, and its
panorama is resampled at 8 x our panorama's resolution at our rows' elevations and columns'
azimuths, then area-averaged to our size; the normalized correlation is taken over every
pixel that both sample inside the image.
"""

from __future__ import annotations

import json
import os
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.cli import main
from hierloc.data import read_dataset, write_dataset
from hierloc.data.cameras import (
    DEFAULT_ELEVATION,
    EquirectCamera,
    OCamCalibCamera,
    OCamModel,
    camera_from_meta,
    read_ocamcalib,
)
from hierloc.sim import Camera, Catadioptric, simulate


def _pyomni_data() -> Path:
    pyomni = pytest.importorskip("pyomniunwarp")
    return Path(pyomni.__file__).parent / "data"


def _corr(a, b) -> float:
    return float(np.corrcoef(np.ravel(a), np.ravel(b))[0, 1])


# --------------------------------------------------------------------------------------------
# the OCamCalib reader


def test_reads_the_fields_of_calib_results():
    m = read_ocamcalib(_pyomni_data() / "calib_results.txt")
    assert m.pol == (-266.588, 0.0, 1.220001e-03, -5.781730e-07, 2.003631e-09)
    assert len(m.invpol) == 12 and m.invpol[0] == 443.183827 and m.invpol[-1] == 0.200601
    assert (m.xc, m.yc) == (545.872616, 674.318875)          # row, column
    assert (m.c, m.d, m.e) == (0.999998, 0.000003, 0.000026)
    assert (m.height, m.width) == (1080, 1300)
    # the layout it writes reads back to the same model
    assert OCamModel.from_text(m.to_text()) == m


def test_world_to_image_and_back():
    m = read_ocamcalib(_pyomni_data() / "calib_results.txt")
    rng = np.random.default_rng(0)
    rho = rng.uniform(240, 530, 2000)
    ang = rng.uniform(0, 2 * np.pi, 2000)
    rows, cols = m.xc + rho * np.sin(ang), m.yc + rho * np.cos(ang)
    r2, c2 = m.world2cam(m.cam2world(rows, cols))            # invpol after pol
    assert np.abs(r2 - rows).max() < 0.01 and np.abs(c2 - cols).max() < 0.01
    # pol after invpol: rays at elevations -40..25 degrees, any azimuth
    el = np.deg2rad(rng.uniform(-40, 25, 2000))
    ray = np.c_[np.cos(el) * np.cos(ang), np.cos(el) * np.sin(ang), np.sin(el)]
    back = m.cam2world(*m.world2cam(ray * rng.uniform(0.5, 3, (2000, 1))))
    assert np.rad2deg(np.arccos(np.clip(np.sum(back * ray, axis=1), -1, 1))).max() < 0.01


def test_unwarp_agrees_with_pyomniunwarp(tmp_path):
    from pyomniunwarp.remap import OmniUnwarp, ScaramuzzaOcamModel

    data = _pyomni_data()
    calib = data / "calib_results.txt"
    info = types.SimpleNamespace()
    assert OmniUnwarp.read_calib_results(info, str(calib))
    raw = cv2.imread(str(data / "example.jpg"), cv2.IMREAD_GRAYSCALE)
    # pyomniunwarp's file adds the columns cropped off the 1920-wide frame before calibrating
    crop = raw[:, info.left_cropped_pixel: info.width - info.right_copped_pixel]
    theirs_model = ScaramuzzaOcamModel(param=info.calib_results)
    mapx, mapy = theirs_model.create_LUT_cylinder()
    theirs = cv2.remap(crop.astype(np.float32) / 255, mapx, mapy, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)

    # ours, through a dataset folder: the forward direction at the image angle -pi/2 (down
    # in the image), where pyomniunwarp's column 0 looks
    ds_dir = tmp_path / "omni"
    write_dataset(ds_dir, [crop], meta={
        "projection": "ocamcalib", "calibration": {"file": "calib_results.txt",
                                                   "azimuth_zero": -np.pi / 2}})
    (ds_dir / "calib_results.txt").write_bytes(calib.read_bytes())
    h, w = 96, 384
    ours = read_dataset(ds_dir, size=(h, w)).images[0]
    cam = camera_from_meta(json.loads((ds_dir / "dataset.json").read_text()), ds_dir)
    lo, hi = cam.band
    # the default band, narrowed to the elevation of the largest circle inside the image
    assert lo == DEFAULT_ELEVATION[0] and 15 < hi < DEFAULT_ELEVATION[1]

    # their panorama onto our grid: row i -> radius -> elevation through the file's pol
    pol = np.array(info.calib_results["ss"][1:], dtype=np.float64)
    hp, wp = theirs.shape
    rho_i = theirs_model.Rmax - (theirs_model.Rmax - theirs_model.Rmin) / hp * np.arange(hp)
    el_i = np.rad2deg(np.arctan2(np.polynomial.polynomial.polyval(rho_i, pol), rho_i))
    k = 8
    el = hi - (np.arange(h * k) + 0.5) / (h * k) * (hi - lo)
    az = 2 * np.pi * ((np.arange(w * k) + 0.5) / k - 0.5) / w     # our column centres
    row = np.interp(el, el_i[::-1], np.arange(hp, dtype=float)[::-1])
    col = np.mod(-az * wp / (2 * np.pi), wp)                       # their angle is -az
    fine = cv2.remap(np.concatenate([theirs, theirs[:, :1]], axis=1),
                     np.broadcast_to(col[None], (h * k, w * k)).astype(np.float32),
                     np.broadcast_to(row[:, None], (h * k, w * k)).astype(np.float32),
                     cv2.INTER_LINEAR)
    ref = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA)
    ok = np.isfinite(ref)
    assert ok.mean() > 0.99                      # the common field of view: all but a few
    assert _corr(ours[ok], ref[ok]) >= 0.98
    # and the comparison sees a one-column turn or a mirrored azimuth
    assert _corr(np.roll(ours, 1, axis=1)[ok], ref[ok]) < 0.95
    assert _corr(ours[:, ::-1][ok], ref[ok]) < 0.5


# --------------------------------------------------------------------------------------------
# the simulator's OCamCalib description of its mirror images


def test_simulated_mirror_as_ocamcalib_model():
    cata, cam = Catadioptric(), Camera()
    m = cata.ocamcalib_model(cam)
    cx, cy = cata.center
    rho = np.linspace(cata.radius_inner, cata.radius_outer, 41)[:, None]
    phi = np.linspace(0, 2 * np.pi, 36, endpoint=False)[None, :]
    ray = m.cam2world(cy - rho * np.sin(phi), cx + rho * np.cos(phi))
    el = np.rad2deg(np.arcsin(ray[..., 2]))
    want = cam.elev_bottom + (rho - cata.radius_inner) / (
        cata.radius_outer - cata.radius_inner) * (cam.elev_top - cam.elev_bottom)
    assert np.abs(el - want).max() < 0.05                       # degrees
    # the model's horizontal direction is the image angle plus 90 degrees (x along rows)
    psi = np.arctan2(ray[..., 1], ray[..., 0])
    assert np.abs(np.angle(np.exp(1j * (psi - phi - np.pi / 2)))).max() < 1e-6
    with pytest.raises(HierlocError, match="clockwise"):
        Catadioptric(clockwise=True).ocamcalib_model(cam)


def test_image_centre_looking_up_mirrors_the_panorama(sim_runs):
    """A camera whose image centre looks up (a fisheye lens pointing at the ceiling) sees
    elevation -t and the azimuth clockwise: the mirror image turned upside down in the
    image (rows reversed: the model's x turns round, the image angle phi becomes -phi)
    and read as such a camera gives the panorama upside down, the azimuth unchanged when
    its forward direction is at the mirrored image angle."""
    folder, run = sim_runs["ocamcalib"]
    model = read_ocamcalib(folder / "calib_results.txt")
    raw = run.images[0]
    down = OCamCalibCamera(model, (-35.0, 30.0), np.pi / 2, center_up=False)
    up = OCamCalibCamera(model, (-30.0, 35.0), -np.pi / 2, center_up=True)
    a = down.unwarp(raw, (48, 192))
    b = up.unwarp(np.ascontiguousarray(raw[::-1]), (48, 192))
    assert np.abs(b - a[::-1]).max() < 0.02


@pytest.fixture(scope="module")
def sim_runs(tmp_path_factory):
    """A short noise-free run of indoor-1 written with every camera (same seed)."""
    base = tmp_path_factory.mktemp("cams")
    out = {}
    for camera in ("panoramic", "catadioptric", "ocamcalib", "equirectangular"):
        run = simulate("indoor-1", seed=0, n_train=12, n_test=6, camera=camera, noise=False)
        out[camera] = (run.write(base / camera), run)
    return out


def test_simulated_cameras_unwarp_to_the_panoramas(sim_runs):
    pano = sim_runs["panoramic"][1].panoramas
    for camera in ("catadioptric", "ocamcalib", "equirectangular"):
        folder, run = sim_runs[camera]
        assert np.array_equal(run.panoramas, pano)
        ds = read_dataset(folder)
        assert ds.images.shape == pano.shape
        c = [_corr(a, b) for a, b in zip(ds.images, pano, strict=True)]
        c1 = [_corr(np.roll(a, 1, axis=1), b) for a, b in zip(ds.images, pano, strict=True)]
        # not 1: the renderer samples one elevation per panorama row, an unwarp averages
        # over the row's height (horizontal edges differ), the mirror has fewer pixels
        assert min(c) > 0.95, (camera, c)
        assert all(np.less(c1, c)), camera                   # aligned to the column
    folder = sim_runs["ocamcalib"][0]
    meta = json.loads((folder / "dataset.json").read_text())
    assert meta["calibration"] == {"file": "calib_results.txt", "azimuth_zero": np.pi / 2}
    assert read_ocamcalib(folder / "calib_results.txt") == Catadioptric().ocamcalib_model()
    assert json.loads((sim_runs["equirectangular"][0] / "dataset.json").read_text())[
        "elevation"] == [-35.0, 35.0]


# --------------------------------------------------------------------------------------------
# equirectangular


def _blob(shape, row, col, sigma=1.5):
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    du = np.angle(np.exp(1j * 2 * np.pi * (u - col) / w)) * w / (2 * np.pi)   # wrapped
    return np.exp(-((v - row) ** 2 + du ** 2) / (2 * sigma ** 2))


def _peak(img):
    """Sub-pixel centre of the brightest blob: centroid of the 7x7 around the maximum."""
    h, w = img.shape
    i, j = np.unravel_index(np.argmax(img), img.shape)
    rows = np.arange(i - 3, i + 4)
    rows = rows[(rows >= 0) & (rows < h)]
    cols = np.arange(j - 3, j + 4)
    patch = img[np.ix_(rows, cols % w)]
    patch = patch - patch.min()
    return (float((patch.sum(1) * rows).sum() / patch.sum()),
            float((patch.sum(0) * cols).sum() / patch.sum()) % w)


@pytest.mark.parametrize("forward", [0.5, 0.0])
def test_equirectangular_planted_pattern(forward):
    H, W = 360, 720
    az, el = 60.0, 10.0             # degrees counterclockwise from forward, above the horizon
    # longitude grows clockwise to the right of the forward column
    col = (forward * W - az / 360 * W - 0.5) % W
    row = (90 - el) / 180 * H - 0.5
    img = _blob((H, W), row, col, sigma=3.0).astype(np.float32)
    cam = EquirectCamera((-30.0, 30.0), forward)
    pano = cam.unwarp(img, (60, 240))
    r, c = _peak(pano)
    assert abs(c - az / 360 * 240) < 0.3                       # column j at 2*pi*j/W
    assert abs(r - ((30 - el) / 60 * 60 - 0.5)) < 0.3           # row 0 at the band's top


def test_equirectangular_strip_of_the_band(tmp_path):
    # a strip already cropped to [-30, 30] at the equirectangular resolution (720 x 120)
    full = _blob((360, 720), (90 - 20) / 180 * 360 - 0.5, 100.0, 3.0).astype(np.float32)
    strip = full[120:240]
    a = EquirectCamera((-30.0, 30.0)).unwarp(full, (60, 240))
    b = EquirectCamera((-30.0, 30.0)).unwarp(strip, (60, 240))
    assert np.abs(a - b).max() < 1e-3
    with pytest.raises(HierlocError, match="not 2:1"):
        EquirectCamera().check_image(strip.shape, "x")
    with pytest.raises(HierlocError, match="neither the 180"):
        EquirectCamera((-40.0, 40.0)).check_image(strip.shape, "x")


# --------------------------------------------------------------------------------------------
# bad input: one line, exit 2, nothing written


def _snapshot(folder: Path):
    return sorted((str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in folder.rglob("*"))


def _bad_case(folder: Path, case: str) -> str:
    """Make the dataset copy ``folder`` bad in one way; the text the error must hold."""
    meta_path = folder / "dataset.json"
    meta = json.loads(meta_path.read_text())
    calib = folder / "calib_results.txt"
    if case == "calibration file missing":
        calib.unlink()
        return "calib_results.txt: calibration file not found"
    if case == "calibration file unreadable":
        calib.write_bytes(b"\xff\xfe\x00garbage\x9c")
        return "calib_results.txt: cannot read the calibration file"
    if case == "calibration lacks affine terms":
        text = calib.read_text()
        start = text.index("#affine")
        calib.write_text(text[:start] + text[text.index("#image size"):])
        return "calib_results.txt: lacks the affine section"
    if case == "calibration pol count":
        lines = calib.read_text().splitlines()
        k = next(i for i, ln in enumerate(lines) if ln and ln[0].isdigit())
        lines[k] = "7" + lines[k][1:]
        calib.write_text("\n".join(lines) + "\n")
        return "pol must be its number of coefficients"
    if case == "elevation beyond 90":
        meta["elevation"] = [-95, 20]
        meta_path.write_text(json.dumps(meta))
        return "dataset.json: elevation must have -90 <= low < high <= 90"
    if case == "elevation low >= high":
        meta["elevation"] = [20, 10]
        meta_path.write_text(json.dumps(meta))
        return "dataset.json: elevation must have -90 <= low < high <= 90"
    if case == "ocamcalib band outside the image":
        meta["elevation"] = [-35, 60]
        meta_path.write_text(json.dumps(meta))
        return "dataset.json: the elevation band -35..60 degrees"
    if case == "ocamcalib image size":
        for p in sorted((folder / "images").iterdir()):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(p), img[:, :-2])
        return "the OCamCalib calibration is for 212x212 images"
    if case.startswith("equirectangular"):
        for p in sorted((folder / "images").iterdir()):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(p), img[:150])
        if case == "equirectangular not 2:1, no band":
            del meta["elevation"]
            meta_path.write_text(json.dumps(meta))
            return "image images/000000.png is 384x150 (WxH), not 2:1"
        return "spans 140.6 degrees of elevation, neither the 180 of a 2:1"
    raise AssertionError(case)


@pytest.mark.parametrize("case", [
    "calibration file missing", "calibration file unreadable", "calibration lacks affine terms",
    "calibration pol count", "elevation beyond 90", "elevation low >= high",
    "ocamcalib band outside the image", "ocamcalib image size",
    "equirectangular not 2:1, no band", "equirectangular strip not the band"])
def test_bad_camera_input_one_line_exit_2(case, sim_runs, tmp_path, capfd):
    import shutil

    camera = "equirectangular" if case.startswith(("equirectangular", "elevation low")) \
        else "ocamcalib"
    folder = tmp_path / "bad"
    shutil.copytree(sim_runs[camera][0], folder)
    want = _bad_case(folder, case)
    before = _snapshot(folder)
    assert main(["check", str(folder)]) == 2
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hierloc: error: "), err
    assert want in lines[0], lines[0]
    assert "status" not in out
    assert _snapshot(folder) == before


def test_camera_meta_errors_name_the_problem(tmp_path):
    with pytest.raises(HierlocError, match="projection ocamcalib needs a 'calibration'"):
        camera_from_meta({"projection": "ocamcalib"}, tmp_path)
    with pytest.raises(HierlocError, match="not a path inside the dataset folder"):
        camera_from_meta({"projection": "ocamcalib",
                          "calibration": {"file": "../calib_results.txt"}}, tmp_path)
    with pytest.raises(HierlocError, match="unknown key 'elevation'"):
        camera_from_meta({"projection": "equirectangular",
                          "calibration": {"elevation": [-10, 10]}}, tmp_path)
    with pytest.raises(HierlocError, match=r"forward_column must be in \[0, 1\)"):
        camera_from_meta({"projection": "equirectangular",
                          "calibration": {"forward_column": 1.5}}, tmp_path)
    with pytest.raises(HierlocError, match=r"elevation must be \[low_deg, high_deg\]"):
        camera_from_meta({"projection": "equirectangular", "elevation": "wide"}, tmp_path)
    # the inline form: the file's sections by name
    m = Catadioptric().ocamcalib_model()
    cam = camera_from_meta({"projection": "ocamcalib", "calibration": {
        "pol": list(m.pol), "invpol": list(m.invpol), "center": [m.xc, m.yc],
        "image_size": [m.height, m.width]}}, tmp_path)
    assert isinstance(cam, OCamCalibCamera) and cam.model == m
    assert cam.band == DEFAULT_ELEVATION == (-20.0, 20.0)


def test_simulate_cli_cameras(tmp_path, capfd):
    out = tmp_path / "o"
    assert main(["simulate", "rooms", str(out), "--camera", "ocamcalib",
                 "--capture", "sparse"]) == 0
    assert (out / "calib_results.txt").is_file()
    assert json.loads((out / "dataset.json").read_text())["projection"] == "ocamcalib"
    assert main(["check", str(out)]) == 0
    assert "status      ok" in capfd.readouterr().out
    assert main(["simulate", "rooms", str(tmp_path / "x"), "--catadioptric",
                 "--camera", "equirectangular"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--catadioptric" in err[0]
    assert not os.path.exists(tmp_path / "x")


# --------------------------------------------------------------------------------------------
# small-scale twins (evaluation/cameras.py measures them on tune worlds over seeds)


def test_camera_twins_localize_alike(tmp_path):
    """The rooms world, 120 training and 90 test frames, one seed: each camera's map from its
    own training frames localizes its own test frames; the OCamCalib description of the
    mirror images and the equirectangular twin of the panoramas get the correct aspect of
    their twin within 3 test frames, and every camera at least 85%."""
    from hierloc.build import build_map
    from hierloc.localize import Localizer, score

    rate = {}
    for camera in ("panoramic", "catadioptric", "ocamcalib", "equirectangular"):
        folder = simulate("rooms", seed=0, n_train=120, n_test=90, camera=camera).write(
            tmp_path / camera)
        hmap = build_map(read_dataset(folder, split="train"), seed=0, progress=False)
        test = read_dataset(folder, split="test")
        for method in ("hierarchy", "filter"):
            est = Localizer(hmap, method, rng=0).run(test)
            rate[camera, method] = score(hmap, est, test.poses)["correct_aspect_rate"]
    assert min(rate.values()) >= 0.85, rate
    for method in ("hierarchy", "filter"):
        assert abs(rate["ocamcalib", method] - rate["catadioptric", method]) <= 3 / 90, rate
        assert abs(rate["equirectangular", method] - rate["panoramic", method]) <= 3 / 90, rate
