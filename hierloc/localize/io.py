"""Writing localization results and the ``hierloc localize`` entry point (Štivec et al. Sect. 3.2).

``write_localize_csv`` writes one row per localized frame, atomically
(:func:`hierloc._util.atomic_file`)::

    frame, aspect, matched_frame, heading, confidence[, aspect_posterior, kidnapped]

``frame`` and ``matched_frame`` are rows of frames.csv (DATASET.md), ``heading`` radians in the
map's reference frame; the filter adds ``aspect_posterior`` (posterior probability of the
reported aspect) and ``kidnapped`` (0/1).

``localize_dataset`` does what the command line needs: load the map and the dataset's split,
localize, score against ground truth when the dataset has poses, write the CSV.  The CSV
holds no ground truth and no error column, so a position-only ground truth (``x, y`` without
``theta``) changes nothing in it; the summary then says the heading was not measured.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, atomic_file
from hierloc.data.dataset import HEADING_NOT_MEASURED
from hierloc.localize.estimate import check_method
from hierloc.localize.localizer import Localizer
from hierloc.localize.params import LocalizeParams

__all__ = ["write_localize_csv", "localize_dataset", "format_summary", "CSV_COLUMNS"]

CSV_COLUMNS = ("frame", "aspect", "matched_frame", "heading", "confidence")
FILTER_COLUMNS = ("aspect_posterior", "kidnapped")


def write_localize_csv(path, dataset_rows, estimates, method: str) -> Path:
    """Write the results of ``estimates`` for the frames ``dataset_rows`` (rows of frames.csv)
    to ``path`` atomically; returns the path."""
    method = check_method(method)
    rows = np.asarray(dataset_rows)
    if rows.ndim != 1 or (rows.size and not np.issubdtype(rows.dtype, np.integer)):
        raise HierlocError(f"write_localize_csv: dataset_rows must be a 1-D array of frame "
                           f"rows, got shape {rows.shape} dtype {rows.dtype}")
    if rows.size != len(estimates):
        raise HierlocError(f"write_localize_csv: {rows.size} frame rows for {len(estimates)} "
                           "estimates")
    path = Path(path)
    cols = CSV_COLUMNS + (FILTER_COLUMNS if method == "filter" else ())
    with atomic_file(path, "w") as fh:
        wr = csv.writer(fh, lineterminator="\n")
        wr.writerow(cols)
        for r, e in zip(rows.tolist(), estimates, strict=True):
            row = [int(r), int(e.aspect), int(e.matched_frame), f"{float(e.heading):.6f}",
                   f"{float(e.confidence):.6f}"]
            if method == "filter":
                post = e.aspect_posterior
                pa = float(post[e.aspect]) if post is not None else float("nan")
                row += [f"{pa:.6f}", int(bool(e.kidnapped))]
            wr.writerow(row)
    return path


def localize_dataset(model_path, dataset_path, method: str = "hierarchy", *,
                     split: str | None = "test", seed: int = 0, limit: int | None = None,
                     output=None, progress: bool = False,
                     params: LocalizeParams | None = None, perturb=None,
                     illumination: str | None = None, batch: bool = False) -> dict:
    """Localize a dataset's frames in a model file; the ``hierloc localize`` command.

    Returns ``{"estimates", "rows", "score" (None without ground truth or map truth),
    "warning", "output"}``.  ``seed`` seeds the localizer.  ``perturb``: None, or a function
    ``(frame index, image) -> image`` applied to every query (:meth:`Localizer.run`; the
    command line's ``--occlusion`` is :class:`hierloc.evaluate.perturb.Occlusion`).
    ``illumination``: :class:`Localizer`'s (None or ``model``: what the model records).  ``batch``:
    :meth:`Localizer.run` with ``batch=True`` (the same estimates, the frames of
    ``hierarchy`` and ``global*`` in blocks).
    """
    from hierloc.data import read_dataset
    from hierloc.hmap import HierarchicalMap
    from hierloc.localize.evaluate import kidnap_report, score

    method = check_method(method)
    hmap = HierarchicalMap.load(model_path)
    ds = read_dataset(dataset_path, size=tuple(hmap.image_shape), split=split,
                      progress=progress)
    hmap.check_dataset(ds)
    s_loc = np.random.SeedSequence(int(seed)).spawn(2)[0]
    loc = Localizer(hmap, method, rng=np.random.default_rng(s_loc), params=params,
                    illumination=illumination)
    est = loc.run(ds, limit=limit, progress=progress, perturb=perturb, batch=batch)
    rows = np.asarray(ds.index[: len(est)], dtype=np.int64)
    summary = None
    if ds.poses is not None and hmap.truth is not None:
        summary = score(hmap, est, ds.poses[: len(est)])
        kid = ds.kidnapped
        if kid is not None and kid[: len(est)].any():
            summary["kidnap"] = kidnap_report(hmap, est, ds.poses[: len(est)],
                                              kid[: len(est)])
    if output is not None:
        write_localize_csv(output, rows, est, method)
    return {"estimates": est, "rows": rows, "score": summary, "warning": loc.warning,
            "output": None if output is None else Path(output)}


def format_summary(result: dict, method: str) -> str:
    """A few lines for the terminal."""
    est = result["estimates"]
    lines = [f"method       {method}", f"frames       {len(est)}"]
    s = result.get("score")
    if s:
        lines.append(f"aspect       {100 * s['correct_aspect_rate']:.1f}% correct")
        if s.get("ambiguous_rate", 0) > 0 and np.isfinite(s["correct_aspect_rate_clear"]):
            lines.append(f"             {100 * s['correct_aspect_rate_clear']:.1f}% on the "
                         f"{100 * (1 - s['ambiguous_rate']):.0f}% of frames whose true aspect "
                         "is decided by >= 0.1 m")
        lines.append(f"position     median error {s['median_position_error']:.3f} m, "
                     f"{100 * s['within_radius_rate']:.1f}% within 0.5 m")
        if "median_heading_error_deg" in s:
            lines.append(f"heading      median error {s['median_heading_error_deg']:.2f} deg")
        elif not s.get("heading_measured", True):
            lines.append(f"heading      {HEADING_NOT_MEASURED.split(': ', 1)[1]}")
        if "kidnap" in s:
            k = s["kidnap"]
            lines.append(f"kidnapping   {k['n_teleports']} teleports, recovery frames "
                         f"{k['recovery_frames']}, {100 * k['correct_rate_away']:.1f}% right "
                         "away from teleports")
    if method == "filter":
        lines.append(f"flags        {sum(bool(e.kidnapped) for e in est)} kidnapping flags")
    if result.get("warning"):
        lines.append(f"warning      {result['warning']}")
    if result.get("output") is not None:
        lines.append(f"wrote        {result['output']}")
    return "\n".join(lines)
