"""The loop check as a safeguard (Štivec et al. Sect. 2.3, "Loop closing"; ``hierloc
check-loops``), measured on simulated worlds with ground truth.

For every world (a dataset folder and the map built from it):

1. ``--inject-false N``: the map's own closures plus N perceptual-aliasing false closures
   (:func:`hierloc.posegraph.aliasing_closures`: the pairs most alike in the global eigenspace
   among those truly >= 2 m and 30 frames apart); the share of the true closures (<= 0.5 m)
   kept, of the injected ones rejected, and the precision of the accepted ones.
2. ``--closures FILE.csv``: a file mixing true revisits (for every aspect and pair of its
   passes, the cross-pass frame pairs truly at most 0.3 m apart whose images are the most
   alike, at most ``--file-true`` of them) and the N aliasing pairs, written to a CSV and read
   back as the command does; the same three figures for the file's closures.
3. ``--apply``: the map with ``--false-merges`` false merges planted (pairs of one aspect truly
   >= 1 m apart, most alike in the global eigenspace, added to the aspect's merged and
   loop-closing pairs and the aspect laid out again with them pulled together), checked and
   applied; its layout quality (:func:`hierloc.evaluate.layout.layout_quality`) against the
   clean map's.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/loop_check_eval.py \\
        --world office /tmp/data/office /tmp/models/office.hmap [--world ...] \\
        [--inject 20] [--false-merges 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import tempfile
from pathlib import Path

import numpy as np

from hierloc.data import read_dataset
from hierloc.evaluate.layout import layout_quality, pass_labels, training_truth
from hierloc.hmap import BottomLevel, HierarchicalMap
from hierloc.loops import apply_loop_check, check_map_loops, read_closures
from hierloc.posegraph import aliasing_closures
from hierloc.topology import ForceParams, bottom_springs, layout, same_place


def true_revisits(hmap, truth, limit, near_m=0.3):
    """Cross-pass frame pairs of one aspect truly within ``near_m``, the most alike in the
    global eigenspace first (one per frame), at most ``limit``: frame rows (k, 2)."""
    g = np.asarray(hmap.global_coeffs)
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    found = []
    for asp in hmap.aspects:
        idx = np.array([pos_of[int(f)] for f in asp.members])
        if idx.size < 2:
            continue
        lab = pass_labels(asp.members, 3)
        d = np.linalg.norm(truth[idx][:, None] - truth[idx][None], axis=2)
        app = np.linalg.norm(g[idx][:, None] - g[idx][None], axis=2)
        ok = (lab[:, None] != lab[None]) & (d <= near_m)
        for i in range(idx.size):
            js = np.flatnonzero(ok[i])
            js = js[js > i]
            if js.size:
                j = js[np.argmin(app[i, js])]
                found.append((app[i, j], int(asp.members[i]), int(asp.members[j])))
    found.sort()
    step = max(1, len(found) // max(limit, 1))
    return np.array([[a, b] for _, a, b in found[::step][:limit]], np.int64).reshape(-1, 2)


def plant_false_merges(hmap, truth, k, min_dist=1.0, seed=0):
    """A copy of ``hmap`` with ``k`` false merges: pairs of one aspect truly >= ``min_dist``
    apart and most alike in the global eigenspace, added to the aspect's loop-closing springs
    (zero rest length) and merged pairs, the aspect laid out again with them.  Returns (map,
    frame rows (k, 2) of the planted pairs)."""
    g = np.asarray(hmap.global_coeffs)
    pos_of = {int(f): kk for kk, f in enumerate(hmap.frames)}
    cands = []
    for a, asp in enumerate(hmap.aspects):
        idx = np.array([pos_of[int(f)] for f in asp.members])
        if idx.size < 4:
            continue
        try:
            pr = aliasing_closures(min(k, idx.size), g[idx], truth[idx], min_dist=min_dist,
                                   min_sep_frames=1, suppress=3)
        except Exception:                       # noqa: BLE001 (too few far pairs here)
            continue
        for u, v in pr:
            cands.append((float(np.linalg.norm(g[idx[u]] - g[idx[v]])), a, int(u), int(v)))
    cands.sort()
    chosen = cands[:k]
    out = copy.deepcopy(hmap)
    force = ForceParams()
    planted = []
    for a in sorted({c[1] for c in chosen}):
        bl = out.bottom[a]
        extra = np.array([[u, v] for _, aa, u, v in chosen if aa == a], np.int64)
        springs, lengths = bottom_springs(hmap, a)
        lp = np.concatenate([np.asarray(springs, np.int64).reshape(-1, 2), extra])
        ll = np.concatenate([np.zeros(len(springs)) if lengths is None else lengths,
                             np.zeros(len(extra))])
        lay = layout(len(bl.positions), bl.edges, bl.headings, lp, force, seed,
                     loop_lengths=ll)
        merged = np.unique(np.sort(np.concatenate([lay.merged, extra]), axis=1), axis=0)
        out.bottom[a] = BottomLevel(lay.positions, bl.edges, bl.headings, merged,
                                    same_place(lp, ll))
        planted += [[int(out.aspects[a].members[u]), int(out.aspects[a].members[v])]
                    for u, v in extra]
    return out, np.array(planted, np.int64).reshape(-1, 2)


def _gt(doc, source=None):
    gt = doc["summary"]["ground_truth"]
    if source is None:
        return {"true_kept": gt["true_accepted_rate"], "true": gt["true_candidates"],
                "injected_rejected": gt["injected_rejected_rate"], "injected": gt["injected"],
                "precision": gt["precision"]}
    s = gt["by_source"][source]
    return {"true_kept": s["true_accepted_rate"], "true": s["true"],
            "false_rejected": s["false_rejected_rate"], "false": s["n"] - s["true"],
            "precision": s["precision"]}


def _q(hmap, truth):
    s = layout_quality(hmap, truth)["summary"]
    return {k: s[k] for k in ("top_residual", "bottom_residual_median",
                              "bottom_residual_weighted", "merge_precision", "merge_recall")}


def evaluate(name, data, model, inject, file_true, false_merges):
    hmap = HierarchicalMap.load(model)
    ds = read_dataset(data, load_images=False)
    truth = training_truth(hmap, ds)
    out = {"world": name}
    rep = check_map_loops(hmap, ds, inject_false=inject)
    out["inject"] = _gt(rep.document)
    # --closures: true revisits and aliasing pairs in one file, read back as the command does
    alias = aliasing_closures(inject, hmap.global_coeffs, truth, min_dist=2.0,
                              min_sep_frames=30)
    rows = np.asarray(hmap.frames)
    mixed = np.concatenate([true_revisits(hmap, truth, file_true), rows[alias]])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "closures.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["a", "b"])
            w.writerows(mixed.tolist())
        closures = read_closures(path, hmap.frames)
    rep_f = check_map_loops(hmap, ds, closures=closures)
    out["file"] = _gt(rep_f.document, "file")
    # --apply on a map with planted false merges
    bad, planted = plant_false_merges(hmap, truth, false_merges)
    rep_b = check_map_loops(bad, ds)
    fixed, record = apply_loop_check(bad, rep_b)
    undone = {tuple(sorted(p)) for p in record["merges_undone"]}
    out["apply"] = {"planted": int(len(planted)),
                    "planted_undone": int(sum(tuple(sorted(p)) in undone for p in
                                              planted.tolist())),
                    "merges_undone": len(record["merges_undone"]),
                    "aspects_relaid": len(record["aspects_relaid"]),
                    "clean": _q(hmap, truth), "corrupted": _q(bad, truth),
                    "applied": _q(fixed, truth)}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", nargs=3, action="append", required=True,
                    metavar=("NAME", "DATA", "MODEL"), help="a world: name, dataset, map")
    ap.add_argument("--inject", type=int, default=20, help="aliasing closures (default 20)")
    ap.add_argument("--file-true", type=int, default=30,
                    help="true revisits in the --closures file (default 30)")
    ap.add_argument("--false-merges", type=int, default=10,
                    help="false merges planted for --apply (default 10)")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    args = ap.parse_args()
    res = []

    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    for name, data, model in args.world:
        r = evaluate(name, data, model, args.inject, args.file_true, args.false_merges)
        res.append(r)
        i, fl, a = r["inject"], r["file"], r["apply"]
        print(f"{name:10s} inject: true kept {f(i['true_kept'])} (of {i['true']}), injected "
              f"rejected {f(i['injected_rejected'])} (of {i['injected']}), precision "
              f"{f(i['precision'])}")
        print(f"{'':10s} file:   true kept {f(fl['true_kept'])} (of {fl['true']}), false "
              f"rejected {f(fl['false_rejected'])} (of {fl['false']}), precision "
              f"{f(fl['precision'])}")
        c, b, x = a["clean"], a["corrupted"], a["applied"]
        print(f"{'':10s} apply:  {a['planted_undone']} of {a['planted']} planted merges undone "
              f"({a['merges_undone']} undone in all); bottom residual median / weighted "
              f"clean {f(c['bottom_residual_median'])} / {f(c['bottom_residual_weighted'])}, "
              f"corrupted {f(b['bottom_residual_median'])} / "
              f"{f(b['bottom_residual_weighted'])}, applied {f(x['bottom_residual_median'])} / "
              f"{f(x['bottom_residual_weighted'])}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
