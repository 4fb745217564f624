"""Ablation of LocalizeParams.filter.relocalize_surprise: relocalization on every frame (1) or on
frames explained like 99% of the training images.

    python evaluation/ablations/relocalize_surprise/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion.  The record of README.md: ``--worlds office,campus --levels
0.6 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("filter.relocalize_surprise", (1.0, 0.99), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
