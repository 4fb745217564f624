"""``hierloc compass``, ``build``, ``extend``, ``info`` and ``plot``: learning a map and
looking at it (Štivec et al., Sect. 2; Jogan et al., Sect. 3.3 for ``build --online`` and
``extend``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError
from hierloc.cli.args import int_at_least
from hierloc.cli.args import size_arg as _size
from hierloc.cli.common import learning_line, summarize_map
from hierloc.cli.common import load_map as _load_map

__all__ = ["LEARNING_MODES", "register"]

#: ``--learning`` choices: :data:`hierloc.subspace.learning.LEARNING_MODES` (not imported, so
#: that building the parser stays light; a test checks they agree)
LEARNING_MODES = ("plain", "robust")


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
    from hierloc.subspace.learning import LearningParams

    if getattr(args, "online", False) and getattr(args, "dask", None) is not None:
        raise HierlocError("--dask runs parts of the batch build; it does not go with --online")
    learning = getattr(args, "learning", "plain")
    if getattr(args, "online", False):
        from hierloc.cli.online import cmd_build_online
        from hierloc.hmap import HierarchicalMap

        rc = cmd_build_online(args)
        m = HierarchicalMap.load(args.output)
        if args.illumination != "none":
            from hierloc.localize.illumination import record_illumination

            record_illumination(m, args.illumination)
            m.save(args.output)
        for w in m.warnings:
            print(f"warning: {w}", file=sys.stderr)
        return rc
    if getattr(args, "trace", None) is not None:
        raise HierlocError("--trace needs --online (the batch build has no per-frame trace)")

    if args.output.suffix != ".hmap":
        raise HierlocError(f"-o: a model file name ends in .hmap, got {args.output}")
    ds = read_dataset(args.dataset, size=args.size, split=args.split,
                      progress=sys.stderr.isatty())
    params = BuildParams(flat=args.flat, learning=LearningParams(mode=learning))
    dask = getattr(args, "dask", None)
    if dask is None:
        m = build_map(ds, params, seed=args.seed, workers=args.workers,
                      progress=sys.stderr.isatty())
    else:
        from hierloc.evaluate.executor import DaskExecutor

        with DaskExecutor(dask, workers=args.workers) as ex:
            m = build_map(ds, params, seed=args.seed, workers=args.workers,
                          progress=sys.stderr.isatty(), executor=ex)
    m.info["split"] = args.split
    if args.illumination != "none":
        from hierloc.localize.illumination import record_illumination

        record_illumination(m, args.illumination)
    m.save(args.output)
    print(summarize_map(m), flush=True)
    print(learning_line(m), flush=True)
    for w in m.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {args.output}")
    return 0


def _cmd_extend(args) -> int:
    from hierloc.cli.online import cmd_extend

    return cmd_extend(args)


def cmd_info(args) -> int:
    import json

    m = _load_map(args.model)
    if args.json:
        print(json.dumps(m.to_info(), indent=1))
    else:
        print(summarize_map(m))
        print(learning_line(m))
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


def register(sub) -> None:
    """Add the mapping sub-commands to the sub-command action ``sub``."""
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
                "  hierloc build office-run -o office.hmap --dask local --workers 2\n"
                "  hierloc build office-run --online -o office-online.hmap --trace trace.csv\n"
                "  hierloc build office-run -o office-lit.hmap --illumination filtered"))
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
                   help="processes for the bottom-level layouts, one aspect per task, and "
                        "(2 or more) the compass check beside the build (default "
                        "%(default)s; with --dask local: the cluster's worker processes; "
                        "not used with --online)")
    c.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the independent parts of the build (the compass check, the "
                        "bottom-level layouts) on a Dask cluster: a scheduler address "
                        "(tcp://host:8786) or 'local' for a LocalCluster of --workers "
                        "processes; the model is the same, byte for byte (docs/dask.md; "
                        "default: this machine)")
    c.add_argument("--size", type=_size, default=(48, 192), metavar="HxW",
                   help="working panorama size in pixels, height x width (default 48x192)")
    c.add_argument("--online", action="store_true",
                   help="map the frames one at a time with incremental eigenspaces, discarding "
                        "each image once encoded (Jogan et al., Sect. 3.3); not with --flat")
    c.add_argument("--trace", type=Path, default=None, metavar="TRACE.csv",
                   help="with --online: write one row per frame: frame, aspect, revisit_of "
                        "(the earlier frame recognized as the same place, or -1), seconds")
    c.add_argument("--illumination", choices=("none", "filtered"), default="none",
                   help="filtered: record a filter bank (derivatives of Gaussians and the image "
                        "itself) in the model; localize then fits every view's light robustly "
                        "on the filtered view and eigenimages and divides it out before "
                        "localizing (Jogan et al., Sect. 3.2); the model itself stays "
                        "unfiltered (default %(default)s)")
    c.add_argument("--learning", choices=LEARNING_MODES, default="plain",
                   help="robust: find the outlying pixels of the aligned training images "
                        "(passers-by: coherent blobs the frames before and after do not show), "
                        "treat them as missing in an EM-PCA of the frames around them and "
                        "replace them by their reconstruction before every eigenspace is "
                        "learned (Jogan et al., Sect. 3.1); with --online the run is aligned "
                        "and filled so before it is mapped (default %(default)s)")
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
    c.add_argument("--learning", choices=LEARNING_MODES, default="plain",
                   help="robust: the new run is aligned by the compass, its outlying pixels "
                        "(passers-by) are replaced by their EM-PCA reconstruction from the "
                        "frames around them, and the filled frames are mapped (Jogan et al., "
                        "Sect. 3.1; default %(default)s)")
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
