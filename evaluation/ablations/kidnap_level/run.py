"""Ablation of LocalizeParams.filter.kidnap.level: 0.5 or 0.99.

    python evaluation/ablations/kidnap_level/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion without teleports (every flag a false alarm); ``--kidnaps 4
--levels 0`` for the teleports.  The record of README.md: ``--worlds
office,outdoor,campus --levels 0.6 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("filter.kidnap.level", (0.5, 0.99), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
