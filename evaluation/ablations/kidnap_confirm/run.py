"""Ablation of LocalizeParams.filter.kidnap.confirm: a kidnapping reported at once or one frame
later.

    python evaluation/ablations/kidnap_confirm/run.py [--worlds ...] [--seeds N] [--levels ...]

Without teleports the column that matters is ``kidnap flags`` (every flag is a false
alarm); ``--kidnaps 4`` adds the kidnapped-robot figures.  The record of README.md:
``--worlds office,outdoor,campus --levels 0.45,0.6 --seeds 24``, and ``--kidnaps 4
--levels 0 --seeds 3``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.45, 0.6))
    run_ablation("filter.kidnap.confirm", (False, True), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
