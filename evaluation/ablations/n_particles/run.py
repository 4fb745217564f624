"""Ablation of LocalizeParams.filter.n_particles: 150 to 1000 particles.

    python evaluation/ablations/n_particles/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion.  The record of README.md: ``--worlds office --levels 0.6
--seeds 12`` (and ``--seeds 96`` for 600).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("filter.n_particles", (150, 220, 300, 500, 600, 1000), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
