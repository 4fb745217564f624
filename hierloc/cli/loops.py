"""``hierloc check-loops``: the map's loop closures checked in a gtsam pose graph
(Štivec et al., Sect. 2.3)."""

from __future__ import annotations

from pathlib import Path

from hierloc._util import HierlocError
from hierloc.cli.args import int_at_least
from hierloc.cli.common import load_map as _load_map

__all__ = ["register"]


def cmd_check_loops(args) -> int:
    import importlib.util
    import json

    from hierloc.data import read_dataset
    from hierloc.loops import apply_loop_check, check_map_loops, read_closures

    m = _load_map(args.model)
    if args.apply and args.output is None:
        raise HierlocError("--apply writes a new model: name it with -o MODEL2.hmap")
    if args.apply and args.output.suffix != ".hmap":
        raise HierlocError(f"-o: with --apply the output is a model file ending in .hmap, got "
                           f"{args.output}")
    closures = None if args.closures is None else read_closures(args.closures, m.frames)
    if importlib.util.find_spec("gtsam") is None:
        raise HierlocError("the pose-graph check needs gtsam: pip install hierloc[posegraph]")
    ds = read_dataset(args.dataset, load_images=False)
    rep = check_map_loops(m, ds, inject_false=args.inject_false, seed=args.seed,
                          closures=closures)
    doc = rep.document
    record = None
    if args.apply:
        new, record = apply_loop_check(m, rep, seed=args.seed)
        new.save(args.output)
    elif args.output is not None:
        from hierloc._util import atomic_dir
        from hierloc.loops import plot_layout_comparison

        with atomic_dir(args.output, "loop check") as tmp:
            (tmp / "report.json").write_text(json.dumps(doc, indent=1) + "\n")
            plot_layout_comparison(m, rep, tmp / "posegraph.png")
    if args.json:
        print(json.dumps(doc if record is None else {**doc, "applied": record}, indent=1))
        return 0
    s = doc["summary"]
    acc = sum(c["accepted"] for c in doc["closures"])
    print(f"closures     {len(doc['closures'])} checked, {acc} accepted")
    by = {}
    for c in doc["closures"]:
        t = by.setdefault(c["source"], [0, 0])
        t[0] += 1
        t[1] += c["accepted"]
    for k, (n, a) in by.items():
        print(f"  {k:12s} {a}/{n} accepted")
    lay = s["layout"]["mean_rmse_m"]
    if lay is not None:
        print(f"layout       force-model layouts vs optimized trajectory: RMSE {lay:.3f} m "
              "(mean over aspects, after similarity alignment)")
    gt = s.get("ground_truth")
    if gt:
        def pct(v):
            return "n/a" if v is None else f"{100 * v:.1f}%"

        print(f"ground truth true closures accepted {pct(gt['true_accepted_rate'])} "
              f"(of {gt['true_candidates']}), injected rejected "
              f"{pct(gt['injected_rejected_rate'])} (of {gt['injected']}), precision "
              f"{pct(gt['precision'])}")
        if "file" in gt["by_source"]:
            f = gt["by_source"]["file"]
            print(f"  --closures true accepted {pct(f['true_accepted_rate'])} (of {f['true']}), "
                  f"false rejected {pct(f['false_rejected_rate'])} (of {f['n'] - f['true']}), "
                  f"precision {pct(f['precision'])}")
    pr = s.get("place_recognition")
    if pr:
        def num(v):
            return "n/a" if v is None else f"{v:.2f}"

        print(f"place recog. closures by appearance: AP {num(pr['average_precision'])}, "
              f"recall at 100% precision {num(pr['recall_at_100_precision'])} "
              f"({pr['n_correct']} of {pr['n']} within {pr['threshold_m']:g} m); "
              f"revisiting frames found: recall@1 {num(pr['recall@1'])}, @5 "
              f"{num(pr['recall@5'])}, @10 {num(pr['recall@10'])} (of "
              f"{pr['n_with_positive']})")
    if record is not None:
        print(f"applied      {len(record['merges_undone'])} merges undone, "
              f"{len(record['closures_added'])} closures added "
              f"({len(record['closures_skipped_across_aspects'])} across aspects skipped), "
              f"{len(record['aspects_relaid'])} aspects laid out again")
        print(f"wrote {args.output}")
    elif args.output is not None:
        print(f"wrote {args.output}/report.json and posegraph.png")
    return 0


# ---------------------------------------------------------------------------- parser


def register(sub) -> None:
    """Add the loop-check sub-commands to the sub-command action ``sub``."""
    c = sub.add_parser(
        "check-loops", help="check the map's loop closures in a gtsam pose graph",
        description=(
            "Check the loop closures of a map (Štivec et al., Sect. 2.3: the node pairs the "
            "force model merged, and the revisits that share an aspect), and any candidate "
            "closures of a --closures file, in a gtsam pose graph of the dataset's odometry "
            "and the compass headings: each closure is accepted or rejected, and the "
            "force-model layouts are compared with the optimized trajectory (RMSE in metres "
            "after a similarity alignment).  With ground truth it also reports how many true "
            "closures (within 0.5 m) were accepted and how many injected false ones "
            "(--inject-false: perceptual aliasing, the pairs that look most alike among those "
            "truly 2 m apart) were rejected.  With --apply it writes a new model (-o "
            "MODEL2.hmap) in which the rejected merges are undone, the accepted --closures "
            "are loop-closing forces, and the aspects that changed are laid out again; "
            "'hierloc info --json' of that model lists what changed (info.loop_checks).  "
            "Needs gtsam (pip install hierloc[posegraph]) and a dataset with odometry."),
        epilog=("examples:\n"
                "  hierloc check-loops office.hmap office-run\n"
                "  hierloc check-loops office.hmap office-run --inject-false 20 -o loops\n"
                "  hierloc check-loops office.hmap office-run --closures other.csv\n"
                "  hierloc check-loops office.hmap office-run --apply -o office-checked.hmap"))
    c.add_argument("model", type=Path, help="model file (.hmap) whose closures are checked")
    c.add_argument("dataset", type=Path,
                   help="the dataset the model was built from (its odometry is used)")
    c.add_argument("--closures", type=Path, default=None, metavar="FILE.csv",
                   help="also check these candidate closures: a CSV file with columns a,b "
                        "(frame indices, rows of frames.csv), e.g. another place-recognition "
                        "system's output")
    c.add_argument("--inject-false", type=int_at_least("--inject-false", 0), default=0,
                   metavar="N",
                   help="add N perceptual-aliasing false closures (the most alike pairs among "
                        "those truly far apart; needs ground truth) to measure how well they "
                        "are rejected (default %(default)s)")
    c.add_argument("--seed", type=int_at_least("--seed", 0), default=0,
                   help="seed of the layouts --apply anneals again; an integer >= 0 (default "
                        "%(default)s)")
    c.add_argument("--apply", action="store_true",
                   help="write a new model (-o MODEL2.hmap) with the verdicts applied")
    c.add_argument("--json", action="store_true",
                   help="print the whole JSON document instead of the summary")
    c.add_argument("-o", "--output", type=Path, default=None, metavar="PATH",
                   help="with --apply: the new model file (.hmap); otherwise a folder for "
                        "report.json and posegraph.png (default: write nothing)")
    c.set_defaults(func=cmd_check_loops)
