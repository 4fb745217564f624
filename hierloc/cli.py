"""The ``hierloc`` command line.

One sub-command per stage of the data flow of Štivec et al. (Sec. 2: compass, aspects, layouts;
Sec. 3.2: localization) and Jogan et al. (Sec. 3: robust, incremental eigenspaces); README,
"Command line".  Every
sub-command turns a user error (``HierlocError``/``ValueError``, a missing file,
a bad option) into one line on stderr and exit status 2, with no traceback and
nothing half-written (outputs are written atomically by the library).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, parse_size
from hierloc.cli_args import check_outputs, int_at_least

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise HierlocError(f"{self.prog}: {message}")


def _size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text, "--size")
    except HierlocError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--size: ")) from None


# ---------------------------------------------------------------------------- commands


def summarize_dataset(ds) -> str:
    """A one-screen summary of a dataset (used by ``check`` and the demo)."""
    lines = [f"dataset     {ds.root}  (name: {ds.name}, projection: {ds.projection})"]
    per = "  ".join(f"{k}: {v}" for k, v in ds.splits().items())
    lines.append(f"frames      {len(ds)}  {per}")
    if ds.raw_shape is not None:
        h, w = ds.raw_shape
        lines.append(f"image size  {h}x{w} (HxW) in the files, working panoramas "
                     f"{ds.size[0]}x{ds.size[1]}")
    length = ds.path_length()
    lines.append("ground truth " + (f"yes, path length {length:.1f} m" if length is not None
                                    else "no"))
    lines.append("odometry    " + ("yes" if ds.odometry is not None else "no"))
    kid = ds.kidnapped
    if kid is not None:
        lines.append(f"kidnapped   {int(kid.sum())} teleports marked")
    known = {"image", "t", "x", "y", "theta", "odom_x", "odom_y", "odom_theta", "split",
             "kidnapped"}
    extra = [c for c in ds.header if c not in known]
    if extra:
        lines.append("other cols  " + ", ".join(extra))
    return "\n".join(lines)


def cmd_check(args) -> int:
    from hierloc.data import read_dataset

    ds = read_dataset(args.dataset, size=args.size, progress=sys.stderr.isatty())
    print(summarize_dataset(ds))
    print("status      ok")
    return 0


def cmd_simulate(args) -> int:
    from hierloc.sim import simulate, world_names

    if args.world not in world_names():
        raise HierlocError(
            f"unknown world {args.world!r}; known worlds: {', '.join(world_names())}"
        )
    run = simulate(args.world, seed=args.seed, size=args.size, catadioptric=args.catadioptric,
                   kidnaps=args.kidnaps)
    run.write(args.out)
    n_train = int((run.split == "train").sum())
    print(f"wrote {args.out}: world {args.world}, {len(run.split)} frames "
          f"({n_train} train, {len(run.split) - n_train} test), seed {args.seed}")
    return 0


def cmd_import_video(args) -> int:
    from hierloc.data import import_video

    n = import_video(args.video, args.out, every=args.every, calibration=args.calibration,
                     progress=sys.stderr.isatty())
    print(f"wrote {args.out}: {n} frames from {args.video}")
    return 0


def _load_map(path):
    from hierloc.hmap import HierarchicalMap

    return HierarchicalMap.load(path)


def cmd_compass(args) -> int:
    from hierloc.compass import (
        CompassParams,
        align_sequence,
        odometry_motion,
        write_headings_csv,
    )
    from hierloc.data import read_dataset, write_dataset

    ds = read_dataset(args.dataset, size=args.size, split=args.split,
                      progress=sys.stderr.isatty())
    kw = {}
    if ds.odometry is not None:
        kw["odometry_dtheta"], kw["travel_azimuth"] = odometry_motion(ds.odometry)
    res = align_sequence(ds.images, CompassParams(robust=args.robust), args.seed, **kw)
    if args.aligned is not None:
        keep = {k: v for k, v in ds.columns.items() if k not in (
            "image", "t", "x", "y", "theta", "odom_x", "odom_y", "odom_theta", "split")}
        keep["source_frame"] = [int(i) for i in ds.index]
        keep["compass_heading"] = [float(h) for h in res.headings]
        write_dataset(args.aligned, res.aligned, poses=ds.poses, odometry=ds.odometry,
                      split=list(ds.split), t=ds.t, extra_columns=keep,
                      meta={"name": f"{ds.name}-aligned", "aligned_by": "hierloc compass"},
                      bits=16)
    write_headings_csv(args.output, ds.index, res.headings, res.residuals)
    print(f"wrote {args.output}: headings of {len(ds)} frames "
          f"(Procedure 1: {res.n_iter_initial} sweeps)"
          + (f"; aligned images in {args.aligned}" if args.aligned else ""))
    return 0


def cmd_build(args) -> int:
    from hierloc.build import BuildParams, build_map
    from hierloc.data import read_dataset

    if getattr(args, "online", False):
        from hierloc.online.cli import cmd_build_online

        return cmd_build_online(args)
    if getattr(args, "trace", None) is not None:
        raise HierlocError("--trace needs --online (the batch build has no per-frame trace)")

    if args.output.suffix != ".hmap":
        raise HierlocError(f"-o: a model file name ends in .hmap, got {args.output}")
    ds = read_dataset(args.dataset, size=args.size, split=args.split,
                      progress=sys.stderr.isatty())
    params = BuildParams(flat=args.flat)
    m = build_map(ds, params, seed=args.seed, workers=args.workers,
                  progress=sys.stderr.isatty())
    m.info["split"] = args.split
    m.save(args.output)
    print(summarize_map(m))
    print(f"wrote {args.output}")
    return 0


def _cmd_extend(args) -> int:
    from hierloc.online.cli import cmd_extend

    return cmd_extend(args)


def summarize_map(m) -> str:
    n = m.frames.size
    trans = int((m.aspect_of_frame < 0).sum())
    dims = [a.dim for a in m.aspects]
    t = m.timings
    stages = ", ".join(f"{k} {t[k]:.1f}s" for k in
                       ("compass", "aspects", "layout", "global eigenspace", "calibration",
                        "total") if k in t)
    return "\n".join([
        f"frames       {n} (dataset {m.info.get('dataset', '?')}, "
        f"split {m.info.get('split', 'train')})",
        f"aspects      {m.n_aspects}, mean eigenspace dimension {np.mean(dims):.2f} "
        f"(total {int(np.sum(dims))})",
        f"transitional {trans} frames ({100.0 * trans / max(n, 1):.1f}%)",
        f"top level    {len(m.top_edges)} edges; merged node pairs {len(m.merged_frames())}",
        f"layout       {m.info.get('layout', 'hierarchical')}",
        f"time         {stages}",
    ])


def cmd_info(args) -> int:
    import json

    m = _load_map(args.model)
    if args.json:
        print(json.dumps(m.to_info(), indent=1))
    else:
        print(summarize_map(m))
        for a in m.aspects:
            nb = ", ".join(f"{d['id']} ({np.degrees(d['heading']):.0f} deg)"
                           for d in m.neighbors(a.id))
            print(f"  aspect {a.id:3d}: {a.members.size:4d} frames, dim {a.dim}, "
                  f"neighbours {nb}")
    return 0


def cmd_plot(args) -> int:
    from hierloc.plots import plot_map

    m = _load_map(args.model)
    paths = plot_map(m, args.output, truth_xy=None if m.truth is None else m.truth[:, :2])
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_localize(args) -> int:
    from hierloc.localize.io import format_summary, localize_dataset

    res = localize_dataset(args.model, args.dataset, args.method, split=args.split,
                           occlusion=args.occlusion, fill=args.occlusion_fill, seed=args.seed,
                           limit=args.limit, output=args.output, progress=sys.stderr.isatty())
    print(format_summary(res, args.method))
    return 0


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {v}")
    return v


def cmd_check_loops(args) -> int:
    import importlib.util
    import json

    from hierloc.data import read_dataset
    from hierloc.loops import check_map_loops

    m = _load_map(args.model)
    if importlib.util.find_spec("gtsam") is None:
        raise HierlocError("the pose-graph check needs gtsam: pip install hierloc[posegraph]")
    ds = read_dataset(args.dataset, load_images=False)
    rep = check_map_loops(m, ds, inject_false=args.inject_false, seed=args.seed)
    doc = rep.document
    if args.output is not None:
        from hierloc._util import atomic_dir
        from hierloc.loops import plot_layout_comparison

        with atomic_dir(args.output, "loop check") as tmp:
            (tmp / "report.json").write_text(json.dumps(doc, indent=1) + "\n")
            plot_layout_comparison(m, rep, tmp / "posegraph.png")
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        s = doc["summary"]
        acc = sum(c["accepted"] for c in doc["closures"])
        print(f"closures     {len(doc['closures'])} checked, {acc} accepted")
        by = {}
        for c in doc["closures"]:
            t = by.setdefault(c["source"], [0, 0])
            t[0] += 1
            t[1] += c["accepted"]
        for k, (n, a) in by.items():
            print(f"  {k:12s} {a}/{n} accepted")
        lay = s["layout"]["mean_rmse_m"]
        if lay is not None:
            print(f"layout       force-model layouts vs optimized trajectory: RMSE {lay:.3f} m "
                  "(mean over aspects, after similarity alignment)")
        gt = s.get("ground_truth")
        if gt:
            def pct(v):
                return "n/a" if v is None else f"{100 * v:.1f}%"

            print(f"ground truth true closures accepted {pct(gt['true_accepted_rate'])} "
                  f"(of {gt['true_candidates']}), injected rejected "
                  f"{pct(gt['injected_rejected_rate'])} (of {gt['injected']}), precision "
                  f"{pct(gt['precision'])}")
        if args.output is not None:
            print(f"wrote {args.output}/report.json and posegraph.png")
    return 0


# ---------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hierloc", description=(
        "Appearance-based localization with a hierarchy of topological maps learned from "
        "panoramic images."))
    from hierloc import __version__

    p.add_argument("--version", action="version", version=f"hierloc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("check", help="validate a dataset folder and print a summary")
    c.add_argument("dataset", type=Path)
    c.add_argument("--size", type=_size, default=(48, 192), help="working size HxW (48x192)")
    c.set_defaults(func=cmd_check)

    c = sub.add_parser("simulate", help="simulate a run of a built-in world into a dataset")
    c.add_argument("world", help="office, outdoor, campus or rooms")
    c.add_argument("out", type=Path)
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--size", type=_size, default=(48, 192), help="panorama size HxW (48x192)")
    c.add_argument("--catadioptric", action="store_true",
                   help="write raw mirror images plus their calibration")
    c.add_argument("--kidnaps", type=int_at_least("--kidnaps", 0), default=0,
                   help="teleport the robot K times in the test run")
    c.set_defaults(func=cmd_simulate)

    c = sub.add_parser("import-video", help="frames of a video file into a dataset folder")
    c.add_argument("video", type=Path)
    c.add_argument("out", type=Path)
    c.add_argument("--every", type=int_at_least("--every", 1), default=1,
                   help="keep every N-th frame")
    c.add_argument("--calibration", type=Path, default=None,
                   help="JSON with the catadioptric calibration (DATASET.md keys)")
    c.set_defaults(func=cmd_import_video)

    c = sub.add_parser("compass", help="visual compass: heading of every frame")
    c.add_argument("dataset", type=Path)
    c.add_argument("--split", choices=("train", "test"), default=None,
                   help="only this split (default: all frames, as one sequence)")
    c.add_argument("-o", "--output", type=Path, required=True, help="headings.csv to write")
    c.add_argument("--aligned", type=Path, default=None,
                   help="also write the aligned panoramas as a dataset folder")
    c.add_argument("--robust", action="store_true", help="robust re-scoring (occlusions)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--size", type=_size, default=(48, 192), help="working size HxW (48x192)")
    c.set_defaults(func=cmd_compass)

    c = sub.add_parser("build", help="learn the hierarchical map of a dataset")
    c.add_argument("dataset", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="MODEL.hmap to write")
    c.add_argument("--split", choices=("train", "test"), default="train")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--flat", action="store_true",
                   help="one flat layout of all frames instead of the hierarchy")
    c.add_argument("--workers", type=int_at_least("--workers", 1), default=1,
                   help="processes for the bottom-level layouts")
    c.add_argument("--size", type=_size, default=(48, 192), help="working size HxW (48x192)")
    c.add_argument("--online", action="store_true",
                   help="map the frames one at a time (incremental eigenspaces, Jogan et al. 3.3)")
    c.add_argument("--trace", type=Path, default=None,
                   help="with --online: TRACE.csv of frame,aspect,revisit_of,seconds")
    c.set_defaults(func=cmd_build)

    c = sub.add_parser("extend", help="augment a model with a new run (online mapping)")
    c.add_argument("model", type=Path)
    c.add_argument("dataset", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="MODEL2.hmap to write")
    c.add_argument("--split", choices=("train", "test"), default="train")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--trace", type=Path, default=None,
                   help="TRACE.csv of frame,aspect,revisit_of,seconds of the new frames")
    c.set_defaults(func=_cmd_extend)

    c = sub.add_parser("info", help="summary of a model file")
    c.add_argument("model", type=Path)
    c.add_argument("--json", action="store_true", help="the full JSON description")
    c.set_defaults(func=cmd_info)

    c = sub.add_parser("plot", help="figures of a model (membership, hierarchy, path)")
    c.add_argument("model", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="folder for the PNGs")
    c.set_defaults(func=cmd_plot)

    c = sub.add_parser("localize", help="localize every frame of a dataset in a map")
    c.add_argument("model", type=Path)
    c.add_argument("dataset", type=Path)
    c.add_argument("--split", choices=("train", "test"), default="test")
    c.add_argument("--method", choices=("global", "global-robust", "hierarchy", "filter"),
                   default="hierarchy")
    c.add_argument("--occlusion", type=_fraction, default=0.0,
                   help="cover this fraction of each image with random rectangles")
    c.add_argument("--occlusion-fill", choices=("const", "noise"), default="const",
                   help="one random grey level per rectangle (default) or random pixels")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--limit", type=int_at_least("--limit", 1), default=None,
                   help="stop after N frames")
    c.add_argument("-o", "--output", type=Path, required=True, help="OUT.csv to write")
    c.set_defaults(func=cmd_localize)

    c = sub.add_parser("check-loops", help="check the map's loop closures in a gtsam pose graph")
    c.add_argument("model", type=Path)
    c.add_argument("dataset", type=Path, help="the dataset the model was built from")
    c.add_argument("--inject-false", type=int_at_least("--inject-false", 0), default=0,
                   help="add N false closures to measure how well they are rejected")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0)
    c.add_argument("--json", action="store_true", help="print the JSON document")
    c.add_argument("-o", "--output", type=Path, default=None,
                   help="folder for report.json and the figure")
    c.set_defaults(func=cmd_check_loops)

    from hierloc.evaluate.cli import register

    register(sub)          # evaluate (occlusion, kidnapped, layout, homing) and demo

    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        check_outputs(args)
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader of our output went away (``hierloc info M | head``): not an error of the
        # input; keep Python from complaining again when it flushes stdout at exit
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except (HierlocError, ValueError, OSError) as exc:
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else (
            f"{exc.filename}: {exc.strerror}")
        print(f"hierloc: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hierloc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
