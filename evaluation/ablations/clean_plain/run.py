"""Ablation of LocalizeParams.hierarchy.clean_plain: a clean view localized by plain projection.

    python evaluation/ablations/clean_plain/run.py [--worlds ...] [--seeds N] [--levels ...]

``hierarchy`` at 0 and 30% occlusion.  The table of README.md: ``--worlds
office,outdoor,campus --levels 0 --seeds 3``; ``--worlds office --levels 0.3 --seeds 12``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("hierarchy",), levels=(0.0, 0.3))
    run_ablation("hierarchy.clean_plain", (False, True), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
