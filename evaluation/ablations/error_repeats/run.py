"""Ablation of LocalizeParams.filter.error_repeats: 1 against 3 averaged robust projections.

    python evaluation/ablations/error_repeats/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The table of README.md: ``--worlds office --levels
0.6 --seeds 24`` (and ``--first-seed 24 --seeds 72``); ``--worlds office,outdoor,campus
--levels 0,0.3,0.45,0.6 --seeds 24``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.error_repeats", (1, 3), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
