"""Ablation of LocalizeParams.filter.motion: the particles' motion noise, default and tighter.

    python evaluation/ablations/motion_noise/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 60% occlusion: the default ``MotionNoise()``, length 5%, jitter 0.01 m, and
both.  The record of README.md: ``--worlds office --levels 0.6 --seeds 24``.
"""

import sys
from pathlib import Path

from hierloc.bayes import MotionNoise

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.6,))
    run_ablation("filter.motion", (MotionNoise(), MotionNoise(length_sigma=0.05),
                            MotionNoise(position_sigma=0.01),
                            MotionNoise(length_sigma=0.05, position_sigma=0.01)), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
