"""Jogan et al.'s framework in the pipeline: the tables of issue 28 on simulated worlds.

Four questions, each on the worlds given (tune worlds by default; the report worlds 100-109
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
  0.3``: 30% of the frames each 30% covered) against the clean map, each learned ``plain``
  and ``robust`` (``hierloc build --learning``, Jogan et al. Sect. 3.1; ``--learning`` picks
  the modes): aspects, transitional frames, correct aspect of ``hierarchy`` and ``filter`` on
  the clean test run, the median bottom-level layout residual (``hierloc evaluate layout``),
  the share of training pixels replaced and the build time;
* ``detection``: how the outlying pixels of ``--learning robust`` are found
  (:mod:`hierloc.subspace.learning`), against the truth of the simulator (the pixels where the
  occluded training run differs from the clean one): on the occluded run the share of the
  pixels flagged, their precision, the share of the occluders' squared error in flagged pixels
  and the RMS error of the filled images against the clean ones; on the clean run the share
  flagged and the RMS change.  Variants: the default (signed box mean), the box mean of
  absolute differences, and a global robust eigenspace (:func:`hierloc.subspace.robust_em_pca`,
  pixel by pixel, dimension 10, on at most 400 evenly spaced frames).

Datasets and maps are cached in ``--work`` (simulated and built once).  Frames: every
``--stride``-th test frame, at most ``--limit``.  Prints markdown tables and writes
``framework.json`` there.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/framework.py --worlds indoor-0,outdoor-0 \\
        --work /tmp/framework --limit 100 --stride 7 [--sections training,detection]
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
LEARNING = ("plain", "robust")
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


def model(work: Path, ds: Path, learning: str = "plain") -> Path:
    """The map of ``ds`` built with ``--learning learning``, built once into ``work``."""
    out = work / f"{ds.name}{'' if learning == 'plain' else '-' + learning}.hmap"
    if not out.is_file():
        _run(HIERLOC + ["build", str(ds), "-o", str(out), "--learning", learning])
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


def section_training(work, world, pos_of, seed, learning=LEARNING) -> dict:
    from hierloc.evaluate.layout import run_layout_quality
    from hierloc.hmap import HierarchicalMap

    clean = dataset(work, world)
    harsh = dataset(work, world, train_occluders=0.3)
    te = None
    out = {}
    for name, ds_path in (("clean", clean), ("occluded", harsh)):
        for mode in learning:
            hmap = HierarchicalMap.load(model(work, ds_path, mode))
            te = _split(clean, hmap)           # the clean test run for every map
            pos = pos_of(len(te))
            lay = run_layout_quality(hmap, ds_path)[0]["summary"]
            row = {"aspects": hmap.n_aspects,
                   "transitional": float(np.mean(hmap.aspect_of_frame < 0)),
                   "bottom_residual": lay["bottom_residual_median"],
                   "replaced": float(hmap.info.get("learning_replaced", 0.0)),
                   "build_s": float(hmap.timings.get("total", float("nan"))),
                   "learning_s": float(hmap.timings.get("robust learning", 0.0))}
            for m in ("hierarchy", "filter"):
                est, _ = localize(hmap, te, pos, m, te.images[pos], seed=seed)
                row[m] = figures(hmap, est, te.poses[pos])["correct_aspect"]
            out[f"{name}/{mode}"] = row
            print(f"  {world} {name} training run, {mode} learning: {row}", flush=True)
    return out


def _aligned(ds, seed):
    from hierloc.compass import CompassParams, align_sequence, odometry_motion

    kw = {}
    if ds.odometry is not None:
        kw["odometry_dtheta"], kw["travel_azimuth"] = odometry_motion(ds.odometry)
    return align_sequence(ds.images, CompassParams(), seed, **kw)


DETECTORS = {
    "signed box (default)": {},
    "absolute box": {"signed": False, "seed_z": 8.0, "grow_z": 3.0, "pixel_z": None},
    "global robust eigenspace": None,
}


def _detect(name, images, seed):
    """(mask, filled images, the rows of ``images`` they are of) of the detector ``name`` on
    the aligned ``images``."""
    from hierloc.subspace import robust_em_pca
    from hierloc.subspace.learning import LearningParams, robust_fill

    kw = DETECTORS[name]
    if kw is not None:
        r = robust_fill(images, LearningParams(mode="robust", **kw), return_mask=True)
        return r.mask, r.images, np.arange(len(images))
    n = len(images)
    rows = np.unique(np.round(np.linspace(0, n - 1, min(n, 400))).astype(int))
    X = images[rows].reshape(len(rows), -1)
    es, keep = robust_em_pca(X, 10, rng=seed, n_iter=10, return_mask=True)
    mask = ~keep.reshape(images[rows].shape)
    C = X - es.mean
    rec = (es.mean + C @ es.basis @ es.basis.T).reshape(mask.shape)
    return mask, np.where(mask, rec, images[rows]), rows


def section_detection(work, world, pos_of, seed) -> dict:
    from hierloc.data import read_dataset

    clean = read_dataset(dataset(work, world), split="train", progress=False)
    harsh = read_dataset(dataset(work, world, train_occluders=0.3), split="train",
                         progress=False)
    occ = _aligned(harsh, seed)
    shifts = np.rint(occ.shifts).astype(int)
    truth_img = np.stack([np.roll(im, s, axis=1) for im, s in zip(clean.images, shifts,
                                                                 strict=True)])
    truth = np.abs(truth_img - occ.aligned) > 1e-6
    own = _aligned(clean, seed).aligned
    out = {}
    for name in DETECTORS:
        M, F, rows = _detect(name, occ.aligned, seed)
        T, ref, O = truth[rows], truth_img[rows], occ.aligned[rows]
        err = (O - ref) ** 2
        Mc, Fc, rows_c = _detect(name, own, seed)
        out[name] = {
            "flagged": float(M.mean()),
            "precision": float((M & T).sum() / max(int(M.sum()), 1)),
            "error_caught": float(err[M & T].sum() / max(float(err[T].sum()), 1e-300)),
            "rms_filled": float(np.sqrt(np.mean((F - ref) ** 2))),
            "rms_unfilled": float(np.sqrt(np.mean(err))),
            "clean_flagged": float(Mc.mean()),
            "clean_rms_change": float(np.sqrt(np.mean((Fc - own[rows_c]) ** 2)))}
        print(f"  {world} detection {name}: {out[name]}", flush=True)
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
        lines += ["", "### Training run with passers-by (30% of frames, 30% covered), plain and "
                  "robust learning", "", "| world | training run | learning | aspects | "
                  "transitional | hierarchy | filter | bottom residual | replaced | build s |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for w, r in res.items():
            for key, t in r["training"].items():
                name, mode = key.split("/")
                br = "n/a" if t["bottom_residual"] is None else f"{t['bottom_residual']:.3f}"
                lines.append(f"| {w} | {name} | {mode} | {t['aspects']} | "
                             f"{t['transitional']:.1%} | {t['hierarchy']:.3f} | "
                             f"{t['filter']:.3f} | {br} | {t['replaced']:.1%} | "
                             f"{t['build_s']:.1f} |")
    if any("detection" in r for r in res.values()):
        lines += ["", "### Outlying pixels of --learning robust (occluded run: flagged, "
                  "precision, occluders' squared error caught, RMS filled / unfilled; clean "
                  "run: flagged, RMS change)", "", "| world | detector | flagged | precision "
                  "| error caught | RMS filled / unfilled | clean flagged | clean RMS change |",
                  "|---|---|---|---|---|---|---|---|"]
        for w, r in res.items():
            for name, t in r.get("detection", {}).items():
                lines.append(f"| {w} | {name} | {t['flagged']:.1%} | {t['precision']:.2f} | "
                             f"{t['error_caught']:.2f} | {t['rms_filled']:.3f} / "
                             f"{t['rms_unfilled']:.3f} | {t['clean_flagged']:.1%} | "
                             f"{t['clean_rms_change']:.3f} |")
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
    ap.add_argument("--learning", default=",".join(LEARNING),
                    help="learning modes of the training section (default plain,robust)")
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
    learning = tuple(m.strip() for m in a.learning.split(",") if m.strip())
    for m in learning:
        if m not in LEARNING:
            ap.error(f"unknown learning mode {m!r} (plain, robust)")
    for s in sections:
        if s not in ("spinning", "illumination", "training", "detection"):
            ap.error(f"unknown section {s!r}")
    a.work.mkdir(parents=True, exist_ok=True)

    def pos_of(n):
        return np.arange(0, n, a.stride)[: a.limit]

    fn = {"spinning": section_spinning, "illumination": section_illumination,
          "training": lambda *args: section_training(*args, learning=learning),
          "detection": section_detection}
    res = {w: {s: fn[s](a.work, w, pos_of, a.seed) for s in sections} for w in worlds}
    (a.work / "framework.json").write_text(json.dumps(res, indent=1))
    print(_tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
