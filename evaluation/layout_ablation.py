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

With the pieces of an aspect tied (``LoopParams.tie_pieces``) and the top level's edges
between the aspects' centroids (``layout_offsets``), on the tune worlds indoor-0, indoor-1,
outdoor-0, outdoor-1, mixed-0, mixed-1 (seed-0 maps; ``--world indoor-0 DATA MAP ...``;
per world in that order, then the mean; merges: the smallest precision / recall)::

    setting          top level                       bottom, weighted by members     merges
    default          .58 .09 .06 .02 .06 .27 (.180)  .21 .18 .12 .11 .16 .19 (.161)  1.00/.83
    top: visits      .65 .15 .12 .14 .23 .22 (.254)  (the same)
    top: unit edges  .56 .30 .38 .31 .28 .32 (.359)  (the same)
    ratio 2          .60 .10 .03 .02 .06 .26 (.177)  .26 .21 .11 .10 .17 .20 (.175)  1.00/.84
    ratio 4          .59 .10 .06 .02 .07 .26 (.183)  .20 .21 .12 .11 .14 .19 (.161)  1.00/.84
    merge 0.25       .65 .09 .06 .02 .06 .26 (.190)  .20 .17 .12 .10 .13 .17 (.147)  1.00/.18
    merge 1.0        .52 .08 .10 .03 .11 .25 (.181)  .35 .25 .19 .17 .21 .26 (.237)   .94/.93
    rest 0, m 0.25   .60 .08 .04 .06 .06 .24 (.182)  .30 .29 .19 .21 .25 .27 (.251)   .98/.82
    paper, m 0.25    .62 .16 .14 .17 .21 .20 (.252)  .65 .61 .29 .35 .46 .44 (.466)   .96/.00

The top level's edges between the visits' centroids (the vector from where the robot was
in one aspect to where it was in the next) pull two long aspects together when a visit only
touches one end of an aspect; between the aspects' centroids, located in every visit by
the bottom layouts, the mean top residual falls from 0.254 to 0.180 (indoor-0 stays at
0.58: an aspect there holds two places 8-9 m apart and folds the graph). Ratio and merge
stay at 3 and 0.5: ratio 4 is the same, merge 0.25 lowers the weighted residual by 0.014
and merges almost nothing (recall 0.18 against the goal of 0.5).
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
from hierloc.evaluate.layout import layout_quality, training_truth
from hierloc.hmap import BottomLevel, HierarchicalMap
from hierloc.topology import (
    ForceParams,
    LoopParams,
    MergeParams,
    bottom_graph,
    hierarchical_layout,
    layout,
    top_level_graph,
)
from hierloc.topology.hierarchy import _top_layout

DEFAULT = (ForceParams(), LoopParams())
SETTINGS = {
    "default (passes, rest lengths, merge 0.5)": DEFAULT + ("global", "aspects"),
    "paper test (sequence), aspect coefficients, merge 0.25": (
        ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(method="sequence"), "aspect",
        "aspects"),
    "passes in the aspect coefficients": DEFAULT + ("aspect", "aspects"),
    "passes, zero rest length (eq. 6), merge 0.25": (
        ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(rest_lengths=False), "global",
        "aspects"),
    "passes, zero rest length (eq. 6), merge 0.5": (
        ForceParams(), LoopParams(rest_lengths=False), "global", "aspects"),
    "ratio 2": (ForceParams(), LoopParams(ratio=2.0), "global", "aspects"),
    "ratio 4": (ForceParams(), LoopParams(ratio=4.0), "global", "aspects"),
    "merge 0.25": (ForceParams(merge=MergeParams(ratio=0.25)), LoopParams(), "global", "aspects"),
    "merge 1.0": (ForceParams(merge=MergeParams(ratio=1.0)), LoopParams(), "global", "aspects"),
    "tie pieces 0 (left apart)": (ForceParams(), LoopParams(tie_pieces=0.0), "global",
                                  "aspects"),
    **{f"tie pieces {v:g}": (ForceParams(), LoopParams(tie_pieces=v), "global", "aspects")
       for v in (1.25, 1.5, 2.0)},
    "top level: edges between the visits' centroids": DEFAULT + ("global", "visits"),
    "top level: unit edges": DEFAULT + ("global", "unit"),
}


def relayout(hmap, force, loop, space, top_mode="aspects", max_gap=3):
    """A copy of ``hmap`` laid out again with these settings.

    top_mode: ``"aspects"`` the top level as the build lays it out (edges along the vectors
    between the aspects' centroids, :func:`hierloc.topology.layout_offsets`), ``"visits"``
    the vectors between the visits' centroids (``top_level_graph`` without offsets),
    ``"unit"`` unit edges along the transition headings."""
    import copy

    m = copy.deepcopy(hmap)
    motion = motion_headings(m.headings, m.odometry)
    app = (np.asarray(m.global_coeffs) if space == "global" else
           {a.id: np.asarray(a.coeffs) for a in m.aspects})
    hl = hierarchical_layout(m.aspect_of_frame, motion, app, force, 0, loop=loop,
                             max_gap=max_gap)
    top = hl.top
    if top_mode == "visits":
        top = _top_layout(top_level_graph(m.aspect_of_frame, motion), force,
                          np.random.default_rng(0))
    elif top_mode == "unit":
        top = layout(len(hl.graph.nodes), hl.graph.edge_index, hl.graph.headings, None, force,
                     0)
    elif top_mode != "aspects":
        raise ValueError(f"top_mode must be 'aspects', 'visits' or 'unit', got {top_mode!r}")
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
    ap.add_argument("--settings", default=None,
                    help="only the settings whose label contains this text (e.g. 'top level')")
    args = ap.parse_args(argv)
    rows = []

    def f(v):
        return "  n/a" if v is None else f"{v:5.3f}"

    for name, data, model in args.world:
        hmap = HierarchicalMap.load(model)
        ds = read_dataset(data, load_images=False)
        truth = training_truth(hmap, ds)
        for label, (force, loop, space, top_mode) in SETTINGS.items():
            if args.settings and args.settings not in label:
                continue
            t0 = time.perf_counter()
            m = relayout(hmap, force, loop, space, top_mode)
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
