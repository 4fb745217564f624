"""Layouts of the ablation of LoopParams.tie_pieces: the pieces of an aspect's layout left
apart (0) or tied along the minimum spanning tree of their most alike images, within 1.0 /
1.25 / 1.5 / 2.0 times the tree edge's ratio.

    OPENBLAS_NUM_THREADS=1 python evaluation/ablations/tie_pieces/relayout.py \\
        --world NAME DATA MODEL [--world ...] [--json out.json]

Every map is laid out again from its own aspects, compass headings and global eigenspace
(``evaluation/layout_ablation.py``'s ``relayout``; no other stage re-run), once per setting,
and scored by :func:`hierloc.evaluate.layout.layout_quality` against the dataset's ground
truth.  The table of README.md: the tune worlds indoor-0, indoor-1, outdoor-0, outdoor-1,
mixed-0, mixed-1 (``hierloc simulate FAMILY-N DATA``, ``hierloc build DATA -o MODEL``).
"""

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from layout_ablation import relayout  # noqa: E402

from hierloc.data import read_dataset  # noqa: E402
from hierloc.evaluate.layout import layout_quality  # noqa: E402
from hierloc.hmap import HierarchicalMap  # noqa: E402
from hierloc.topology import ForceParams, LoopParams  # noqa: E402

VALUES = (0.0, 1.0, 1.25, 1.5, 2.0)
KEYS = ("top_residual", "bottom_residual_median", "bottom_residual_weighted",
        "one_piece_rate", "merge_precision", "merge_recall")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", nargs=3, action="append", required=True,
                    metavar=("NAME", "DATA", "MODEL"), help="a world: name, dataset, map")
    ap.add_argument("--json", default=None, help="write every row to this JSON file")
    args = ap.parse_args(argv)
    rows = []
    for name, data, model in args.world:
        hmap = HierarchicalMap.load(model)
        ds = read_dataset(data, load_images=False)
        where = {int(r): k for k, r in enumerate(ds.index)}
        truth = ds.poses[[where[int(fr)] for fr in hmap.frames], :2]
        for v in VALUES:
            t0 = time.perf_counter()
            m = relayout(hmap, ForceParams(), replace(LoopParams(), tie_pieces=v), "global")
            q = layout_quality(m, truth)
            s = q["summary"]
            lp = sum(a["loop_pairs"] for a in q["aspects"])
            lpc = sum(a["loop_pairs_correct"] for a in q["aspects"])
            row = {"world": name, "tie_pieces": v, "seconds": time.perf_counter() - t0,
                   "loop_pairs": lp, "loop_pair_precision": lpc / lp if lp else None,
                   **{k: s[k] for k in KEYS}}
            rows.append(row)
            print(f"{name:10s} tie {v:4.2f} " + " ".join(
                f"{k} {'n/a' if row[k] is None else format(row[k], '.3f')}"
                for k in (*KEYS, "loop_pair_precision")), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
