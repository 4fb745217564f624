"""Ablation of LocalizeParams.filter.relocalize: the particles' relocalization mixture off (0) or
1e-3.

    python evaluation/ablations/relocalize/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 0% occlusion; the column that matters is the right-place rate.  The record
of README.md: ``--worlds office,outdoor,campus --levels 0 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.0,))
    run_ablation("filter.relocalize", (0.0, 1e-3), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
