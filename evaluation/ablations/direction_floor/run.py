"""Ablation of LocalizeParams.filter.direction_floor: the direction of travel in the transition
row (0.05) or half each way (0.5).

    python evaluation/ablations/direction_floor/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The table of README.md: ``--worlds
office,outdoor,campus --levels 0.3,0.6 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.direction_floor", (0.5, 0.05), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
