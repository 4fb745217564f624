"""Ablation of LocalizeParams.plain_match: the matched frame of a clean view by robust
(None) or plain projection, quantile 0.95 or 0.99.

    python evaluation/ablations/plain_match/run.py [--worlds ...] [--seeds N] [--levels ...]

``hierarchy`` and the filter at 0% occlusion.  The table of README.md: ``--worlds
office,outdoor,campus --levels 0 --seeds 1``; the frames right away from teleports
``--methods filter --kidnaps 4 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("hierarchy", "filter"), levels=(0.0,), seeds=1)
    run_ablation("plain_match", (None, 0.95, 0.99), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
