"""Ablation of LocalizeParams.filter.overlap_reach: the overlap report off (0), 1 and 2.

    python evaluation/ablations/overlap_reach/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 0% occlusion (occluded views are not clean and keep the particles' frame).
The table of README.md: ``--worlds office,outdoor,campus --levels 0 --seeds 1``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.0,), seeds=1)
    run_ablation("filter.overlap_reach", (0.0, 1.0, 2.0), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
