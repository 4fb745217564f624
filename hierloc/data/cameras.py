"""Camera models beyond the ideal panorama and the circular catadioptric annulus.

Two projections of ``dataset.json`` (``docs/DATASET.md``, "Camera models") become the
working panorama that Štivec et al. (Sect. 2.1, omnidirectional images) and Jogan et al.
(Sect. 2.1, the panoramic sensor) start from: rows evenly spaced in elevation from the top of
an elevation band (row 0) to its bottom, column ``j`` of a ``W``-wide panorama looking at
azimuth ``a = 2*pi*j/W`` counterclockwise (seen from above) from the robot's forward
direction.

``ocamcalib``: Scaramuzza's omnidirectional camera model (Scaramuzza, Martinelli and
Siegwart, "A toolbox for easily calibrating omnidirectional cameras", 2006), read from the
``calib_results.txt`` that the OCamCalib toolbox writes.  A pixel at (row, column) is
centred and un-skewed by the affine terms, ``[row - xc, col - yc] = [[c, d], [e, 1]] [x, y]``,
and sees the ray ``(x, y, f(rho))``, ``rho = sqrt(x^2 + y^2)``, ``f = pol`` (cam2world); a
ray at angle ``t = atan(z / sqrt(x^2 + y^2))`` above the sensor plane lands at radius
``rho = invpol(t)`` (world2cam).  The model frame is right-handed (x along the image rows,
y along the columns, the image centre's ray along -z as ``f(0) = a0 < 0``), so its
handedness fixes the direction of the azimuth: with the image centre looking down (a camera
under a mirror, the default) ``z`` points up, elevation ``= t`` and the world's
counterclockwise azimuth runs counterclockwise in the image; with the centre looking up (a
fisheye lens pointing at the ceiling) ``z`` points down, elevation ``= -t`` and the azimuth
runs clockwise.  The robot's forward
direction lies at the image angle ``azimuth_zero`` (radians, counterclockwise from the
image's rightward axis as displayed, rows pointing down; the catadioptric convention), so
panorama column ``j`` samples the image angle ``azimuth_zero + a`` (``- a`` with the centre
looking up).

``equirectangular``: a 360-degree camera's 2:1 image, column ``u`` looking
``360 * ((u + 0.5) / W - forward_column)`` degrees to the right (clockwise seen from above)
of the robot's forward direction (``forward_column`` default 0.5: forward at the image
centre), row ``v`` at elevation ``90 - 180 * (v + 0.5) / H``.  An image that is not 2:1 is
accepted only with an explicit elevation band that it spans at the equirectangular's own
resolution (``360 * H / W`` degrees): a strip already cropped to the band.

Both unwarp with ``cv2.remap`` (bilinear) from maps built once per dataset (cached on the
camera, the raw image size and the working size) onto an integer multiple of the working
size at about the source's own resolution, then area-average down to the working size:
bilinear sampling alone would alias a large image.

Default elevation band ``[-20, 20]`` degrees (:data:`DEFAULT_ELEVATION`): the walls and objects
around a robot whose camera is about 1 m above the floor, leaving out the floor near the robot
and the ceiling, which change fastest as it moves.  Chosen on the tune worlds against
``[-35, 35]`` (the simulated camera's band) and ``[-50, 50]``: the figures are in the module
doc of ``evaluation/cameras.py``.  For ``ocamcalib`` the band is narrowed on the side of the
image rim to the elevation seen all around (the largest circle about the centre inside the
image), so that no default panorama row samples outside the image.
"""

from __future__ import annotations

import math
import posixpath
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from hierloc._util import HierlocError

__all__ = [
    "DEFAULT_ELEVATION",
    "EQUIRECT_TOLERANCE",
    "CAMERA_PROJECTIONS",
    "OCamModel",
    "OCamCalibCamera",
    "EquirectCamera",
    "camera_from_meta",
    "parse_elevation",
    "read_ocamcalib",
]

DEFAULT_ELEVATION: tuple[float, float] = (-20.0, 20.0)
EQUIRECT_TOLERANCE = 0.01
"""Relative tolerance of the 2:1 aspect (and of a strip's span against its band): a 360
camera's export may be a pixel off 2:1."""
CAMERA_PROJECTIONS = ("ocamcalib", "equirectangular")
ROUND_TRIP_TOLERANCE_DEG = 0.5
"""Largest disagreement of ``pol`` and ``invpol`` (degrees) accepted inside the elevation band:
beyond it the band leaves the field of view the calibration was fitted on."""
_MAX_CALIB_BYTES = 1 << 20
_MAX_SUPERSAMPLE = 8


def _poly(coef, x):
    """``sum_i coef[i] * x**i`` (coefficients in ascending order, as OCamCalib writes them)."""
    return np.polynomial.polynomial.polyval(x, np.asarray(coef, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# the OCamCalib model


_SECTIONS = (  # (field, words that name it in the file's comment line, the comment quoted)
    ("pol", ("direct", "cam2world"), "polynomial coefficients for the DIRECT mapping"),
    ("invpol", ("inverse", "world2cam", "invpol"), "coefficients for the inverse mapping"),
    ("center", ("center", "centre"), 'center: "row" and "column"'),
    ("affine", ("affine",), 'affine parameters "c", "d", "e"'),
    ("size", ("image size", "size"), 'image size: "height" and "width"'),
)
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


@dataclass(frozen=True)
class OCamModel:
    """Scaramuzza's omnidirectional camera model as OCamCalib's ``calib_results.txt`` gives it.

    pol: coefficients ``a0, a1, ...`` of ``f(rho)`` (ascending; cam2world), ``a0 < 0``;
    invpol: coefficients of ``rho(t)``, ``t`` the ray's angle above the sensor plane in
    radians (world2cam); xc, yc: the centre's row and column (pixels from 0); c, d, e: the
    affine terms; height, width: the image size the calibration is for.
    """

    pol: tuple[float, ...]
    invpol: tuple[float, ...]
    xc: float
    yc: float
    c: float = 1.0
    d: float = 0.0
    e: float = 0.0
    height: int = 0
    width: int = 0

    def __post_init__(self):
        vals = [*self.pol, *self.invpol, self.xc, self.yc, self.c, self.d, self.e]
        if not np.isfinite(vals).all():
            raise HierlocError("OCamCalib model: every coefficient must be finite")
        if len(self.pol) < 1 or len(self.invpol) < 1:
            raise HierlocError("OCamCalib model: pol and invpol need at least one coefficient")
        if abs(self.c - self.d * self.e) < 1e-9:
            raise HierlocError(f"OCamCalib model: the affine terms c={self.c:g}, d={self.d:g}, "
                               f"e={self.e:g} are singular (c - d*e = 0)")
        if not (self.height >= 1 and self.width >= 1):
            raise HierlocError(f"OCamCalib model: image size must be positive, got "
                               f"{self.height} x {self.width}")

    def cam2world(self, rows, cols) -> np.ndarray:
        """Unit rays (..., 3) of pixels at ``rows``, ``cols`` (OCamCalib's cam2world)."""
        dr = np.asarray(rows, dtype=np.float64) - self.xc
        dc = np.asarray(cols, dtype=np.float64) - self.yc
        inv = 1.0 / (self.c - self.d * self.e)
        x = inv * (dr - self.d * dc)
        y = inv * (-self.e * dr + self.c * dc)
        z = _poly(self.pol, np.hypot(x, y))
        v = np.stack([x, y, z], axis=-1)
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def world2cam(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (rows, cols) of rays ``xyz`` (..., 3) (OCamCalib's world2cam)."""
        xyz = np.asarray(xyz, dtype=np.float64)
        X, Y, Z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
        norm = np.hypot(X, Y)
        rho = _poly(self.invpol, np.arctan2(Z, norm))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(norm > 0, rho / norm, 0.0)
        x, y = X * s, Y * s
        return x * self.c + y * self.d + self.xc, x * self.e + y + self.yc

    def ray_angle(self, rho) -> np.ndarray:
        """Angle (radians) above the sensor plane of the rays at radius ``rho`` (pol)."""
        rho = np.asarray(rho, dtype=np.float64)
        return np.arctan2(_poly(self.pol, rho), rho)

    def radius(self, t) -> np.ndarray:
        """Radius (pixels, in the un-skewed sensor plane) of rays at angle ``t`` (invpol)."""
        return _poly(self.invpol, np.asarray(t, dtype=np.float64))

    def rim_radius(self) -> float:
        """Radius of the largest circle about the centre whose image (through the affine
        terms) lies inside the image: the radius seen in every direction."""
        sr, sc = math.hypot(self.c, self.d), math.hypot(self.e, 1.0)
        return min(min(self.xc + 0.5, self.height - 0.5 - self.xc) / sr,
                   min(self.yc + 0.5, self.width - 0.5 - self.yc) / sc)

    def to_text(self) -> str:
        """The model in the layout of OCamCalib's ``calib_results.txt`` (every number at
        full precision, so that it reads back to the same model)."""
        def line(v):
            return " ".join(repr(float(x)) for x in v)
        return (
            "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in "
            "MATLAB). These are used by cam2world\n\n"
            f"{len(self.pol)} {line(self.pol)} \n\n"
            "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in "
            "MATLAB). These are used by world2cam\n\n"
            f"{len(self.invpol)} {line(self.invpol)} \n\n"
            '#center: "row" and "column", starting from 0 (C convention)\n\n'
            f"{line((self.xc, self.yc))}\n\n"
            '#affine parameters "c", "d", "e"\n\n'
            f"{line((self.c, self.d, self.e))}\n\n"
            '#image size: "height" and "width"\n\n'
            f"{self.height} {self.width}\n\n")

    @classmethod
    def from_text(cls, text: str, where: str = "calib_results.txt") -> OCamModel:
        """Parse a ``calib_results.txt``: each ``#`` comment line names the numbers below it
        (pol, invpol, centre, affine terms, image size, by the words OCamCalib writes);
        sections it does not name (pyomniunwarp's ROI radii and crop) are ignored."""
        groups: dict[str, list[tuple[int, list[str]]]] = {}
        current = None
        for k, raw in enumerate(text.splitlines(), 1):
            ln = raw.strip()
            if not ln:
                continue
            if ln.startswith("#"):
                low = ln.lower()
                current = None
                for name, words, _ in _SECTIONS:
                    if name not in groups and any(w in low for w in words):
                        current = name
                        groups[name] = []
                        break
                continue
            if current is not None:
                groups[current].append((k, ln.replace(",", " ").split()))
        out = {}
        for name, _, quoted in _SECTIONS:
            if not groups.get(name):
                raise HierlocError(f"{where}: lacks the {name} section (a comment line "
                                   f"'#{quoted} ...' and its numbers below it)")
            k, toks = groups[name][0]
            toks = [t for lst in groups[name] for t in lst[1]]
            bad = [t for t in toks if not _NUMBER.match(t)]
            if bad:
                raise HierlocError(f"{where}: line {k}: {name} holds {bad[0]!r}, not a number")
            vals = [float(t) for t in toks]
            if not np.isfinite(vals).all():
                raise HierlocError(f"{where}: line {k}: {name} holds a value that is not finite")
            if name in ("pol", "invpol"):
                n = vals[0] if vals else -1
                if not (n >= 1 and n == int(n) and len(vals) - 1 == int(n)):
                    raise HierlocError(
                        f"{where}: line {k}: {name} must be its number of coefficients N "
                        f"followed by N coefficients, got {len(vals)} numbers starting with "
                        f"{toks[0]}")
                out[name] = tuple(vals[1:])
            else:
                need = 3 if name == "affine" else 2
                if len(vals) != need:
                    raise HierlocError(f"{where}: line {k}: {name} needs {need} numbers, got "
                                       f"{len(vals)}")
                out[name] = vals
        h, w = out["size"]
        if not (h == int(h) and w == int(w) and h >= 4 and w >= 4):
            raise HierlocError(f"{where}: image size must be two whole numbers >= 4 "
                               f"(height width), got {h:g} {w:g}")
        if out["pol"][0] >= 0:
            raise HierlocError(f"{where}: the first pol coefficient (f at the centre) must be "
                               f"negative, got {out['pol'][0]:g}")
        try:
            return cls(out["pol"], out["invpol"], *out["center"], *out["affine"],
                       int(h), int(w))
        except HierlocError as exc:
            raise HierlocError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None


def read_ocamcalib(path: str | Path) -> OCamModel:
    """Read an OCamCalib ``calib_results.txt``; :class:`HierlocError` naming the file for a
    missing, unreadable or incomplete one."""
    path = Path(path)
    if not path.is_file():
        raise HierlocError(f"{path}: calibration file not found")
    try:
        if path.stat().st_size > _MAX_CALIB_BYTES:
            raise HierlocError(f"{path}: {path.stat().st_size:,} bytes, too large for an "
                               "OCamCalib calib_results.txt")
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise HierlocError(f"{path}: cannot read the calibration file "
                           f"({exc.__class__.__name__})") from None
    return OCamModel.from_text(text, str(path))


# ---------------------------------------------------------------------------------------------
# dataset.json


def parse_elevation(value, where: str) -> tuple[float, float]:
    """An ``"elevation": [low_deg, high_deg]`` band: finite, ``-90 <= low < high <= 90``."""
    try:
        if isinstance(value, (str, bytes)) or len(value) != 2 or any(
                isinstance(v, bool) for v in value):
            raise TypeError
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise HierlocError(f"{where}: elevation must be [low_deg, high_deg], two numbers, got "
                           f"{value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and -90 <= lo < hi <= 90):
        raise HierlocError(f"{where}: elevation must have -90 <= low < high <= 90 degrees, got "
                           f"[{lo:g}, {hi:g}]")
    return lo, hi


def _check_relative(where: str, value: str) -> None:
    p = value.replace("\\", "/")
    norm = posixpath.normpath(p)
    if (not p or p.startswith("/") or (len(p) > 1 and p[1] == ":") or norm == ".."
            or norm.startswith("../")):
        raise HierlocError(f"{where}: calibration file {value!r} is not a path inside the "
                           "dataset folder (expected a relative path such as "
                           "calib_results.txt)")


def _keys(d, allowed, where, what):
    if not isinstance(d, dict):
        raise HierlocError(f"{where}: 'calibration' must be an object, got {type(d).__name__}")
    extra = sorted(set(d) - set(allowed))
    if extra:
        raise HierlocError(f"{where}: {what} calibration has the unknown key {extra[0]!r} "
                           f"(known: {', '.join(allowed)})")


def _number(d, key, default, where):
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise HierlocError(f"{where}: calibration {key} must be a number, got {v!r}")
    return float(v)


_OCAM_KEYS = ("file", "pol", "invpol", "center", "affine", "image_size", "azimuth_zero",
              "center_looks")
_EQUI_KEYS = ("forward_column",)


def _inline_model(d: dict, where: str) -> OCamModel:
    """The model from the calibration object's own fields (the file's sections by name)."""
    try:
        pol = tuple(float(v) for v in d["pol"])
        invpol = tuple(float(v) for v in d["invpol"])
        xc, yc = (float(v) for v in d["center"])
        c, dd, e = (float(v) for v in d.get("affine", (1.0, 0.0, 0.0)))
        h, w = (int(v) for v in d["image_size"])
    except KeyError as exc:
        raise HierlocError(f"{where}: ocamcalib calibration lacks {exc.args[0]!r} (give "
                           "'file' or pol, invpol, center [row, column], image_size "
                           "[height, width])") from None
    except (TypeError, ValueError):
        raise HierlocError(f"{where}: ocamcalib calibration needs number lists pol, invpol, "
                           "center [row, column], affine [c, d, e], image_size [height, "
                           "width]") from None
    if pol and pol[0] >= 0:
        raise HierlocError(f"{where}: the first pol coefficient must be negative, got "
                           f"{pol[0]:g}")
    try:
        return OCamModel(pol, invpol, xc, yc, c, dd, e, h, w)
    except HierlocError as exc:
        raise HierlocError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None


def camera_from_meta(meta: dict, root: str | Path, where: str = "dataset.json"):
    """The camera of a dataset whose ``projection`` is ``ocamcalib`` or ``equirectangular``
    (:class:`OCamCalibCamera`, :class:`EquirectCamera`); None for the other projections.

    Reads and checks the calibration (and its file, relative to the dataset folder ``root``)
    and the optional ``elevation`` band; each problem is one :class:`HierlocError` naming
    ``where`` (dataset.json) or the calibration file.
    """
    proj = meta.get("projection", "panoramic")
    if proj not in CAMERA_PROJECTIONS:
        return None
    band = parse_elevation(meta["elevation"], where) if "elevation" in meta else None
    if proj == "equirectangular":
        cal = meta.get("calibration", {})
        _keys(cal, _EQUI_KEYS, where, "equirectangular")
        fwd = _number(cal, "forward_column", 0.5, where)
        if not 0 <= fwd < 1:
            raise HierlocError(f"{where}: calibration forward_column must be in [0, 1) (a "
                               f"fraction of the image width), got {fwd:g}")
        return EquirectCamera(band, fwd)
    if "calibration" not in meta:
        raise HierlocError(f"{where}: projection ocamcalib needs a 'calibration' object, e.g. "
                           '{"file": "calib_results.txt"}')
    cal = meta["calibration"]
    _keys(cal, _OCAM_KEYS, where, "ocamcalib")
    if "file" in cal:
        f = cal["file"]
        if not isinstance(f, str):
            raise HierlocError(f"{where}: calibration file must be a path string, got {f!r}")
        _check_relative(where, f)
        model = read_ocamcalib(Path(root) / f)
    else:
        model = _inline_model(cal, where)
    a0 = _number(cal, "azimuth_zero", 0.0, where)
    looks = cal.get("center_looks", "down")
    if looks not in ("down", "up"):
        raise HierlocError(f"{where}: calibration center_looks must be 'down' (a camera under "
                           f"a mirror) or 'up' (a fisheye lens pointing up), got {looks!r}")
    cam = OCamCalibCamera(model, band, a0, looks == "up")
    try:
        _ocam_band(cam)            # the band against the model, before any image is read
    except HierlocError as exc:
        raise HierlocError(f"{where}: {exc}") from None
    return cam


# ---------------------------------------------------------------------------------------------
# the cameras


def _az_centres(n: int, k: int) -> np.ndarray:
    """Azimuths (radians) of ``n * k`` intermediate columns whose groups of ``k``, area
    averaged, are centred at the working columns' azimuths ``2*pi*j/n``."""
    return 2 * np.pi * ((np.arange(n * k) + 0.5) / k - 0.5) / n


def _el_centres(lo: float, hi: float, n: int) -> np.ndarray:
    """Elevations (degrees) of ``n`` rows evenly spaced from ``hi`` (row 0) down to ``lo``."""
    return hi - (np.arange(n) + 0.5) / n * (hi - lo)


def _fixed_maps(mapx: np.ndarray, mapy: np.ndarray):
    return cv2.convertMaps(mapx.astype(np.float32), mapy.astype(np.float32), cv2.CV_16SC2)


def _area(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape == (h, w):
        return np.ascontiguousarray(img, dtype=np.float32)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)


@dataclass(frozen=True)
class OCamCalibCamera:
    """An OCamCalib-calibrated camera on the robot (module doc): the model, the elevation
    band (None: the default), the image angle of the robot's forward direction and whether
    the image centre looks up (a fisheye lens pointing up) rather than down."""

    model: OCamModel
    elevation: tuple[float, float] | None = None
    azimuth_zero: float = 0.0
    center_up: bool = False

    @property
    def sign(self) -> float:
        """+1 when the model's z axis points up (the image centre looks down), else -1."""
        return -1.0 if self.center_up else 1.0

    def rim_elevation(self) -> float:
        """World elevation (degrees) of the rays at the rim radius (seen all around)."""
        return float(np.rad2deg(self.sign * self.model.ray_angle(self.model.rim_radius())))

    @property
    def band(self) -> tuple[float, float]:
        """The elevation band in degrees: the given one, else :data:`DEFAULT_ELEVATION`
        narrowed on the rim's side to :meth:`rim_elevation`; checked against the model (the
        rays' radii grow towards the rim and pol and invpol agree within
        ``ROUND_TRIP_TOLERANCE_DEG`` over the band)."""
        return _ocam_band(self)

    def check_image(self, shape, where: str, what: str = "the image") -> None:
        """Refuse an image of another size than the calibration's, or a band whose panorama
        samples outside the image by more than a pixel."""
        h, w = int(shape[0]), int(shape[1])
        m = self.model
        if (h, w) != (m.height, m.width):
            raise HierlocError(f"{where}: {what} is {w}x{h} (WxH), the OCamCalib calibration "
                               f"is for {m.width}x{m.height} images")
        try:
            _ocam_inside(self)
        except HierlocError as exc:
            raise HierlocError(f"{where}: {exc}") from None

    def unwarp(self, raw: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """The working panorama of ``size = (H, W)`` from a grey float32 image."""
        (m1, m2), _ = _ocam_maps(self, tuple(size))
        pano = cv2.remap(np.ascontiguousarray(raw, dtype=np.float32), m1, m2, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return _area(pano, size)


@lru_cache(maxsize=32)
def _ocam_band(cam: OCamCalibCamera) -> tuple[float, float]:
    m = cam.model
    if cam.elevation is not None:
        lo, hi = cam.elevation
    else:
        lo, hi = DEFAULT_ELEVATION
        rim = cam.rim_elevation()
        if cam.center_up:
            lo = max(lo, rim)
        else:
            hi = min(hi, rim)
        if not lo < hi:
            raise HierlocError(
                f"the OCamCalib calibration sees no elevations of the default band "
                f"{DEFAULT_ELEVATION[0]:g}..{DEFAULT_ELEVATION[1]:g} all around (its rim is "
                f"at {rim:.1f} degrees); give \"elevation\": [low, high] in dataset.json")
    el = np.linspace(lo, hi, 181)
    t = np.deg2rad(cam.sign * el)
    rho = m.radius(t)
    back = np.rad2deg(m.ray_angle(np.maximum(rho, 1e-9)))
    err = np.abs(back - np.rad2deg(t))
    grows = np.all(np.diff(rho) > 0) if not cam.center_up else np.all(np.diff(rho) < 0)
    if not (np.all(rho > 0) and grows and err.max() <= ROUND_TRIP_TOLERANCE_DEG):
        bad = int(np.argmax(err)) if err.max() > ROUND_TRIP_TOLERANCE_DEG else (
            int(np.argmin(rho)) if not np.all(rho > 0) else 0)
        raise HierlocError(
            f"the elevation band {lo:g}..{hi:g} degrees leaves the field of view the OCamCalib "
            f"calibration was fitted on (at {el[bad]:.1f} degrees invpol gives radius "
            f"{rho[bad]:.1f} px, where pol gives {back[bad]:.1f} degrees); narrow "
            "\"elevation\" in dataset.json")
    return float(lo), float(hi)


def _ocam_float_maps(cam: OCamCalibCamera, size: tuple[int, int], k: tuple[int, int] = (1, 1)):
    """Float remap maps (x = column, y = row) of the intermediate panorama: ``size`` (H, W)
    times ``k`` (row and column factors), its column groups centred on the working columns."""
    lo, hi = cam.band
    (h, w), (kh, kw) = size, k
    m = cam.model
    el = np.deg2rad(_el_centres(lo, hi, h * kh))
    psi = cam.azimuth_zero + np.pi / 2 + cam.sign * _az_centres(w, kw)
    ce = np.cos(el)[:, None]
    xyz = np.stack([ce * np.cos(psi)[None, :], ce * np.sin(psi)[None, :],
                    np.broadcast_to(cam.sign * np.sin(el)[:, None], (h * kh, w * kw))], axis=-1)
    rows, cols = m.world2cam(xyz)
    return cols, rows


@lru_cache(maxsize=32)
def _ocam_inside(cam: OCamCalibCamera) -> None:
    """Refuse a band whose edges (every 0.5 degree of azimuth) map outside the image by more
    than one pixel: those panorama rows would be black, silently."""
    lo, hi = cam.band
    m = cam.model
    el = np.deg2rad(np.linspace(lo, hi, 9))[:, None]
    psi = np.linspace(0, 2 * np.pi, 720, endpoint=False)[None, :]
    xyz = np.stack(np.broadcast_arrays(np.cos(el) * np.cos(psi), np.cos(el) * np.sin(psi),
                                       cam.sign * np.sin(el)), axis=-1)
    rows, cols = m.world2cam(xyz)
    tol = 1.0
    if (rows.min() < -0.5 - tol or cols.min() < -0.5 - tol or rows.max() > m.height - 0.5 + tol
            or cols.max() > m.width - 0.5 + tol):
        raise HierlocError(
            f"the elevation band {lo:g}..{hi:g} degrees reaches outside the "
            f"{m.width}x{m.height} image in some directions (seen all around: up to "
            f"{cam.rim_elevation():.1f} degrees on the rim's side); narrow \"elevation\" in "
            "dataset.json")


def _factor(native: float, n: int) -> int:
    """Integer supersampling of ``n`` working pixels covering ``native`` source pixels."""
    return int(np.clip(np.ceil(native / n - 1e-6), 1, _MAX_SUPERSAMPLE))


@lru_cache(maxsize=8)
def _ocam_maps(cam: OCamCalibCamera, size: tuple[int, int]):
    """Fixed-point ``cv2.remap`` maps for one camera and working size, built once (cached),
    and the intermediate size: about the image's own resolution at the band's outer edge."""
    lo, hi = cam.band
    h, w = size
    m = cam.model
    _ocam_inside(cam)
    r = m.radius(np.deg2rad(cam.sign * np.array([lo, hi])))
    kh = _factor(abs(r[1] - r[0]), h)
    kw = _factor(2 * np.pi * np.max(np.abs(r)), w)
    mapx, mapy = _ocam_float_maps(cam, size, (kh, kw))
    return _fixed_maps(mapx, mapy), (h * kh, w * kw)


@dataclass(frozen=True)
class EquirectCamera:
    """A 360-degree camera's equirectangular images (module doc): the elevation band kept
    (None: :data:`DEFAULT_ELEVATION`) and the column of the robot's forward direction as a
    fraction of the width (0.5: the image centre)."""

    elevation: tuple[float, float] | None = None
    forward_column: float = 0.5

    @property
    def band(self) -> tuple[float, float]:
        return self.elevation if self.elevation is not None else DEFAULT_ELEVATION

    def source_band(self, shape, where: str = "dataset.json",
                    what: str = "the image") -> tuple[float, float]:
        """The elevations (degrees) an image of ``shape`` spans: [-90, 90] for 2:1 (within
        :data:`EQUIRECT_TOLERANCE`), the given band for a strip that spans it at the
        equirectangular resolution; anything else is refused."""
        h, w = int(shape[0]), int(shape[1])
        if abs(w - 2 * h) <= max(1.0, EQUIRECT_TOLERANCE * w):
            return (-90.0, 90.0)
        span = 360.0 * h / w
        if self.elevation is None:
            raise HierlocError(
                f"{where}: {what} is {w}x{h} (WxH), not 2:1: an equirectangular image spans "
                f"360 x 180 degrees (a strip cropped to an elevation band needs that band as "
                f"\"elevation\" in dataset.json)")
        lo, hi = self.elevation
        if abs(span - (hi - lo)) > max(EQUIRECT_TOLERANCE * (hi - lo), 360.0 / w):
            raise HierlocError(
                f"{where}: {what} is {w}x{h} (WxH): at 360 degrees across it spans "
                f"{span:.1f} degrees of elevation, neither the 180 of a 2:1 equirectangular "
                f"image nor the {hi - lo:g} of the elevation band [{lo:g}, {hi:g}]")
        return (lo, hi)

    def check_image(self, shape, where: str, what: str = "the image") -> None:
        """Refuse an image that is neither 2:1 nor a strip of the band (:meth:`source_band`)."""
        self.source_band(shape, where, what)

    def unwarp(self, raw: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """The working panorama of ``size = (H, W)`` from a grey float32 image."""
        raw = np.ascontiguousarray(raw, dtype=np.float32)
        (m1, m2), _ = _equirect_maps(self, raw.shape[:2], tuple(size))
        # one wrapped column on the right: columns W - 0.5 .. W interpolate towards column 0
        src = np.concatenate([raw, raw[:, :1]], axis=1)
        pano = cv2.remap(src, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return _area(pano, size)


@lru_cache(maxsize=8)
def _equirect_maps(cam: EquirectCamera, shape: tuple[int, int], size: tuple[int, int]):
    """Fixed-point remap maps for one camera, raw image shape and working size (cached).

    Working column ``j`` (azimuth ``a = 2*pi*j/W`` counterclockwise) samples the source at
    ``x = (forward_column - a / (2*pi)) * W_src - 0.5`` (wrapped), row ``i`` at elevation
    ``el`` samples ``y = (top - el) / (top - bottom) * H_src - 0.5``, ``top``/``bottom`` the
    source's band (:meth:`EquirectCamera.source_band`)."""
    hs, ws = shape
    top_lo, top_hi = cam.source_band(shape)
    lo, hi = cam.band
    if not (top_lo - 1e-9 <= lo and hi <= top_hi + 1e-9):
        raise HierlocError(f"elevation band [{lo:g}, {hi:g}] is not inside the "
                           f"[{top_lo:g}, {top_hi:g}] the images span")
    h, w = size
    kh = _factor((hi - lo) / (top_hi - top_lo) * hs, h)
    kw = _factor(ws, w)
    el = _el_centres(lo, hi, h * kh)
    az = _az_centres(w, kw)
    x = np.mod((cam.forward_column - az / (2 * np.pi)) * ws - 0.5, ws)
    y = (top_hi - el) / (top_hi - top_lo) * hs - 0.5
    mapx = np.broadcast_to(x[None, :], (h * kh, w * kw))
    mapy = np.broadcast_to(y[:, None], (h * kh, w * kw))
    return _fixed_maps(np.ascontiguousarray(mapx), np.ascontiguousarray(mapy)), (h * kh, w * kw)
