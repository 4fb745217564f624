"""Ablation of LocalizeParams.hierarchy.clean_full_error: a clean view's aspect by the full error.

    python evaluation/ablations/clean_full_error/run.py [--worlds ...] [--seeds N] [--levels ...]

``hierarchy`` at 0 and 30% occlusion, twice: at the defaults, where ``clean_plain``
localizes most clean views before this option is reached, and with ``clean_plain=False``
(the context of the record).  The table of README.md: ``--worlds office,outdoor,campus
--levels 0,0.3 --seeds 1``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("hierarchy",), levels=(0.0, 0.3), seeds=1)
    run_ablation("hierarchy.clean_full_error", (False, True), **args)
    run_ablation("hierarchy.clean_full_error", (False, True),
                 **{**args, "localize_overrides": {**(args["localize_overrides"] or {}),
                                                   **{"hierarchy.clean_plain": False}}})
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
