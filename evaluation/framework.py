"""Jogan et al.'s framework in the pipeline: the tables of issue 28 on simulated worlds.

Three questions, each on the worlds given (tune worlds by default; the report worlds 100-109
of a family only with ``--report``):

* ``spinning``: correct aspect, median heading error and frames/s of every localization
  method (``global``, ``global-robust``, ``hierarchy``, ``filter``, ``spinning``) on the clean
  test run occluded at 0 / 30 / 60% (Štivec et al. Fig. 15/16; occlusion as
  ``hierloc evaluate occlusion``: random rectangles of one grey each, ``hierloc.sim.occlude``,
  the same rectangles for every method);
* ``illumination``: correct aspect of ``hierarchy`` and ``filter`` on the test run under the
  map's lighting and re-lit (``hierloc simulate --relight dim|side|sunset``; the training run is
  the same, so one map serves), with ``--illumination none`` and ``filtered`` side by side;
* ``training``: the map learned from a training run with passers-by (``--train-occluders
  0.3``: 30% of the frames each 30% covered) against the clean map: aspects, transitional
  frames, and correct aspect of ``hierarchy`` and ``filter`` on the clean test run.

Datasets and maps are cached in ``--work`` (simulated and built once).  Frames: every
``--stride``-th test frame, at most ``--limit``.  Prints markdown tables and writes
``framework.json`` there.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/framework.py --worlds indoor-0,outdoor-0 \\
        --work /tmp/framework --limit 100 --stride 7
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

METHODS = ("global", "global-robust", "hierarchy", "filter", "spinning")
LEVELS = (0.0, 0.3, 0.6)
RELIGHTS = ("dim", "side", "sunset")
HIERLOC = [sys.executable, "-m", "hierloc.cli"]


def _run(cmd):
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def dataset(work: Path, world: str, **cond) -> Path:
    """The simulated run of ``world`` with ``cond`` (``relight=``, ``train_occluders=``),
    simulated once into ``work``."""
    tag = "-".join(f"{k}{v}" for k, v in sorted(cond.items())) or "clean"
    out = work / f"{world}-{tag}"
    if not (out / "frames.csv").is_file():
        extra = []
        if "relight" in cond:
            extra += ["--relight", cond["relight"]]
        if "train_occluders" in cond:
            extra += ["--train-occluders", str(cond["train_occluders"])]
        _run(HIERLOC + ["simulate", world, str(out), *extra])
    return out


def model(work: Path, ds: Path) -> Path:
    out = work / f"{ds.name}.hmap"
    if not out.is_file():
        _run(HIERLOC + ["build", str(ds), "-o", str(out)])
    return out


def localize(hmap, ds, pos, method, images, illumination=None, seed=0):
    """Estimates of ``images`` (the frames ``pos`` of the test split ``ds``) and frames/s."""
    from hierloc._util import one_blas_thread
    from hierloc.localize import Localizer, odometry_increments

    loc = Localizer(hmap, method, rng=seed, illumination=illumination)
    inc = None if ds.odometry is None else odometry_increments(ds.odometry[pos])
    t = time.perf_counter()
    with one_blas_thread():
        est = [loc.step(images[k], None if inc is None or k == 0 else inc[k])
               for k in range(len(pos))]
    return est, len(pos) / (time.perf_counter() - t)


def figures(hmap, est, poses) -> dict:
    from hierloc.localize.evaluate import heading_errors, true_aspects

    ok = np.array([e.aspect for e in est]) == true_aspects(hmap, poses)
    return {"correct_aspect": float(ok.mean()),
            "heading_error_deg": float(np.rad2deg(np.median(heading_errors(hmap, est, poses))))}


def occluded(images, level, seed):
    from hierloc.sim import occlude

    if level <= 0:
        return images
    rng = np.random.default_rng([seed, int(round(1000 * level))])
    return np.stack([occlude(im, level, rng, "const")[0] for im in images])


def _split(path, hmap):
    from hierloc.data import read_dataset

    return read_dataset(path, size=tuple(hmap.image_shape), split="test")


def section_spinning(work, world, pos_of, seed) -> dict:
    from hierloc.hmap import HierarchicalMap

    ds_path = dataset(work, world)
    hmap = HierarchicalMap.load(model(work, ds_path))
    te = _split(ds_path, hmap)
    pos = pos_of(len(te))
    out = {}
    for lv in LEVELS:
        imgs = occluded(te.images[pos], lv, seed)
        for m in METHODS:
            est, fps = localize(hmap, te, pos, m, imgs, seed=seed)
            out[f"{m}@{lv:g}"] = {**figures(hmap, est, te.poses[pos]), "frames_per_s": fps}
            print(f"  {world} {m:13s} occlusion {lv:.0%}: {out[f'{m}@{lv:g}']}", flush=True)
    return out


def section_illumination(work, world, pos_of, seed) -> dict:
    from hierloc.hmap import HierarchicalMap

    hmap = HierarchicalMap.load(model(work, dataset(work, world)))
    out = {}
    for light in ("none",) + RELIGHTS:
        ds_path = dataset(work, world) if light == "none" else dataset(work, world,
                                                                        relight=light)
        te = _split(ds_path, hmap)
        pos = pos_of(len(te))
        for m in ("hierarchy", "filter"):
            for mode in ("none", "filtered"):
                est, fps = localize(hmap, te, pos, m, te.images[pos], illumination=mode,
                                    seed=seed)
                out[f"{m}/{light}/{mode}"] = {**figures(hmap, est, te.poses[pos]),
                                              "frames_per_s": fps}
                print(f"  {world} {m:9s} light {light:6s} illumination {mode:8s}: "
                      f"{out[f'{m}/{light}/{mode}']}", flush=True)
    return out


def section_training(work, world, pos_of, seed) -> dict:
    from hierloc.hmap import HierarchicalMap

    clean = dataset(work, world)
    harsh = dataset(work, world, train_occluders=0.3)
    te = None
    out = {}
    for name, ds_path in (("clean", clean), ("occluded", harsh)):
        hmap = HierarchicalMap.load(model(work, ds_path))
        te = _split(clean, hmap)           # the clean test run for both maps
        pos = pos_of(len(te))
        row = {"aspects": hmap.n_aspects,
               "transitional": float(np.mean(hmap.aspect_of_frame < 0))}
        for m in ("hierarchy", "filter"):
            est, _ = localize(hmap, te, pos, m, te.images[pos], seed=seed)
            row[m] = figures(hmap, est, te.poses[pos])["correct_aspect"]
        out[name] = row
        print(f"  {world} {name} training run: {row}", flush=True)
    return out


def _tables(res: dict) -> str:
    lines = []
    if any("spinning" in r for r in res.values()):
        lines += ["", "### Methods under occlusion (correct aspect / median heading error deg / "
                  "frames/s)", "", "| world | method | " + " | ".join(
                      f"{lv:.0%}" for lv in LEVELS) + " |",
                  "|---|---|" + "---|" * len(LEVELS)]
        for w, r in res.items():
            for m in METHODS:
                cells = []
                for lv in LEVELS:
                    f = r["spinning"][f"{m}@{lv:g}"]
                    cells.append(f"{f['correct_aspect']:.3f} / {f['heading_error_deg']:.1f} / "
                                 f"{f['frames_per_s']:.0f}")
                lines.append(f"| {w} | {m} | " + " | ".join(cells) + " |")
    if any("illumination" in r for r in res.values()):
        lines += ["", "### Lighting (correct aspect, --illumination none / filtered)", "",
                  "| world | method | map's light | dim | side | sunset |",
                  "|---|---|---|---|---|---|"]
        for w, r in res.items():
            for m in ("hierarchy", "filter"):
                cells = [f"{r['illumination'][f'{m}/{lt}/none']['correct_aspect']:.3f} / "
                         f"{r['illumination'][f'{m}/{lt}/filtered']['correct_aspect']:.3f}"
                         for lt in ("none",) + RELIGHTS]
                lines.append(f"| {w} | {m} | " + " | ".join(cells) + " |")
    if any("training" in r for r in res.values()):
        lines += ["", "### Training run with passers-by (30% of frames, 30% covered), plain "
                  "learning", "", "| world | training run | aspects | transitional | hierarchy "
                  "| filter |", "|---|---|---|---|---|---|"]
        for w, r in res.items():
            for name in ("clean", "occluded"):
                t = r["training"][name]
                lines.append(f"| {w} | {name} | {t['aspects']} | {t['transitional']:.1%} | "
                             f"{t['hierarchy']:.3f} | {t['filter']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default="indoor-0,outdoor-0")
    ap.add_argument("--work", type=Path, default=Path("framework-work"))
    ap.add_argument("--sections", default="spinning,illumination,training")
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("--stride", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", action="store_true",
                    help="allow the report worlds 100-109 of a family")
    a = ap.parse_args(argv)
    from hierloc.sim import parse_world_name

    worlds = [w.strip() for w in a.worlds.split(",") if w.strip()]
    for w in worlds:
        fam = parse_world_name(w)
        num = fam[1] if isinstance(fam, tuple) else None
        if num is not None and 100 <= int(num) <= 109 and not a.report:
            ap.error(f"{w} is a report world; tune on worlds 0-9 (or pass --report)")
    sections = [s.strip() for s in a.sections.split(",") if s.strip()]
    for s in sections:
        if s not in ("spinning", "illumination", "training"):
            ap.error(f"unknown section {s!r}")
    a.work.mkdir(parents=True, exist_ok=True)

    def pos_of(n):
        return np.arange(0, n, a.stride)[: a.limit]

    fn = {"spinning": section_spinning, "illumination": section_illumination,
          "training": section_training}
    res = {w: {s: fn[s](a.work, w, pos_of, a.seed) for s in sections} for w in worlds}
    (a.work / "framework.json").write_text(json.dumps(res, indent=1))
    print(_tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
