"""Ablation of LocalizeParams.kidnap_test: the augmented-MCL detector or the posterior.

    python evaluation/ablations/kidnap_test/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 0% occlusion; every flag of a run without teleports is a false alarm, and
``--kidnaps 4`` counts the teleports recovered.  The record of README.md: ``--worlds
office,outdoor,campus --levels 0 --seeds 1`` with and without ``--kidnaps 4``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.0,), seeds=1)
    run_ablation("kidnap_test", ("augmented", "posterior"), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
