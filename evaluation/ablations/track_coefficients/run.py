"""Ablation of LocalizeParams.filter.track_coefficients: the previous frame's coefficients as a
hypothesis.

    python evaluation/ablations/track_coefficients/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The table of README.md: ``--worlds office --levels
0.6 --seeds 96``, ``--worlds outdoor --levels 0.6 --seeds 48``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.track_coefficients", (False, True), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
