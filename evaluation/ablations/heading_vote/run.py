"""Ablation of LocalizeParams.filter.heading.vote: the startup heading vote off (0) and on (6).

    python evaluation/ablations/heading_vote/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion; a run that reports a kidnapping shows in the
``kidnap flags`` column.  The record of README.md: ``--worlds office --levels 0.6
--first-seed 24 --seeds 24`` (seed 39).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.heading.vote", (0, 6), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
