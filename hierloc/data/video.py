"""Import a video file into a dataset folder (``docs/DATASET.md``).

A robot's omnidirectional camera often records video (Štivec et al. Sec. 3.2 uses 409
images extracted from the video of the FS2HSC data set).  Every ``every``-th frame
is written as a grey PNG, with its time stamp; with a calibration the folder is
marked ``catadioptric`` so that readers unwrap the mirror images.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
from tqdm import tqdm

from hierloc._util import HierlocError, atomic_dir
from hierloc.data.images import Calibration

__all__ = ["import_video"]


def _load_calibration(path: Path) -> dict:
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HierlocError(f"--calibration: file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HierlocError(f"--calibration: {path}: not valid JSON ({exc})") from None
    if isinstance(d, dict) and "calibration" in d:
        d = d["calibration"]
    return Calibration.from_dict(d, f"--calibration {path}").to_dict()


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
    cal = _load_calibration(Path(calibration)) if calibration is not None else None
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
                        Calibration.from_dict(cal).check_inside(
                            frame.shape, f"--calibration {calibration}", f"frames of {video}")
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
                meta["projection"] = "catadioptric"
                meta["calibration"] = cal
            (tmp / "dataset.json").write_text(json.dumps(meta, indent=2) + "\n")
    finally:
        cap.release()
    return len(rows)
