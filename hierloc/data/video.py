"""Import a video file into a dataset folder (``docs/DATASET.md``).

A robot's omnidirectional camera often records video (Štivec et al. Sec. 3.2 uses 409
images extracted from the video of the FS2HSC data set).  Every ``every``-th frame
is written as a grey PNG, with its time stamp; with a calibration (:class:`ImportCalibration`:
a catadioptric JSON or an OCamCalib file) the folder is marked ``catadioptric`` or
``ocamcalib`` so that readers unwarp the images.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
from tqdm import tqdm

from hierloc._util import HierlocError, atomic_dir
from hierloc.data.images import Calibration

__all__ = ["ImportCalibration", "OCAMCALIB_FILE", "import_video"]

#: the file name an imported OCamCalib calibration gets in the dataset folder
OCAMCALIB_FILE = "calib_results.txt"


class ImportCalibration:
    """What ``--calibration FILE`` of ``import-video`` and ``import-bag`` puts into the dataset:
    a JSON catadioptric calibration (:class:`~hierloc.data.images.Calibration`, projection
    ``catadioptric``) or an OCamCalib ``calib_results.txt`` (Scaramuzza et al., 2006; copied
    into the dataset, projection ``ocamcalib``; docs/DATASET.md, "Camera models").  A file
    named ``*.json`` or starting with ``{`` is read as JSON, any other as an OCamCalib file."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise HierlocError(f"--calibration: file not found: {self.path}")
        try:
            text = self.path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            raise HierlocError(f"--calibration: {self.path}: cannot read ({exc})") from None
        if self.path.suffix.lower() != ".json" and not text.lstrip().startswith(("{", "[")):
            from hierloc.data.cameras import read_ocamcalib

            self.projection = "ocamcalib"
            self.model = read_ocamcalib(self.path)
            self.calibration = {"file": OCAMCALIB_FILE}
            return
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise HierlocError(f"--calibration: {self.path}: not valid JSON ({exc})") from None
        if isinstance(d, dict) and "calibration" in d:
            d = d["calibration"]
        self.projection = "catadioptric"
        self.model = None
        self.calibration = Calibration.from_dict(d, f"--calibration {self.path}").to_dict()

    def check_image(self, shape, what: str) -> None:
        """One line when the images (``shape`` (H, W)) do not fit the calibration."""
        h, w = int(shape[0]), int(shape[1])
        if self.model is None:
            Calibration.from_dict(self.calibration).check_inside(
                (h, w), f"--calibration {self.path}", what)
        elif (h, w) != (self.model.height, self.model.width):
            raise HierlocError(f"--calibration {self.path}: the calibration is for "
                               f"{self.model.width}x{self.model.height} images, the {what} are "
                               f"{w}x{h}")

    def write(self, folder: Path, meta: dict) -> None:
        """Set ``projection`` and ``calibration`` of the dataset.json ``meta`` and copy an
        OCamCalib file into ``folder``."""
        meta["projection"] = self.projection
        meta["calibration"] = self.calibration
        if self.model is not None:
            shutil.copyfile(self.path, Path(folder) / OCAMCALIB_FILE)


def import_video(
    video: str | Path,
    out: str | Path,
    every: int = 1,
    calibration: str | Path | None = None,
    progress: bool = True,
) -> int:
    """Write frames ``0, every, 2*every, ...`` of ``video`` into the dataset ``out``.

    Returns the number of frames written.  Nothing is written when the video cannot
    be opened, holds no frames, or the calibration is invalid.
    """
    if int(every) < 1:
        raise HierlocError(f"--every: must be a positive integer, got {every}")
    every = int(every)
    video = Path(video)
    cal = ImportCalibration(calibration) if calibration is not None else None
    if not video.is_file():
        raise HierlocError(f"{video}: video file not found")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise HierlocError(f"{video}: cannot open as a video")
    fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    rows: list[tuple[str, str, str]] = []
    try:
        with atomic_dir(out, "dataset") as tmp:
            (tmp / "images").mkdir()
            bar = tqdm(total=total or None, desc="importing", unit="frame", disable=not progress,
                       leave=False)
            k = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                bar.update(1)
                if k % every == 0:
                    if frame.ndim == 3:
                        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
                    if cal is not None and not rows:
                        cal.check_image(frame.shape, f"frames of {video}")
                    name = f"images/{len(rows):06d}.png"
                    if not cv2.imwrite(str(tmp / name), frame):
                        raise HierlocError(f"could not write {name}")
                    t = k / fps if fps > 0 else float(k)
                    rows.append((name, repr(float(t)), str(k)))
                k += 1
            bar.close()
            if not rows:
                raise HierlocError(f"{video}: no frames could be decoded")
            with open(tmp / "frames.csv", "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh, lineterminator="\n")
                w.writerow(["image", "t", "video_frame"])
                w.writerows(rows)
            meta = {"name": Path(out).name, "projection": "panoramic", "units": "m",
                    "source": video.name}
            if cal is not None:
                cal.write(tmp, meta)
            (tmp / "dataset.json").write_text(json.dumps(meta, indent=2) + "\n")
    finally:
        cap.release()
    return len(rows)
