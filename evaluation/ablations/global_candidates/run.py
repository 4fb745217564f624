"""Ablation of LocalizeParams.align.global_candidates: the compass alone (0) or with 4 minima.

    python evaluation/ablations/global_candidates/run.py [--worlds ...] [--seeds N] [--levels ...]

``global-robust`` without templates (``global_templates=0``, the only case the option acts
in), every other frame, one seed.  The record of README.md: ``--worlds office --levels
0.3,0.45,0.6 --seeds 1 --every 2``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("global-robust",), levels=(0.3, 0.45, 0.6), seeds=1,
                      every=2, overrides={"align.global_templates": 0})
    run_ablation("align.global_candidates", (0, 4), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
