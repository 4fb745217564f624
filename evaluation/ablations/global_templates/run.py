"""Ablation of LocalizeParams.align.global_templates: 0, 16, 64 and 128 global templates.

    python evaluation/ablations/global_templates/run.py [--worlds ...] [--seeds N] [--levels ...]

``global-robust`` and ``hierarchy`` at 30, 45 and 60% occlusion, one seed.  The table of
README.md: ``--worlds office,outdoor,campus --levels 0,0.3,0.45,0.6 --seeds 1`` (hierarchy,
every frame) and ``--methods global-robust --every 2 --levels 0.3,0.45,0.6 --seeds 1``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("global-robust", "hierarchy"),
                      levels=(0.3, 0.45, 0.6), seeds=1)
    run_ablation("align.global_templates", (0, 16, 64, 128), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
