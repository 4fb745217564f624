"""Camera models against their twins: OCamCalib vs circular catadioptric, equirectangular vs
panoramic (docs/DATASET.md, "Camera models").

For every (tune) world one simulated run is written four times with the same seed, so the
poses, odometry and sensor-noise draws are the same: as panoramas (``panoramic``), as raw
mirror images with their circular calibration (``catadioptric``), as the same mirror images
described by the equivalent OCamCalib ``calib_results.txt`` (``ocamcalib``,
:meth:`hierloc.sim.Catadioptric.ocamcalib_model`) and as 2:1 equirectangular images of the
full sphere (``equirectangular``, band ``[-35, 35]`` as the panoramic camera's).  Each is read
the way every command reads it (``hierloc.data.read_dataset``, unwarped to the working size),
its map built with the default :func:`hierloc.build.build_map` from the training split (same
seed), and the test split localized by ``hierarchy`` and ``filter`` (Štivec et al., Sect. 3.2)
and scored by :func:`hierloc.localize.score`: correct aspect rate, median position error and
heading error.  The table gives each, mean and standard error over ``--seeds``, and the
differences ``ocamcalib - catadioptric`` and ``equirectangular - panoramic`` in points.
``--bands`` adds equirectangular runs cut to other elevation bands (the choice of the
default band).

Tune worlds only (numbers 0-9 of a family, or the named worlds): the report worlds 100-109 are
refused.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/cameras.py --worlds indoor-1 \\
        --seeds 0,1,2 --n-train 500 --n-test 200 [--bands=-20:20,-50:50] [--json out.json]

A map built from one run and localized on 200 test frames moves by a few points from seed to
seed (indoor-1, equirectangular - panoramic, hierarchy: -4.5, -0.5 and +2.5 points for seeds
0, 1, 2), so the comparison is the mean over seeds.  About 2 minutes per world and seed
(four builds and eight localizations of 500 / 200 frames) on one core.

Measured (``--worlds indoor-1,outdoor-1,mixed-1 --seeds 0,1,2 --n-train 500 --n-test 200
--bands=-20:20,-50:50``), correct aspect %, hierarchy / filter, mean of the three seeds::

    world      panoramic  equirect.  [-20,20]   [-50,50]   catadioptric  ocamcalib
    indoor-1   95.8/97.2  95.0/96.2  95.3/97.5  94.7/96.3  97.3/96.3     95.7/96.5
    outdoor-1  98.0/98.0  97.2/97.8  98.8/99.2  98.7/99.3  97.3/97.8     97.2/97.8
    mixed-1    99.2/99.2  98.5/99.0  98.3/99.2  97.7/98.5  97.0/98.5     97.5/98.5

``equirectangular - panoramic``: -0.8 / -1.0, -0.8 / -0.2, -0.7 / -0.2 points;
``ocamcalib - catadioptric``: -1.7 / +0.2, -0.2 / 0.0, +0.5 / 0.0 points.  The band
``[-20, 20]`` is the highest of the three bands on four of the six figures and within 0.2
points of the highest on the other two (mean 98.1 % against 97.3 for ``[-35, 35]`` and 97.5
for ``[-50, 50]``): the default of ``hierloc.data.cameras``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hierloc.build import build_map
from hierloc.data import read_dataset
from hierloc.localize import Localizer, score
from hierloc.sim import parse_world_name, simulate

CAMERAS = ("panoramic", "catadioptric", "ocamcalib", "equirectangular")
PAIRS = (("ocamcalib", "catadioptric"), ("equirectangular", "panoramic"))


def _tune_only(world: str) -> str:
    parsed = parse_world_name(world)
    number = parsed[1] if isinstance(parsed, tuple) else None
    if number is not None and not 0 <= int(number) <= 9:
        raise SystemExit(f"cameras.py: {world} is not a tune world (numbers 0-9 only; the "
                         "report worlds 100-109 are never tuned on)")
    return world


def _band_copy(src: Path, dest: Path, band) -> Path:
    shutil.copytree(src, dest)
    meta = json.loads((dest / "dataset.json").read_text())
    meta["elevation"] = [float(band[0]), float(band[1])]
    (dest / "dataset.json").write_text(json.dumps(meta, indent=2) + "\n")
    return dest


def evaluate(folder: Path, methods, seed: int, size, limit=None) -> dict:
    """Build the map of ``folder``'s training split and localize its test split."""
    t0 = time.perf_counter()
    train = read_dataset(folder, size=size, split="train")
    hmap = build_map(train, seed=seed, progress=False)
    t_build = time.perf_counter() - t0
    test = read_dataset(folder, size=size, split="test")
    out = {"n_train": len(train), "n_test": len(test), "build_s": t_build,
           "n_aspects": len(hmap.aspects)}
    for m in methods:
        t1 = time.perf_counter()
        est = Localizer(hmap, m, rng=seed).run(test, limit=limit)
        s = score(hmap, est, test.poses[: len(est)])
        out[m] = {"correct_aspect_rate": float(s["correct_aspect_rate"]),
                  "median_position_error": float(s["median_position_error"]),
                  "median_heading_error_deg": float(s.get("median_heading_error_deg",
                                                          float("nan"))),
                  "seconds": time.perf_counter() - t1}
    return out


def run_world(world: str, seed: int, args, work: Path) -> dict:
    """Every camera (and band) of one world and seed: {camera: evaluate(...)}."""
    res = {}
    base = work / world / f"seed{seed}"
    for cam in CAMERAS:
        t0 = time.perf_counter()
        run = simulate(world, seed=seed, size=args.size, camera=cam,
                       n_train=args.n_train, n_test=args.n_test)
        folder = run.write(base / cam)
        del run
        res[cam] = evaluate(folder, args.methods, seed, args.size, args.limit)
        res[cam]["total_s"] = time.perf_counter() - t0
        _line(world, seed, cam, res[cam], args.methods)
    for lo, hi in args.bands:
        name = f"equirectangular[{lo:g},{hi:g}]"
        t0 = time.perf_counter()
        folder = _band_copy(base / "equirectangular", base / name, (lo, hi))
        res[name] = evaluate(folder, args.methods, seed, args.size, args.limit)
        res[name]["total_s"] = time.perf_counter() - t0
        _line(world, seed, name, res[name], args.methods)
    return res


def _line(world, seed, cam, r, methods):
    parts = [f"{world:10s} seed {seed} {cam:26s} aspects {r['n_aspects']:3d}"]
    for m in methods:
        s = r[m]
        parts.append(f"{m} {100 * s['correct_aspect_rate']:5.1f}% "
                     f"pos {s['median_position_error']:.3f} m "
                     f"head {s['median_heading_error_deg']:5.2f} deg")
    parts.append(f"({r['total_s']:.0f} s)")
    print("  ".join(parts), flush=True)


def _mean_se(values, scale=1.0, digits=1, sign=False) -> str:
    """``mean +- standard error`` (ddof=1) over the seeds; the mean alone for one seed."""
    v = scale * np.asarray(values, dtype=float)
    f = f"{{:{'+' if sign else ''}.{digits}f}}"
    if len(v) < 2:
        return f.format(v.mean())
    return f.format(v.mean()) + " +- " + f"{{:.{digits}f}}".format(
        v.std(ddof=1) / np.sqrt(len(v)))


def table(results: dict, methods) -> str:
    """Markdown table: per world and camera the mean over the seeds (+- standard error) of
    the correct aspect rate (%), median position error (m) and median heading error (deg),
    and per pair the mean of the per-seed differences of the correct aspect rate (points)."""
    head = ["world", "seeds", "camera"] + [f"{m} aspect %" for m in methods] + [
        f"{m} pos m" for m in methods] + [f"{m} head deg" for m in methods]
    rows = []
    for world, by_seed in results.items():
        seeds = list(by_seed)
        cams = list(by_seed[seeds[0]])

        def col(cam, m, key, by_seed=by_seed, seeds=seeds):
            return [by_seed[s][cam][m][key] for s in seeds]

        for cam in cams:
            rows.append([world, len(seeds), cam]
                        + [_mean_se(col(cam, m, "correct_aspect_rate"), 100) for m in methods]
                        + [_mean_se(col(cam, m, "median_position_error"), 1, 3)
                           for m in methods]
                        + [_mean_se(col(cam, m, "median_heading_error_deg"), 1, 2)
                           for m in methods])
        for a, b in PAIRS:
            diff = [np.subtract(col(a, m, "correct_aspect_rate"),
                                col(b, m, "correct_aspect_rate")) for m in methods]
            rows.append([world, len(seeds), f"{a} - {b}"]
                        + [_mean_se(d, 100, sign=True) for d in diff]
                        + ["" for _ in methods] * 2)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]

    def fmt(r):
        return "| " + " | ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True)) + " |"

    return "\n".join([fmt(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
                     + [fmt(r) for r in rows])


def _bands(text: str):
    out = []
    for part in filter(None, text.split(",")):
        lo, hi = (float(v) for v in part.split(":"))
        if not -90 <= lo < hi <= 90:
            raise argparse.ArgumentTypeError(f"band {part}: need -90 <= low < high <= 90")
        out.append((lo, hi))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default="indoor-1",
                    help="comma-separated tune worlds (default indoor-1)")
    ap.add_argument("--seeds", default="0,1,2",
                    help="comma-separated seeds of the simulation, build and localizers; the "
                         "table gives the mean and standard error over them (default 0,1,2)")
    ap.add_argument("--n-train", type=int, default=500,
                    help="training frames evenly spaced over the route (default 500)")
    ap.add_argument("--n-test", type=int, default=200,
                    help="test frames evenly spaced over the test route (default 200)")
    ap.add_argument("--limit", type=int, default=None, help="localize only the first N")
    ap.add_argument("--methods", default="hierarchy,filter")
    ap.add_argument("--bands", type=_bands, default=[],
                    help="extra equirectangular bands, low:high,... in degrees")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the simulated datasets in this folder (default: a temporary one)")
    args = ap.parse_args(argv)
    args.size = (48, 192)
    args.methods = [m for m in args.methods.split(",") if m]
    worlds = [_tune_only(w) for w in args.worlds.split(",") if w]
    tmp = None
    if args.keep is None:
        tmp = tempfile.TemporaryDirectory(prefix="hierloc-cameras-")
        work = Path(tmp.name)
    else:
        work = args.keep
    try:
        seeds = [int(v) for v in args.seeds.split(",") if v]
        results = {w: {s: run_world(w, s, args, work) for s in seeds} for w in worlds}
    finally:
        if tmp is not None:
            tmp.cleanup()
    print()
    print(table(results, args.methods))
    if args.json:
        args.json.write_text(json.dumps({"args": {k: v for k, v in vars(args).items()
                                                  if k not in ("json", "keep")},
                                         "results": results}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
