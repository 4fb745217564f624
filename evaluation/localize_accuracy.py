"""Localization accuracy under occlusion and kidnapping (Štivec et al. Sect. 3.2, Fig. 15-16).

For every world: the map built from the training split, every method run on the test split at
several occlusion levels (hierloc.sim.occlude, seeded), scored against ground truth
(hierloc.localize.evaluate): correct aspect rate (Fig. 15) and median position error (Fig. 16).
Each line also gives the correct aspect rate over the "clear" test frames, those whose true
aspect is decided by at least 0.1 m (``aspect_margins``: the nearest training frame of any
other aspect lies that much farther than the nearest one), and the share of the wrong frames
that are near misses (the reported aspect has a training frame less than 0.1 m farther).
With ``--kidnap DIR`` (a dataset simulated with ``--kidnaps 4`` and its map) also the
kidnapped-robot report of the filter.

    .venv/bin/python evaluation/localize_accuracy.py --map /tmp/loc/office.hmap \
        --data /tmp/loc/office [--kidnap-data /tmp/loc/office_k4 --kidnap-map ...] \
        [--methods hierarchy,filter] [--occlusions 0,0.3,0.6] [--limit N] [--repeats K]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hierloc.data import read_dataset
from hierloc.evaluate.perturb import occlusion as occlusion_of
from hierloc.hmap import HierarchicalMap
from hierloc.localize import METHODS, Localizer, kidnap_report, score


def evaluate(map_path, data_path, methods, occlusions, limit=None, fill="const", seed=0,
             every=1, repeats=1):
    hmap = HierarchicalMap.load(map_path)
    ds = read_dataset(data_path, size=tuple(hmap.image_shape), split="test")
    if every > 1:
        ds = ds.select(np.arange(0, len(ds), every))
    out = []
    for method in methods:
        for occ in occlusions:
            rates = []
            for sd in range(seed, seed + repeats):
                loc = Localizer(hmap, method, rng=sd)
                t0 = time.perf_counter()
                est = loc.run(ds, limit=limit, perturb=occlusion_of(occ, fill, sd + 1))
                dt = time.perf_counter() - t0
                s = score(hmap, est, ds.poses[: len(est)])
                s.update(method=method, occlusion=occ, seed=sd, seconds=dt, fps=len(est) / dt)
                out.append(s)
                rates.append(s["correct_aspect_rate"])
                print(f"{method:14s} occ {occ:4.2f}  seed {sd}"
                      f"  aspect {100 * s['correct_aspect_rate']:5.1f}%"
                      f" (clear {100 * s['correct_aspect_rate_clear']:5.1f}%,"
                      f" wrong within 0.1 m {100 * s['wrong_within_ambiguity']:3.0f}%)"
                      f"  median pos err {s['median_position_error']:.3f} m"
                      f"  heading {s.get('median_heading_error_deg', float('nan')):.2f} deg"
                      f"  flags {s['n_kidnap_flags']}  {s['fps']:.0f} fps", flush=True)
            if repeats > 1:
                # the standard error of the mean over the seeds: how far from a goal a
                # mean has to lie before the difference is more than the draw of the seeds
                sem = np.std(rates, ddof=1) / np.sqrt(repeats)
                print(f"{method:14s} occ {occ:4.2f}  mean of {repeats} seeds: aspect"
                      f" {100 * np.mean(rates):5.2f}% +- {100 * sem:4.2f} (standard error;"
                      f" min {100 * np.min(rates):5.1f}%, max {100 * np.max(rates):5.1f}%)",
                      flush=True)
    return out


def kidnapped(map_path, data_path, seed=0, occlusion=0.0):
    hmap = HierarchicalMap.load(map_path)
    ds = read_dataset(data_path, size=tuple(hmap.image_shape), split="test")
    loc = Localizer(hmap, "filter", rng=seed)
    est = loc.run(ds, perturb=occlusion_of(occlusion, "const", seed + 1))
    rep = kidnap_report(hmap, est, ds.poses, ds.kidnapped)
    rep["score"] = score(hmap, est, ds.poses)
    print(f"kidnap  teleports {rep['n_teleports']}  recovery frames {rep['recovery_frames']}"
          f"  all recovered {rep['all_recovered']}"
          f"  right away {100 * rep['correct_rate_away']:.1f}%"
          f" (aspect {100 * rep['correct_aspect_rate_away']:.1f}%)  flags {rep['flags']}"
          f" ({len(rep['flags']) - len(rep['flags_away'])} within 10 frames of a teleport,"
          f" {len(rep['flags_away'])} away)", flush=True)
    return rep


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--kidnap-data", default=None)
    ap.add_argument("--kidnap-map", default=None, help="default: --map")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--occlusions", default="0,0.3,0.6")
    ap.add_argument("--fill", default="const",
                    help="occlusion fill: const (default, one grey per rectangle) or noise")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--every", type=int, default=1, help="use every k-th test frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1,
                    help="run seeds seed .. seed + repeats - 1 (localizer and occlusion) and "
                         "report their mean too")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error(f"--repeats: expected a positive number of seeds, got {a.repeats}")
    res = {"map": a.map, "data": a.data}
    if a.methods:
        res["runs"] = evaluate(a.map, a.data, a.methods.split(","),
                               [float(v) for v in a.occlusions.split(",")], a.limit, a.fill,
                               a.seed, a.every, a.repeats)
    if a.kidnap_data:
        res["kidnap"] = kidnapped(a.kidnap_map or a.map, a.kidnap_data, a.seed)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
