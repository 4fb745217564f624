"""Hostile input at every command of the command line (issue 9, item 1).

Every case runs ``hierloc.cli.main`` in-process on a fresh copy of a small simulated dataset
(and of its model) made hostile in one way, and checks what DATASET.md "Errors" and the CLI
contract promise: exit status 2, exactly one line on stderr (file descriptor 2 included, so a
C library printing its own complaint would fail the case) that names the problem -- the file
and the row, or the option --, no traceback, nothing on stdout claiming a result, and nothing
written: the case's folder (inputs, the would-be outputs, a previous model) is byte for byte
and time stamp for time stamp what it was before.  A few cases run as a real subprocess.

Decisions recorded here: a frames.csv that names one image file in two rows is refused at the
second row (one file is one capture); a ``catadioptric`` calibration whose outer circle
reaches more than one pixel outside the raw image is refused (the unwrapped rows would sample
outside the image); a JPEG without its end-of-image marker is refused as truncated.

Round 2 decisions: CRLF line endings and a UTF-8 byte-order mark are ACCEPTED in frames.csv and
dataset.json (spreadsheet exports write them; they change no value), as are colour, 16-bit and
grey+alpha images and non-ASCII file names; an image path that is absolute or climbs out of the
dataset folder (``../``) is refused; so are an unbalanced quote (it would swallow the rest of
the file as one field), a number with ``_`` (Python reads ``1_0`` as 10), a pose beyond 1e9 (it
overflows the distances), a ``kidnapped`` flag other than 0/1/true/false/yes/no, an image under
4x4 pixels or over the pixel limit (read from its header, before decoding), and an output
path that would destroy an input (equal to it, a folder holding it, a dataset folder, a
folder holding models, the current folder) or that two outputs of one command share.  A
header with an empty column name is accepted (an unknown column, kept and ignored).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from hierloc.cli import main

# --------------------------------------------------------------------------- edit helpers


def _lines(ds: Path) -> list[str]:
    return (ds / "frames.csv").read_text().splitlines()


def _write_lines(ds: Path, lines: list[str]) -> None:
    (ds / "frames.csv").write_text("\n".join(lines) + ("\n" if lines else ""))


def _set_field(ds: Path, row: int, column: str, value: str) -> None:
    lines = _lines(ds)
    col = lines[0].split(",").index(column)
    f = lines[row + 1].split(",")
    f[col] = value
    lines[row + 1] = ",".join(f)
    _write_lines(ds, lines)


def _image(ds: Path, row: int) -> Path:
    return ds / _lines(ds)[row + 1].split(",")[0]


def _drop_column(ds: Path, column: str) -> None:
    rows = [ln.split(",") for ln in _lines(ds)]
    j = rows[0].index(column)
    _write_lines(ds, [",".join(r[:j] + r[j + 1:]) for r in rows])


def _meta(ds: Path, **changes) -> None:
    meta = json.loads((ds / "dataset.json").read_text())
    meta.update(changes)
    (ds / "dataset.json").write_text(json.dumps(meta))


def _flip_png_byte(ds: Path, row: int) -> None:
    p = _image(ds, row)
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x10          # inside the IDAT data: zlib's check or the chunk CRC fails
    p.write_bytes(bytes(b))


def _model_entries(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _write_entries(path: Path, entries: dict[str, np.ndarray]) -> None:
    """A zip of .npy entries as the saver writes them (valid zip CRCs)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, v in entries.items():
            with zf.open(name + ".npy", "w") as fh:
                np.lib.format.write_array(fh, np.asarray(v), allow_pickle=False)


def _edit_doc(path: Path, edit: Callable[[dict], None], arrays=None) -> None:
    entries = _model_entries(path)
    doc = json.loads(bytes(entries["__model__.json"]).decode())
    for k, v in (arrays or {}).items():
        import hashlib

        v = np.ascontiguousarray(v)
        entries[k] = v
        doc["arrays"][k].update(sha256=hashlib.sha256(v.tobytes()).hexdigest(),
                                shape=list(v.shape))
    edit(doc)
    entries["__model__.json"] = np.frombuffer(json.dumps(doc).encode(), np.uint8)
    _write_entries(path, entries)


def _flip_model_payload(path: Path) -> None:
    """Flip one byte inside the stored data of one array (the zip's CRC and then the array's
    SHA-256 would both disagree)."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("global_mean.npy")
    data = bytearray(path.read_bytes())
    name_len = int.from_bytes(data[info.header_offset + 26:info.header_offset + 28], "little")
    extra_len = int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    data[start + info.file_size - 9] ^= 0x01
    path.write_bytes(bytes(data))


def _rewrite_array_same_crc(path: Path) -> None:
    """An array changed after the checksums were taken (a valid zip, a stale SHA-256)."""
    entries = _model_entries(path)
    entries["headings"] = entries["headings"] + 1e-9
    _write_entries(path, entries)


def _write_video(path: Path, n: int = 3, size=(40, 60)) -> None:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (size[1], size[0]))
    for i in range(n):
        vw.write(np.full((size[0], size[1], 3), 20 * i, np.uint8))
    vw.release()


def _png_header_only(w: int, h: int) -> bytes:
    """A well-formed PNG whose header declares w x h pixels (its data is far too short)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 100)) + chunk(b"IEND", b""))


def _mini_dataset(tmp: Path) -> None:
    """A folder that is a dataset (it has a frames.csv) but no input of the command."""
    (tmp / "ds").mkdir()
    (tmp / "ds" / "frames.csv").write_text("image\nimages/a.png\n")


# --------------------------------------------------------------------------- the cases

TEST_ROW = 135      # a row of the test split (rows 120..149 of the fixture run)
TRAIN_ROW = 40


@dataclass(frozen=True)
class Case:
    """``argv`` may hold ``{ds}`` (a fresh copy of the dataset), ``{model}`` (a fresh copy of
    its model), ``{out}`` (an output that must not appear) and ``{tmp}`` (the case folder);
    ``setup(tmp)`` makes the inputs hostile; every pattern of ``expect`` must be found in the
    one stderr line."""

    id: str
    argv: str
    expect: tuple[str, ...]
    setup: Callable[[Path], None] | None = None


def ds_edit(fn):
    return lambda tmp: fn(tmp / "ds")


CSV = r"frames\.csv"
C = Case
CASES = [
    # ---------------------------------------------------------------- dataset folders, rows
    C("no_dataset_folder", "check {tmp}/nowhere", (r"nowhere: not a dataset folder",)),
    C("no_frames_csv", "check {ds}", (CSV, "not found"),
      ds_edit(lambda d: (d / "frames.csv").unlink())),
    C("empty_frames_csv", "compass {ds} -o {out}.csv", (CSV, "empty file"),
      ds_edit(lambda d: _write_lines(d, []))),
    C("header_only", "build {ds} -o {out}.hmap", (CSV, "no frames"),
      ds_edit(lambda d: _write_lines(d, _lines(d)[:1]))),
    C("no_image_column", "localize {model} {ds} -o {out}.csv", (CSV, "no 'image' column"),
      ds_edit(lambda d: _write_lines(d, [_lines(d)[0].replace("image", "picture")]
                                     + _lines(d)[1:]))),
    C("extra_field", "check {ds}", (CSV, r"row 3 \(line 5\) has 13 fields, the header has 12"),
      ds_edit(lambda d: _write_lines(d, [ln + (",x" if i == 4 else "")
                                         for i, ln in enumerate(_lines(d))]))),
    C("missing_field", "compass {ds} -o {out}.csv", (CSV, r"row 7 \(line 9\) has 11 fields"),
      ds_edit(lambda d: _write_lines(d, [ln.rsplit(",", 1)[0] if i == 8 else ln
                                         for i, ln in enumerate(_lines(d))]))),
    C("non_numeric_pose", "build {ds} -o {out}.hmap",
      (CSV, r"row 2 \(line 4\): column 'x' is not a number: 'abc'"),
      ds_edit(lambda d: _set_field(d, 2, "x", "abc"))),
    C("nan_pose", "localize {model} {ds} -o {out}.csv", (CSV, r"row 4 .*'theta' is 'nan'"),
      ds_edit(lambda d: _set_field(d, 4, "theta", "nan"))),
    C("inf_odometry", "check-loops {model} {ds} -o {out}", (CSV, r"row 9 .*'odom_x' is 'inf'"),
      ds_edit(lambda d: _set_field(d, 9, "odom_x", "inf"))),
    C("neg_inf_time", "evaluate kidnapped {model} {ds} -o {out}", (CSV, r"row 0 .*'t' is '-inf'"),
      ds_edit(lambda d: _set_field(d, 0, "t", "-inf"))),
    C("empty_pose_field", "check {ds}", (CSV, r"row 5 .*column 'y' is not a number: ''"),
      ds_edit(lambda d: _set_field(d, 5, "y", ""))),
    C("partial_pose_columns", "check {ds}", (CSV, r"lacks \['y'\]"),
      ds_edit(lambda d: _drop_column(d, "y"))),
    C("duplicate_image_row", "check {ds}", (CSV, r"row 7 \(line 9\): image .*000003\.png is "
                                                 r"already row 3"),
      ds_edit(lambda d: _set_field(d, 7, "image", "images/000003.png"))),
    C("duplicate_image_dot_path", "evaluate occlusion {model} {ds} -o {out}",
      (CSV, r"row 131 .*already row 130"),
      ds_edit(lambda d: _set_field(d, 131, "image", "./images/000130.png"))),
    C("empty_image_field", "check {ds}", (CSV, r"row 6 .*empty 'image' field"),
      ds_edit(lambda d: _set_field(d, 6, "image", ""))),
    C("bad_split_value", "build {ds} -o {out}.hmap",
      (CSV, r"row 11 .*split must be train or test, got 'validation'"),
      ds_edit(lambda d: _set_field(d, 11, "split", "validation"))),
    C("duplicate_column", "check {ds}", (CSV, "duplicate column names"),
      ds_edit(lambda d: _write_lines(d, [_lines(d)[0].replace("region", "x")] + _lines(d)[1:]))),
    C("not_utf8_csv", "check {ds}", (CSV, "cannot read"),
      ds_edit(lambda d: (d / "frames.csv").write_bytes(b"image\n\xff\xfe\x00bad.png\n"))),
    C("nul_in_csv", "check {ds}", (CSV, r"row 0 .*column 'x' is not a number"),
      ds_edit(lambda d: (d / "frames.csv").write_bytes(b"image,x\nimages/000000.png,1\x00\n"))),
    C("too_few_frames", "build {ds} -o {out}.hmap", ("5 frames are too few",),
      ds_edit(lambda d: _write_lines(d, _lines(d)[:6]))),
    # ---------------------------------------------------------------- image files
    C("image_missing", "localize {model} {ds} -o {out}.csv",
      (CSV, rf"row {TEST_ROW} .*image file not found: .*000{TEST_ROW}\.png"),
      ds_edit(lambda d: _image(d, TEST_ROW).unlink())),
    C("image_empty", "check {ds}", (CSV, r"row 12 .*empty image file \(0 bytes\)"),
      ds_edit(lambda d: _image(d, 12).write_bytes(b""))),
    C("image_truncated", "build {ds} -o {out}.hmap", (CSV, rf"row {TRAIN_ROW} .*truncated PNG"),
      ds_edit(lambda d: _image(d, TRAIN_ROW).write_bytes(
          _image(d, TRAIN_ROW).read_bytes()[:300]))),
    C("image_truncated_last_byte", "check {ds}", (CSV, r"row 1 .*cannot read image"),
      ds_edit(lambda d: _image(d, 1).write_bytes(_image(d, 1).read_bytes()[:-1]))),
    C("image_garbage", "compass {ds} -o {out}.csv", (CSV, r"row 8 .*corrupt or not PNG/JPEG"),
      ds_edit(lambda d: _image(d, 8).write_bytes(bytes(range(256)) * 4))),
    C("image_bit_flip", "check {ds}", (CSV, r"row 3 .*cannot read image .*corrupt"),
      ds_edit(lambda d: _flip_png_byte(d, 3))),
    C("image_is_text", "localize {model} {ds} -o {out}.csv", (CSV, rf"row {TEST_ROW} .*corrupt"),
      ds_edit(lambda d: _image(d, TEST_ROW).write_text("not an image\n"))),
    C("image_is_folder", "check {ds}", (CSV, r"row 2 .*image file not found"),
      ds_edit(lambda d: (_image(d, 2).unlink(), _image(d, 2).mkdir()))),
    C("image_jpeg_truncated", "check {ds}", (CSV, r"row 4 .*truncated JPEG"),
      ds_edit(lambda d: (_set_field(d, 4, "image", "images/x.jpg"), (d / "images/x.jpg")
                         .write_bytes(cv2.imencode(".jpg", np.zeros((48, 192), np.uint8))[1]
                                      .tobytes()[:-40])))),
    C("image_other_size", "evaluate layout {ds} -o {out}",
      (CSV, r"row 10 .*all must have one size"),
      ds_edit(lambda d: cv2.imwrite(str(_image(d, 10)), np.zeros((48, 190), np.uint8)))),
    # ---------------------------------------------------------------- dataset.json
    C("dataset_json_malformed", "evaluate kidnapped {model} {ds} -o {out}",
      (r"dataset\.json: not valid JSON",),
      ds_edit(lambda d: (d / "dataset.json").write_text('{"name": "rooms",'))),
    C("dataset_json_not_object", "check {ds}", (r"dataset\.json: expected a JSON object",),
      ds_edit(lambda d: (d / "dataset.json").write_text("[1, 2]"))),
    C("unknown_projection", "check {ds}", (r"dataset\.json: projection must be",),
      ds_edit(lambda d: _meta(d, projection="fisheye"))),
    C("catadioptric_no_calibration", "check {ds}",
      (r"dataset\.json: projection catadioptric needs a 'calibration'",),
      ds_edit(lambda d: _meta(d, projection="catadioptric"))),
    C("catadioptric_radius_outside_image", "localize {model} {ds} -o {out}.csv",
      (r"dataset\.json: calibration center \(96, 24\) with radius_outer 60 reaches outside",),
      ds_edit(lambda d: _meta(d, projection="catadioptric", calibration={
          "center": [96, 24], "radius_inner": 5, "radius_outer": 60}))),
    C("catadioptric_center_outside_image", "build {ds} -o {out}.hmap",
      (r"dataset\.json: calibration center \(500, -3\)",),
      ds_edit(lambda d: _meta(d, projection="catadioptric", calibration={
          "center": [500, -3], "radius_inner": 2, "radius_outer": 10}))),
    C("catadioptric_inner_above_outer", "check {ds}", (r"dataset\.json: .*radius_inner < "
                                                        r"radius_outer",),
      ds_edit(lambda d: _meta(d, projection="catadioptric", calibration={
          "center": [96, 24], "radius_inner": 20, "radius_outer": 10}))),
    C("catadioptric_nan_radius", "check {ds}", (r"dataset\.json: calibration needs finite",),
      ds_edit(lambda d: (d / "dataset.json").write_text(
          '{"projection": "catadioptric", "calibration": {"center": [9, 9], '
          '"radius_inner": 1, "radius_outer": NaN}}'))),
    C("units_not_metres", "check {ds}", (r"dataset\.json: units must be 'm'",),
      ds_edit(lambda d: _meta(d, units="ft"))),
    # ---------------------------------------------------------------- model files
    C("model_missing", "info {tmp}/none.hmap", (r"none\.hmap: model file not found",)),
    C("model_is_folder", "info {tmp}/dir.hmap", (r"dir\.hmap: model file not found",),
      lambda t: (t / "dir.hmap").mkdir()),
    C("model_empty", "plot {model} -o {out}", (r"m\.hmap: empty model file",),
      lambda t: (t / "m.hmap").write_bytes(b"")),
    C("model_truncated", "localize {model} {ds} -o {out}.csv",
      (r"m\.hmap: unreadable or truncated model file",),
      lambda t: (t / "m.hmap").write_bytes((t / "m.hmap").read_bytes()[:50_000])),
    C("model_bit_flip", "info {model}", (r"m\.hmap: corrupt model file .*CRC",),
      lambda t: _flip_model_payload(t / "m.hmap")),
    C("model_checksum", "check-loops {model} {ds}", (r"m\.hmap: corrupt model: array headings "
                                                     r"fails its checksum",),
      lambda t: _rewrite_array_same_crc(t / "m.hmap")),
    C("model_plain_zip", "evaluate occlusion {model} {ds} -o {out}",
      (r"m\.hmap: not a hierloc model \(no __model__\.json\)",),
      lambda t: zipfile.ZipFile(t / "m.hmap", "w").writestr("readme.txt", "hello")),
    C("model_npz_without_doc", "evaluate kidnapped {model} {ds} -o {out}",
      (r"m\.hmap: not a hierloc model \(no __model__\.json\)",),
      lambda t: np.savez(t / "m.npz", a=np.arange(3)) or (t / "m.npz").replace(t / "m.hmap")),
    C("model_text_file", "localize {model} {ds} -o {out}.csv",
      (r"m\.hmap: not a hierloc model \(not a NumPy \.npz archive\)",),
      lambda t: (t / "m.hmap").write_text("frames,aspect\n1,2\n")),
    C("model_bare_npy", "info {model}", (r"m\.hmap: not a hierloc model \(not a NumPy",),
      lambda t: np.save(t / "m.npy", np.arange(4)) or (t / "m.npy").replace(t / "m.hmap")),
    C("model_newer_version", "info {model}", (r"m\.hmap: model format version 2, this hierloc "
                                              r"reads version 1",),
      lambda t: _edit_doc(t / "m.hmap", lambda d: d.update(version=2))),
    C("model_foreign_format", "plot {model} -o {out}", (r"m\.hmap: not a hierloc model \(format "
                                                        r"'other-map'\)",),
      lambda t: _edit_doc(t / "m.hmap", lambda d: d.update(format="other-map"))),
    C("model_doc_not_json", "info {model}", (r"m\.hmap: unreadable or truncated model file",),
      lambda t: _write_entries(t / "m.hmap", {**_model_entries(t / "m.hmap"), "__model__.json":
                                              np.frombuffer(b"{oops", np.uint8)})),
    C("model_doc_not_object", "info {model}", (r"__model__\.json is not a JSON object",),
      lambda t: _write_entries(t / "m.hmap", {**_model_entries(t / "m.hmap"), "__model__.json":
                                              np.frombuffer(b"[1]", np.uint8)})),
    C("model_array_missing", "info {model}", (r"m\.hmap: truncated model: array frames is "
                                              r"missing",),
      lambda t: _write_entries(t / "m.hmap", {k: v for k, v in _model_entries(t / "m.hmap")
                                              .items() if k != "frames"})),
    C("model_inconsistent_shapes", "localize {model} {ds} -o {out}.csv",
      (r"m\.hmap: inconsistent model file \(global eigenspace",),
      lambda t: _edit_doc(t / "m.hmap", lambda d: None, {"global_mean": np.zeros(7)})),
    C("build_over_model_bad_dataset", "build {ds} -o {model}", (CSV, r"row 17 .*cannot read"),
      ds_edit(lambda d: _image(d, 17).write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 50))),
    # ---------------------------------------------------------------- options
    C("occlusion_negative", "localize {model} {ds} -o {out}.csv --occlusion -0.1",
      ("--occlusion", r"\[0, 1\)")),
    C("occlusion_one", "localize {model} {ds} -o {out}.csv --occlusion 1", ("--occlusion",)),
    C("occlusion_nan", "localize {model} {ds} -o {out}.csv --occlusion nan", ("--occlusion",)),
    C("occlusion_text", "localize {model} {ds} -o {out}.csv --occlusion half", ("--occlusion",)),
    C("unknown_method", "localize {model} {ds} -o {out}.csv --method nearest", ("--method",)),
    C("limit_zero", "localize {model} {ds} -o {out}.csv --limit 0", ("--limit", ">= 1")),
    C("unknown_split", "compass {ds} -o {out}.csv --split val", ("--split",)),
    C("output_is_folder", "localize {model} {ds} -o {tmp}/sub", (r"sub",),
      lambda t: (t / "sub").mkdir()),
    C("levels_above_one", "evaluate occlusion {model} {ds} -o {out} --levels 0,1.5",
      ("--levels",)),
    C("levels_negative", "evaluate occlusion {model} {ds} -o {out} --levels=-0.2,0.3",
      ("--levels",)),
    C("levels_text", "evaluate occlusion {model} {ds} -o {out} --levels low,high",
      ("--levels",)),
    C("levels_empty", "evaluate occlusion {model} {ds} -o {out} --levels ,", ("--levels",)),
    C("methods_unknown", "evaluate occlusion {model} {ds} -o {out} --methods global,bogus",
      ("--methods", "bogus")),
    C("trials_zero", "evaluate occlusion {model} {ds} -o {out} --trials 0", ("--trials",)),
    C("stride_zero", "evaluate occlusion {model} {ds} -o {out} --stride 0", ("--stride",)),
    C("eval_workers_zero", "evaluate occlusion {model} {ds} -o {out} --workers 0",
      ("--workers",)),
    C("teleports_zero", "evaluate kidnapped {model} {ds} -o {out} --teleports 0",
      ("--teleports",)),
    C("min_piece_one", "evaluate kidnapped {model} {ds} -o {out} --min-piece 1",
      ("--min-piece",)),
    C("dask_timeout_zero", "evaluate kidnapped {model} {ds} -o {out} --dask-timeout 0",
      ("--dask-timeout",)),
    C("time_limit_negative", "evaluate layout {ds} -o {out} --time-limit=-5", ("--time-limit",)),
    C("eval_output_is_file", "evaluate layout {ds} -o {tmp}/f.txt", (r"-o: .*f\.txt exists and "
                                                                     r"is not a folder",),
      lambda t: (t / "f.txt").write_text("keep me\n")),
    C("homing_unknown_world", "evaluate homing atlantis -o {out}", ("unknown world 'atlantis'",)),
    C("homing_pairs_zero", "evaluate homing rooms -o {out} --pairs 0", ("--pairs",)),
    C("homing_max_steps_zero", "evaluate homing rooms -o {out} --max-steps 0", ("--max-steps",)),
    C("demo_workers_zero", "demo -o {out} --workers 0", ("--workers",)),
    C("demo_seed_negative", "demo -o {out} --seed -3", ("--seed", ">= 0")),
    C("demo_output_is_file", "demo -o {tmp}/f.txt", (r"-o: .*f\.txt exists",),
      lambda t: (t / "f.txt").write_text("keep me\n")),
    C("simulate_unknown_world", "simulate atlantis {out}", ("unknown world 'atlantis'",)),
    C("simulate_seed_negative", "simulate rooms {out} --seed -1", ("--seed", ">= 0")),
    C("simulate_size_too_small", "simulate rooms {out} --size 2x2", ("--size", r"\[4, 4096\]")),
    C("simulate_kidnaps_negative", "simulate rooms {out} --kidnaps -2", ("--kidnaps",)),
    C("build_workers_zero", "build {ds} -o {out}.hmap --workers 0", ("--workers", ">= 1")),
    C("build_seed_text", "build {ds} -o {out}.hmap --seed one", ("--seed",)),
    C("build_not_hmap", "build {ds} -o {out}.model", (r"-o: a model file name ends in \.hmap",)),
    C("check_size_too_large", "check {ds} --size 48x5000", ("--size", r"\[4, 4096\]")),
    C("compass_size_malformed", "compass {ds} -o {out}.csv --size 48", ("--size", "HxW")),
    C("inject_false_negative", "check-loops {model} {ds} --inject-false -1", ("--inject-false",)),
    C("unknown_option", "info {model} --verbose", ("unrecognized arguments: --verbose",)),
    C("unknown_command", "frobnicate", ("invalid choice: 'frobnicate'",)),
    # ---------------------------------------------------------------- round 2
    C("image_pixel_bomb", "check {ds}", (CSV, r"row 3 .*60000x60000 .*more than the limit"),
      ds_edit(lambda d: _image(d, 3).write_bytes(_png_header_only(60000, 60000)))),
    C("image_too_small", "check {ds}", (CSV, r"row 0 .*image is 2x3 \(WxH\), too small"),
      ds_edit(lambda d: cv2.imwrite(str(_image(d, 0)), np.zeros((3, 2), np.uint8)))),
    C("image_absolute_path", "check {ds}", (CSV, r"row 3 .*/etc/passwd is not a path inside"),
      ds_edit(lambda d: _set_field(d, 3, "image", "/etc/passwd"))),
    C("image_escapes_folder", "localize {model} {ds} -o {out}.csv",
      (CSV, rf"row {TEST_ROW} .*\.\./outside\.png is not a path inside the dataset folder",),
      ds_edit(lambda d: (shutil.copyfile(_image(d, TEST_ROW), d.parent / "outside.png"),
                         _set_field(d, TEST_ROW, "image", "images/../../outside.png")))),
    C("csv_unbalanced_quote", "build {ds} -o {out}.hmap", (CSV, "malformed CSV"),
      ds_edit(lambda d: _set_field(d, 3, "region", '"A'))),
    C("number_with_underscore", "check {ds}", (CSV, r"row 4 .*'odom_y' is not a number: '1_0'"),
      ds_edit(lambda d: _set_field(d, 4, "odom_y", "1_0"))),
    C("pose_overflowing", "check {ds}", (CSV, r"row 3 .*'x' is 1e\+?308, beyond"),
      ds_edit(lambda d: _set_field(d, 3, "x", "1e308"))),
    C("kidnapped_not_flag", "evaluate kidnapped {model} {ds} -o {out}",
      (CSV, r"row 130 .*kidnapped must be 0 or 1 .*got 'maybe'"),
      ds_edit(lambda d: _set_field(d, 130, "kidnapped", "maybe"))),
    C("dataset_json_name_not_string", "check {ds}", (r"dataset\.json: name must be a string",),
      ds_edit(lambda d: _meta(d, name=[1, 2]))),
    C("output_is_input_model", "localize {model} {ds} -o {model}", (r"-o: .*m\.hmap is the "
                                                                     r"input model",)),
    C("output_is_input_frames_csv", "compass {ds} -o {ds}/frames.csv",
      (r"-o: .*frames\.csv is the input dataset's frames\.csv",)),
    C("aligned_is_input_dataset", "compass {ds} -o {out}.csv --aligned {ds}",
      (r"--aligned: .*is the input dataset",)),
    C("aligned_equals_output", "compass {ds} -o {out} --aligned {out}",
      (r"--aligned: .*is also the -o output",)),
    C("trace_equals_output", "build {ds} --online -o {out}.hmap --trace {out}.hmap",
      (r"--trace: .*is also the -o output",)),
    C("plot_folder_holds_model", "plot {model} -o {tmp}", (r"-o: .* holds the input model",)),
    C("plot_folder_is_dataset", "plot {model} -o {tmp}/ds", (r"-o: .*ds is a dataset folder",),
      _mini_dataset),
    C("eval_folder_holds_models", "evaluate layout {ds} -o {tmp}/models",
      (r"models: a folder that hierloc did not write is in the way",),
      lambda t: ((t / "models").mkdir(), (t / "models" / "a.hmap").write_bytes(b"PK"))),
    C("eval_folder_is_other_output", "evaluate layout {ds} -o {tmp}/ev",
      (r"ev: holds hierloc output of kind 'dataset', not 'evaluation'",),
      lambda t: ((t / "ev").mkdir(), (t / "ev" / ".hierloc-output").write_text("dataset\n"))),
    C("video_output_is_video", "import-video {tmp}/v.avi {tmp}/v.avi", (r"out: .*v\.avi is the "
                                                                        r"input video",),
      lambda t: _write_video(t / "v.avi")),
    C("dask_timeout_infinite", "evaluate occlusion {model} {ds} -o {out} --dask tcp://127.0.0.1:9 "
      "--dask-timeout inf", ("--dask-timeout", "finite")),
    C("inject_false_beyond_pairs", "check-loops {model} {ds} --inject-false 100000000",
      (r"cannot inject 100000000 false closures: 120 positions make only 7140",)),
    # ---------------------------------------------------------------- import-video
    C("video_missing", "import-video {tmp}/none.avi {out}", (r"none\.avi: video file not found",)),
    C("video_garbage", "import-video {tmp}/junk.avi {out}", (r"junk\.avi",),
      lambda t: (t / "junk.avi").write_bytes(b"\x00\x01" * 500)),
    C("video_every_negative", "import-video {tmp}/v.avi {out} --every -1", ("--every",),
      lambda t: _write_video(t / "v.avi")),
    C("video_calibration_outside_frame", "import-video {tmp}/v.avi {out} --calibration "
      "{tmp}/cal.json", (r"--calibration .*cal\.json: calibration center \(30, 20\) with "
                         r"radius_outer 50 reaches outside the 60x40",),
      lambda t: (_write_video(t / "v.avi"), (t / "cal.json").write_text(json.dumps(
          {"center": [30, 20], "radius_inner": 5, "radius_outer": 50})))),
    C("video_calibration_malformed", "import-video {tmp}/v.avi {out} --calibration "
      "{tmp}/cal.json", (r"--calibration: .*cal\.json: not valid JSON",),
      lambda t: (_write_video(t / "v.avi"), (t / "cal.json").write_text("{center"))),
]


def test_enough_distinct_cases():
    assert len({c.id for c in CASES}) == len(CASES) >= 30
    commands = {c.argv.split()[0] if c.argv.split()[0] != "evaluate" else
                " ".join(c.argv.split()[:2]) for c in CASES}
    assert commands >= {"check", "simulate", "import-video", "compass", "build", "info", "plot",
                        "localize", "check-loops", "evaluate occlusion", "evaluate kidnapped",
                        "evaluate layout", "evaluate homing", "demo"}


# --------------------------------------------------------------------------- the runner


def _tree(root: Path) -> dict[str, tuple]:
    """Every file and folder under root: kind, size, modification time, content hash."""
    import hashlib

    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        rel = str(p.relative_to(root))
        if p.is_dir():
            out[rel] = ("dir", st.st_mtime_ns)
        else:
            out[rel] = ("file", st.st_size, st.st_mtime_ns,
                        hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def _prepare(case: Case, tmp: Path, rooms_run, rooms_map) -> list[str]:
    if "{ds}" in case.argv:
        shutil.copytree(rooms_run[0], tmp / "ds")
    if "{model}" in case.argv:
        shutil.copyfile(rooms_map, tmp / "m.hmap")
    if case.setup is not None:
        case.setup(tmp)
    text = case.argv.format(ds=tmp / "ds", model=tmp / "m.hmap", out=tmp / "out", tmp=tmp)
    return text.split()


def _assert_refused(rc: int, out: str, err: str, case: Case) -> None:
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err and "Error:" not in err.split("error:", 1)[-1], err
    assert err.startswith("hierloc: error: ") and err.endswith("\n") and err.count("\n") == 1, \
        f"not exactly one error line: {err!r}"
    for pat in case.expect:
        assert re.search(pat, err), f"{pat!r} not in {err!r}"
    assert "wrote" not in out, out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input_is_refused(case, tmp_path, rooms_run, rooms_map, capfd):
    argv = _prepare(case, tmp_path, rooms_run, rooms_map)
    before = _tree(tmp_path)
    capfd.readouterr()
    rc = main(argv)
    out, err = capfd.readouterr()
    _assert_refused(rc, out, err, case)
    assert _tree(tmp_path) == before, "the failed command wrote or changed something"


SUBPROCESS = ["image_bit_flip", "model_text_file", "occlusion_one", "video_garbage"]


@pytest.mark.parametrize("case_id", SUBPROCESS)
def test_hostile_input_in_a_real_process(case_id, tmp_path, rooms_run, rooms_map):
    """The same contract in a separate interpreter: only our one line reaches stderr (no
    libpng/libjpeg/FFmpeg chatter, no warnings, no traceback)."""
    case = next(c for c in CASES if c.id == case_id)
    argv = _prepare(case, tmp_path, rooms_run, rooms_map)
    before = _tree(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "hierloc.cli", *argv], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    _assert_refused(proc.returncode, proc.stdout, proc.stderr, case)
    assert _tree(tmp_path) == before


def test_tolerated_variants_are_read_unchanged(rooms_run, tmp_path):
    """CRLF + BOM in frames.csv, a BOM in dataset.json, a colour, a 16-bit and a grey+alpha
    copy of three images and a non-ASCII file name: the same frames and (up to rounding) the
    same panoramas as the original."""
    from hierloc.data import read_dataset

    src = rooms_run[0]
    ds = tmp_path / "ds"
    shutil.copytree(src, ds)
    grey = [cv2.imread(str(_image(ds, r)), cv2.IMREAD_GRAYSCALE) for r in (3, 4, 5)]
    cv2.imwrite(str(_image(ds, 3)), cv2.cvtColor(grey[0], cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(_image(ds, 4)), grey[1].astype(np.uint16) * 257)
    cv2.imwrite(str(_image(ds, 5)), np.dstack([cv2.cvtColor(grey[2], cv2.COLOR_GRAY2BGR),
                                               np.full_like(grey[2], 255)]))
    _image(ds, 6).rename(ds / "images" / "Bild_ä_日本.png")
    _set_field(ds, 6, "image", "images/Bild_ä_日本.png")
    csv_bytes = (ds / "frames.csv").read_bytes()
    (ds / "frames.csv").write_bytes(b"\xef\xbb\xbf" + csv_bytes.replace(b"\n", b"\r\n"))
    (ds / "dataset.json").write_bytes(b"\xef\xbb\xbf" + (ds / "dataset.json").read_bytes())
    a, b = read_dataset(src), read_dataset(ds)
    assert b.header == a.header and len(b) == len(a) and b.name == a.name
    np.testing.assert_array_equal(b.poses, a.poses)
    np.testing.assert_array_equal(b.split, a.split)
    np.testing.assert_allclose(b.images, a.images, atol=1.5 / 255)
