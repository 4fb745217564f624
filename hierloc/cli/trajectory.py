"""``hierloc export-trajectory`` and ``hierloc evaluate trajectory``: a localization run as
TUM / KITTI trajectory files and its absolute and relative trajectory errors, with the
conventions of the ``evo`` package (:mod:`hierloc.evaluate.trajectory`)."""

from __future__ import annotations

import os
from pathlib import Path

from hierloc._util import HierlocError

__all__ = ["register", "register_evaluate", "cmd_export_trajectory", "cmd_evaluate_trajectory"]


def _resolved(p) -> Path:
    return Path(os.path.abspath(os.path.expanduser(os.fspath(p)))).resolve()


def _check_not_result(args) -> None:
    """The output must not be (or hold) the results file it reads."""
    out, res = _resolved(args.output), _resolved(args.result)
    if out == res or out in res.parents:
        what = "is" if out == res else "holds"
        raise HierlocError(f"-o: {args.output} {what} the results file {args.result}; writing "
                           "there would replace it (choose another output path)")


def cmd_export_trajectory(args) -> int:
    from hierloc.evaluate.trajectory import load_trajectories, write_trajectory

    _check_not_result(args)
    ts = load_trajectories(args.result, args.dataset, args.model)
    traj = ts.get(args.which)
    write_trajectory(args.output, traj, args.format)
    when = "t (seconds)" if ts.stamp_kind == "t" else "frame rows"
    print(f"wrote {args.output}: {len(traj)} poses of the {args.which} "
          f"({args.format.upper()}{', timestamps ' + when if args.format == 'tum' else ''})")
    notes = [n for n in ts.notes if args.which == "estimate" or n.startswith("timestamps")]
    if traj.note and traj.note not in notes:
        notes.append(traj.note)
    for n in notes:
        print(f"note: {n}")
    return 0


def cmd_evaluate_trajectory(args, write_report) -> int:
    from hierloc.evaluate.trajectory import (
        evaluate_trajectory,
        parse_deltas,
        trajectory_sections,
        write_trajectory_figures,
    )

    _check_not_result(args)
    if args.output.exists() and not args.output.is_dir():
        raise HierlocError(f"-o: {args.output} exists and is not a folder")
    deltas = parse_deltas(args.delta, args.delta_unit)
    rep = evaluate_trajectory(args.result, args.dataset, align_mode=args.align, deltas=deltas,
                              delta_unit=args.delta_unit, all_pairs=args.all_pairs,
                              model=args.model)
    write_report(args.output, rep, "Trajectory errors", write_trajectory_figures,
                 trajectory_sections)
    unit = "m" if args.delta_unit == "m" else " frames"
    for name, r in rep["results"].items():
        a = r["ate"]
        h = a["heading_deg"]
        head = f", heading RMSE {h['rmse']:.2f} deg" if h else ", heading not measured"
        print(f"{name}: ATE RMSE {a['translation_m']['rmse']:.3f} m ({args.align}, scale "
              f"{a['alignment']['scale']:.4f}){head}")
        for d in r["rpe"]:
            key = "translation_m" if d["relation"] == "trans_part" else "point_distance_m"
            s = d[key]
            if s["rmse"] is None:
                print(f"  RPE {d['delta']:g}{unit}: no pairs (the path is shorter)")
                continue
            if d["relation"] == "trans_part":
                print(f"  RPE {d['delta']:g}{unit}: {d['pairs']} pairs, translation RMSE "
                      f"{s['rmse']:.3f} m, rotation RMSE {d['rotation_deg']['rmse']:.2f} deg")
            else:
                print(f"  RPE {d['delta']:g}{unit}: {d['pairs']} pairs, point-distance RMSE "
                      f"{s['rmse']:.3f} m")
    for n in rep["notes"]:
        print(f"note: {n}")
    print(f"wrote {args.output}/report.md, report.html, report.json and trajectory.png")
    return 0


def _common(c) -> None:
    c.add_argument("result", type=Path, metavar="RESULT.csv",
                   help="results file of hierloc localize (frame, matched_frame, heading)")
    c.add_argument("dataset", type=Path,
                   help="the dataset folder the results were computed on (its ground truth, "
                        "odometry and t give the poses and the timestamps)")
    c.add_argument("--model", type=Path, default=None, metavar="MAP.hmap",
                   help="the map the results were computed with: turns each estimated heading "
                        "into the world frame through its matched training frame (default: "
                        "through the first training frame, the compass reference)")


def register(sub) -> None:
    """Add ``export-trajectory`` to the sub-command action ``sub``."""
    c = sub.add_parser(
        "export-trajectory", help="write a localization run as a TUM or KITTI trajectory file",
        description=(
            "Write the estimated trajectory of a localization run (hierloc localize's "
            "results: the ground-truth position of each frame's matched training frame, the "
            "reported heading turned into the world frame), or the ground truth or the "
            "odometry at the same frames, as a trajectory file: TUM (timestamp tx ty tz qx "
            "qy qz qw per line; the dataset's t, else the frame row) or KITTI (the 3x4 pose "
            "matrix per line).  Planar poses become 3-D ones with z = 0 and a yaw about z.  "
            "The three files of one run match pose for pose, so evo_ape / evo_rpe give the "
            "numbers of 'hierloc evaluate trajectory' (docs/trajectory.md)."),
        epilog=("examples:\n"
                "  hierloc export-trajectory office-loc.csv office-run --format tum -o est.tum\n"
                "  hierloc export-trajectory office-loc.csv office-run --format tum "
                "--which ground-truth -o gt.tum\n"
                "  hierloc export-trajectory office-loc.csv office-run --format kitti "
                "--which odometry -o odom.kitti"))
    _common(c)
    c.add_argument("--format", choices=("tum", "kitti"), required=True,
                   help="tum or kitti")
    c.add_argument("--which", choices=("estimate", "ground-truth", "odometry"),
                   default="estimate",
                   help="the trajectory written: estimate, ground-truth or odometry (default "
                        "%(default)s)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FILE",
                   help="trajectory file to write")
    c.set_defaults(func=cmd_export_trajectory)


def register_evaluate(esub, write_report) -> None:
    """Add ``trajectory`` to the ``evaluate`` sub-command action ``esub``; ``write_report``
    writes the evaluation folder (:func:`hierloc.cli.evaluate._write_report`)."""
    c = esub.add_parser(
        "trajectory", help="ATE and RPE of a localization run, as evo computes them",
        description=(
            "The absolute trajectory error (ATE: translation error per frame after an "
            "Umeyama alignment of the estimated positions onto the ground truth, rigid or "
            "with scale) and the relative pose error (RPE: translation and rotation error of "
            "pose pairs --delta apart along the ground-truth path) of a localization run, "
            "and of the dataset's odometry, with the definitions of evo's evo_ape and "
            "evo_rpe (report.md lists the equivalent evo command lines).  Writes "
            "trajectory.png, report.md, report.html and report.json.  A position-only "
            "ground truth gives the ATE of positions and the point-distance RPE; headings "
            "are then not measured."),
        epilog=("examples:\n"
                "  hierloc evaluate trajectory office-loc.csv office-run -o office-traj\n"
                "  hierloc evaluate trajectory office-loc.csv office-run -o traj-frames "
                "--align se2 --delta 10,50 --delta-unit f"))
    _common(c)
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="evaluation folder to write")
    c.add_argument("--align", choices=("none", "se2", "sim2"), default="sim2",
                   help="alignment of the estimate before the errors: none, se2 (rotation "
                        "and translation; evo -a) or sim2 (also the scale; evo -as) (default "
                        "%(default)s)")
    c.add_argument("--delta", default="1,2,5",
                   help="comma-separated RPE deltas, each > 0 (integers for frames) "
                        "(default %(default)s)")
    c.add_argument("--delta-unit", choices=("m", "f"), default="m",
                   help="unit of --delta: m (metres travelled along the ground truth) or f "
                        "(frames of the results file) (default %(default)s)")
    c.add_argument("--all-pairs", action="store_true",
                   help="RPE over all pose pairs --delta apart (within 10%% for metres) "
                        "instead of consecutive ones (evo --all_pairs)")
    c.set_defaults(func=lambda a: cmd_evaluate_trajectory(a, write_report))
