"""Every adopted option's effect (default on / off) on the report worlds.

For every option of the "Adopted" table of ``evaluation/README.md`` that still exists (the
removed ones are skipped), this script compares the default with the option's "off" or
alternative value, as its ``evaluation/ablations/<folder>/run.py`` lists it
(:data:`OPTIONS`), on the report worlds (default ``indoor-100,outdoor-100,mixed-100``, the
quick protocol's worlds of ``evaluation/generalization.py``).  It chooses nothing: the
defaults were chosen on the tune worlds (numbers 0-9) and stay as they are whatever this
report says; it only shows, per kept option, what the option does on worlds the defaults
never saw (issue 25: "for every option kept, the report lists its effect").

Each option is run by :func:`evaluation.ablations.common.run_ablation` with
``report=True`` (the only caller allowed the report worlds; its tables carry "effect on
report worlds, not used to choose defaults"): one map per world with the default build
(``simulate(world, seed=0)``, ``build_map(..., seed=0)``, both cached in ``--cache``), the
option's methods at 0 / 30 / 60 % occlusion on the first ``--limit`` (150) test frames, on
``--seeds`` (1) paired seeds.  The build option ``build.aspects.assign.knn`` builds the two
maps.  The default's runs are the same for every option measured in the same context, so
they are localized once per world (``memo`` of ``run_ablation``).

Per option, method and occlusion level, ``OUT/options.md`` and ``OUT/options.json`` give the
correct-aspect rate of the default and of the alternative (mean over the worlds), the
**effect of the default** ``e_w = rate_w(default) - rate_w(alternative)`` in points (positive:
the option helps), its mean over the worlds with the standard error ``std(e_w, ddof=1) /
sqrt(n_worlds)`` (with one world: the seed-paired standard error), and the worst world (least
``e_w``).  An effect against the default, ``mean(e) < 0`` and ``mean(e) < -2 s.e.``, is
listed at the end for the lead; nothing is changed because of it.

Every (world, option) result is written to ``OUT/runs/<world>/<option>.json`` as soon as it
is done; a rerun with the same settings takes it from there (resumable).  ``--workers N``
runs the worlds in N processes.

    python evaluation/options_report.py --out DIR [--worlds indoor-100,outdoor-100,mixed-100]
        [--options a,b] [--seeds 1] [--limit 150] [--levels 0,0.3,0.6] [--cache DIR]
        [--workers 1]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per process

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
if str(HERE / "ablations") not in sys.path:
    sys.path.insert(0, str(HERE / "ablations"))

from common import REPORT_LABEL, is_report_world, run_ablation  # noqa: E402

from hierloc._util import HierlocError  # noqa: E402

#: the report worlds of the quick protocol of evaluation/generalization.py
REPORT_WORLDS = ("indoor-100", "outdoor-100", "mixed-100")
LEVELS = (0.0, 0.3, 0.6)


@dataclasses.dataclass(frozen=True)
class Option:
    """One adopted option: its ablation folder, dotted path, the "off" / alternative value
    of its run.py, the methods it is measured with, the context (other options set for both
    values, as its run.py sets them) and the teleports of its test run."""

    folder: str
    option: str
    alternative: object
    methods: tuple
    context: tuple = ()
    kidnaps: int = 0

    @property
    def key(self) -> str:
        return self.option.replace(".", "_")


#: the adopted options of evaluation/README.md, with the "off" value of each run.py
OPTIONS = (
    Option("error_repeats", "filter.error_repeats", 1, ("filter",)),
    Option("clean_plain", "hierarchy.clean_plain", False, ("hierarchy",)),
    Option("clean_full_error", "hierarchy.clean_full_error", False, ("hierarchy",)),
    Option("plain_match", "plain_match", None, ("hierarchy", "filter")),
    Option("global_templates", "align.global_templates", 0, ("global-robust", "hierarchy")),
    Option("global_candidates", "align.global_candidates", 0, ("global-robust",),
           context=(("align.global_templates", 0),)),
    Option("gate_margin", "filter.heading.gate_margin", 0.0, ("filter",)),
    Option("gate_margin", "filter.heading.gate", None, ("filter",)),
    Option("match_outside_gate", "filter.heading.match_outside_gate", 0.0, ("filter",)),
    Option("heading_filter", "filter.heading.kalman", None, ("filter",)),
    Option("heading_vote", "filter.heading.vote", 0, ("filter",)),
    Option("track_coefficients", "filter.track_coefficients", False, ("filter",)),
    Option("direction_floor", "filter.direction_floor", 0.5, ("filter",)),
    Option("occluded_outlier", "filter.occluded_outlier", None, ("filter",)),
    Option("particle_hop", "filter.particle_hop", 0.0, ("filter",)),
    Option("off_path", "filter.off_path", None, ("filter",)),
    Option("overlap_reach", "filter.overlap_reach", 0.0, ("filter",)),
    Option("relocalize", "filter.relocalize", 0.0, ("filter",)),
    Option("relocalize_surprise", "filter.relocalize_surprise", 1.0, ("filter",)),
    Option("kidnap_window", "filter.kidnap.window", 1, ("filter",), kidnaps=4),
    Option("kidnap_confirm", "filter.kidnap.confirm", False, ("filter",)),
    Option("assign_knn", "build.aspects.assign.knn", 0, ("hierarchy",)),
)


# ---------------------------------------------------------------------------------------------
# running


def _settings(opt: Option, args: dict) -> dict:
    """What a (world, option) result depends on; a stored result with other settings is
    recomputed."""
    return {"option": opt.option, "alternative": repr(opt.alternative),
            "methods": list(opt.methods), "context": [[k, repr(v)] for k, v in opt.context],
            "kidnaps": opt.kidnaps, "levels": list(args["levels"]),
            "seeds": list(args["seeds"]), "limit": args["limit"]}


def _write(path: Path, doc) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=float))
    tmp.replace(path)


def run_world(world: str, options, args: dict) -> list[dict]:
    """Every option of ``options`` on ``world``; each result also goes to
    ``OUT/runs/<world>/<option>.json``.  Returns the results."""
    out = Path(args["out"]) / "runs" / world
    out.mkdir(parents=True, exist_ok=True)
    memo_file = out / "memo.json"         # the localization runs done so far, for a rerun
    memo = ({tuple(json.loads(k)): v for k, v in json.loads(memo_file.read_text()).items()}
            if memo_file.is_file() else {})
    results = []
    for i, opt in enumerate(options):
        path = out / f"{opt.key}.json"
        settings = _settings(opt, args)
        if path.is_file():
            stored = json.loads(path.read_text())
            if stored.get("settings") == settings:
                results.append(stored)
                print(f"[{world} {i + 1}/{len(options)}] {opt.option}: done before "
                      f"({path})", file=sys.stderr, flush=True)
                continue
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):     # the table is rebuilt below
            res = run_ablation(opt.option, (opt.alternative,), methods=opt.methods,
                               levels=args["levels"], worlds=(world,), seeds=args["seeds"],
                               limit=args["limit"], cache=args["cache"], kidnaps=opt.kidnaps,
                               localize_overrides=dict(opt.context) or None, quiet=True,
                               report=True, memo=memo)
        res = {"settings": settings, "world": world, "seconds": time.perf_counter() - t0,
               **{k: res[k] for k in ("option", "default", "rows", "maps", "runs", "note")}}
        _write(path, res)
        _write(memo_file, {json.dumps(list(k)): v for k, v in memo.items()})
        results.append(res)
        cells = ", ".join(
            f"{r['method']} {100 * r['level']:.0f}%: {100 * r['rate']:.1f}"
            for r in res["rows"] if not r["default"])
        print(f"[{world} {i + 1}/{len(options)}] {opt.option} = {opt.alternative!r} against "
              f"{res['default']}: {cells} ({res['seconds']:.0f} s)", file=sys.stderr, flush=True)
    return results


# ---------------------------------------------------------------------------------------------
# the summary


def _sem(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")


def summarize(opt: Option, per_world: dict) -> dict:
    """Per method and level, over the worlds of ``per_world`` (``{world: run_ablation
    result restricted to that world}``): the default's and the alternative's mean rate, the
    effect of the default ``e_w = rate_w(default) - rate_w(alternative)``, its mean and
    standard error over the worlds (the seed-paired one with a single world), the worst world
    (least ``e_w``) and ``against``: ``mean(e) < 0`` and ``mean(e) < -2 s.e.``."""
    cells: dict = {}
    for world, res in per_world.items():
        for r in res["rows"]:
            c = cells.setdefault((r["method"], r["level"]), {})
            c.setdefault(world, {})["default" if r["default"] else "alternative"] = r
    out = []
    for (method, level), by_world in cells.items():
        worlds = [w for w in by_world if {"default", "alternative"} <= set(by_world[w])]
        if not worlds:
            continue
        d = [by_world[w]["default"] for w in worlds]
        a = [by_world[w]["alternative"] for w in worlds]
        e = np.array([x["rate"] - y["rate"] for x, y in zip(d, a, strict=True)])
        if len(worlds) > 1:
            sem, over = _sem(e), "worlds"
        else:
            sem, over = float(a[0]["diff_sem"]), "seeds"   # diff_sem: s.e. of (alt - default)
        mean = float(e.mean())
        worst = int(np.argmin(e))
        cell = {"method": method, "level": level, "worlds": worlds,
                "default_rate": float(np.mean([x["rate"] for x in d])),
                "alternative_rate": float(np.mean([y["rate"] for y in a])),
                "effect": mean, "effect_sem": sem, "sem_over": over,
                "worst_world": worlds[worst], "worst_effect": float(e[worst]),
                "default_flags": int(sum(x["kidnap_flags"] for x in d)),
                "alternative_flags": int(sum(y["kidnap_flags"] for y in a)),
                "against": bool(mean < 0 and math.isfinite(sem) and mean < -2 * sem),
                "per_world": [{"world": w, "default_rate": x["rate"],
                               "alternative_rate": y["rate"], "effect": x["rate"] - y["rate"],
                               "effect_sem_seeds": y["diff_sem"],
                               "default_flags": x["kidnap_flags"],
                               "alternative_flags": y["kidnap_flags"],
                               **({"default_recovered": x["recovered"],
                                   "alternative_recovered": y["recovered"],
                                   "teleports": x["teleports"],
                                   "default_flags_away": x["flags_away"],
                                   "alternative_flags_away": y["flags_away"]}
                                  if "recovered" in x else {})}
                              for w, x, y in zip(worlds, d, a, strict=True)]}
        out.append(cell)
    out.sort(key=lambda c: (opt.methods.index(c["method"]) if c["method"] in opt.methods
                            else len(opt.methods), c["level"]))
    default = (next(iter(per_world.values()))["default"].removesuffix(" (default)")
               if per_world else None)
    maps = [m for res in per_world.values() for m in res.get("maps", [])]
    return {"folder": opt.folder, "option": opt.option, "default": default,
            "alternative": repr(opt.alternative), "methods": list(opt.methods),
            "context": {k: repr(v) for k, v in opt.context}, "kidnaps": opt.kidnaps,
            "seconds": float(sum(r.get("seconds", 0.0) for r in per_world.values())),
            "cells": out, "maps": maps}


def _pts(x: float, sem: float | None = None, sign: bool = True) -> str:
    if not math.isfinite(x):
        return "-"
    s = f"{100 * x:+.2f}" if sign else f"{100 * x:.1f}"
    return s if sem is None or not math.isfinite(sem) else f"{s} ± {100 * sem:.2f}"


def format_report(summaries, header: dict) -> str:
    """The markdown of ``options.md``: a summary table over the worlds, the options against
    the default, and per option the per-world rows (and maps, teleports)."""
    levels = ", ".join(f"{100 * v:.0f}%" for v in header["levels"])
    seeds = header["seeds"]
    title = "# Options: effect of every adopted option"
    lines = [f"{title} ({REPORT_LABEL})" if header["report"] else title, "",
             f"- worlds: {', '.join(header['worlds'])}; occlusion {levels} (one grey level per "
             f"rectangle); seed{'s' if len(seeds) > 1 else ''} "
             f"{seeds[0]}{'-' + str(seeds[-1]) if len(seeds) > 1 else ''}; the first "
             f"{header['limit']} test frames",
             f"- package: `{header['package']}` at commit `{header['package_commit']}`",
             f"- command: `{header['command']}`",
             f"- time: {header['seconds'] / 60:.1f} min wall for this invocation; "
             f"{sum(x['seconds'] for x in summaries) / 60:.1f} min summed over the (world, "
             "option) results it reports (simulation and builds included)",
             "",
             "Effect of the default = correct-aspect rate with the default minus the rate with "
             "the alternative, in points (positive: the option helps), mean over the worlds "
             "± standard error over the worlds (std / sqrt(n), ddof=1); worst world: the "
             "least effect.  Against the default: mean < 0 by more than 2 s.e.  The defaults "
             "were chosen on the tune worlds (0-9) and are not changed because of this table.",
             "",
             "| option | default | alternative | method | occlusion | default % | "
             "alternative % | effect of the default (points) | worst world | kidnap flags "
             "(default / alternative) | against |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    against = []
    for s in summaries:
        ctx = "".join(f", {k}={v}" for k, v in s["context"].items())
        for c in s["cells"]:
            lines.append(
                f"| `{s['option']}`{ctx} | {s['default']} | {s['alternative']} | {c['method']} "
                f"| {100 * c['level']:.0f}% | {_pts(c['default_rate'], sign=False)} "
                f"| {_pts(c['alternative_rate'], sign=False)} "
                f"| {_pts(c['effect'], c['effect_sem'])} "
                f"| {c['worst_world']} {_pts(c['worst_effect'])} "
                f"| {c['default_flags']} / {c['alternative_flags']} "
                f"| {'**yes**' if c['against'] else ''} |")
            if c["against"]:
                against.append((s, c))
    lines += ["", "## Against the default (for the lead; no default changed)", ""]
    if not against:
        lines.append("None: no option's effect is negative by more than 2 standard errors.")
    for s, c in against:
        lines.append(f"- `{s['option']}` (default {s['default']}, alternative "
                     f"{s['alternative']}), {c['method']} at {100 * c['level']:.0f}%: "
                     f"{_pts(c['effect'], c['effect_sem'])} points (worst {c['worst_world']} "
                     f"{_pts(c['worst_effect'])})")
    lines += ["", "## Per world", ""]
    for s in summaries:
        ctx = "".join(f", {k}={v}" for k, v in s["context"].items())
        lines += [f"### `{s['option']}` ([{s['folder']}](../ablations/{s['folder']}/)){ctx}", ""]
        if s["maps"]:
            lines += ["| world | value | aspects | cross-pass pairs sharing an aspect "
                      "(non-transitional / all) |", "|---|---|---|---|"]
            for m in s["maps"]:
                nt, al = (("-" if m[k] is None else f"{100 * m[k]:.1f}%")
                          for k in ("share_nontransitional", "share_all"))
                lines.append(f"| {m['world']} | {m['value']} | {m['n_aspects']} | {nt} / {al} |")
            lines.append("")
        kid = s["kidnaps"] > 0
        lines += ["| world | method | occlusion | default % | alternative % | effect (points) "
                  "| kidnap flags |" + (" teleports recovered within 10 frames | flags away "
                                        "from teleports |" if kid else ""),
                  "|---|---|---|---|---|---|---|" + ("---|---|" if kid else "")]
        for c in s["cells"]:
            for p in c["per_world"]:
                line = (f"| {p['world']} | {c['method']} | {100 * c['level']:.0f}% "
                        f"| {_pts(p['default_rate'], sign=False)} "
                        f"| {_pts(p['alternative_rate'], sign=False)} "
                        f"| {_pts(p['effect'], p['effect_sem_seeds'])} "
                        f"| {p['default_flags']} / {p['alternative_flags']} |")
                if kid and "teleports" in p:
                    line += (f" {p['default_recovered']} / {p['alternative_recovered']} of "
                             f"{p['teleports']} | {p['default_flags_away']} / "
                             f"{p['alternative_flags_away']} |")
                lines.append(line)
        lines.append(f"\n({s['seconds'] / 60:.1f} min for this option)\n")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# the command line


def _commit(path: Path) -> str:
    """``git rev-parse --short HEAD`` of the repository holding ``path``, ``-dirty`` when
    the package folder has changes."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=path, text=True,
                              capture_output=True, check=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=path,
                               text=True, capture_output=True, check=True,
                               timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def select(names) -> tuple:
    """The :data:`OPTIONS` named by folder or dotted option (all of them for ``None``)."""
    if not names:
        return OPTIONS
    known = {o.folder for o in OPTIONS} | {o.option for o in OPTIONS}
    bad = [n for n in names if n not in known]
    if bad:
        raise HierlocError(f"--options: unknown option {bad[0]!r}; known: "
                           + ", ".join(o.option for o in OPTIONS))
    return tuple(o for o in OPTIONS if o.folder in names or o.option in names)


def _csv(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder of options.md, options.json, runs/")
    ap.add_argument("--worlds", default=",".join(REPORT_WORLDS),
                    help=f"comma-separated worlds (default {','.join(REPORT_WORLDS)})")
    ap.add_argument("--options", default=None,
                    help="comma-separated folders or dotted options (default: all adopted)")
    ap.add_argument("--seeds", type=int, default=1, help="paired seeds (default 1)")
    ap.add_argument("--limit", type=int, default=150, help="first N test frames (default 150)")
    ap.add_argument("--levels", default=",".join(f"{v:g}" for v in LEVELS),
                    help="occlusion levels (default 0,0.3,0.6)")
    ap.add_argument("--cache", default=None,
                    help="folder of the simulated datasets and maps (default OUT/cache)")
    ap.add_argument("--workers", type=int, default=1, help="processes over the worlds")
    a = ap.parse_args(argv)
    try:
        levels = [float(v) for v in _csv(a.levels)]
    except ValueError:
        ap.error(f"--levels: expected comma-separated numbers, got {a.levels!r}")
    worlds = _csv(a.worlds)
    if not worlds:
        ap.error("--worlds: expected at least one world")
    if a.seeds < 1 or a.limit < 1 or a.workers < 1:
        ap.error("--seeds, --limit and --workers must be positive")
    try:
        options = select(_csv(a.options) if a.options else None)
    except HierlocError as exc:
        ap.error(str(exc))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(a.cache) if a.cache else out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    args = {"out": str(out), "cache": str(cache), "levels": levels,
            "seeds": list(range(a.seeds)), "limit": a.limit}
    import hierloc

    package = Path(hierloc.__file__).resolve().parent
    print(f"hierloc from {package} ({_commit(package)}); {len(options)} options on "
          f"{', '.join(worlds)}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        if a.workers == 1 or len(worlds) == 1:
            per = {w: run_world(w, options, args) for w in worlds}
        else:
            with ProcessPoolExecutor(min(a.workers, len(worlds))) as ex:
                futs = {w: ex.submit(run_world, w, options, args) for w in worlds}
                per = {w: f.result() for w, f in futs.items()}
    except HierlocError as exc:
        print(f"options_report.py: error: {exc}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - t0
    summaries = [summarize(opt, {w: per[w][i] for w in worlds})
                 for i, opt in enumerate(options)]
    header = {"worlds": worlds, "levels": levels, "seeds": args["seeds"], "limit": a.limit,
              "report": any(is_report_world(w) for w in worlds), "package": str(package),
              "package_commit": _commit(package), "seconds": seconds,
              "command": " ".join(["python", "evaluation/options_report.py",
                                   *(argv if argv is not None else sys.argv[1:])])}
    (out / "options.json").write_text(json.dumps(
        {**header, "note": REPORT_LABEL if header["report"] else None,
         "options": summaries}, indent=1, default=float))
    (out / "options.md").write_text(format_report(summaries, header))
    print(f"wrote {out / 'options.md'} and {out / 'options.json'} ({seconds / 60:.1f} min)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
