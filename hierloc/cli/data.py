"""``hierloc check``, ``simulate`` and ``import-video``: datasets in (docs/DATASET.md)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hierloc.cli.args import int_at_least
from hierloc.cli.args import size_arg as _size
from hierloc.cli.common import summarize_dataset

__all__ = ["register"]


def cmd_check(args) -> int:
    from hierloc.data import read_dataset

    ds = read_dataset(args.dataset, size=args.size, progress=sys.stderr.isatty())
    print(summarize_dataset(ds))
    print("status      ok")
    return 0


def cmd_simulate(args) -> int:
    from hierloc.sim import parse_world_name, simulate

    parse_world_name(args.world)  # one clear error for unknown or malformed names
    camera = args.camera or ("catadioptric" if args.catadioptric else "panoramic")
    if args.catadioptric and camera != "catadioptric":
        from hierloc._util import HierlocError

        raise HierlocError(f"--catadioptric is --camera catadioptric; it conflicts with "
                           f"--camera {camera}")
    run = simulate(args.world, seed=args.seed, size=args.size, camera=camera,
                   kidnaps=args.kidnaps, capture=args.capture,
                   train_occluders=args.train_occluders, relight=args.relight)
    run.write(args.out)
    n_train = int((run.split == "train").sum())
    print(f"wrote {args.out}: world {args.world}, {len(run.split)} frames "
          f"({n_train} train, {len(run.split) - n_train} test), capture {args.capture}, "
          f"seed {args.seed}")
    cond = run.meta.get("conditions", {})
    if cond:
        occ = cond.get("train_occluders")
        print("conditions  " + "; ".join(
            ([f"passers-by over {occ['fraction']:g} of {len(occ['frames'])} training frames"]
             if occ else []) + ([f"test run relit {cond['relight']['mode']}"]
                                if "relight" in cond else [])))
    return 0


def cmd_import_video(args) -> int:
    from hierloc.data import import_video

    n = import_video(args.video, args.out, every=args.every, calibration=args.calibration,
                     progress=sys.stderr.isatty())
    print(f"wrote {args.out}: {n} frames from {args.video}")
    return 0


def _fraction(name: str):
    """An argparse ``type`` for a fraction option ``name`` in [0, 1)."""
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and 0.0 <= v < 1.0):
            raise argparse.ArgumentTypeError(f"{name} must be a fraction in [0, 1), got {v:g}")
        return v

    return conv


def register(sub) -> None:
    """Add the dataset sub-commands to the sub-command action ``sub``."""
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
                "  hierloc simulate campus campus-run --seed 3 --kidnaps 3 --catadioptric\n"
                "  hierloc simulate indoor-1 indoor-360 --camera equirectangular\n"
                "  hierloc simulate office office-harsh --train-occluders 0.3 --relight side"))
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
    c.add_argument("--camera", default=None,
                   choices=("panoramic", "catadioptric", "equirectangular", "ocamcalib"),
                   help="what the images are (docs/DATASET.md, camera models): panoramic "
                        "panoramas (default); catadioptric raw mirror images with their "
                        "circular calibration; ocamcalib the same mirror images described by "
                        "an OCamCalib calib_results.txt written beside them; equirectangular "
                        "2:1 images of the full sphere, twice the panorama's width wide")
    c.add_argument("--catadioptric", action="store_true",
                   help="the same as --camera catadioptric")
    c.add_argument("--kidnaps", type=int_at_least("--kidnaps", 0), default=0, metavar="K",
                   help="cut the test run into K+1 pieces and shuffle them: K teleports, marked "
                        "in the kidnapped column (default %(default)s)")
    c.add_argument("--capture", choices=("dense", "sparse", "tour"), default="dense",
                   help="dense: frames every ~0.1 m indoors (the world's spacing); sparse: "
                        "every ~1 m along the same routes; tour: a few panoramas per room or "
                        "area at random positions and headings, in no order and without "
                        "odometry (default %(default)s)")
    c.add_argument("--train-occluders", type=_fraction("--train-occluders"), default=0.0,
                   metavar="F",
                   help="passers-by in the training run: 30%% of the training frames, in "
                        "episodes of 3-8 frames, each covered over the fraction F in [0, 1) "
                        "of its pixels by people walking past (default 0: none)")
    c.add_argument("--relight", choices=("none", "dim", "side", "sunset"), default="none",
                   help="the test run at another time of day, lighting fixed in the world: "
                        "dim (everything x0.6), side (a low light from one azimuth: x(1 - "
                        "0.35 cos) by the world direction of view, surfaces shaded again), "
                        "sunset (both, x0.7(1 - 0.4 cos)); the light's azimuth comes from "
                        "--seed (default %(default)s)")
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
    c.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="the camera's calibration: a catadioptric JSON file (center [cx, cy], "
                        "radius_inner, radius_outer in pixels, azimuth_zero in radians, "
                        "clockwise) or an OCamCalib calib_results.txt, copied into the dataset "
                        "(docs/DATASET.md, 'Camera models'); default: the frames are panoramas")
    c.set_defaults(func=cmd_import_video)
