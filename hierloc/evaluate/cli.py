"""The ``hierloc evaluate ...`` and ``hierloc demo`` commands (Štivec et al. Sec. 2.3, 3.2;
Jogan et al. Sec. 4).

``register(sub)`` is called by :func:`hierloc.cli.build_parser` with its sub-command action.
Every command writes its folder atomically (a temporary folder renamed at the end) and turns
bad input into one line on stderr and exit status 2 (``HierlocError``, handled by
:func:`hierloc.cli.main`).
"""

from __future__ import annotations

from pathlib import Path

from hierloc._util import HierlocError
from hierloc.cli_args import float_above as _float
from hierloc.cli_args import int_at_least as _int

__all__ = ["register", "register_demo", "cmd_occlusion", "cmd_kidnapped", "cmd_layout",
           "cmd_homing", "cmd_demo"]


def _exec_opts(c, default_workers: int = 1):
    c.add_argument("--workers", type=_int("--workers", 1), default=default_workers,
                   help=f"local processes ({default_workers})")
    c.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the tasks on a Dask scheduler (tcp://host:8786) or 'local' "
                        "(a LocalCluster of --workers processes)")
    c.add_argument("--dask-timeout", type=_float("--dask-timeout", 0.0), default=10.0,
                   help="seconds to wait for the Dask scheduler (10)")


def _frames_opts(c):
    c.add_argument("--split", choices=("train", "test"), default="test")
    c.add_argument("--limit", type=_int("--limit", 1), default=None,
                   help="at most N frames (after --stride)")
    c.add_argument("--stride", type=_int("--stride", 1), default=1,
                   help="every k-th frame of the split (1)")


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
    from hierloc.evaluate.layout import LayoutParams, run_layout, write_layout_figure
    from hierloc.evaluate.report import layout_sections

    out = _check_out(args.output)
    params = LayoutParams(time_limit=args.time_limit, seed=args.seed, split=args.split)
    with _executor(args) as ex:
        rep = run_layout(args.dataset, params, executor=ex, progress=_say)
    _write_report(out, rep, "Layout timing", write_layout_figure, layout_sections)
    s = rep["summary"]
    how = "capped" if s["flat_capped"] else s["flat_stopped"]
    print(f"hierarchical layout {s['hierarchical_layout_seconds']:.2f} s, flat layout "
          f"{s['flat_layout_seconds']:.2f} s ({how})"
          f"; flat / hierarchical {'>= ' if s['flat_capped'] else ''}{s['ratio']:.1f}")
    print(f"wrote {out}/report.md, report.html, report.json and fig9_layout_timing.png")
    return 0


def cmd_homing(args) -> int:
    from hierloc.evaluate.homing import HomingParams, run_homing, write_homing_figures
    from hierloc.evaluate.report import homing_sections
    from hierloc.sim import world_names

    if args.world not in world_names():
        raise HierlocError(f"unknown world {args.world!r}; known worlds: "
                           f"{', '.join(world_names())}")
    out = _check_out(args.output)
    params = HomingParams(seed=args.seed, pairs=args.pairs, max_steps=args.max_steps)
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


def register(sub) -> None:
    """Add ``evaluate`` (occlusion, kidnapped, layout, homing) and ``demo`` to ``sub``."""
    from hierloc.localize import METHODS

    e = sub.add_parser("evaluate", help="evaluations: occlusion sweep, kidnapped robot, layout "
                                        "timing, homing")
    esub = e.add_subparsers(dest="evaluation", metavar="EVALUATION")  # same parser class
    e.set_defaults(func=lambda a: (e.print_help(), 2)[1])

    c = esub.add_parser("occlusion", help="Štivec et al. Fig. 15-17: all methods against occlusion")
    c.add_argument("model", type=Path)
    c.add_argument("dataset", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="folder to write")
    c.add_argument("--levels", default="0,0.15,0.3,0.45,0.6,0.75",
                   help="occlusion fractions in [0, 1) (0,0.15,0.3,0.45,0.6,0.75)")
    c.add_argument("--methods", default=",".join(METHODS), help=",".join(METHODS))
    c.add_argument("--trials", type=_int("--trials", 1), default=1)
    c.add_argument("--seed", type=_int("--seed", 0), default=0)
    c.add_argument("--fill", choices=("const", "noise"), default="const",
                   help="one grey per rectangle (const) or random pixels (noise)")
    _frames_opts(c)
    _exec_opts(c)
    c.set_defaults(func=cmd_occlusion)

    c = esub.add_parser("kidnapped", help="kidnapped-robot protocol (teleports, re-localizing)")
    c.add_argument("model", type=Path)
    c.add_argument("dataset", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="folder to write")
    c.add_argument("--trials", type=_int("--trials", 1), default=3)
    c.add_argument("--teleports", type=_int("--teleports", 1), default=3)
    c.add_argument("--min-piece", type=_int("--min-piece", 2), default=25,
                   help="frames between teleports at least (25)")
    c.add_argument("--seed", type=_int("--seed", 0), default=0)
    c.add_argument("--methods", default="filter", help="(filter) any of " + ",".join(METHODS))
    _frames_opts(c)
    _exec_opts(c)
    c.set_defaults(func=cmd_kidnapped)

    c = esub.add_parser("layout", help="Štivec et al. Fig. 9: hierarchical against flat layout")
    c.add_argument("dataset", type=Path)
    c.add_argument("-o", "--output", type=Path, required=True, help="folder to write")
    c.add_argument("--time-limit", type=_float("--time-limit", 0.0), default=None,
                   help="cap of the flat layout in seconds (default 100 x the hierarchical "
                        "layout time, within [10, 300])")
    c.add_argument("--split", choices=("train", "test"), default="train")
    c.add_argument("--seed", type=_int("--seed", 0), default=0)
    _exec_opts(c, 2)
    c.set_defaults(func=cmd_layout)

    c = esub.add_parser("homing", help="Jogan et al. Fig. 5: closed-loop point-to-point navigation")
    c.add_argument("world", help="a simulated world: office, outdoor, campus or rooms")
    c.add_argument("-o", "--output", type=Path, required=True, help="folder to write")
    c.add_argument("--seed", type=_int("--seed", 0), default=0)
    c.add_argument("--pairs", type=_int("--pairs", 1), default=6,
                   help="start-goal pairs per condition (6)")
    c.add_argument("--max-steps", type=_int("--max-steps", 1), default=40)
    _exec_opts(c, 2)
    c.set_defaults(func=cmd_homing)

    register_demo(sub)


def register_demo(sub) -> None:
    """Add ``hierloc demo`` to ``sub``."""
    c = sub.add_parser("demo", help="the main job: simulate office, build, evaluate, report")
    c.add_argument("-o", "--output", type=Path, default=Path("demo-out"))
    c.add_argument("--seed", type=_int("--seed", 0), default=0)
    c.add_argument("--workers", type=_int("--workers", 1), default=2)
    c.set_defaults(func=cmd_demo)
