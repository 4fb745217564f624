"""Ablation of LocalizeParams.filter.kidnap.window: 1, 3 and 5 frames.

    python evaluation/ablations/kidnap_window/run.py [--worlds ...] [--seeds N] [--levels ...]

The filter at 0% occlusion on the test run with 4 teleports.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import guard, parse_args, run_ablation  # noqa: E402


def main(argv=None) -> int:
    args = parse_args(argv, __doc__, methods=("filter",), levels=(0.0,), kidnaps=4)
    run_ablation("filter.kidnap.window", (1, 3, 5), **args)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))
