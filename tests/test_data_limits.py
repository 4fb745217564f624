"""Bounded memory on any input: image sizes are read from the headers before decoding."""

from __future__ import annotations

import csv
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.data.images import image_header_size, max_pixels, read_image


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def bomb_png(path, w: int, h: int) -> None:
    """A valid 8-bit grey PNG of w x h black pixels, compressed row block by row block."""
    comp = zlib.compressobj(9)
    row = b"\x00" * (w + 1)                 # filter byte + pixels
    block = row * 256
    parts = []
    for start in range(0, h, 256):
        parts.append(comp.compress(block if start + 256 <= h else row * (h - start)))
    parts.append(comp.flush())
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
                     + _chunk(b"IDAT", b"".join(parts)) + _chunk(b"IEND", b""))


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_header_size_matches_the_decoded_image(tmp_path, ext):
    img = (np.arange(37 * 53) % 251).astype(np.uint8).reshape(37, 53)
    p = tmp_path / f"a{ext}"
    cv2.imwrite(str(p), img)
    dec = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert image_header_size(p) == (dec.shape[1], dec.shape[0]) == (53, 37)


def test_progressive_jpeg_with_exif_header_size(tmp_path):
    img = np.zeros((20, 70, 3), np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    raw = bytes(buf)
    # an APP1 segment before the frame header, as cameras write one
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 100) + b"Exif\x00\x00" + b"\x00" * 94
    p = tmp_path / "p.jpg"
    p.write_bytes(raw[:2] + app1 + raw[2:])
    assert image_header_size(p) == (70, 20)


def test_not_an_image_header_is_none(tmp_path):
    p = tmp_path / "x.png"
    p.write_bytes(b"hello world, not an image at all")
    assert image_header_size(p) is None


def test_a_large_header_is_refused_before_decoding(tmp_path, monkeypatch):
    p = tmp_path / "big.png"
    bomb_png(p, 300, 200)
    monkeypatch.setenv("HIERLOC_MAX_PIXELS", "50000")
    with pytest.raises(HierlocError, match=r"300x200 .*HIERLOC_MAX_PIXELS"):
        read_image(p)
    monkeypatch.setenv("HIERLOC_MAX_PIXELS", "60000")
    assert read_image(p).shape == (200, 300)
    monkeypatch.setenv("HIERLOC_MAX_PIXELS", "lots")
    with pytest.raises(HierlocError, match="HIERLOC_MAX_PIXELS"):
        max_pixels()


def test_decompression_bomb_refused_by_check_with_little_memory(tmp_path):
    """A 1 MB PNG that decodes to 30,000 x 30,000 pixels: `hierloc check` refuses it with
    one line and exit status 2, in a child process whose peak memory stays far below the
    900 MB the pixels would take."""
    ds = tmp_path / "ds"
    (ds / "images").mkdir(parents=True)
    bomb_png(ds / "images" / "0.png", 30000, 30000)
    assert (ds / "images" / "0.png").stat().st_size < 2_000_000
    with open(ds / "frames.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([["image"], ["images/0.png"]])
    # VmHWM, the peak resident memory of this process image (ru_maxrss would also count
    # the pages the child shared with pytest before exec)
    code = ("import sys\n"
            "from hierloc.cli import main\n"
            "rc = main(['check', sys.argv[1]])\n"
            "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
            "print(int(hwm[0].split()[1]))\n"
            "sys.exit(rc)\n")
    r = subprocess.run([sys.executable, "-c", code, str(ds)], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hierloc: error:")
    assert "30000x30000" in lines[0] and "HIERLOC_MAX_PIXELS" in lines[0]
    peak_kib = int(r.stdout.split()[-1])          # kB
    assert peak_kib < 200 * 1024
