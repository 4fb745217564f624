"""Ablation of LocalizeParams.temper: the filter's aspect likelihood tempered per frame.

    python evaluation/ablations/temper/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 30 and 60% occlusion.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.3, 0.6))
    run_ablation("temper", (False, True), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
