"""The runner every ``evaluation/ablations/<option>/run.py`` calls: one option, several values.

:func:`run_ablation` simulates each world once (``hierloc.sim.simulate(world, seed=0)``, the
dataset folder cached under ``--cache DIR``), builds its map once per set of build parameters
(``hierloc.build.build_map(..., seed=0)``, cached there too), and localizes the test split with
every value of the option, everything else at its default, on the same seeds: for seed ``s``
``Localizer(hmap, method, rng=s, params=...).run(ds, perturb=occlusion(level, "const",
s + 1))``, scored by
:func:`hierloc.localize.score`, as ``evaluation/localize_accuracy.py`` does.  The same seeds for
every value make the comparison *paired*: the table gives, per world, method, occlusion level
and value, the mean correct-aspect rate over the seeds with its standard error, and the mean
over the seeds of (this value's rate minus the default's rate, same seed) with the standard
error of that mean, which is much smaller than the spread of the rates themselves.

Options are dotted paths.  ``"error_repeats"``, ``"heading_filter"`` (values such as ``None``),
``"kidnap.threshold"``, ``"projection.scale_quantile"`` and ``"motion.length_sigma"`` name
fields of :class:`hierloc.localize.LocalizeParams` and of the dataclasses it holds (replaced
with :func:`dataclasses.replace` at every level).  ``"build.aspects.assign.knn"`` names a
field of :class:`hierloc.build.BuildParams`: every value then builds its own map, and the
table gains, per world and value, the share of cross-pass pairs (training frames within
0.25 m, more than 30 frames apart in capture order, both non-transitional) that share an
aspect (``revisit_share`` of ``evaluation/aspects_quality.py``).  ``build_overrides``
(``{"aspects.knn": 8}``) changes the maps of every value alike.

Worlds: the named worlds of :func:`hierloc.sim.simulate` (``office``, ``outdoor``,
``campus``, ``rooms``) and, where the simulator has them, the procedural families
(``indoor-N``, ``outdoor-N``, ``mixed-N``).  The ablations choose defaults, so they run only
on the *tune* worlds (numbers 0-9 of a family) and the named worlds: a *report* world
(numbers 100-109) is refused.  Without ``--worlds`` a ``run.py`` uses :data:`TUNE_WORLDS`
when the families exist, ``office`` otherwise.  The one exception is ``report=True``, for
``evaluation/options_report.py`` only: it lists every adopted option's effect on the report
worlds after the defaults were chosen, and its tables say so (:data:`REPORT_LABEL`).

``memo``: a dict shared by several :func:`run_ablation` calls; a run whose world, map, test
frames, method, level, seed and LocalizeParams are those of a run already in it is taken from
it, so the default's runs are localized once for many options (a run is a deterministic
function of these, the seeds fixing every draw).

Command line of every ``run.py`` (:func:`parse_args`)::

    python evaluation/ablations/<option>/run.py [--worlds a,b] [--seeds N] [--first-seed S]
        [--levels 0.3,0.6] [--methods filter] [--limit N] [--every K] [--kidnaps K]
        [--set NAME=VALUE ...] [--cache DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import json
import math
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError

__all__ = ["TUNE_WORLDS", "REPORT_LABEL", "is_report_world", "families_ready", "default_worlds",
           "check_world", "get_path", "replace_path", "run_ablation", "parse_args", "guard",
           "format_table"]

#: the tune worlds: number 0 of each procedural family (defaults are chosen on numbers 0-9)
TUNE_WORLDS = ("indoor-0", "outdoor-0", "mixed-0")
#: world numbers of the report worlds, never used to choose anything
REPORT_NUMBERS = range(100, 110)
#: the title note of a run on report worlds (``report=True``)
REPORT_LABEL = "effect on report worlds, not used to choose defaults"
#: working size of the maps (``hierloc build``'s default)
SIZE = (48, 192)
_FAMILY = re.compile(r"^(?P<family>[a-z]+)-(?P<number>-?\d+)$")
_EVALUATION = Path(__file__).resolve().parents[1]


def families_ready() -> bool:
    """True when :func:`hierloc.sim.get_world` knows the procedural family ``indoor-0``."""
    from hierloc.sim import get_world

    try:
        get_world("indoor-0")
    except Exception:  # noqa: BLE001 - any failure means: not available here
        return False
    return True


def default_worlds() -> tuple[str, ...]:
    """:data:`TUNE_WORLDS` when the families exist, else ``("office",)``."""
    return TUNE_WORLDS if families_ready() else ("office",)


def is_report_world(name: str) -> bool:
    """True for a procedural world numbered 100-109 (``indoor-100`` ... ``mixed-109``)."""
    m = _FAMILY.match(name) if isinstance(name, str) else None
    return bool(m) and int(m["number"]) in REPORT_NUMBERS


def check_world(name: str, report: bool = False) -> str:
    """``name`` if it is a world an ablation may run on; HierlocError for a report world
    unless ``report`` (the effect report of ``evaluation/options_report.py``, which chooses
    nothing)."""
    if not isinstance(name, str) or not name:
        raise HierlocError(f"--worlds: expected world names, got {name!r}")
    if is_report_world(name) and not report:
        raise HierlocError(f"--worlds: {name} is a report world (numbers "
                           f"{REPORT_NUMBERS.start}-{REPORT_NUMBERS.stop - 1}); ablations choose "
                           "defaults and run on the tune worlds (numbers 0-9) or the named worlds")
    return name


# ---------------------------------------------------------------------------------------------
# dotted options


def get_path(obj, path: str):
    """The value at dotted ``path`` of a (nested) dataclass, e.g. ``"kidnap.threshold"``."""
    cur = obj
    for i, part in enumerate(path.split(".")):
        if not dataclasses.is_dataclass(cur):
            where = ".".join(path.split(".")[:i]) or type(obj).__name__
            raise HierlocError(f"option {path!r}: {where} is {cur!r}, not a parameter set")
        if part not in {f.name for f in dataclasses.fields(cur)}:
            raise HierlocError(f"option {path!r}: {type(cur).__name__} has no field {part!r}")
        cur = getattr(cur, part)
    return cur


def replace_path(obj, path: str, value):
    """A copy of the (nested, frozen) dataclass ``obj`` with dotted ``path`` set to ``value``
    (``dataclasses.replace`` at every level, so each level's validation runs)."""
    head, _, rest = path.partition(".")
    get_path(obj, head)
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})


def _split_option(option: str) -> tuple[str, str]:
    if not isinstance(option, str) or not option:
        raise HierlocError(f"option: expected a dotted parameter name, got {option!r}")
    if option.startswith("build."):
        return "build", option.removeprefix("build.")
    return "localize", option


def _label(value, default) -> str:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        try:
            fresh = type(value)()
        except Exception:  # noqa: BLE001 - no defaults: every field
            fresh = None
        diff = [f"{f.name}={getattr(value, f.name)!r}" for f in dataclasses.fields(value)
                if fresh is None or getattr(value, f.name) != getattr(fresh, f.name)]
        text = f"{type(value).__name__}({', '.join(diff)})"
    else:
        text = repr(value)
    return text + (" (default)" if _same(value, default) else "")


def _same(a, b) -> bool:
    if type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))
                                       and not isinstance(a, bool) and not isinstance(b, bool)):
        return False
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - incomparable values differ
        return False


# ---------------------------------------------------------------------------------------------
# worlds, datasets, maps (cached)


def _key(doc) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:12]


def world_data(world: str, cache: Path, kidnaps: int = 0) -> Path:
    """The dataset folder of ``simulate(world, seed=0, kidnaps=kidnaps)`` under ``cache``."""
    from hierloc.sim import simulate

    folder = cache / (f"{world}-seed0" + (f"-k{kidnaps}" if kidnaps else ""))
    if not (folder / "frames.csv").is_file():
        tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=cache))
        print(f"simulating {world} (seed 0{f', {kidnaps} kidnaps' if kidnaps else ''})",
              file=sys.stderr, flush=True)
        simulate(world, seed=0, kidnaps=int(kidnaps)).write(tmp / "data")
        try:
            (tmp / "data").rename(folder)
        except OSError:     # another run of the same cache got there first
            if not (folder / "frames.csv").is_file():
                raise
            shutil.rmtree(tmp / "data")
        tmp.rmdir()
    return folder


def world_map(world: str, cache: Path, build) -> Path:
    """The map of ``world``'s training split built with ``build`` (a BuildParams), cached."""
    from hierloc.build import build_map
    from hierloc.data import read_dataset

    data = world_data(world, cache)
    path = cache / f"{world}-seed0-{_key(build.to_dict())}.hmap"
    if not path.is_file():
        print(f"building the map of {world}", file=sys.stderr, flush=True)
        ds = read_dataset(data, size=SIZE, split="train")
        m = build_map(ds, build, seed=0, workers=1, progress=False)
        m.info["split"] = "train"
        m.save(path)
    return path


def _cross_pass(hmap, data: Path) -> dict:
    """Cross-pass pairs of the map's training frames that share an aspect, and the quality of
    its bottom-level layouts (:func:`hierloc.evaluate.layout.layout_quality`: the residual
    of the median aspect and weighted by members, the share of aspects in one piece)."""
    if str(_EVALUATION) not in sys.path:
        sys.path.insert(0, str(_EVALUATION))
    from aspects_quality import revisit_share

    from hierloc.data import read_dataset
    from hierloc.evaluate.layout import layout_quality, training_truth

    ds = read_dataset(data, size=None, split="train", load_images=False)
    pairs, share_all, share_nt = revisit_share(np.asarray(hmap.aspect_of_frame), ds.poses)
    lay = layout_quality(hmap, training_truth(hmap, ds))["summary"]
    return {"n_aspects": int(hmap.n_aspects), "pairs": pairs, "share_all": share_all,
            "share_nontransitional": share_nt,
            "bottom_residual_median": lay["bottom_residual_median"],
            "bottom_residual_weighted": lay["bottom_residual_weighted"],
            "one_piece_rate": lay["one_piece_rate"]}


# ---------------------------------------------------------------------------------------------
# the runner


def _sem(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")


def _check_levels(levels):
    out = []
    for v in levels:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise HierlocError(f"--levels: occlusion levels lie in [0, 1), got {v!r}")
        out.append(float(v))
    if not out:
        raise HierlocError("--levels: expected at least one occlusion level")
    return out


def run_ablation(option: str, values, *, methods=("filter",), levels=(0.3, 0.6),
                 worlds=("office",), seeds=range(3), limit=None, every=1,
                 build_overrides=None, out=None, cache=None, kidnaps: int = 0,
                 localize_overrides=None, quiet: bool = False, report: bool = False,
                 memo: dict | None = None) -> dict:
    """Localize with each of ``values`` of ``option`` on the same seeds; print the table.

    option: a dotted field of LocalizeParams, or ``"build.<field of BuildParams>"``.  values:
    the values compared; the option's default is added when missing (the paired differences
    are against it).  methods / levels / worlds / seeds: the grid (levels: occlusion in
    [0, 1)).  limit: first test frames only; every: every k-th test frame.  build_overrides:
    ``{dotted BuildParams field: value}`` for every map; localize_overrides: ``{dotted
    LocalizeParams field: value}`` for every value (the context the option is measured in,
    e.g. ``{"clean_plain": False}``).  out: a JSON file for every run and row.  cache: the
    folder of the simulated datasets and maps (default: a new temporary folder).  kidnaps:
    > 0 runs on the test run simulated with that many teleports and adds the kidnapped-robot
    figures (right away from the teleports, teleports recovered within 10 frames).
    report: allow the report worlds (numbers 100-109), for the effect report of
    ``evaluation/options_report.py`` only; the table's title then carries
    :data:`REPORT_LABEL`.  Without it a report world is refused, since ablations choose
    defaults.  memo: a dict of runs shared between calls (see the module docstring).
    Returns ``{"option", "default", "runs", "rows", "maps", "table", ...}``.
    """
    from hierloc.build import BuildParams
    from hierloc.localize import METHODS, LocalizeParams

    target, path = _split_option(option)
    base_loc, base_build = LocalizeParams(), BuildParams()
    for k, v in (build_overrides or {}).items():
        base_build = replace_path(base_build, k, v)
    for k, v in (localize_overrides or {}).items():
        base_loc = replace_path(base_loc, k, v)
    default = get_path(base_build if target == "build" else base_loc, path)
    values = list(values)
    if not values:
        raise HierlocError(f"{option}: expected at least one value to compare")
    if not any(_same(v, default) for v in values):
        values.append(default)
    # every value is validated before any work
    variants = []
    for v in values:
        if target == "build":
            variants.append((v, base_loc, replace_path(base_build, path, v)))
        else:
            variants.append((v, replace_path(base_loc, path, v), base_build))
    methods = list(methods)
    for m in methods:
        if m not in METHODS:
            raise HierlocError(f"--methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    levels = _check_levels(levels)
    worlds = [check_world(w, report=report) for w in worlds]
    from hierloc.sim import get_world

    for w in worlds:                # an unknown world fails here, before any run
        get_world(w)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise HierlocError("--seeds: expected at least one seed")
    if limit is not None and (isinstance(limit, bool) or int(limit) < 1):
        raise HierlocError(f"--limit: expected a positive number of frames, got {limit!r}")
    if int(every) < 1:
        raise HierlocError(f"--every: expected a positive integer, got {every!r}")
    if int(kidnaps) < 0:
        raise HierlocError(f"--kidnaps: expected a number of teleports >= 0, got {kidnaps!r}")
    if cache is None:
        with tempfile.TemporaryDirectory(prefix="ablation-") as tmp:
            return _run(option, path, target, variants, default, methods, levels, worlds, seeds,
                        limit, every, kidnaps, build_overrides, localize_overrides, out,
                        Path(tmp), quiet, bool(report), memo)
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    return _run(option, path, target, variants, default, methods, levels, worlds, seeds, limit,
                every, kidnaps, build_overrides, localize_overrides, out, cache, quiet,
                bool(report), memo)


def _run(option, path, target, variants, default, methods, levels, worlds, seeds, limit, every,
         kidnaps, build_overrides, localize_overrides, out, cache, quiet, report=False,
         memo=None) -> dict:
    from hierloc.data import read_dataset
    from hierloc.evaluate.perturb import occlusion
    from hierloc.hmap import HierarchicalMap
    from hierloc.localize import Localizer, kidnap_report, score


    runs, maps = [], []
    t_start = time.perf_counter()
    for world in worlds:
        data = world_data(world, cache)
        test_data = world_data(world, cache, kidnaps) if kidnaps else data
        loaded: dict = {}
        for vi, (v, lp, bp) in enumerate(variants):
            mpath = world_map(world, cache, bp)
            if mpath not in loaded:
                hmap = HierarchicalMap.load(mpath)
                ds = read_dataset(test_data, size=tuple(hmap.image_shape), split="test")
                if every > 1:
                    ds = ds.select(np.arange(0, len(ds), int(every)))
                loaded[mpath] = (hmap, ds)
            hmap, ds = loaded[mpath]
            if target == "build":
                maps.append({"world": world, "value": _label(v, default), "vi": vi,
                             **_cross_pass(hmap, data)})
            for method in methods:
                for level in levels:
                    for sd in seeds:
                        key = (str(mpath), str(test_data), int(every), limit, method, level, sd,
                               repr(lp))
                        if memo is not None and key in memo:
                            rec = {**memo[key], "world": world, "value": _label(v, default),
                                   "vi": vi, "memo": True}
                            runs.append(rec)
                            if not quiet:
                                print(f"{world} {method} occ {level:.2f} {rec['value']} seed "
                                      f"{sd}: aspect {100 * rec['correct_aspect_rate']:.1f}%"
                                      " (the same run as before)", file=sys.stderr, flush=True)
                            continue
                        loc = Localizer(hmap, method, rng=sd, params=lp)
                        t0 = time.perf_counter()
                        est = loc.run(ds, limit=limit, perturb=occlusion(level, "const", sd + 1))
                        dt = time.perf_counter() - t0
                        s = score(hmap, est, ds.poses[: len(est)])
                        rec = {"world": world, "method": method, "level": level,
                               "value": _label(v, default), "vi": vi, "seed": sd,
                               "seconds": dt, "n": len(est),
                               "correct_aspect_rate": s["correct_aspect_rate"],
                               "correct_rate": s["correct_rate"],
                               "median_position_error": s["median_position_error"],
                               "n_kidnap_flags": s["n_kidnap_flags"]}
                        if kidnaps:
                            rep = kidnap_report(hmap, est, ds.poses[: len(est)],
                                                ds.kidnapped[: len(est)])
                            rec.update(correct_rate_away=rep["correct_rate_away"],
                                       n_teleports=rep["n_teleports"],
                                       recovered=sum(r is not None and r < 10
                                                     for r in rep["recovery_frames"]),
                                       flags_away=len(rep["flags_away"]))
                        runs.append(rec)
                        if memo is not None:
                            memo[key] = dict(rec)
                        if not quiet:
                            print(f"{world} {method} occ {level:.2f} {rec['value']} seed {sd}:"
                                  f" aspect {100 * rec['correct_aspect_rate']:.1f}%"
                                  f" flags {rec['n_kidnap_flags']}"
                                  f" ({len(est) / dt:.0f} fps)", file=sys.stderr, flush=True)
    rows = _rows(runs, variants, default, kidnaps)
    context = {**{f"build.{k}": v for k, v in (build_overrides or {}).items()},
               **(localize_overrides or {})}
    frames = ("every test frame" if limit is None and every == 1 else
              f"test frames {'every ' + str(every) + ', ' if every > 1 else ''}"
              f"{'first ' + str(limit) if limit is not None else 'all'}")
    what = f"seeds {seeds[0]}-{seeds[-1]}, {frames}" + (f", {kidnaps} teleports" if kidnaps
                                                        else "")
    if report:
        what = f"{REPORT_LABEL}; {what}"
    table = format_table(option, rows, maps, kidnaps, context, what)
    print(table)
    print(f"\n{len(runs)} runs in {time.perf_counter() - t_start:.0f} s")
    result = {"option": option, "default": _label(default, default), "worlds": worlds,
              "methods": methods, "levels": levels, "seeds": seeds, "limit": limit,
              "every": int(every), "kidnaps": int(kidnaps), "report": bool(report),
              "note": REPORT_LABEL if report else None,
              "build_overrides": {k: repr(v) for k, v in (build_overrides or {}).items()},
              "localize_overrides": {k: repr(v) for k, v in
                                     (localize_overrides or {}).items()},
              "runs": runs, "rows": rows, "maps": maps, "table": table}
    if out is not None:
        Path(out).write_text(json.dumps(result, indent=1, default=float))
    return result


def _rows(runs, variants, default, kidnaps) -> list[dict]:
    d_vi = next(i for i, (v, _, _) in enumerate(variants) if _same(v, default))
    groups: dict = {}
    for r in runs:
        groups.setdefault((r["world"], r["method"], r["level"]), {}).setdefault(
            r["vi"], {})[r["seed"]] = r
    rows = []
    for (world, method, level), by_vi in groups.items():
        ref = by_vi.get(d_vi, {})
        for vi in sorted(by_vi):
            per_seed = by_vi[vi]
            rates = [per_seed[s]["correct_aspect_rate"] for s in sorted(per_seed)]
            diffs = [per_seed[s]["correct_aspect_rate"] - ref[s]["correct_aspect_rate"]
                     for s in sorted(per_seed) if s in ref]
            row = {"world": world, "method": method, "level": level,
                   "value": next(iter(per_seed.values()))["value"], "default": vi == d_vi,
                   "n_seeds": len(rates), "rate": float(np.mean(rates)), "rate_sem": _sem(rates),
                   "diff": float(np.mean(diffs)) if diffs else float("nan"),
                   "diff_sem": _sem(diffs),
                   "right_place": float(np.mean(
                       [per_seed[s]["correct_rate"] for s in per_seed])),
                   "median_position_error": float(np.median(
                       [per_seed[s]["median_position_error"] for s in per_seed])),
                   "kidnap_flags": int(sum(per_seed[s]["n_kidnap_flags"] for s in per_seed))}
            if kidnaps:
                row.update(correct_rate_away=float(np.mean(
                    [per_seed[s]["correct_rate_away"] for s in per_seed])),
                    recovered=int(sum(per_seed[s]["recovered"] for s in per_seed)),
                    teleports=int(sum(per_seed[s]["n_teleports"] for s in per_seed)),
                    flags_away=int(sum(per_seed[s]["flags_away"] for s in per_seed)))
            rows.append(row)
    return rows


def _pm(mean, sem, scale=100.0, sign=False) -> str:
    if not math.isfinite(mean):
        return "-"
    m = f"{scale * mean:+.2f}" if sign else f"{scale * mean:.2f}"
    return m if not math.isfinite(sem) else f"{m} ± {scale * sem:.2f}"


def format_table(option: str, rows, maps=(), kidnaps: int = 0, context=None,
                 what: str = "") -> str:
    """The markdown table(s) of :func:`run_ablation`'s rows (and, for a build option, maps);
    ``context``: the other options changed for every value, ``what``: the seeds and frames
    (both named in the title)."""
    out = []
    if maps:
        out += [f"Maps ({option}): aspects, the cross-pass pairs (training frames within "
                "0.25 m, more than 30 frames apart) that share an aspect, of the pairs of two "
                "non-transitional frames / of all pairs, and the bottom-level layouts "
                "(`hierloc evaluate layout`: residual of the median aspect / weighted by "
                "members, aspects in one piece)", "",
                "| world | value | aspects | cross-pass pairs sharing an aspect | of all pairs "
                "| bottom residual | one piece |",
                "|---|---|---|---|---|---|---|"]

        def res(m, k):
            return "-" if m.get(k) is None else f"{m[k]:.3f}"

        for m in maps:
            nt, al, one = (("-" if m.get(k) is None else f"{100 * m[k]:.1f}%")
                           for k in ("share_nontransitional", "share_all", "one_piece_rate"))
            out.append(f"| {m['world']} | {m['value']} | {m['n_aspects']} | {nt} | {al} | "
                       f"{res(m, 'bottom_residual_median')} / "
                       f"{res(m, 'bottom_residual_weighted')} | {one} |")
        out.append("")
    head = ("| world | method | occlusion | value | correct aspect % (± s.e.) "
            "| paired difference to the default (points) | right place % "
            "| median position error (m) | kidnap flags |")
    sep = "|---|---|---|---|---|---|---|---|---|"
    if kidnaps:
        head += " right away from teleports % | teleports recovered within 10 frames | " \
                "flags away from teleports |"
        sep += "---|---|---|"
    n = rows[0]["n_seeds"] if rows else 0
    ctx = "".join(f", {k}={v!r}" for k, v in (context or {}).items())
    out += [f"{option}: mean over {n} seed{'s' if n != 1 else ''}"
            f"{' (' + what + ')' if what else ''}{ctx}", "", head, sep]
    for r in rows:
        line = (f"| {r['world']} | {r['method']} | {100 * r['level']:.0f}% | {r['value']} "
                f"| {_pm(r['rate'], r['rate_sem'])} "
                f"| {'-' if r['default'] else _pm(r['diff'], r['diff_sem'], sign=True)} "
                f"| {100 * r['right_place']:.1f} "
                f"| {r['median_position_error']:.3f} | {r['kidnap_flags']} |")
        if kidnaps:
            line += (f" {100 * r['correct_rate_away']:.1f} | {r['recovered']} / {r['teleports']}"
                     f" | {r['flags_away']} |")
        out.append(line)
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# the command line of every run.py


def _csv(kind):
    def parse(text):
        try:
            return [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")\
                from None
    return parse


def _setting(text):
    name, eq, value = text.partition("=")
    if not eq or not name.strip():
        raise argparse.ArgumentTypeError(f"expected name=value, got {text!r}")
    try:
        parsed = ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        parsed = value.strip()
    return name.strip(), parsed


def parse_args(argv, doc: str, *, methods=("filter",), levels=(0.3, 0.6), seeds: int = 3,
               worlds=None, kidnaps: int = 0, every: int = 1, overrides=None) -> dict:
    """Parse a run.py's command line; the keyword arguments of :func:`run_ablation`.

    The keywords are that run.py's defaults (``worlds=None``: :func:`default_worlds`;
    ``overrides``: ``{dotted option: value}`` of the context, LocalizeParams fields or
    ``build.``-prefixed BuildParams fields, which ``--set`` adds to)."""
    first = (doc or "").strip().splitlines()[0] if doc else None
    ap = argparse.ArgumentParser(description=first,
                                 epilog="Worlds: named (office, outdoor, campus, rooms) or "
                                        "tune worlds of the families (indoor-N, outdoor-N, "
                                        "mixed-N with N in 0-9); never the report worlds "
                                        "(100-109).")
    ap.add_argument("--worlds", type=_csv(str), default=None,
                    help="comma-separated worlds (default: "
                         + (",".join(worlds) if worlds else
                            f"{','.join(TUNE_WORLDS)} where the families exist, else office")
                         + ")")
    ap.add_argument("--seeds", type=int, default=seeds,
                    help=f"number of seeds of the localizer and the occlusion (default {seeds})")
    ap.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--levels", type=_csv(float), default=list(levels),
                    help="occlusion levels (default " + ",".join(f"{v:g}" for v in levels) + ")")
    ap.add_argument("--methods", type=_csv(str), default=list(methods),
                    help="localization methods (default " + ",".join(methods) + ")")
    ap.add_argument("--limit", type=int, default=None, help="first N test frames only")
    ap.add_argument("--every", type=int, default=every,
                    help=f"every k-th test frame (default {every})")
    ap.add_argument("--kidnaps", type=int, default=kidnaps,
                    help=f"teleports in the test run (default {kidnaps})")
    ap.add_argument("--cache", default=None,
                    help="folder for the simulated datasets and maps (default: a temporary one)")
    ap.add_argument("--set", type=_setting, action="append", default=[], metavar="NAME=VALUE",
                    help="another option for every value, e.g. clean_plain=False or "
                         "build.aspects.knn=8 (repeatable)")
    ap.add_argument("--json", default=None, help="write every run and row to this JSON file")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds: expected a positive number of seeds, got {a.seeds}")
    settings = {**(overrides or {}), **dict(a.set)}
    loc = {k: v for k, v in settings.items() if not k.startswith("build.")}
    build = {k.removeprefix("build."): v for k, v in settings.items() if k.startswith("build.")}
    return {"worlds": tuple(a.worlds) if a.worlds else tuple(worlds or default_worlds()),
            "seeds": range(a.first_seed, a.first_seed + a.seeds), "levels": tuple(a.levels),
            "methods": tuple(a.methods), "limit": a.limit, "every": a.every,
            "kidnaps": a.kidnaps, "cache": a.cache, "out": a.json,
            "localize_overrides": loc or None, "build_overrides": build or None}


def guard(main, argv=None) -> int:
    """Run ``main(argv)``; a HierlocError is one line on stderr and exit status 2."""
    try:
        return int(main(argv) or 0)
    except HierlocError as exc:
        print(f"{Path(sys.argv[0]).name}: error: {exc}", file=sys.stderr)
        return 2
