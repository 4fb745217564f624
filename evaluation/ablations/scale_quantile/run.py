"""Ablation of ProjectionParams.scale_quantile (the localizer's): 0.1, 0.15 and 0.25.

    python evaluation/ablations/scale_quantile/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The record of README.md: ``--worlds office --levels
0.6 --seeds 24``; ``--worlds office,outdoor,campus --levels 0,0.3,0.45,0.6 --seeds 24``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("projection.scale_quantile", (0.1, 0.15, 0.25), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
