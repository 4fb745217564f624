"""Ablation of LocalizeParams.filter.heading.kalman: the Kalman-filtered compass shift or None.

    python evaluation/ablations/heading_filter/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The table of README.md: ``--worlds
office,outdoor,campus --levels 0,0.3,0.45,0.6 --seeds 3``; ``--worlds office --levels 0.6
--seeds 12``.
"""

import sys
from pathlib import Path

from hierloc.bayes import HeadingParams

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.heading.kalman", (None, HeadingParams()), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
