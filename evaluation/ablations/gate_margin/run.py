"""Ablation of LocalizeParams.filter.heading.gate_margin (0, 0.65) and of the heading gate itself.

    python evaluation/ablations/gate_margin/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 45 and 60% occlusion: ``gate_margin`` 0 (a hard gate) against 0.65, then
``heading_gate`` None (no gate) against 6 columns.  ``--kidnaps 4`` gives the
re-localization after teleports.  The record of README.md: ``--worlds office --levels
0.45,0.6``; ``--worlds office,outdoor,campus --kidnaps 4 --levels 0``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.45, 0.6))
    run_ablation("filter.heading.gate_margin", (0.0, 0.65), **args)
    run_ablation("filter.heading.gate", (None, 6.0), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
