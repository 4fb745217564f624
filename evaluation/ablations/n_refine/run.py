"""Ablation of ProjectionParams.n_refine (the localizer's): 1, 2 and 3 refits.

    python evaluation/ablations/n_refine/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion.  The record of README.md: ``--worlds office --levels 0.6
--seeds 24``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("projection.n_refine", (1, 2, 3), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
