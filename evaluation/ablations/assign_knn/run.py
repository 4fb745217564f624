"""Ablation of AspectParams.assign.knn: final clusters off (0), 6, 9 and 12 neighbours.

    python evaluation/ablations/assign_knn/run.py [--worlds ...] [--seeds N] [--levels ...]

Every value builds its own map; the table gives the share of cross-pass pairs sharing an
aspect and ``hierarchy``'s correct aspect at 0% occlusion.  The table of README.md:
``--worlds office,outdoor,campus --seeds 1 --levels 0``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("hierarchy",), levels=(0.0,), seeds=1)
    run_ablation("build.aspects.assign.knn", (0, 6, 9, 12), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
