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
from hierloc.cli_args import HelpFormatter, check_outputs, int_at_least
from hierloc.cli_common import load_map as _load_map
from hierloc.cli_common import summarize_dataset, summarize_map
from hierloc.evaluate.cli import register as register_evaluate

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2) and, unless told otherwise,
    :class:`hierloc.cli_args.HelpFormatter` (examples in the epilog kept as written); the
    sub-command parsers are of this class too."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse API
        raise HierlocError(f"{self.prog}: {message}")


def _size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text, "--size")
    except HierlocError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--size: ")) from None


# ---------------------------------------------------------------------------- commands


def cmd_check(args) -> int:
    from hierloc.data import read_dataset

    ds = read_dataset(args.dataset, size=args.size, progress=sys.stderr.isatty())
    print(summarize_dataset(ds))
    print("status      ok")
    return 0


def cmd_simulate(args) -> int:
    from hierloc.sim import parse_world_name, simulate

    parse_world_name(args.world)  # one clear error for unknown or malformed names
    run = simulate(args.world, seed=args.seed, size=args.size, catadioptric=args.catadioptric,
                   kidnaps=args.kidnaps, capture=args.capture)
    run.write(args.out)
    n_train = int((run.split == "train").sum())
    print(f"wrote {args.out}: world {args.world}, {len(run.split)} frames "
          f"({n_train} train, {len(run.split) - n_train} test), capture {args.capture}, "
          f"seed {args.seed}")
    return 0


def cmd_import_video(args) -> int:
    from hierloc.data import import_video

    n = import_video(args.video, args.out, every=args.every, calibration=args.calibration,
                     progress=sys.stderr.isatty())
    print(f"wrote {args.out}: {n} frames from {args.video}")
    return 0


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
        from hierloc.hmap import HierarchicalMap
        from hierloc.online.cli import cmd_build_online

        rc = cmd_build_online(args)
        for w in HierarchicalMap.load(args.output).warnings:
            print(f"warning: {w}", file=sys.stderr)
        return rc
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
    print(summarize_map(m), flush=True)
    for w in m.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {args.output}")
    return 0


def _cmd_extend(args) -> int:
    from hierloc.online.cli import cmd_extend

    return cmd_extend(args)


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
        for w in m.warnings:
            print(f"warning: {w}")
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
        "panoramic images (Štivec et al.), with the robust and incremental eigenspaces of "
        "Jogan et al.\n\n"
        "A dataset is a folder with frames.csv, an optional dataset.json and the images "
        "(docs/DATASET.md).  A model (.hmap) is learned from a dataset's training frames and "
        "localizes the frames of the same or another run.  Every command has --help with its "
        "arguments and an example.  On bad input a command prints one line 'hierloc: error: "
        "...', exits with status 2 and writes nothing."),
        epilog=("a first run:\n"
                "  hierloc simulate office office-run\n"
                "  hierloc build office-run -o office.hmap\n"
                "  hierloc localize office.hmap office-run -o office-loc.csv\n"
                "  hierloc evaluate occlusion office.hmap office-run -o office-sweep"))
    from hierloc import __version__

    p.add_argument("--version", action="version", version=f"hierloc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser,
                           help="the command to run; 'hierloc COMMAND --help' describes it")

    c = sub.add_parser(
        "check", help="validate a dataset folder and print a summary",
        description=(
            "Read a dataset folder the way every other command does (frames.csv, dataset.json, "
            "every image, unwrapped to panoramas when the projection asks for it and resized "
            "to --size) and print a summary: frames per split, image size, whether there is "
            "ground truth (and the path length in metres), odometry, kidnap marks and any "
            "extra columns.  Writes nothing.  A missing image, a malformed row or images of "
            "differing sizes is reported as one error line naming the file and the row."),
        epilog=("examples:\n"
                "  hierloc check office-run\n"
                "  hierloc check lab-run --size 64x256"))
    c.add_argument("dataset", type=Path,
                   help="dataset folder: frames.csv, optional dataset.json, the images")
    c.add_argument("--size", type=_size, default=(48, 192), metavar="HxW",
                   help="working panorama size in pixels, height x width, each in [4, 4096] "
                        "(default 48x192)")
    c.set_defaults(func=cmd_check)

    c = sub.add_parser(
        "simulate", help="simulate a run of a built-in world into a dataset",
        description=(
            "Render a training run and a test run of a simulated world with the ray-casting "
            "renderer and write them as one dataset folder OUT: panoramas (or raw mirror "
            "images with --catadioptric), ground-truth poses, drifting odometry, the split of "
            "every frame, and with --kidnaps the teleports of the test run.  The test run "
            "follows the training route at a sideways offset, so its views are never those "
            "of the training run; --capture tour writes panoramas in no order and without "
            "odometry instead.  The office world is the setting of Štivec et al., Sect. 3.1 "
            "(loops around a table).  The same world, --seed and options give the same "
            "dataset."),
        epilog=("examples:\n"
                "  hierloc simulate office office-run\n"
                "  hierloc simulate campus campus-run --seed 3 --kidnaps 3 --catadioptric"))
    c.add_argument("world", help="a named world (office, outdoor, campus, rooms) or a generated "
                                 "one, FAMILY-N with FAMILY indoor, outdoor or mixed and N any "
                                 "integer (indoor-3, outdoor-105, mixed--2)")
    c.add_argument("out", type=Path,
                   help="dataset folder to write (replaced if it is a dataset hierloc wrote)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the paths, heading wander, odometry and sensor noise; an "
                        "integer >= 0 (default %(default)s)")
    c.add_argument("--size", type=_size, default=(48, 192), metavar="HxW",
                   help="panorama size in pixels, height x width (default 48x192)")
    c.add_argument("--catadioptric", action="store_true",
                   help="write raw mirror images and their calibration (projection "
                        "catadioptric in dataset.json) instead of panoramas")
    c.add_argument("--kidnaps", type=int_at_least("--kidnaps", 0), default=0, metavar="K",
                   help="cut the test run into K+1 pieces and shuffle them: K teleports, marked "
                        "in the kidnapped column (default %(default)s)")
    c.add_argument("--capture", choices=("dense", "sparse", "tour"), default="dense",
                   help="dense: frames every ~0.1 m indoors (the world's spacing); sparse: "
                        "every ~1 m along the same routes; tour: a few panoramas per room or "
                        "area at random positions and headings, in no order and without "
                        "odometry (default %(default)s)")
    c.set_defaults(func=cmd_simulate)

    c = sub.add_parser(
        "import-video", help="frames of a video file into a dataset folder",
        description=(
            "Decode a video file (any format OpenCV reads) and write frames 0, N, 2N, ... as "
            "grey PNG images of a new dataset folder OUT, with frames.csv columns image, t "
            "(seconds from the video's frame rate) and video_frame.  The video is taken to "
            "show unwrapped panoramas unless --calibration gives the mirror geometry of a "
            "catadioptric camera.  There is no ground truth or odometry: add x, y, theta or "
            "odom_* columns to frames.csv to evaluate or to use the filter."),
        epilog=("examples:\n"
                "  hierloc import-video corridor.mp4 corridor-run --every 5\n"
                "  hierloc import-video mirror.avi lab-run --calibration mirror.json"))
    c.add_argument("video", type=Path, help="video file to read")
    c.add_argument("out", type=Path,
                   help="dataset folder to write (replaced if it is a dataset hierloc wrote)")
    c.add_argument("--every", type=int_at_least("--every", 1), default=1, metavar="N",
                   help="keep every N-th frame, N >= 1 (default %(default)s: every frame)")
    c.add_argument("--calibration", type=Path, default=None, metavar="JSON",
                   help="JSON file with the catadioptric calibration: center [cx, cy], "
                        "radius_inner, radius_outer in pixels, azimuth_zero in radians, "
                        "clockwise (docs/DATASET.md); default: the frames are panoramas")
    c.set_defaults(func=cmd_import_video)

    c = sub.add_parser(
        "compass", help="visual compass: heading of every frame",
        description=(
            "Align every panorama of a dataset to one reference heading with the visual "
            "compass of Štivec et al., Appendix A: the first images by iterating until their "
            "rotations agree (Procedure 1), then every further image at the rotation that an "
            "incremental eigenspace of the images aligned so far reconstructs best "
            "(Jogan et al., Sect. 3.3).  The dataset's odometry, when it has one, serves as a "
            "motion prior.  Writes OUT.csv with the columns frame (row of frames.csv), "
            "heading (radians counterclockwise in (-pi, pi], relative to the reference) and "
            "residual; --aligned also writes the rotated panoramas as a dataset."),
        epilog=("examples:\n"
                "  hierloc compass office-run --split train -o headings.csv\n"
                "  hierloc compass office-run -o headings.csv --aligned office-aligned "
                "--robust"))
    c.add_argument("dataset", type=Path, help="dataset folder to align")
    c.add_argument("--split", choices=("train", "test"), default=None,
                   help="align only this split, train or test (default: all frames, in the "
                        "order of frames.csv, as one sequence)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.csv",
                   help="headings file to write (frame, heading, residual)")
    c.add_argument("--aligned", type=Path, default=None, metavar="FOLDER",
                   help="also write the aligned panoramas as a dataset folder (16-bit PNG, "
                        "with source_frame and compass_heading columns); default: not written")
    c.add_argument("--robust", action="store_true",
                   help="re-score the best candidate rotations with robust coefficients "
                        "(Jogan et al., Sect. 3.2), for occluded views; default off")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the random pixel subsets of --robust (unused without it); an "
                        "integer >= 0 (default %(default)s)")
    c.add_argument("--size", type=_size, default=(48, 192), metavar="HxW",
                   help="working panorama size in pixels, height x width (default 48x192)")
    c.set_defaults(func=cmd_compass)

    c = sub.add_parser(
        "build", help="learn the hierarchical map of a dataset",
        description=(
            "Learn the hierarchical map of Štivec et al. from the frames of one split: the "
            "visual compass aligns the panoramas (Appendix A), multiple eigenspaces group them "
            "into visual aspects with transitional fields between them (Sect. 2.1, 2.2), and "
            "force-model layouts place the aspects at the top level and the frames of each "
            "aspect at the bottom level, closing loops (Sect. 2.3).  The global eigenspace of "
            "the baseline (Sect. 3.2) and the calibration of the Bayesian filter are stored "
            "too.  Ground truth is never read.  Writes one model file MODEL.hmap and prints "
            "its summary.  --online maps the frames one at a time instead (Jogan et al., "
            "Sect. 3.3)."),
        epilog=("examples:\n"
                "  hierloc build office-run -o office.hmap --workers 2\n"
                "  hierloc build office-run --online -o office-online.hmap --trace trace.csv"))
    c.add_argument("dataset", type=Path, help="dataset folder to learn the map from")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="MODEL.hmap",
                   help="model file to write; the name ends in .hmap")
    c.add_argument("--split", choices=("train", "test"), default="train",
                   help="the frames mapped: train or test (default %(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of every random draw of the build; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--flat", action="store_true",
                   help="one flat force-model layout of all frames instead of the hierarchy, "
                        "for comparison (Štivec et al., Sect. 2.3); stopped after 60 s")
    c.add_argument("--workers", type=int_at_least("--workers", 1), default=1,
                   help="processes for the bottom-level layouts, one aspect per task "
                        "(default %(default)s; not used with --online)")
    c.add_argument("--size", type=_size, default=(48, 192), metavar="HxW",
                   help="working panorama size in pixels, height x width (default 48x192)")
    c.add_argument("--online", action="store_true",
                   help="map the frames one at a time with incremental eigenspaces, discarding "
                        "each image once encoded (Jogan et al., Sect. 3.3); not with --flat")
    c.add_argument("--trace", type=Path, default=None, metavar="TRACE.csv",
                   help="with --online: write one row per frame: frame, aspect, revisit_of "
                        "(the earlier frame recognized as the same place, or -1), seconds")
    c.set_defaults(func=cmd_build)

    c = sub.add_parser(
        "extend", help="augment a model with a new run (online mapping)",
        description=(
            "Run the frames of a new dataset through the online mapper started from an "
            "existing model (Jogan et al., Sect. 3.3; the augmenting of a map that Štivec et "
            "al., Sect. 4 leave to future work): a frame recognized as a known place updates "
            "that aspect's incremental eigenspace, a new place starts a new aspect.  The "
            "images are read at the model's working size; frames the model already holds "
            "(the same dataset and rows) are refused.  Writes the extended model to "
            "MODEL2.hmap (which may be MODEL itself: the model is read whole first)."),
        epilog=("examples:\n"
                "  hierloc extend office.hmap office-run --split test -o office2.hmap\n"
                "  hierloc extend office-online.hmap office-run2 -o office-online2.hmap "
                "--trace trace2.csv"))
    c.add_argument("model", type=Path, help="model file (.hmap) to extend")
    c.add_argument("dataset", type=Path, help="dataset folder of the new run")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="MODEL2.hmap",
                   help="model file to write; the name ends in .hmap")
    c.add_argument("--split", choices=("train", "test"), default="train",
                   help="the frames of the new run mapped: train or test (default "
                        "%(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the mapper's random draws; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--trace", type=Path, default=None, metavar="TRACE.csv",
                   help="write one row per new frame: frame, aspect, revisit_of (the earlier "
                        "frame recognized as the same place, or -1), seconds")
    c.set_defaults(func=_cmd_extend)

    c = sub.add_parser(
        "info", help="summary of a model file",
        description=(
            "Print what a model file holds: frames, aspects and their eigenspace dimensions, "
            "transitional frames, top-level edges, merged (loop-closed) node pairs, the layout "
            "kind and the time of each build stage, then one line per aspect with its number "
            "of frames, its eigenspace dimension and its top-level neighbours (with the "
            "heading of the edge in degrees).  Writes nothing."),
        epilog=("examples:\n"
                "  hierloc info office.hmap\n"
                "  hierloc info office.hmap --json > office.json"))
    c.add_argument("model", type=Path, help="model file (.hmap) to describe")
    c.add_argument("--json", action="store_true",
                   help="print the full JSON description instead (every frame's aspect and "
                        "heading, the aspects, the build parameters and timings)")
    c.set_defaults(func=cmd_info)

    c = sub.add_parser(
        "plot", help="figures of a model (membership, hierarchy, path)",
        description=(
            "Draw a model into a folder, as the figures of Štivec et al., Sect. 2 and 3.1: "
            "membership.png (the aspect of every frame along the run, transitional frames "
            "grey; Fig. 3a), hierarchy.png (the top-level layout of the aspects beside the "
            "bottom-level layout of each, merged node pairs in red; Fig. 7, 14b) and, when "
            "the model carries the ground truth of its frames, aspects_on_path.png (the true "
            "path coloured by aspect; Fig. 3b, 14a).  Other files in the folder are kept."),
        epilog=("example:\n"
                "  hierloc plot office.hmap -o office-figures"))
    c.add_argument("model", type=Path, help="model file (.hmap) to draw")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="folder for the PNG files (created if missing)")
    c.set_defaults(func=cmd_plot)

    c = sub.add_parser(
        "localize", help="localize every frame of a dataset in a map",
        description=(
            "Localize every frame of a dataset split in a model, each view aligned by the "
            "visual compass first (Štivec et al., Sect. 3.2): 'global' projects it into one "
            "global eigenspace, 'global-robust' does so with robust coefficients (Jogan et "
            "al., Sect. 3.2), 'hierarchy' picks the aspect whose eigenspace reconstructs it "
            "best and then the nearest training frame inside it, 'filter' tracks the aspect "
            "over time with the odometry (a Bayesian filter that also flags kidnapping; on "
            "appearance alone when the dataset has no odometry).  "
            "Writes OUT.csv with the columns frame, aspect, matched_frame, heading (radians), "
            "confidence, and for the filter aspect_posterior and kidnapped.  When the dataset "
            "and the model have ground truth, prints the share of correct aspects and the "
            "position error in metres."),
        epilog=("examples:\n"
                "  hierloc localize office.hmap office-run -o office-loc.csv\n"
                "  hierloc localize office.hmap office-run --method filter --occlusion 0.3 "
                "-o occluded.csv"))
    c.add_argument("model", type=Path, help="model file (.hmap) to localize in")
    c.add_argument("dataset", type=Path,
                   help="dataset folder whose frames are localized (same camera as the model)")
    c.add_argument("--split", choices=("train", "test"), default="test",
                   help="the frames localized: train or test (default %(default)s)")
    c.add_argument("--method", choices=("global", "global-robust", "hierarchy", "filter"),
                   default="hierarchy",
                   help="global, global-robust, hierarchy or filter (default %(default)s)")
    c.add_argument("--occlusion", type=_fraction, default=0.0, metavar="F",
                   help="cover the fraction F in [0, 1) of each image with random rectangles "
                        "before localizing it (default %(default)s)")
    c.add_argument("--occlusion-fill", choices=("const", "noise"), default="const",
                   help="const: one random grey level per rectangle; noise: random pixels "
                        "(default %(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the localizer and of the occlusion; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--limit", type=int_at_least("--limit", 1), default=None, metavar="N",
                   help="stop after the first N frames of the split (default: all)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.csv",
                   help="results file to write, one row per localized frame")
    c.set_defaults(func=cmd_localize)

    c = sub.add_parser(
        "check-loops", help="check the map's loop closures in a gtsam pose graph",
        description=(
            "Check the loop closures of a map (Štivec et al., Sect. 2.3: the node pairs the "
            "force model merged, and the revisits that share an aspect) in a gtsam pose graph "
            "of the dataset's odometry and the compass headings: each closure is accepted or "
            "rejected, and the force-model layouts are compared with the optimized trajectory "
            "(RMSE in metres after a similarity alignment).  With ground truth it also reports "
            "how many true closures (within 0.5 m) were accepted and injected false ones "
            "rejected.  Needs gtsam (pip install hierloc[posegraph]) and a dataset with "
            "odometry."),
        epilog=("examples:\n"
                "  hierloc check-loops office.hmap office-run\n"
                "  hierloc check-loops office.hmap office-run --inject-false 20 -o loops"))
    c.add_argument("model", type=Path, help="model file (.hmap) whose closures are checked")
    c.add_argument("dataset", type=Path,
                   help="the dataset the model was built from (its odometry is used)")
    c.add_argument("--inject-false", type=int_at_least("--inject-false", 0), default=0,
                   metavar="N",
                   help="add N false closures to measure how well they are rejected (default "
                        "%(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the injected false closures; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--json", action="store_true",
                   help="print the whole JSON document instead of the summary")
    c.add_argument("-o", "--output", type=Path, default=None, metavar="FOLDER",
                   help="also write report.json and posegraph.png into this folder (default: "
                        "write nothing)")
    c.set_defaults(func=cmd_check_loops)

    register_evaluate(sub)          # evaluate (occlusion, kidnapped, layout, homing) and demo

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
