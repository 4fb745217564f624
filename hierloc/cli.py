"""The ``hierloc`` command line.

One sub-command per stage of the data flow (README, "Command line").  Every
sub-command turns a user error (``HierlocError``/``ValueError``, a missing file,
a bad option) into one line on stderr and exit status 2, with no traceback and
nothing half-written (outputs are written atomically by the library).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hierloc._util import HierlocError, parse_size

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


def _nonneg_int(name: str):
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {v}")
        return v

    return conv


def _pos_int(name: str):
    def conv(text: str) -> int:
        v = _nonneg_int(name)(text)
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v

    return conv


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


def cmd_demo(args) -> int:
    from hierloc.data import read_dataset
    from hierloc.sim import simulate

    out = Path(args.output)
    ds_dir = out / "office"
    print(f"simulating the office world into {ds_dir} ...", flush=True)
    simulate("office", seed=args.seed).write(ds_dir)
    ds = read_dataset(ds_dir)
    print(summarize_dataset(ds))
    print(f"demo output in {out.resolve()}")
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
    c.add_argument("--seed", type=_nonneg_int("--seed"), default=0)
    c.add_argument("--size", type=_size, default=(48, 192), help="panorama size HxW (48x192)")
    c.add_argument("--catadioptric", action="store_true",
                   help="write raw mirror images plus their calibration")
    c.add_argument("--kidnaps", type=_nonneg_int("--kidnaps"), default=0,
                   help="teleport the robot K times in the test run")
    c.set_defaults(func=cmd_simulate)

    c = sub.add_parser("import-video", help="frames of a video file into a dataset folder")
    c.add_argument("video", type=Path)
    c.add_argument("out", type=Path)
    c.add_argument("--every", type=_pos_int("--every"), default=1, help="keep every N-th frame")
    c.add_argument("--calibration", type=Path, default=None,
                   help="JSON with the catadioptric calibration (DATASET.md keys)")
    c.set_defaults(func=cmd_import_video)

    c = sub.add_parser("demo", help="the main job: simulate, build, evaluate, report")
    c.add_argument("-o", "--output", type=Path, default=Path("demo-out"))
    c.add_argument("--seed", type=_nonneg_int("--seed"), default=0)
    c.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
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
