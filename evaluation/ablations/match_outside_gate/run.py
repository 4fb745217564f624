"""Ablation of LocalizeParams.filter.heading.match_outside_gate: 0 (hard gate), 0.6 and 1 (no gate).

    python evaluation/ablations/match_outside_gate/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion.  The record of README.md: ``--worlds office,outdoor
--levels 0.6 --seeds 1``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("filter.heading.match_outside_gate", (0.0, 0.6, 1.0), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
