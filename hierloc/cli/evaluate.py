"""The ``hierloc evaluate ...`` and ``hierloc demo`` commands (Štivec et al. Sec. 2.3, 3.2;
Jogan et al. Sec. 4).

``register(sub)`` is called by :func:`hierloc.cli.build_parser` with its sub-command action
(this module is listed in :data:`hierloc.cli.COMMAND_MODULES`); the evaluations themselves
live in :mod:`hierloc.evaluate`.
Every command writes its folder atomically (a temporary folder renamed at the end) and turns
bad input into one line on stderr and exit status 2 (``HierlocError``, handled by
:func:`hierloc.cli.main`).
"""

from __future__ import annotations

from pathlib import Path

from hierloc._util import HierlocError
from hierloc.cli.args import float_above as _float
from hierloc.cli.args import int_at_least as _int

__all__ = ["register", "register_demo", "cmd_occlusion", "cmd_kidnapped", "cmd_layout",
           "cmd_homing", "cmd_demo"]


def _exec_opts(c, default_workers: int = 1):
    c.add_argument("--workers", type=_int("--workers", 1), default=default_workers,
                   help="local processes running the tasks, >= 1 (default %(default)s)")
    c.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the tasks on a Dask scheduler (tcp://host:8786) or 'local' "
                        "(a LocalCluster of --workers processes); default: local processes, "
                        "no Dask")
    c.add_argument("--dask-timeout", type=_float("--dask-timeout", 0.0), default=10.0,
                   metavar="SECONDS",
                   help="seconds to wait for the Dask scheduler, > 0 (default %(default)s)")


def _frames_opts(c):
    c.add_argument("--split", choices=("train", "test"), default="test",
                   help="the frames evaluated: train or test (default %(default)s)")
    c.add_argument("--limit", type=_int("--limit", 1), default=None, metavar="N",
                   help="at most N frames, counted after --stride (default: all)")
    c.add_argument("--stride", type=_int("--stride", 1), default=1, metavar="K",
                   help="every K-th frame of the split, >= 1 (default %(default)s)")


def _executor(args):
    from hierloc.evaluate.executor import make_executor

    if args.dask is None:
        return make_executor(args.workers)
    return make_executor(args.workers, args.dask, timeout=args.dask_timeout)


def _check_out(path: Path) -> Path:
    if path.exists() and not path.is_dir():
        raise HierlocError(f"-o: {path} exists and is not a folder")
    return path


def _say(s: str) -> None:
    print(s, flush=True)


# ---------------------------------------------------------------------------- commands


def cmd_occlusion(args) -> int:
    from hierloc.evaluate.common import parse_levels, parse_methods
    from hierloc.evaluate.report import sweep_sections
    from hierloc.evaluate.sweep import SweepParams, run_sweep, write_sweep_figures

    out = _check_out(args.output)
    params = SweepParams(levels=parse_levels(args.levels), methods=parse_methods(args.methods),
                         trials=args.trials, seed=args.seed, fill=args.fill, split=args.split,
                         limit=args.limit, stride=args.stride)
    with _executor(args) as ex:
        rep = run_sweep(args.model, args.dataset, params, executor=ex, progress=_say)
    _write_report(out, rep, "Occlusion sweep", write_sweep_figures, sweep_sections)
    _summary_sweep(rep)
    print(f"wrote {out}/report.md, report.html, report.json and the figures")
    return 0


def _write_report(out, rep, title, write_figures, sections):
    """One evaluation folder, written atomically: the figures, report.json (every plotted
    number), report.md and report.html."""
    from hierloc._util import atomic_dir
    from hierloc.evaluate.report import write_html, write_json, write_markdown

    with atomic_dir(out, "evaluation") as tmp:
        write_figures(rep, tmp)
        write_json(tmp / "report.json", rep)
        secs = sections(rep)
        write_markdown(tmp / "report.md", title, secs)
        write_html(tmp / "report.html", title, secs)


def _summary_sweep(rep):
    head = "occlusion " + " ".join(f"{m:>14s}" for m in rep["methods"])
    print("P(correct aspect)\n" + head)
    for i, lv in enumerate(rep["levels"]):
        print(f"{100 * lv:8.0f}% " + " ".join(f"{rep['curves']['correct_aspect'][m][i]:14.2f}"
                                             for m in rep["methods"]))
    print("mean position error (m)\n" + head)
    for i, lv in enumerate(rep["levels"]):
        print(f"{100 * lv:8.0f}% " + " ".join(
            f"{rep['curves']['position_error_m'][m][i]:14.2f}" for m in rep["methods"]))
    pr = rep.get("place_recognition")
    if pr:
        def cell(v):
            return f"{'n/a':>6s}" if v is None else f"{v:6.2f}"

        print(f"place recognition: recall@1 / average precision (within "
              f"{pr['threshold_m']:g} m)\n" + head)
        for i, lv in enumerate(rep["levels"]):
            print(f"{100 * lv:8.0f}% " + " ".join(
                f"{cell(pr['recall@1'][m][i])} /{cell(pr['average_precision'][m][i])}"
                for m in rep["methods"]))


def cmd_kidnapped(args) -> int:
    from hierloc.evaluate.common import parse_methods
    from hierloc.evaluate.kidnapped import KidnapParams, run_kidnapped, write_kidnap_figures
    from hierloc.evaluate.report import kidnap_sections

    out = _check_out(args.output)
    params = KidnapParams(trials=args.trials, teleports=args.teleports, seed=args.seed,
                          methods=parse_methods(args.methods), split=args.split,
                          limit=args.limit, stride=args.stride, min_piece=args.min_piece)
    with _executor(args) as ex:
        rep = run_kidnapped(args.model, args.dataset, params, executor=ex, progress=_say)
    _write_report(out, rep, "Kidnapped robot", write_kidnap_figures, kidnap_sections)
    for m, s in rep["summary"].items():
        fr = s["frames_to_relocalize_median"]
        print(f"{m}: success {100 * s['success_rate']:.0f}% of {s['trials']} trials, "
              f"teleports kept {100 * s['teleport_success_rate']:.0f}% of {s['teleports']}, "
              f"median {'n/a' if fr is None else f'{fr:.0f}'} frames to re-localize, "
              f"{s['false_alarms']} false alarms")
    print(f"wrote {out}/report.md, report.html, report.json and the figures")
    return 0


def cmd_layout(args) -> int:
    from hierloc.evaluate.layout import (
        LayoutParams,
        quality_sections,
        run_layout,
        run_layout_quality,
        timing_sections,
        write_layout_figure,
        write_quality_figures,
    )

    if len(args.paths) > 2:
        raise HierlocError(f"evaluate layout takes MODEL DATASET (or DATASET alone for the "
                           f"timing), got {len(args.paths)} paths")
    out = _check_out(args.output)
    params = LayoutParams(time_limit=args.time_limit, seed=args.seed, split=args.split)
    if len(args.paths) == 1:                # the dataset alone: the Fig. 9 timing
        with _executor(args) as ex:
            rep = run_layout(args.paths[0], params, executor=ex, progress=_say)
        _write_report(out, rep, "Layout timing", write_layout_figure, timing_sections)
        _summary_timing(rep)
        print(f"wrote {out}/report.md, report.html, report.json and fig9_layout_timing.png")
        return 0
    model, dataset = args.paths
    rep, hmap, truth = run_layout_quality(model, dataset)
    if args.timing:
        with _executor(args) as ex:
            rep["timing"] = run_layout(dataset, params, executor=ex, progress=_say)
    _write_report(out, rep, "Layout quality",
                  lambda r, tmp: write_quality_figures(r, tmp, hmap, truth), quality_sections)
    s = rep["summary"]

    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    print(f"top level    residual {f(s['top_residual'])}")
    print(f"bottom level residual {f(s['bottom_residual_median'])} median aspect, "
          f"{f(s['bottom_residual_weighted'])} weighted by members; "
          f"{s['aspects_one_piece']} of {s['aspects']} aspects in one piece")
    print(f"converged    {s['layouts_converged'] if s['layouts_converged'] is not None else 'n/a'}"
          f" of {s['layouts']} layouts")
    print(f"merges       {s['merged']}, precision {f(s['merge_precision'])}, recall "
          f"{f(s['merge_recall'])} of {s['cross_pass_pairs']} cross-pass pairs")
    if args.timing:
        _summary_timing(rep["timing"])
    print(f"wrote {out}/report.md, report.html, report.json and the figures")
    return 0


def _summary_timing(rep):
    s = rep["summary"]
    how = "capped" if s["flat_capped"] else s["flat_stopped"]
    low = ">= " if s["ratio_is_lower_bound"] else ""
    print(f"hierarchical layout {s['hierarchical_layout_seconds']:.2f} s "
          f"({s['hierarchical_cpu_seconds']:.2f} s on one core), flat layout "
          f"{s['flat_layout_seconds']:.2f} s ({how}); flat / hierarchical {low}{s['ratio']:.1f}"
          f" ({low}{s['ratio_cpu']:.1f} on one core)")


def cmd_homing(args) -> int:
    from hierloc.evaluate.homing import HomingParams, run_homing, write_homing_figures
    from hierloc.evaluate.report import homing_sections
    from hierloc.sim import parse_world_name

    parse_world_name(args.world)      # before anything is written
    out = _check_out(args.output)
    params = HomingParams(seed=args.seed, pairs=args.pairs, max_steps=args.max_steps,
                          learning=args.learning, illumination=args.illumination)
    with _executor(args) as ex:
        rep = run_homing(args.world, params, executor=ex, progress=_say)
    _write_report(out, rep, "Homing", write_homing_figures, homing_sections)
    for k, v in rep["summary"].items():
        print(f"{k}: median final distance {v['median_final_distance']:.2f} m, within "
              f"{params.success_radius} m in {100 * v['success_rate']:.0f}% of {v['runs']} runs")
    print(f"wrote {out}/report.md, report.html, report.json and the figures")
    return 0


def cmd_demo(args) -> int:
    from hierloc.evaluate.demo import DemoParams, run_demo

    out = _check_out(args.output)
    path = run_demo(out, DemoParams(seed=args.seed, workers=args.workers))
    print(f"report: {path.resolve()} (and report.html beside it)")
    return 0


# ---------------------------------------------------------------------------- parsers

_REPORT = ("report.md, report.html (figures embedded) and report.json (every plotted number)")


def register(sub) -> None:
    """Add ``evaluate`` (occlusion, kidnapped, layout, homing) and ``demo`` to ``sub``."""
    from hierloc.cli.args import METHODS
    from hierloc.cli.mapping import LEARNING_MODES

    methods = ", ".join(METHODS)
    e = sub.add_parser(
        "evaluate", help="evaluations: occlusion sweep, kidnapped robot, layout quality and "
                          "timing, homing, trajectory errors",
        description=(
            "Run one evaluation of the papers' experiments and write its folder: the figures, "
            f"{_REPORT}.  The folder is written atomically and replaces only an earlier "
            "evaluation folder.  The tasks run on --workers local processes or on a Dask "
            "cluster (--dask); every task is seeded by --seed and its own key, so the numbers "
            "other than timings do not depend on where the tasks ran."),
        epilog=("examples:\n"
                "  hierloc evaluate occlusion office.hmap office-run -o office-sweep\n"
                "  hierloc evaluate kidnapped office.hmap office-run -o office-kidnapped\n"
                "  hierloc evaluate layout office.hmap office-run -o office-layout\n"
                "  hierloc evaluate homing rooms -o rooms-homing"))
    esub = e.add_subparsers(dest="evaluation", metavar="EVALUATION",  # same parser class
                            help="the evaluation to run; 'hierloc evaluate EVALUATION "
                                 "--help' describes it")
    e.set_defaults(func=lambda a: (e.print_help(), 2)[1])

    c = esub.add_parser(
        "occlusion", help="Štivec et al., Sect. 3.2, Fig. 15-17: all methods against occlusion",
        description=(
            "The occlusion sweep of Štivec et al., Sect. 3.2: at every occlusion level and "
            "trial each selected frame is covered by random rectangles (the same rectangles "
            "for every method) and localized by every method.  Writes "
            "fig15_correct_aspect.png (probability of the correct visual aspect), "
            "fig16_position_error.png (mean distance in metres from the frame to its matched "
            "training frame), fig17_distance_profiles.png (distances of one test image's "
            f"projection to all training projections) and {_REPORT}; prints both curves as "
            "tables.  Needs a dataset with ground truth and a model built from it."),
        epilog=("examples:\n"
                "  hierloc evaluate occlusion office.hmap office-run -o office-sweep\n"
                "  hierloc evaluate occlusion office.hmap office-run -o quick-sweep \\\n"
                "      --levels 0,0.6 --methods global,hierarchy --stride 4 --workers 2"))
    c.add_argument("model", type=Path, help="model file (.hmap) to localize in")
    c.add_argument("dataset", type=Path,
                   help="dataset folder with ground-truth poses whose frames are localized")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="evaluation folder to write")
    c.add_argument("--levels", default="0,0.15,0.3,0.45,0.6,0.75",
                   help="comma-separated occlusion fractions of the image area, each in "
                        "[0, 1) (default %(default)s)")
    c.add_argument("--methods", default=",".join(METHODS),
                   help=f"comma-separated localization methods, any of {methods} (default "
                        "%(default)s)")
    c.add_argument("--trials", type=_int("--trials", 1), default=1,
                   help="independent occlusion draws per level, >= 1 (default %(default)s)")
    c.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="root seed of every task's occlusion and localizer; an integer >= 0 "
                        "(default %(default)s)")
    c.add_argument("--fill", choices=("const", "noise"), default="const",
                   help="const: one random grey level per rectangle; noise: random pixels, as "
                        "in the paper (default %(default)s)")
    _frames_opts(c)
    _exec_opts(c)
    c.set_defaults(func=cmd_occlusion)

    c = esub.add_parser(
        "kidnapped", help="kidnapped-robot protocol (teleports, re-localizing)",
        description=(
            "The kidnapped-robot protocol (Štivec et al., Sect. 3.2; Jogan et al., Sect. 4) "
            "for a localizer that carries its belief over time: per trial the selected frames "
            "are cut at --teleports random places into pieces of at least --min-piece frames "
            "and the pieces shuffled (odometry sees nothing across a cut); the localizer must "
            "notice each teleport and re-localize.  A frame is right when its aspect is the "
            "true one and its matched training frame within 0.5 m.  Reports per method the "
            "share of successful trials, the frames and metres to re-localize and the false "
            f"kidnapping alarms; writes kidnapped_belief_METHOD.png and {_REPORT}.  Needs a "
            "dataset with ground truth."),
        epilog=("examples:\n"
                "  hierloc evaluate kidnapped office.hmap office-run -o office-kidnapped\n"
                "  hierloc evaluate kidnapped office.hmap office-run -o kidnapped \\\n"
                "      --methods filter,hierarchy --trials 5 --stride 2"))
    c.add_argument("model", type=Path, help="model file (.hmap) to localize in")
    c.add_argument("dataset", type=Path,
                   help="dataset folder with ground-truth poses (and odometry for the filter)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="evaluation folder to write")
    c.add_argument("--trials", type=_int("--trials", 1), default=3,
                   help="independent shuffles of the frames, >= 1 (default %(default)s)")
    c.add_argument("--teleports", type=_int("--teleports", 1), default=3,
                   help="cuts (teleports) per trial, >= 1 (default %(default)s)")
    c.add_argument("--min-piece", type=_int("--min-piece", 2), default=25, metavar="N",
                   help="frames between teleports at least, >= 2 (default %(default)s)")
    c.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="root seed of the shuffles and the localizers; an integer >= 0 "
                        "(default %(default)s)")
    c.add_argument("--methods", default="filter",
                   help=f"comma-separated localization methods, any of {methods} (default "
                        "%(default)s)")
    _frames_opts(c)
    _exec_opts(c)
    c.set_defaults(func=cmd_kidnapped)

    c = esub.add_parser(
        "layout", help="Štivec et al., Sect. 2.3: layout quality, and Fig. 9 timing",
        description=(
            "Layout quality of a map against the ground truth of the dataset it was built "
            "from (Štivec et al., Sect. 2.3): every layout fitted to the true positions by the "
            "best similarity (reflection allowed) and its residual divided by the true "
            "spread (0 the same shape, about 1 none), for the top level (aspects against "
            "their members' centroids) and every aspect's bottom level (median and weighted "
            "by members); the connected pieces of every aspect; whether each layout "
            "converged; the merges' precision against true revisits (<= 0.5 m) and their "
            "recall of the cross-pass frame pairs within 0.25 m.  Writes layouts.png (every "
            f"layout over its aligned ground truth) and {_REPORT}.  With --timing, or with a "
            "DATASET alone, also times the stages of map building (Sect. 2.3, Fig. 9): "
            "visual compass, multiple eigenspaces, then the force-model layout both ways, "
            "hierarchical (top level, then one bottom-level layout per aspect, spread over "
            "the executor) and flat (one layout of all frames), both under the build's "
            "stopping rule, the flat one also under a wall-clock cap; writes "
            "fig9_layout_timing.png and prints the ratio of the two layout times."),
        epilog=("examples:\n"
                "  hierloc evaluate layout office.hmap office-run -o office-layout\n"
                "  hierloc evaluate layout office.hmap office-run -o office-layout --timing\n"
                "  hierloc evaluate layout campus-run -o campus-timing --time-limit 60 "
                "--workers 2"))
    c.add_argument("paths", nargs="+", type=Path, metavar="[MODEL] DATASET",
                   help="the model file (.hmap) and the dataset folder it was built from "
                        "(ground truth needed); a dataset folder alone gives the timing only")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="evaluation folder to write")
    c.add_argument("--timing", action="store_true",
                   help="also time the hierarchical and the flat layouts (Fig. 9) on DATASET")
    c.add_argument("--time-limit", type=_float("--time-limit", 0.0), default=None,
                   metavar="SECONDS",
                   help="wall-clock cap of every layout of the timing in seconds, > 0 "
                        "(default: the flat layout only, at 100 x the hierarchical layout "
                        "time within [10, 300])")
    c.add_argument("--split", choices=("train", "test"), default="train",
                   help="the frames laid out by the timing: train or test (default "
                        "%(default)s)")
    c.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="seed of every stage of the timing; an integer >= 0 (default "
                        "%(default)s)")
    _exec_opts(c, 2)
    c.set_defaults(func=cmd_layout)

    c = esub.add_parser(
        "homing", help="Jogan et al., Sect. 4, Fig. 5: closed-loop point-to-point navigation",
        description=(
            "Closed-loop homing in the simulator (Jogan et al., Sect. 4, Fig. 5): simulate "
            "the world's training run and build its map, then send the robot from a start "
            "3-8 m away to a goal given by a training panorama: localize, take the direction "
            "to the goal from the map, move 0.7 m, repeat.  Runs a clean and a harsh "
            "condition (30% occluded, illumination changed), each with plain (global "
            "eigenspace) and robust (filter) localization.  Writes fig5_homing_pairK.png per "
            f"pair and {_REPORT}; prints the median final distance in metres and the share of "
            "runs ending within 0.3 m of the goal."),
        epilog=("examples:\n"
                "  hierloc evaluate homing rooms -o rooms-homing\n"
                "  hierloc evaluate homing office -o office-homing --pairs 3 --max-steps 20"))
    c.add_argument("world", help="a simulated world: office, outdoor, campus, rooms or "
                                 "FAMILY-N (indoor-3, outdoor-105, mixed-100, ...)")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="FOLDER",
                   help="evaluation folder to write")
    c.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="seed of the simulation, the build, the start-goal pairs and the "
                        "noise; an integer >= 0 (default %(default)s)")
    c.add_argument("--pairs", type=_int("--pairs", 1), default=6,
                   help="start-goal pairs per condition, >= 1 (default %(default)s)")
    c.add_argument("--learning", choices=LEARNING_MODES, default="plain",
                   help="how the map learns its training images: robust replaces passers-by "
                        "by their reconstruction (Jogan et al., Sect. 3.1); default "
                        "%(default)s")
    c.add_argument("--illumination", choices=("model", "none", "filtered"), default="model",
                   help="the robust localization's lighting correction: model: what the map "
                        "records; filtered: fit every view's light on the filtered view and "
                        "divide it out (Jogan et al., Sect. 3.2); default %(default)s")
    c.add_argument("--max-steps", type=_int("--max-steps", 1), default=40,
                   help="moves per run at most, >= 1 (default %(default)s)")
    _exec_opts(c, 2)
    c.set_defaults(func=cmd_homing)

    from hierloc.cli.trajectory import register_evaluate as register_trajectory

    register_trajectory(esub, _write_report)     # evaluate trajectory: ATE / RPE as in evo

    register_demo(sub)


def register_demo(sub) -> None:
    """Add ``hierloc demo`` to ``sub``."""
    c = sub.add_parser(
        "demo", help="the main job: simulate office, build, evaluate, report",
        description=(
            "The whole pipeline on the simulated office of Štivec et al., Sect. 3.1, in a few "
            "minutes on 2 cores: simulate the office world, build its hierarchical map "
            "(Sect. 2), draw it, run the occlusion sweep of Sect. 3.2 on every 4th test frame "
            "and the kidnapped-robot protocol, and write one folder with the figures, "
            f"{_REPORT}.  This is what 'make demo' runs."),
        epilog=("examples:\n"
                "  hierloc demo\n"
                "  hierloc demo -o demo-seed1 --seed 1 --workers 1"))
    c.add_argument("-o", "--output", type=Path, default=Path("demo-out"), metavar="FOLDER",
                   help="demo folder to write (default %(default)s)")
    c.add_argument("--seed", type=_int("--seed", 0), default=0,
                   help="seed of the simulation, the build and the evaluations; an integer >= 0 "
                        "(default %(default)s)")
    c.add_argument("--workers", type=_int("--workers", 1), default=2,
                   help="local processes for the bottom-level layouts and the evaluations, "
                        ">= 1 (default %(default)s)")
    c.set_defaults(func=cmd_demo)
