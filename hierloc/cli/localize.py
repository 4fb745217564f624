"""``hierloc localize``: every frame of a dataset localized in a map (Štivec et al.,
Sect. 3.2)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hierloc.cli.args import METHODS, int_at_least

__all__ = ["register"]


def cmd_localize(args) -> int:
    from hierloc.evaluate.perturb import occlusion
    from hierloc.localize.io import format_summary, localize_dataset

    # the localizer and the occlusion draw from separate streams of one seed
    s_occ = np.random.SeedSequence(int(args.seed)).spawn(2)[1]
    perturb = occlusion(args.occlusion, args.occlusion_fill, np.random.default_rng(s_occ))
    res = localize_dataset(args.model, args.dataset, args.method, split=args.split,
                           seed=args.seed, limit=args.limit, output=args.output,
                           progress=sys.stderr.isatty(), perturb=perturb,
                           illumination=args.illumination, batch=args.batch)
    print(format_summary(res, args.method))
    return 0


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {v}")
    return v


def register(sub) -> None:
    """Add the localization sub-commands to the sub-command action ``sub``."""
    c = sub.add_parser(
        "localize", help="localize every frame of a dataset in a map",
        description=(
            "Localize every frame of a dataset split in a model, each view aligned by the "
            "visual compass first (Štivec et al., Sect. 3.2): 'global' projects it into one "
            "global eigenspace, 'global-robust' does so with robust coefficients (Jogan et "
            "al., Sect. 3.2), 'hierarchy' picks the aspect whose eigenspace reconstructs it "
            "best and then the nearest training frame inside it, 'filter' tracks the aspect "
            "over time with the odometry (a Bayesian filter that also flags kidnapping; on "
            "appearance alone when the dataset has no odometry), 'spinning' matches the view "
            "against every training view at every rotation in the eigenspace of spinning images "
            "without the compass (Jogan et al., Sect. 3.1).  "
            "Writes OUT.csv with the columns frame, aspect, matched_frame, heading (radians), "
            "confidence, and for the filter aspect_posterior and kidnapped.  When the dataset "
            "and the model have ground truth, prints the share of correct aspects and the "
            "position error in metres."),
        epilog=("examples:\n"
                "  hierloc localize office.hmap office-run -o office-loc.csv\n"
                "  hierloc localize office.hmap office-run --method filter --occlusion 0.3 "
                "-o occluded.csv"))
    c.add_argument("model", type=Path, help="model file (.hmap) to localize in")
    c.add_argument("dataset", type=Path,
                   help="dataset folder whose frames are localized (same camera as the model)")
    c.add_argument("--split", choices=("train", "test"), default="test",
                   help="the frames localized: train or test (default %(default)s)")
    c.add_argument("--method", choices=METHODS, default="hierarchy",
                   help="global, global-robust, hierarchy, filter or spinning (default "
                        "%(default)s)")
    c.add_argument("--illumination", choices=("model", "none", "filtered"), default="model",
                   help="model: what the model records (hierloc build --illumination); "
                        "filtered: fit every view's light robustly on the filtered view and "
                        "divide it out first; none: localize the views as they are (default "
                        "%(default)s)")
    c.add_argument("--occlusion", type=_fraction, default=0.0, metavar="F",
                   help="cover the fraction F in [0, 1) of each image with random rectangles "
                        "before localizing it (default %(default)s)")
    c.add_argument("--occlusion-fill", choices=("const", "noise"), default="const",
                   help="const: one random grey level per rectangle; noise: random pixels "
                        "(default %(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the localizer and of the occlusion; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--batch", action="store_true",
                   help="hierarchy, global, global-robust: localize the frames in blocks "
                        "(the compass, the recognition of the map's own views and the plain "
                        "errors of a block at once), with the same results as frame by frame; "
                        "the filter and spinning ignore it")
    c.add_argument("--limit", type=int_at_least("--limit", 1), default=None, metavar="N",
                   help="stop after the first N frames of the split (default: all)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.csv",
                   help="results file to write, one row per localized frame")
    c.set_defaults(func=cmd_localize)
