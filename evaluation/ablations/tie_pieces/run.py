"""Ablation of LoopParams.tie_pieces: an aspect's layout pieces left apart (0) or tied along
the minimum spanning tree of their most alike images, the most alike pair alone (1) or the
pairs within 1.25 / 1.5 / 2 times its ratio.

    python evaluation/ablations/tie_pieces/run.py [--worlds ...] [--seeds N] [--levels ...]

Every value builds its own map; the maps' table gives the bottom-level layouts' residual and
pieces (``hierloc evaluate layout``), the localization table the filter, whose particles
move on those layouts, at 30 and 60% occlusion.  The layout table of README.md was measured
by ``evaluation/layout_ablation.py --settings "tie pieces"`` (every map laid out again from
its own aspects).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6), seeds=1)
    run_ablation("build.loop.tie_pieces", (0.0, 1.0, 1.25, 1.5, 2.0), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
