"""Reading and writing dataset folders (``docs/DATASET.md``).

The folder format is the contract between hierloc and outside tools: ``frames.csv``
(one row per frame in capture order; ``image`` required; ``t``, ``x``, ``y``,
``theta``, ``odom_*``, ``split`` optional; unknown columns kept), optional
``dataset.json`` (projection, calibration, units, name) and the image files.
Frame ``i`` is the ``i``-th data row; every output refers to frames by that index.
Ground truth is ``x, y, theta`` or position only, ``x, y`` (GPS, a tracked marker, a floor
plan): its ``theta`` is then NaN in :attr:`Dataset.poses` and :func:`has_heading` is False, so
that the evaluations report positions and mark headings as not measured (building never needs
the heading).

It feeds the pipeline of Štivec et al. (Sec. 2: a sequence of omnidirectional images
with orientations) and the odometry-aided localization of Jogan et al. (Sec. 2, short
range odometry).  Readers stop at the first problem with one message naming the
file and the row; writers build the folder beside its target and rename it into
place, so a failure leaves nothing half-written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import posixpath
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, atomic_dir
from hierloc.data.cameras import camera_from_meta
from hierloc.data.images import DEFAULT_SIZE, Calibration, read_image, resize_panorama, unwrap

__all__ = ["Dataset", "read_dataset", "read_frames", "write_dataset", "POSE_COLUMNS",
           "ODOM_COLUMNS", "has_heading", "HEADING_NOT_MEASURED"]

POSE_COLUMNS = ("x", "y", "theta")
ODOM_COLUMNS = ("odom_x", "odom_y", "odom_theta")
_NUMERIC = ("t",) + POSE_COLUMNS + ODOM_COLUMNS
_SPLITS = ("train", "test")
PROJECTIONS = ("panoramic", "catadioptric", "ocamcalib", "equirectangular")

#: what a report says where a heading figure would stand for a position-only ground truth
HEADING_NOT_MEASURED = "heading: not measured (ground truth has no theta)"


def has_heading(poses) -> bool:
    """True when ground-truth ``poses`` (n, 3) carry a heading: a third column with every
    value finite.  A position-only ground truth (frames.csv with ``x, y`` and no ``theta``)
    is read with a NaN ``theta`` and has none; so has a map built from it (``HierarchicalMap
    .truth``).  None (no ground truth at all) has none either."""
    if poses is None:
        return False
    p = np.asarray(poses, dtype=np.float64)
    return bool(p.ndim == 2 and p.shape[1] >= 3 and p.shape[0] > 0
                and np.isfinite(p[:, 2]).all())


@dataclass
class Dataset:
    """One recorded run: frames (optionally a subset of them) and their images.

    ``index[k]`` is the row of ``frames.csv`` that frame ``k`` of this object came
    from, so a subset (one split) keeps referring to frames by their file rows.
    """

    root: Path
    header: list[str]
    columns: dict[str, list[str]]
    meta: dict
    index: np.ndarray
    images: np.ndarray | None = None
    t: np.ndarray | None = None
    poses: np.ndarray | None = None
    odometry: np.ndarray | None = None
    split: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U5"))
    raw_shape: tuple[int, int] | None = None

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def image_paths(self) -> list[str]:
        return self.columns["image"]

    @property
    def name(self) -> str:
        return str(self.meta.get("name", self.root.name))

    @property
    def projection(self) -> str:
        return str(self.meta.get("projection", "panoramic"))

    @property
    def size(self) -> tuple[int, int] | None:
        return None if self.images is None else tuple(self.images.shape[1:])

    @property
    def kidnapped(self) -> np.ndarray | None:
        col = self.columns.get("kidnapped")
        if col is None:
            return None
        return np.array([_KIDNAPPED.get(v.strip().lower(), False) for v in col], dtype=bool)

    def column(self, name: str) -> list[str]:
        if name not in self.columns:
            raise HierlocError(f"{self.root / 'frames.csv'}: no column {name!r}")
        return self.columns[name]

    def select(self, which: str | np.ndarray) -> Dataset:
        """A subset: a split name (``"train"``/``"test"``) or a boolean mask / row positions."""
        if isinstance(which, str):
            if which not in _SPLITS:
                raise HierlocError(f"--split: expected one of {', '.join(_SPLITS)}, got {which!r}")
            pos = np.flatnonzero(self.split == which)
            if pos.size == 0:
                raise HierlocError(f"{self.root}: no frames in split {which!r}")
        else:
            which = np.asarray(which)
            pos = np.flatnonzero(which) if which.dtype == bool else which.astype(int)

        def take(a):
            return None if a is None else a[pos]

        return replace(
            self,
            columns={k: [v[i] for i in pos] for k, v in self.columns.items()},
            index=self.index[pos],
            images=take(self.images),
            t=take(self.t),
            poses=take(self.poses),
            odometry=take(self.odometry),
            split=self.split[pos],
        )

    def splits(self) -> dict[str, int]:
        names, counts = np.unique(self.split, return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts, strict=True)}

    @property
    def heading_known(self) -> bool:
        """The ground truth has a heading (``theta``); False without ground truth or for a
        position-only one (:func:`has_heading`)."""
        return has_heading(self.poses)

    def path_length(self) -> float | None:
        """Length of the ground-truth path (metres), summed within each split."""
        if self.poses is None:
            return None
        total = 0.0
        for s in np.unique(self.split):
            p = self.poses[self.split == s, :2]
            total += float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        return total


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise HierlocError(f"{path}: not found (a dataset folder needs frames.csv)")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise HierlocError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    try:
        # strict: an unbalanced quote is an error, not a field that swallows the rest of the file
        rows = list(csv.reader(io.StringIO(text), strict=True))
    except csv.Error as exc:
        raise HierlocError(f"{path}: malformed CSV ({exc})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise HierlocError(f"{path}: empty file (expected a header row and one row per frame)")
    header = [h.strip() for h in rows[0]]
    if "image" not in header:
        raise HierlocError(f"{path}: no 'image' column in the header {header}")
    if len(set(header)) != len(header):
        raise HierlocError(f"{path}: duplicate column names in the header {header}")
    body = rows[1:]
    if not body:
        raise HierlocError(f"{path}: no frames (only a header row)")
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise HierlocError(
                f"{path}: row {i} (line {i + 2}) has {len(r)} fields, the header has {len(header)}"
            )
    return header, body


# metres (and radians) beyond this are a broken file, not a robot's pose: squaring them
# overflows the distance computations (a path length of inf m)
_MAX_POSE = 1e9


def _numeric(path: Path, name: str, values: list[str]) -> np.ndarray:
    out = np.empty(len(values), dtype=np.float64)
    for i, v in enumerate(values):
        try:
            if "_" in v:        # Python's float() reads "1_0" as 10; a CSV number has no "_"
                raise ValueError(v)
            out[i] = float(v)
        except ValueError:
            raise HierlocError(
                f"{path}: row {i} (line {i + 2}): column {name!r} is not a number: {v!r}"
            ) from None
        if not math.isfinite(out[i]):
            raise HierlocError(f"{path}: row {i} (line {i + 2}): column {name!r} is {v!r}")
        if name != "t" and abs(out[i]) > _MAX_POSE:
            raise HierlocError(f"{path}: row {i} (line {i + 2}): column {name!r} is {v}, "
                               f"beyond the plausible range +-{_MAX_POSE:g}")
    return out


_KIDNAPPED = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False,
              "": False}


def _check_image_path(path: Path, i: int, v: str) -> None:
    """An image path names a file inside the dataset folder (DATASET.md: relative to it):
    an absolute path or one climbing out with ``..`` would read files the folder does not
    hold (``../../etc/passwd``)."""
    p = v.replace("\\", "/")
    norm = posixpath.normpath(p)
    if p.startswith("/") or (len(p) > 1 and p[1] == ":") or norm == ".." or norm.startswith(
            "../"):
        raise HierlocError(f"{path}: row {i} (line {i + 2}): image {v} is not a path inside "
                           "the dataset folder (expected a relative path such as "
                           "images/000000.png)")


def _read_meta(root: Path) -> dict:
    path = root / "dataset.json"
    if not path.exists():
        return {}
    try:
        meta = json.loads(path.read_text(encoding="utf-8-sig"))     # a BOM is accepted
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HierlocError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise HierlocError(f"{path}: expected a JSON object")
    if "name" in meta and not isinstance(meta["name"], str):
        raise HierlocError(f"{path}: name must be a string, got {meta['name']!r}")
    proj = meta.get("projection", "panoramic")
    if proj not in PROJECTIONS:
        raise HierlocError(f"{path}: projection must be {', '.join(PROJECTIONS[:-1])} or "
                           f"{PROJECTIONS[-1]}, got {proj!r}")
    if proj == "catadioptric":
        if "calibration" not in meta:
            raise HierlocError(f"{path}: projection catadioptric needs a 'calibration' object")
        Calibration.from_dict(meta["calibration"], str(path))
    camera_from_meta(meta, root, str(path))     # ocamcalib, equirectangular: check the camera
    if meta.get("units", "m") != "m":
        raise HierlocError(f"{path}: units must be 'm', got {meta.get('units')!r}")
    return meta


def read_frames(root: str | Path) -> Dataset:
    """Read ``frames.csv`` and ``dataset.json`` (no images): validated columns and poses."""
    root = Path(root)
    if not root.is_dir():
        raise HierlocError(f"{root}: not a dataset folder")
    meta = _read_meta(root)
    path = root / "frames.csv"
    header, body = _read_csv(path)
    columns = {h: [r[j].strip() for r in body] for j, h in enumerate(header)}
    first_row: dict[str, int] = {}
    for i, v in enumerate(columns["image"]):
        if not v:
            raise HierlocError(f"{path}: row {i} (line {i + 2}): empty 'image' field")
        _check_image_path(path, i, v)
        # one file is one capture: a repeated row would count the same view twice
        key = posixpath.normpath(v.replace("\\", "/"))
        if key in first_row:
            raise HierlocError(f"{path}: row {i} (line {i + 2}): image {v} is already row "
                               f"{first_row[key]} (each row must name its own image file)")
        first_row[key] = i
    num = {c: _numeric(path, c, columns[c]) for c in _NUMERIC if c in columns}

    def group(names, optional=()):
        present = [c for c in names if c in num]
        if not present:
            return None
        missing = [c for c in names if c not in num and c not in optional]
        if missing:
            raise HierlocError(f"{path}: has {present} but lacks {missing}")
        # an optional column that is absent (theta of a position-only ground truth) is NaN
        return np.stack([num[c] if c in num else np.full(len(body), np.nan) for c in names],
                        axis=1)

    for i, v in enumerate(columns.get("kidnapped", ())):
        if v.strip().lower() not in _KIDNAPPED:
            raise HierlocError(f"{path}: row {i} (line {i + 2}): kidnapped must be 0 or 1 "
                               f"(or true/false, yes/no, empty), got {v!r}")
    split = np.array(["train"] * len(body), dtype="<U5")
    if "split" in columns:
        for i, v in enumerate(columns["split"]):
            v = v.lower()
            if v and v not in _SPLITS:
                raise HierlocError(
                    f"{path}: row {i} (line {i + 2}): split must be train or test, got {v!r}"
                )
            split[i] = v or "train"
    return Dataset(
        root=root, header=header, columns=columns, meta=meta,
        index=np.arange(len(body)), t=num.get("t"),
        poses=group(POSE_COLUMNS, optional=("theta",)),
        odometry=group(ODOM_COLUMNS), split=split,
    )


def read_dataset(
    root: str | Path,
    size: tuple[int, int] | None = DEFAULT_SIZE,
    split: str | None = None,
    *,
    load_images: bool = True,
    progress: bool = False,
) -> Dataset:
    """Read a dataset folder; images become grey float32 panoramas of ``size`` (H, W).

    ``size=None`` keeps the panoramas at their file size (catadioptric, ocamcalib and
    equirectangular images are then unwarped to ``DEFAULT_SIZE``; ``hierloc.data.cameras``
    for the last two).  ``split`` keeps only that split's frames (their
    ``index`` still names the rows of ``frames.csv``).
    """
    ds = read_frames(root)
    if split is not None:
        ds = ds.select(split)
    if not load_images:
        return ds
    path = ds.root / "frames.csv"
    cal = None
    if ds.projection == "catadioptric":
        cal = Calibration.from_dict(ds.meta["calibration"])
    camera = camera_from_meta(ds.meta, ds.root, str(ds.root / "dataset.json"))
    images = None
    raw_shape = None
    it = zip(ds.index, ds.image_paths, strict=True)
    if progress:
        it = tqdm(it, total=len(ds), desc="reading images", unit="img", leave=False)
    for k, (row, rel) in enumerate(it):
        where = f"{path}: row {row} (line {row + 2})"
        img = read_image(ds.root / rel, where)
        if raw_shape is None:
            raw_shape = img.shape
            if cal is not None:
                cal.check_inside(raw_shape, f"{ds.root / 'dataset.json'}", f"image {rel}")
            if camera is not None:
                camera.check_image(raw_shape, f"{ds.root / 'dataset.json'}", f"image {rel}")
        elif img.shape != raw_shape:
            raise HierlocError(
                f"{where}: image {rel} is {img.shape[1]}x{img.shape[0]}, "
                f"the first image is {raw_shape[1]}x{raw_shape[0]} (all must have one size)"
            )
        if cal is not None:
            img = unwrap(img, cal, size or DEFAULT_SIZE)
        elif camera is not None:
            img = camera.unwarp(img, size or DEFAULT_SIZE)
        elif size is not None:
            img = resize_panorama(img, size)
        if images is None:
            images = np.empty((len(ds),) + img.shape, dtype=np.float32)
        images[k] = img
    ds.images = images
    ds.raw_shape = raw_shape
    return ds


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def _to_uint(img: np.ndarray, bits: int) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype in (np.uint8, np.uint16):
        return img
    if not np.issubdtype(img.dtype, np.floating):
        raise HierlocError(f"images must be float in [0, 1] or uint8/uint16, got {img.dtype}")
    if not np.isfinite(img).all():
        raise HierlocError("images hold NaN or infinite values")
    top = 255 if bits == 8 else 65535
    return np.round(np.clip(img, 0.0, 1.0) * top).astype(np.uint8 if bits == 8 else np.uint16)


def write_dataset(
    out: str | Path,
    images: np.ndarray | Sequence[np.ndarray],
    *,
    poses: np.ndarray | None = None,
    odometry: np.ndarray | None = None,
    split: Sequence[str] | None = None,
    t: Sequence[float] | None = None,
    extra_columns: dict[str, Sequence] | None = None,
    meta: dict | None = None,
    image_format: str = "png",
    bits: int = 8,
    progress: bool = False,
) -> Path:
    """Write a dataset folder atomically (``out`` appears only when complete).

    ``images`` are (n, H, W) or (n, H, W, 3) arrays: float in [0, 1] (written with
    ``bits`` = 8 or 16 per pixel) or uint8/uint16 as they are.  Files go to
    ``images/000000.png`` and so on; ``meta`` goes to ``dataset.json``.  ``poses`` (n, 3)
    ``x, y, theta``, or a position-only ground truth, (n, 2) or (n, 3) with every ``theta``
    NaN, written as ``x, y`` alone.
    """
    n = len(images)
    if n == 0:
        raise HierlocError("write_dataset: no images to write")
    if image_format not in ("png", "jpg"):
        raise HierlocError(f"image_format must be png or jpg, got {image_format!r}")
    if bits not in (8, 16):
        raise HierlocError(f"bits must be 8 or 16, got {bits}")
    cols: dict[str, list[str]] = {"image": [f"images/{i:06d}.{image_format}" for i in range(n)]}

    def add(names, arr, what):
        if arr is None:
            return
        arr = np.asarray(arr, dtype=np.float64).reshape(n, -1)
        if arr.shape[1] != len(names):
            raise HierlocError(f"{what}: expected shape ({n}, {len(names)}), got {arr.shape}")
        for j, c in enumerate(names):
            cols[c] = [_fmt(v) for v in arr[:, j]]

    add(("t",), t, "t")
    if poses is not None:
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 2 and poses.shape == (n, 3) and np.isnan(poses[:, 2]).all():
            poses = poses[:, :2]            # a position-only ground truth: no theta column
        if poses.ndim == 2 and poses.shape == (n, 2):
            add(POSE_COLUMNS[:2], poses, "poses")
        else:
            add(POSE_COLUMNS, poses, "poses")
    add(ODOM_COLUMNS, odometry, "odometry")
    if split is not None:
        if len(split) != n:
            raise HierlocError(f"split: expected {n} values, got {len(split)}")
        bad = {s for s in split if s not in _SPLITS}
        if bad:
            raise HierlocError(f"split: values must be train or test, got {sorted(bad)}")
        cols["split"] = [str(s) for s in split]
    for k, v in (extra_columns or {}).items():
        if k in cols:
            raise HierlocError(f"extra column {k!r} clashes with a standard column")
        if len(v) != n:
            raise HierlocError(f"extra column {k!r}: expected {n} values, got {len(v)}")
        cols[k] = [_fmt(x) for x in v]
    out = Path(out)
    with atomic_dir(out, "dataset") as tmp:
        (tmp / "images").mkdir()
        it = range(n)
        if progress:
            it = tqdm(it, desc="writing images", unit="img", leave=False)
        params = [cv2.IMWRITE_JPEG_QUALITY, 95] if image_format == "jpg" else []
        for i in it:
            img = _to_uint(images[i], bits)
            ok, buf = cv2.imencode("." + image_format, img, params)
            if not ok:
                raise HierlocError(f"could not encode image {i} as {image_format}")
            buf.tofile(str(tmp / cols["image"][i]))
        names = list(cols)
        with open(tmp / "frames.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(names)
            w.writerows(zip(*(cols[c] for c in names), strict=True))
        md = {"name": out.name, "projection": "panoramic", "units": "m"}
        md.update(meta or {})
        (tmp / "dataset.json").write_text(json.dumps(md, indent=2) + "\n", encoding="utf-8")
    return out
