"""Command bodies of ``hierloc build --online`` and ``hierloc extend`` (Jogan et al. Sect. 3.3).

``hierloc build DATASET --online -o MODEL.hmap [--trace TRACE.csv]`` maps the split's frames
one at a time (:func:`hierloc.online.build_online`); ``hierloc extend MODEL DATASET -o
MODEL2.hmap [--split train] [--seed N] [--trace TRACE.csv]`` runs a dataset through the mapper
started from an existing model (:func:`hierloc.online.extend_map`).  ``TRACE.csv`` has the
header ``frame,aspect,revisit_of,seconds``: one row per mapped frame (its row in the dataset's
frames.csv, its aspect in the written model, the row of the earlier frame recognized as the
same place or -1, the seconds the frame took).  Every output is written atomically and only
after everything has been computed: on a bad input nothing is written.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from hierloc._util import HierlocError, atomic_file
from hierloc.cli.common import learning_line, load_map, summarize_map
from hierloc.data import read_dataset
from hierloc.online.build import build_online, extend_map
from hierloc.online.params import OnlineParams

__all__ = ["cmd_build_online", "cmd_extend", "write_trace"]


def write_trace(path, rows) -> None:
    """Write trace rows ``(frame, aspect, revisit_of, seconds)`` atomically."""
    with atomic_file(path, "w") as fh:
        wr = csv.writer(fh, lineterminator="\n")
        wr.writerow(["frame", "aspect", "revisit_of", "seconds"])
        for f, a, r, s in rows:
            wr.writerow([int(f), int(a), int(r), f"{float(s):.6f}"])


def _check_outputs(output: Path, trace: Path | None) -> None:
    if output.suffix != ".hmap":
        raise HierlocError(f"-o: a model file name ends in .hmap, got {output}")
    if trace is not None:
        if trace.suffix.lower() != ".csv":
            raise HierlocError(f"--trace: a trace file name ends in .csv, got {trace}")
        if Path(trace).resolve() == Path(output).resolve():
            raise HierlocError("--trace and -o name the same file")


def _save(hmap, output: Path, trace_rows, trace: Path | None) -> None:
    # trace first: if the model cannot be written afterwards the trace is removed again
    if trace is not None:
        existed = trace.exists()
        old = trace.read_bytes() if existed else None
        write_trace(trace, trace_rows)
        try:
            hmap.save(output)
        except BaseException:
            if old is not None:
                trace.write_bytes(old)
            else:
                trace.unlink(missing_ok=True)
            raise
    else:
        hmap.save(output)


def _learning(args):
    """The ``--learning`` option as :class:`~hierloc.subspace.learning.LearningParams`."""
    from hierloc.subspace.learning import LearningParams

    return LearningParams(mode=getattr(args, "learning", "plain"))


def cmd_build_online(args) -> int:
    """``hierloc build --online``: the body called from :mod:`hierloc.cli.mapping`."""
    trace = getattr(args, "trace", None)
    _check_outputs(args.output, trace)
    if getattr(args, "flat", False):
        raise HierlocError("--online and --flat cannot be combined (the online map is "
                           "hierarchical)")
    ds = read_dataset(args.dataset, size=args.size, split=args.split,
                      progress=sys.stderr.isatty())
    hmap, rows = build_online(ds, OnlineParams(), seed=args.seed,
                              progress=sys.stderr.isatty(), split=args.split,
                              learning=_learning(args))
    hmap.info["split"] = args.split
    _save(hmap, args.output, rows, trace)
    print(summarize_map(hmap))
    print(learning_line(hmap))
    print(f"online       {len(rows)} frames, {hmap.info['n_revisits']} revisits recognized, "
          f"{hmap.info['n_merged_aspects']} aspect merges")
    print(f"wrote {args.output}" + (f" and {trace}" if trace is not None else ""))
    return 0


def cmd_extend(args) -> int:
    """``hierloc extend MODEL DATASET -o MODEL2``."""
    trace = getattr(args, "trace", None)
    _check_outputs(args.output, trace)
    hmap = load_map(args.model)
    size = tuple(int(v) for v in hmap.image_shape)
    ds = read_dataset(args.dataset, size=size, split=args.split,
                      progress=sys.stderr.isatty())
    n_old, a_old = int(hmap.frames.size), hmap.n_aspects
    out, rows = extend_map(hmap, ds, seed=args.seed, progress=sys.stderr.isatty(),
                           split=args.split, learning=_learning(args))
    _save(out, args.output, rows, trace)
    print(summarize_map(out))
    print(learning_line((out.info.get("extended_learning") or [{}])[-1], "new frames"))
    new = out.n_aspects - a_old
    print(f"extended     {n_old} + {len(rows)} frames; {new} new aspects, "
          f"{sum(1 for r in rows if r[2] >= 0)} revisits recognized")
    print(f"wrote {args.output}" + (f" and {trace}" if trace is not None else ""))
    return 0
