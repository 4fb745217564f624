"""Ablation of LocalizeParams.filter.off_path: the particles' off-path penalty (2 spacings) or None.

    python evaluation/ablations/off_path/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.  The table of README.md: ``--worlds
office,outdoor,campus --levels 0.3,0.6 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("filter.off_path", (None, 2.0), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
