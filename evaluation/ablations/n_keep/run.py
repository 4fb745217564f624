"""Ablation of ProjectionParams.n_keep (the localizer's): 2 or 3 hypotheses refitted.

    python evaluation/ablations/n_keep/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion.  The record of README.md: ``--worlds office --levels 0.6
--seeds 96``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("projection.n_keep", (2, 3), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
