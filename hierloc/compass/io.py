"""Writing the compass's headings (``hierloc compass``) as CSV."""

from __future__ import annotations

import csv

import numpy as np

from hierloc._util import HierlocError, atomic_file

__all__ = ["write_headings_csv"]


def write_headings_csv(path, frame_indices, headings, residuals) -> None:
    """Write ``frame,heading,residual`` rows to ``path`` atomically (DATASET.md frame indices)."""
    frames = np.asarray(frame_indices)
    hd = np.asarray(headings, dtype=np.float64)
    rs = np.asarray(residuals, dtype=np.float64)
    if frames.ndim != 1 or hd.ndim != 1 or rs.ndim != 1:
        raise HierlocError(
            "write_headings_csv: expected 1-D frame_indices, headings and residuals, got shapes "
            f"{frames.shape}, {hd.shape}, {rs.shape}"
        )
    if not (frames.shape == hd.shape == rs.shape):
        raise HierlocError(
            "write_headings_csv: frame_indices, headings and residuals differ in length "
            f"({frames.size}, {hd.size}, {rs.size})"
        )
    if frames.size and (not np.issubdtype(frames.dtype, np.integer) or np.any(frames < 0)):
        raise HierlocError("write_headings_csv: frame_indices must be non-negative integers")
    if not (np.all(np.isfinite(hd)) and np.all(np.isfinite(rs))):
        raise HierlocError("write_headings_csv: headings and residuals must be finite")
    with atomic_file(path, "w") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["frame", "heading", "residual"])
        for f, a, r in zip(frames.tolist(), hd.tolist(), rs.tolist(), strict=True):
            writer.writerow([int(f), repr(float(a)), repr(float(r))])
