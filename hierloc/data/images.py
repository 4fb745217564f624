"""Panorama preprocessing: image files to grey float32 panoramas of a working size,
and the unwrapping of catadioptric (mirror) images into cylindrical panoramas.

Implements the image side of the dataset contract (``docs/DATASET.md``) that
Štivec et al. (Sec. 3, omnidirectional images from a catadioptric camera) and Jogan et al.
(Sec. 2.1, the panoramic sensor) start from.  Unwrapping uses ``cv2.remap`` with a
polar map built once per calibration and raw image size (bilinear), then an
area-averaging resize to the working size.

Mapping from panorama to mirror image (documented in README, "Dataset format"):
row ``r`` (row 0 looks up) samples radius
``rho = radius_outer - (r + 0.5) / H * (radius_outer - radius_inner)``; column ``j``
(azimuth ``a = 2*pi*j/W`` counterclockwise from the robot's forward direction)
samples the image angle ``phi = azimuth_zero + a`` (``- a`` when ``clockwise``),
at pixel ``u = cx + rho*cos(phi)``, ``v = cy - rho*sin(phi)`` (``v`` points down).
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from hierloc._util import HierlocError

__all__ = [
    "DEFAULT_SIZE",
    "Calibration",
    "MAX_PIXELS",
    "image_header_size",
    "max_pixels",
    "read_image",
    "to_grey_float",
    "resize_panorama",
    "unwrap",
    "polar_maps",
]

DEFAULT_SIZE: tuple[int, int] = (48, 192)
MIN_SIDE = 4          # the smallest image side read (as the smallest --size)
MAX_PIXELS = 100_000_000
"""Largest image (width x height) read by default: a 12K equirectangular panorama
(12288 x 6144, 75 megapixels) fits; decoding one costs at most ~1.2 GB (16-bit colour plus
the grey float copy).  Raise it with the environment variable ``HIERLOC_MAX_PIXELS``."""


@dataclass(frozen=True)
class Calibration:
    """Catadioptric calibration (pixels and radians), as in DATASET.md."""

    cx: float
    cy: float
    radius_inner: float
    radius_outer: float
    azimuth_zero: float = 0.0
    clockwise: bool = False

    @classmethod
    def from_dict(cls, d: dict, where: str = "dataset.json") -> Calibration:
        if not isinstance(d, dict):
            raise HierlocError(f"{where}: 'calibration' must be an object, got {type(d).__name__}")
        try:
            center = d["center"]
            cx, cy = (float(v) for v in center)
            r0 = float(d["radius_inner"])
            r1 = float(d["radius_outer"])
        except KeyError as exc:
            raise HierlocError(f"{where}: calibration lacks the key {exc.args[0]!r}") from None
        except (TypeError, ValueError):
            raise HierlocError(
                f"{where}: calibration needs center [cx, cy] and numeric radius_inner, "
                "radius_outer"
            ) from None
        try:
            a0 = float(d.get("azimuth_zero", 0.0))
        except (TypeError, ValueError):
            raise HierlocError(f"{where}: calibration azimuth_zero must be a number") from None
        clockwise = d.get("clockwise", False)
        if not isinstance(clockwise, bool):
            raise HierlocError(f"{where}: calibration clockwise must be true or false")
        if not (np.isfinite([cx, cy, r0, r1, a0]).all() and 0 <= r0 < r1):
            raise HierlocError(
                f"{where}: calibration needs finite values and 0 <= radius_inner < radius_outer, "
                f"got radius_inner={r0}, radius_outer={r1}"
            )
        return cls(cx, cy, r0, r1, a0, clockwise)

    def check_inside(self, shape: tuple[int, int], where: str = "dataset.json",
                     what: str = "the image") -> None:
        """Refuse a calibration whose mirror ring (the outer circle) reaches outside an
        image of ``shape = (H, W)`` by more than one pixel: the unwrapped rows near the outer
        radius would sample outside the image (black bands, silently)."""
        h, w = int(shape[0]), int(shape[1])
        r, tol = self.radius_outer, 1.0
        if (self.cx - r < -0.5 - tol or self.cy - r < -0.5 - tol
                or self.cx + r > w - 0.5 + tol or self.cy + r > h - 0.5 + tol):
            raise HierlocError(
                f"{where}: calibration center ({self.cx:g}, {self.cy:g}) with radius_outer "
                f"{r:g} reaches outside the {w}x{h} (WxH) {what}; the mirror ring must lie "
                "inside the image"
            )

    def to_dict(self) -> dict:
        return {
            "center": [self.cx, self.cy],
            "radius_inner": self.radius_inner,
            "radius_outer": self.radius_outer,
            "azimuth_zero": self.azimuth_zero,
            "clockwise": self.clockwise,
        }


_DECODE_LOCK = threading.Lock()
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8"


@contextlib.contextmanager
def _decoder_messages():
    """Collect what the C decoders (libpng, libjpeg, OpenCV's logger) print on file
    descriptor 2 while the block runs; yields a list that receives the text afterwards.

    libpng and libjpeg report damage they recover from (a CRC error in an ancillary chunk,
    "Corrupt JPEG data: premature end of data segment") only by printing it, and the image
    they return is then partly grey.  Capturing the descriptor both keeps those lines off
    the user's terminal (one line per error, DATASET.md "Errors") and lets the reader refuse
    such a file.  Falls back to no capture where descriptor 2 cannot be duplicated.
    """
    out: list[str] = []
    with _DECODE_LOCK:
        try:
            saved = os.dup(2)
        except OSError:
            yield out
            return
        with tempfile.TemporaryFile() as sink:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            os.dup2(sink.fileno(), 2)
            try:
                yield out
            finally:
                os.dup2(saved, 2)
                os.close(saved)
            sink.seek(0)
            out.append(sink.read().decode("utf-8", "replace"))


def _structure_problem(data: bytes) -> str | None:
    """What is wrong with the container, for damage the decoders accept silently."""
    if data.startswith(_JPEG_MAGIC) and not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        return "truncated JPEG (no end-of-image marker)"
    if data.startswith(_PNG_MAGIC) and b"IEND" not in data[-16:]:
        return "truncated PNG (no IEND chunk)"
    return None


def max_pixels() -> int:
    """The pixel-count limit in force: ``HIERLOC_MAX_PIXELS`` if set, else ``MAX_PIXELS``."""
    text = os.environ.get("HIERLOC_MAX_PIXELS", "").strip()
    if not text:
        return MAX_PIXELS
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = 0
    if value < 1:
        raise HierlocError(f"HIERLOC_MAX_PIXELS must be a positive whole number of pixels, "
                           f"got {text!r}")
    return value


# JPEG start-of-frame markers (baseline, extended, progressive, lossless, arithmetic); C4,
# C8 and CC are other segments (Huffman tables, reserved, arithmetic conditioning)
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def image_header_size(path: str | Path, chunk: int = 65536) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk or a JPEG's start-of-frame segment, read
    without decoding the pixels (at most a few segment headers are read); None when the
    header cannot be parsed (the decoder then decides)."""
    with open(path, "rb") as fh:
        head = fh.read(32)
        if head.startswith(_PNG_MAGIC):
            if len(head) >= 24 and head[12:16] == b"IHDR":
                return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
            return None
        if not head.startswith(_JPEG_MAGIC):
            return None
        pos = 2
        for _ in range(1000):                  # segments before the frame header
            fh.seek(pos)
            seg = fh.read(9)
            if len(seg) < 4 or seg[0] != 0xFF:
                return None
            marker = seg[1]
            if marker == 0xFF:                 # fill byte
                pos += 1
                continue
            if marker in (0x01,) or 0xD0 <= marker <= 0xD7:
                pos += 2
                continue
            length = int.from_bytes(seg[2:4], "big")
            if marker in _JPEG_SOF:
                if len(seg) < 9:
                    return None
                return int.from_bytes(seg[7:9], "big"), int.from_bytes(seg[5:7], "big")
            if marker == 0xDA or length < 2:   # scan data before any frame header
                return None
            pos += 2 + length
    return None


def read_image(path: str | Path, where: str = "") -> np.ndarray:
    """Read an image file (PNG/JPEG, 8/16 bit, grey or colour) as grey float32 in [0, 1].

    Refused with :class:`HierlocError` naming the file: a missing or empty file, one that
    is not PNG/JPEG, a truncated one, one whose decoder reports damage (the message quotes
    the decoder), and one whose header declares more than :func:`max_pixels` pixels
    (checked before anything is decoded, so memory stays bounded on any input).
    """
    path = Path(path)
    prefix = f"{where}: " if where else ""
    if not path.is_file():
        raise HierlocError(f"{prefix}image file not found: {path}")
    try:
        wh = image_header_size(path)
    except OSError as exc:
        raise HierlocError(f"{prefix}cannot read image file {path} ({exc.strerror})") from None
    limit = max_pixels()
    if wh is not None and wh[0] * wh[1] > limit:
        raise HierlocError(
            f"{prefix}image is {wh[0]}x{wh[1]} (WxH, {wh[0] * wh[1]:,} pixels), more than the "
            f"limit of {limit:,}; set HIERLOC_MAX_PIXELS to read larger images: {path}")
    if path.stat().st_size > 4 * limit + (1 << 20):
        raise HierlocError(
            f"{prefix}image file is {path.stat().st_size:,} bytes, more than any image within "
            f"the limit of {limit:,} pixels needs; set HIERLOC_MAX_PIXELS to read it: {path}")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise HierlocError(f"{prefix}cannot read image file {path} ({exc.strerror})") from None
    if not raw:
        raise HierlocError(f"{prefix}empty image file (0 bytes): {path}")
    problem = _structure_problem(raw)
    if problem is not None:
        raise HierlocError(f"{prefix}cannot read image ({problem}): {path}")
    refused = None
    with _decoder_messages() as said:
        try:
            img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            # OpenCV refuses, by an assertion, a header declaring more pixels than it decodes
            # (CV_IO_MAX_IMAGE_PIXELS): a decompression bomb or a damaged IHDR
            img, refused = None, " ".join(str(exc).split(")", 2)[-1].split())
    complaint = " ".join(" ".join(said).split())
    if refused is not None:
        raise HierlocError(f"{prefix}cannot read image (OpenCV refuses it: {refused[:120]}): "
                           f"{path}")
    if img is None:
        why = f"; decoder: {complaint[:120]}" if complaint else ""
        raise HierlocError(f"{prefix}cannot read image (corrupt or not PNG/JPEG{why}): {path}")
    if complaint:
        raise HierlocError(f"{prefix}cannot read image (corrupt: {complaint[:120]}): {path}")
    if img.size == 0:
        raise HierlocError(f"{prefix}cannot read image (no pixels): {path}")
    if img.shape[0] < MIN_SIDE or img.shape[1] < MIN_SIDE:
        raise HierlocError(f"{prefix}image is {img.shape[1]}x{img.shape[0]} (WxH), too small "
                           f"(at least {MIN_SIDE}x{MIN_SIDE}): {path}")
    return to_grey_float(img)


def to_grey_float(img: np.ndarray) -> np.ndarray:
    """Convert an 8/16-bit or float image, grey or BGR(A), to grey float32 in [0, 1]."""
    img = np.asarray(img)
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        scale = 1.0
    else:
        raise HierlocError(f"unsupported image dtype {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            raise HierlocError(f"unsupported number of image channels: {img.shape[2]}")
    elif img.ndim != 2:
        raise HierlocError(f"expected a 2-D or 3-D image array, got shape {img.shape}")
    return (img.astype(np.float32) / np.float32(scale)).astype(np.float32)


def resize_panorama(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize a panorama to ``size = (H, W)`` by area averaging (identity if equal)."""
    h, w = size
    if img.shape == (h, w):
        return np.ascontiguousarray(img, dtype=np.float32)
    interp = cv2.INTER_AREA if (img.shape[0] >= h and img.shape[1] >= w) else cv2.INTER_LINEAR
    return cv2.resize(img, (w, h), interpolation=interp).astype(np.float32)


def _intermediate_size(cal: Calibration, size: tuple[int, int]) -> tuple[int, int]:
    """Unwrap at about the mirror's native resolution (at least the working size), then
    area-average down: bilinear sampling alone would alias a large mirror image."""
    h, w = size
    hi = int(np.clip(np.ceil(cal.radius_outer - cal.radius_inner), h, 8 * h))
    wi = int(np.clip(np.ceil(2 * np.pi * cal.radius_outer), w, 8 * w))
    # integer multiples keep the area resize exact in azimuth
    return (h * max(1, hi // h), w * max(1, wi // w))


@lru_cache(maxsize=16)
def polar_maps(cal: Calibration, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The ``cv2.remap`` maps (fixed-point, from ``cv2.convertMaps``) for one calibration.

    Built once per calibration and panorama size and cached.
    """
    h, w = size
    rows = (np.arange(h) + 0.5) / h
    rho = cal.radius_outer - rows * (cal.radius_outer - cal.radius_inner)
    az = 2.0 * np.pi * np.arange(w) / w
    phi = cal.azimuth_zero + (-az if cal.clockwise else az)
    mapx = (cal.cx + rho[:, None] * np.cos(phi)[None, :]).astype(np.float32)
    mapy = (cal.cy - rho[:, None] * np.sin(phi)[None, :]).astype(np.float32)
    return cv2.convertMaps(mapx, mapy, cv2.CV_16SC2)


def unwrap(raw: np.ndarray, cal: Calibration, size: tuple[int, int] = DEFAULT_SIZE) -> np.ndarray:
    """Unwrap a grey float32 mirror image into a panorama of ``size`` (see module doc)."""
    inter = _intermediate_size(cal, size)
    m1, m2 = polar_maps(cal, inter)
    pano = cv2.remap(
        np.ascontiguousarray(raw, dtype=np.float32), m1, m2, cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    )
    return resize_panorama(pano, size)
