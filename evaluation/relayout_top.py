"""The top level of built maps laid out again as ``hierloc build`` lays it out now, and its
residual against the ground truth (Štivec et al. Sect. 2.3; ``hierloc evaluate layout``).

    OPENBLAS_NUM_THREADS=1 python evaluation/relayout_top.py --run DIR [--json OUT.json]

``DIR``: an ``evaluation/generalization.py`` output folder; every ``worlds/<w>/dense`` task's
``model.hmap`` and ``data``.  The top level depends only on the aspects, the headings, the
odometry and the bottom layouts, and it feeds nothing else of the map, so laying it out
again from a stored map with the build's layout seed (``seed`` of the task) gives the top
level a build with the current code would store.  First the stored top positions are
reproduced with the edges between the visits' centroids (``top_level_graph`` without
offsets), which checks the seed; then they are laid out with the edges between the
aspects' centroids (:func:`hierloc.topology.layout_offsets`).  Used for the top level of
``evaluation/reports/report-worlds-full.md`` (its maps' top levels used the visits'
centroids).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from hierloc.build import BuildParams, motion_headings
from hierloc.data import read_dataset
from hierloc.evaluate.layout import layout_quality, training_truth
from hierloc.hmap import HierarchicalMap
from hierloc.topology import bottom_graph, top_level_graph, top_level_layout
from hierloc.topology.hierarchy import _top_layout


def top_positions(hmap, seed: int, centroids: bool = True):
    """(n_aspects, 2) top positions of ``hmap`` laid out with the build's layout seed (the
    third of ``default_rng(seed).spawn(4)``, as :func:`hierloc.build.build_map` draws it,
    whose first draw :func:`hierloc.topology.hierarchical_layout` takes as its root), and
    whether the layout converged; ``centroids=False``: the edges between the visits'
    centroids instead."""
    root = int(np.random.default_rng(seed).spawn(4)[2].integers(0, 2**63 - 1))
    lab = np.asarray(hmap.aspect_of_frame)
    motion = motion_headings(hmap.headings, hmap.odometry)
    params = BuildParams()
    if centroids:
        members = {a: np.flatnonzero(lab == a) for a in range(hmap.n_aspects)}
        edges = {a: bottom_graph(members[a], motion, params.max_gap)[0] for a in members}
        graph, top = top_level_layout(lab, motion, members,
                                      {a: hmap.bottom[a].positions for a in members}, edges,
                                      params.force, root)
    else:
        graph = top_level_graph(lab, motion)
        top = _top_layout(graph, params.force,
                          np.random.default_rng(np.random.SeedSequence(root, spawn_key=(0,))))
    pos = np.zeros((hmap.n_aspects, 2))
    pos[graph.nodes] = top.positions
    return pos, bool(top.converged)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="a generalization.py output folder")
    ap.add_argument("--json", default=None, help="write every world's figures here")
    args = ap.parse_args(argv)
    out = {}
    for task in sorted(Path(args.run).glob("worlds/*/dense")):
        if not (task / "result.json").is_file():
            continue
        world = task.parent.name
        hmap = HierarchicalMap.load(task / "model.hmap")
        seed = int(json.loads((task / "result.json").read_text())["settings"]["seed"])
        old, _ = top_positions(hmap, seed, centroids=False)
        reproduced = bool(np.allclose(old, hmap.top_positions, atol=1e-9))
        truth = training_truth(hmap, read_dataset(task / "data", load_images=False,
                                                  split="train"))
        stored = layout_quality(hmap, truth)["summary"]["top_residual"]
        hmap.top_positions, converged = top_positions(hmap, seed)
        now = layout_quality(hmap, truth)["summary"]["top_residual"]
        out[world] = {"reproduced": reproduced, "stored": stored, "centroids": now,
                      "converged": converged}
        print(f"{world:12s} stored top positions reproduced: {reproduced}; top residual "
              f"{stored:.3f} -> {now:.3f}{'' if converged else ' (not converged)'}",
              flush=True)
    if not out:
        print(f"{args.run}: no dense task with a result", file=sys.stderr)
        return 2
    vals = np.array([v["centroids"] for v in out.values()])
    print(f"mean {vals.mean():.3f} ± {vals.std(ddof=1) / np.sqrt(len(vals)):.3f} over "
          f"{len(vals)} worlds; {int((vals <= 0.15).sum())} at most 0.15")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
