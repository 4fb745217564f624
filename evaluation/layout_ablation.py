"""Ablation of the bottom-level loop closing and the top-level edge lengths (Štivec et al.
Sect. 2.3; ``LoopParams``, ``MergeParams.ratio``, ``TopGraph.vectors``).

    OPENBLAS_NUM_THREADS=1 python evaluation/layout_ablation.py \\
        --world office DATA/office MODELS/office.hmap [--world ...] [--json out.json]

Every map is laid out again from its own aspects, compass headings and global eigenspace
(no other stage re-run), once per setting, and scored by
:func:`hierloc.evaluate.layout.layout_quality` against the dataset's ground truth: top-level
residual, bottom-level residual (median aspect / weighted by members), aspects in one piece,
layouts converged, merges (precision / recall), and the precision of the loop pairs.

Measured on the tune worlds office, outdoor, campus, indoor-0, outdoor-0, mixed-0 (seed-0
datasets, seed-0 maps of the build with the defaults below; residuals per world in that
order; merge precision and recall the smallest over the worlds; the default on the first
row; ``evaluation/layout_ablation.py --world office DATA/office MAPS/office.hmap ...``):

Bottom-level residual, median aspect and weighted by members, then merges precision /
recall:

    setting                        median aspect                   weighted by members
    default (ratio 3, rest, m 0.5) .24 .05 .05 .24 .12 .12  .34 .09 .06 .36 .34 .18  1.00/.44
    paper test, aspect coeffs,     .48 .05 .05 .44 .17 .35  .49 .10 .07 .50 .37 .30   .97/.00
      merge 0.25 (the former loop closing)
    passes in aspect coefficients  .46 .05 .05 .30 .25 .23  .48 .10 .07 .46 .41 .27   .93/.87
    zero rest length, merge 0.25   .34 .05 .05 .30 .23 .28  .38 .10 .07 .42 .39 .27   .99/.82
    zero rest length, merge 0.5    .38 .05 .05 .41 .24 .39  .46 .12 .08 .48 .41 .33   .90/.93
    ratio 2                        .30 .05 .05 .28 .12 .19  .41 .09 .06 .41 .34 .21  1.00/.43
    ratio 4                        .24 .05 .05 .18 .12 .11  .32 .09 .06 .33 .35 .16   .98/.45
    merge 0.25                     .22 .05 .05 .15 .12 .11  .31 .07 .06 .31 .34 .15  1.00/.00
    merge 1.0                      .40 .05 .05 .33 .23 .18  .41 .11 .07 .50 .39 .25   .90/.80

Top level, the edges along their vectors (the default) or unit edges along the transition
headings: 0.12 / 0.05 / 0.03 / 0.25 / 0.24 / 0.06 against 0.10 / 0.17 / 0.18 / 0.33 / 0.37 /
0.26.  Merging at 0.25 lowers the residuals a little more but merges almost nothing on
office and campus (recall 0.02 and 0); ratio 4 is as good on the residuals and keeps more
false loop pairs (their precision 0.94 on mixed-0, against 0.97 at 3); the default keeps
ratio 3 and merge 0.5.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from hierloc.build import motion_headings
from hierloc.data import read_dataset
from hierloc.evaluate.layout import layout_quality
from hierloc.hmap import BottomLevel, HierarchicalMap
from hierloc.topology import (
    ForceParams,
    LoopParams,
    MergeParams,
    bottom_graph,
    hierarchical_layout,
    layout,
)

DEFAULT = (ForceParams(), LoopParams())
SETTINGS = {
    "default (passes, rest lengths, merge 0.5)": DEFAULT + ("global", True),
    "paper test (sequence), aspect coefficients, merge 0.25": (
        ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(method="sequence"), "aspect",
        True),
    "passes in the aspect coefficients": DEFAULT + ("aspect", True),
    "passes, zero rest length (eq. 6), merge 0.25": (
        ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(rest_lengths=False), "global",
        True),
    "passes, zero rest length (eq. 6), merge 0.5": (
        ForceParams(), LoopParams(rest_lengths=False), "global", True),
    "ratio 2": (ForceParams(), LoopParams(ratio=2.0), "global", True),
    "ratio 4": (ForceParams(), LoopParams(ratio=4.0), "global", True),
    "merge 0.25": (ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(), "global", True),
    "merge 1.0": (ForceParams(merge=MergeParams(ratio=1.0)), LoopParams(), "global", True),
    "top level: unit edges": DEFAULT + ("global", False),
}


def relayout(hmap, force, loop, space, top_vectors, max_gap=3):
    """A copy of ``hmap`` laid out again with these settings."""
    import copy

    m = copy.deepcopy(hmap)
    motion = motion_headings(m.headings, m.odometry)
    app = (np.asarray(m.global_coeffs) if space == "global" else
           {a.id: np.asarray(a.coeffs) for a in m.aspects})
    hl = hierarchical_layout(m.aspect_of_frame, motion, app, force, 0, loop=loop,
                             max_gap=max_gap)
    top = hl.top
    if not top_vectors:
        top = layout(len(hl.graph.nodes), hl.graph.edge_index, hl.graph.headings, None, force,
                     0)
    m.top_positions = np.zeros((m.n_aspects, 2))
    m.top_positions[hl.graph.nodes] = top.positions
    for a in range(m.n_aspects):
        mem = np.flatnonzero(m.aspect_of_frame == a)
        e, hd = bottom_graph(mem, motion, max_gap)
        m.bottom[a] = BottomLevel(hl.bottom[a].positions, e, hd, hl.bottom[a].merged,
                                  hl.loops[a])
    if isinstance(m.params, dict):
        # the springs a quality measure recomputes (topology.bottom_springs) are this
        # setting's, not those of the build
        m.params = dict(m.params, loop=dataclasses.asdict(loop))
    m.info = dict(m.info, layout_converged={
        "top": bool(top.converged), "bottom": [bool(hl.bottom[a].converged)
                                               for a in range(m.n_aspects)]})
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", nargs=3, action="append", required=True,
                    metavar=("NAME", "DATA", "MODEL"), help="a world: name, dataset, map")
    ap.add_argument("--json", default=None, help="write every row to this JSON file")
    args = ap.parse_args(argv)
    rows = []

    def f(v):
        return "  n/a" if v is None else f"{v:5.3f}"

    for name, data, model in args.world:
        hmap = HierarchicalMap.load(model)
        ds = read_dataset(data, load_images=False)
        where = {int(r): k for k, r in enumerate(ds.index)}
        truth = ds.poses[[where[int(fr)] for fr in hmap.frames], :2]
        for label, (force, loop, space, top_vectors) in SETTINGS.items():
            t0 = time.perf_counter()
            m = relayout(hmap, force, loop, space, top_vectors)
            q = layout_quality(m, truth)
            s = q["summary"]
            lp = sum(a["loop_pairs"] for a in q["aspects"])
            lpc = sum(a["loop_pairs_correct"] for a in q["aspects"])
            row = {"world": name, "setting": label, "seconds": time.perf_counter() - t0,
                   "loop_pairs": lp, "loop_pair_precision": lpc / lp if lp else None, **s}
            rows.append(row)
            print(f"{name:10s} {label:55s} top {f(s['top_residual'])} bottom "
                  f"{f(s['bottom_residual_median'])} / {f(s['bottom_residual_weighted'])} "
                  f"one piece {s['aspects_one_piece']:3d}/{s['aspects']:3d} conv "
                  f"{s['layouts_converged']}/{s['layouts']} merges {s['merged']:5d} "
                  f"prec {f(s['merge_precision'])} rec {f(s['merge_recall'])} loop-pair prec "
                  f"{f(row['loop_pair_precision'])}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
