"""Generalization protocol: tune on one set of procedural worlds, report on another.

The defaults of hierloc were chosen on the test runs of fixed simulated worlds; a figure
measured there says little about worlds the method has never seen.  This protocol measures
every figure of the project's goals on procedurally generated worlds
(:func:`hierloc.sim.simulate` with ``"FAMILY-N"``; families ``indoor``, ``outdoor``,
``mixed``) and keeps two disjoint sets of them apart:

* **tune** worlds: numbers 0-9 of every family, for choosing defaults;
* **report** worlds: numbers 100-109, run once, with the final code, for the figures the
  project states.  ``--numbers`` narrows a set (numbers outside it are refused).

For every world and capture (``dense`` ~0.1 m between frames, ``sparse`` ~1 m, ``tour`` a
few unordered panoramas per room without odometry) the run is simulated into
``OUT/worlds/<world>/<capture>/data``, the map is built with the default
:func:`hierloc.build.build_map`, and on ``dense``:

* **compass** (Štivec et al., Appendix A): heading error of the training run's compass
  headings, ``e_i = wrap(h_i - theta_i - c)`` with ``c`` the circular mean of ``h - theta``
  (the compass's reference is free), median and p95 of ``|e|`` in degrees, with odometry
  (the map's own headings: ``build_map`` runs :func:`hierloc.compass.align_sequence` with the
  odometry's turns) and from images alone (``align_sequence`` without odometry); and the
  **direction bias** (:func:`direction_bias`): at the places driven both ways, the mean
  ``e`` of the frames driven forward minus that of the frames driven backward, so an error
  that flips sign with the direction of travel (translation parallax) shows as twice its
  amplitude; a PNG of ``e`` along the run;
* **aspects** (Štivec et al., Sect. 2.1-2.2): number of aspects, share of transitional
  frames, share of the frame pairs within 0.25 m and more than 30 frames apart that share an
  aspect (``evaluation/aspects_quality.py``'s ``revisit_share``);
* **layouts** (Štivec et al., Sect. 2.3; ``hierloc evaluate layout``'s figures): the
  similarity-aligned relative residual of the top level and of the bottom level (median
  aspect, weighted by members), aspects in one piece, layouts converged, merges' precision
  against true revisits and recall of the cross-pass pairs within 0.25 m
  (:func:`measure_layouts`; a stored result without them gains them from its saved
  ``model.hmap`` and ``data`` when resumed, :func:`add_layouts`);
* **localization** (Štivec et al., Sect. 3.2): correct aspect rate of ``hierarchy`` and
  ``filter`` on the test run at 0 / 30 / 60 % occlusion (one grey level per rectangle,
  :func:`hierloc.localize.score`), and the position error ratio: median position error at 0 %
  over the median true distance from every test frame to its nearest training frame (1.0:
  as good as the map's sampling allows);
* **kidnapping** (Štivec et al., Sect. 3.2; Jogan et al., Sect. 4): a second test run
  simulated with ``kidnaps=4``; teleports recovered within 10 frames, recovery frames and
  kidnappings reported away from teleports (:func:`hierloc.localize.kidnap_report`), and the
  frames reported kidnapped on the plain test run (no teleports) at 0 % occlusion;
* **online mapping** (Jogan et al., Sect. 3.3): revisit recall and precision and the model's
  bytes over the raw 8-bit training pixels (``evaluation/online_accuracy.py``);

and on every capture **re-identification**: every training panorama, turned by a seeded
random number of columns and localized alone by each method (a fresh localizer state per
query), must return the same training frame with the heading within one column
(:func:`hierloc.localize.evaluate.reidentify`).

Every world-capture is one task; its ``result.json`` is written as soon as it is done and a
rerun skips the tasks whose result exists (resumable; a result computed with other settings
is refused).  ``OUT/report.json`` and ``OUT/report.md`` give for every figure the mean over
worlds, the standard error ``std / sqrt(n)`` (ddof=1), the worst world, per family and over
all, and each goal with pass / fail (:data:`FIGURES`).

Budget: the full report run (3 families x 10 worlds, dense + sparse + tour, 90 tasks) must
finish in under 3 hours with ``--workers 2`` on this 2-core machine.  CPU seconds per task
(the ``cpu_s`` of each result.json; CPU time, because the machine was shared while
measuring), on the tune worlds 0 with the full protocol (``--worlds tune --numbers 0``)::

    world      train/test  build  localize  kidnap  online  re-id  other  dense  sparse+tour
    indoor-0    1564/764     71      220      24      36     124     27    502      21
    outdoor-0   1038/527     30      101      13      24      57     18    243      14
    mixed-0     1428/746     29      166      17      21     105     18    356      13

    10 x (502 + 243 + 356) + 10 x (21 + 14 + 13) = 11,490 CPU s = 192 CPU min
    over 2 workers: 96 min; one dense task (<= 9 min) with the other worker idle at the end:
    about 105 min; 20 % for two processes sharing the memory bandwidth: about 125 min < 180

so the protocol localizes every test frame (``test_every=1``).  Measured: the full report run
took 67.3 and 76.4 min wall with ``--workers 2`` on two occasions (131.8 and 133.4 CPU min
summed over the 90 tasks; ``evaluation/reports/report-worlds-full.md``).  On a machine
loaded by other jobs the wall time grows with the load (2.3-2.8x the CPU time at a load of
5-7 while these were measured); ``--test-every 2`` halves the localization, the largest
stage.  ``--quick``
(6 dense tasks with 150 test frames, 6 sparse): about 25 CPU min, some 13 min with
``--workers 2`` on an idle machine.

Run::

    .venv/bin/python evaluation/generalization.py --worlds tune --quick --workers 2 --out DIR
    .venv/bin/python evaluation/generalization.py --worlds report --workers 2 --out DIR
        [--families indoor,outdoor,mixed] [--captures dense,sparse,tour] [--numbers 0,1]
        [--seed 0] [--dask ADDR] [--set localize.filter.heading.kalman=false] [--world-names office]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import importlib.util  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from hierloc._util import HierlocError, as_generator, parse_size, write_json_atomic  # noqa: E402
from hierloc.evaluate.perturb import occlusion  # noqa: E402
from hierloc.localize.evaluate import reidentify  # noqa: E402

HERE = Path(__file__).resolve().parent
FAMILIES = ("indoor", "outdoor", "mixed")
CAPTURES = ("dense", "sparse", "tour")
SETS = {"tune": tuple(range(0, 10)), "report": tuple(range(100, 110))}
QUICK_NUMBERS = {"tune": (0, 1), "report": (100, 101)}
METHODS = ("global", "global-robust", "hierarchy", "filter")
OCCLUSIONS = (0.0, 0.3, 0.6)


# ---------------------------------------------------------------------------- protocol
@dataclasses.dataclass(frozen=True)
class Protocol:
    """How much of every run is measured.

    test_every : localize every k-th frame of the dense test run (default 1: all).
    test_limit : at most this many (selected) test frames (default None: all).
    occlusions : occlusion levels of the localization figures (default 0, 0.3, 0.6).
    kidnaps : teleports in the kidnapped test run (default 4).
    size : working size of the panoramas (default 48x192).
    n_train, n_test : frames of the simulated dense runs (default None: the world's spacing;
        small values make tiny runs for tests).
    """

    test_every: int = 1
    test_limit: int | None = None
    occlusions: tuple = OCCLUSIONS
    kidnaps: int = 4
    size: tuple = (48, 192)
    n_train: int | None = None
    n_test: int | None = None


#: The full protocol and the ``--quick`` one (the first 150 test frames).
FULL = Protocol()
QUICK = Protocol(test_limit=150)


@dataclasses.dataclass(frozen=True)
class Task:
    """One world and one capture: where it goes and how it is measured."""

    world: str            # "indoor-3" or a named world ("office")
    family: str           # "indoor" (a named world is its own family)
    number: int | None
    capture: str
    out: str              # OUT/worlds/<world>/<capture>
    seed: int = 0
    protocol: Protocol = FULL
    sets: tuple = ()      # ("localize.filter.heading.kalman=false", ...)
    params: tuple = ()    # (("localize", LocalizeParams(...)), ...): bases for ``sets``

    @property
    def name(self) -> str:
        return f"{self.world}/{self.capture}"

    def settings(self) -> dict:
        """What a stored result must have been computed with to be reused."""
        from hierloc._util import params_dict

        out = {"seed": int(self.seed), "protocol": _plain(dataclasses.asdict(self.protocol)),
               "sets": list(self.sets)}
        if self.params:
            out["params"] = {g: _plain(params_dict(p)) for g, p in self.params}
        return out

    def parameters(self) -> dict:
        """The build, localize and online parameters of the task (:func:`parse_sets`)."""
        return parse_sets(self.sets, dict(self.params))


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def world_numbers(worlds: str, numbers=None, quick: bool = False) -> tuple[int, ...]:
    """The world numbers of the ``tune`` or ``report`` set; ``numbers`` narrows it (every
    number must belong to the set, so tuning never touches a report world)."""
    if worlds not in SETS:
        raise HierlocError(f"--worlds: expected tune or report, got {worlds!r}")
    allowed = SETS[worlds]
    if numbers is None:
        return QUICK_NUMBERS[worlds] if quick else allowed
    nums = tuple(int(n) for n in numbers)
    if not nums:
        raise HierlocError("--numbers: expected at least one world number")
    bad = [n for n in nums if n not in allowed]
    if bad:
        raise HierlocError(f"--numbers: {', '.join(map(str, bad))} not in the {worlds} worlds "
                           f"({allowed[0]}-{allowed[-1]})")
    return tuple(dict.fromkeys(nums))


def make_tasks(out: Path, worlds: str = "tune", families=FAMILIES, captures=None,
               numbers=None, quick: bool = False, seed: int = 0, world_names=None,
               sets=(), params: dict | None = None) -> list[Task]:
    """Every (world, capture) task of a run, in a fixed order (family, number, capture).

    ``captures`` None: dense, sparse and tour (``quick``: dense and sparse).  ``world_names``
    (debugging) replaces the families by named worlds (one world each, no number).
    ``params``: ``{"build": BuildParams, "localize": LocalizeParams, "online":
    OnlineParams}`` (any of them) instead of the defaults; ``sets`` apply on top."""
    if captures is None:
        captures = ("dense", "sparse") if quick else CAPTURES
    captures = tuple(captures)
    bad = [c for c in captures if c not in CAPTURES]
    if bad or not captures:
        raise HierlocError(f"--captures: expected some of {', '.join(CAPTURES)}, got "
                           f"{', '.join(captures) or 'nothing'}")
    protocol = QUICK if quick else FULL
    sets = tuple(sets)
    base = tuple(sorted((params or {}).items()))
    parse_sets(sets, dict(base))    # refuse a bad --set before any work
    root = Path(out) / "worlds"
    tasks = []
    if world_names:
        for name in world_names:
            for cap in captures:
                tasks.append(Task(name, name, None, cap, str(root / name / cap), seed,
                                  protocol, sets, base))
        return tasks
    fams = tuple(families)
    badf = [f for f in fams if f not in FAMILIES]
    if badf or not fams:
        raise HierlocError(f"--families: expected some of {', '.join(FAMILIES)}, got "
                           f"{', '.join(fams) or 'nothing'}")
    for fam in fams:
        for n in world_numbers(worlds, numbers, quick):
            world = f"{fam}-{n}"
            for cap in captures:
                tasks.append(Task(world, fam, n, cap, str(root / world / cap), seed,
                                  protocol, sets, base))
    return tasks


# ---------------------------------------------------------------------------- --set overrides
def _coerce(text: str, current, what: str):
    low = text.strip().lower()
    if dataclasses.is_dataclass(current) or current is None:
        if low in ("none", "null", "false", "off"):
            return None
        if dataclasses.is_dataclass(current) and low in ("true", "on", "default"):
            return type(current)()
    if isinstance(current, bool):
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise HierlocError(f"--set {what}: expected true or false, got {text!r}")
    if isinstance(current, int):
        try:
            return int(text)
        except ValueError:
            raise HierlocError(f"--set {what}: expected an integer, got {text!r}") from None
    if isinstance(current, float):
        try:
            return float(text)
        except ValueError:
            raise HierlocError(f"--set {what}: expected a number, got {text!r}") from None
    if isinstance(current, str):
        return text
    if isinstance(current, tuple):
        return tuple(_coerce(v, current[0] if current else 0.0, what) for v in text.split(","))
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _replace_path(obj, path: list[str], text: str, what: str):
    name = path[0]
    fields = {f.name for f in dataclasses.fields(obj)}
    if name not in fields:
        raise HierlocError(f"--set {what}: {type(obj).__name__} has no field {name!r} "
                           f"(fields: {', '.join(sorted(fields))})")
    cur = getattr(obj, name)
    if len(path) == 1:
        return dataclasses.replace(obj, **{name: _coerce(text, cur, what)})
    if not dataclasses.is_dataclass(cur):
        raise HierlocError(f"--set {what}: {name!r} is not a group of parameters")
    return dataclasses.replace(obj, **{name: _replace_path(cur, path[1:], text, what)})


def parse_sets(sets, base: dict | None = None) -> dict:
    """``["localize.filter.heading.kalman=false", "build.aspects.assign.knn=5"]`` -> parameter
    objects ``{"build": BuildParams, "localize": LocalizeParams, "online": OnlineParams}``
    with those fields replaced (the value parsed as the field's type; ``none`` / ``false``
    switch off an optional group).  ``base``: the objects to start from (default: the
    defaults), e.g. ``{"localize": LocalizeParams(filter=FilterParams(n_particles=100))}``."""
    from hierloc.build import BuildParams
    from hierloc.localize import LocalizeParams
    from hierloc.online import OnlineParams

    types = {"build": BuildParams, "localize": LocalizeParams, "online": OnlineParams}
    params = {g: t() for g, t in types.items()}
    for g, obj in (base or {}).items():
        if g not in types or not isinstance(obj, types[g]):
            raise HierlocError(f"parameters {g!r}: expected one of build (BuildParams), "
                               f"localize (LocalizeParams), online (OnlineParams), got "
                               f"{type(obj).__name__}")
        params[g] = obj
    for item in sets:
        if "=" not in item:
            raise HierlocError(f"--set: expected GROUP.FIELD=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        path = key.strip().split(".")
        if path[0] not in params or len(path) < 2:
            raise HierlocError(f"--set {item}: the name must start with build., localize. "
                               "or online.")
        params[path[0]] = _replace_path(params[path[0]], path[1:], text, item)
    return params


# ---------------------------------------------------------------------------- measurements
def _load_sibling(name: str):
    """A sibling script of evaluation/ as a module (no sys.path changes)."""
    mod = sys.modules.get(f"_generalization_{name}")
    if mod is not None:
        return mod
    spec = importlib.util.spec_from_file_location(f"_generalization_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def signed_heading_errors_deg(headings, true_theta) -> np.ndarray:
    """Signed heading errors (degrees) after removing the compass's free reference offset:
    ``evaluation/compass_accuracy.py``'s definition."""
    return _load_sibling("compass_accuracy").signed_errors_deg(headings, true_theta)


def travel_ways(xy, radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(forward, two_way)`` per frame of a path ``xy (n, 2)``: forward when the frame moves
    within 90 deg of the motion of the earliest frame within ``radius`` of it (default
    ``max(0.5 m, 3 median steps)``); two-way when frames of both ways lie within ``radius``.

    The definition of ``evaluation/compass_accuracy.py``."""
    return _load_sibling("compass_accuracy").travel_ways(xy, radius)


def direction_bias(signed_err_deg, xy) -> float | None:
    """Direction bias (degrees): at the places driven both ways (:func:`travel_ways`), the
    mean signed error of the forward frames minus that of the backward frames; None when
    either way has fewer than 10 % of the frames.  Translation parallax biases an image
    compass by an amount whose sign flips with the direction of travel; comparing the two ways
    at the same places separates it from errors that belong to a place."""
    e = np.asarray(signed_err_deg, dtype=np.float64)
    fwd, two = travel_ways(xy)
    f, b = two & fwd, two & ~fwd
    if f.sum() < 0.1 * e.size or b.sum() < 0.1 * e.size:
        return None
    return float(e[f].mean() - e[b].mean())


def compass_figures(headings, true_theta, xy) -> dict:
    e = signed_heading_errors_deg(headings, true_theta)
    a = np.abs(e)
    return {"median_deg": float(np.median(a)), "p95_deg": float(np.percentile(a, 95)),
            "max_deg": float(a.max()), "direction_bias_deg": direction_bias(e, xy),
            "errors_deg": [round(float(v), 2) for v in e]}


def plot_compass(result: dict, xy, path: Path, title: str) -> None:
    """Signed compass error along the training run, with odometry and from images alone;
    the background marks the frames driven backward at places driven both ways."""
    from hierloc.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(9, 3.2))
    fwd, two = travel_ways(xy)
    k = np.arange(len(fwd))
    ax.fill_between(k, -1e3, 1e3, where=two & ~fwd, color="0.88", step="mid", lw=0,
                    label="driven backward (two-way places)")
    for key, colour in (("with_odometry", "C0"), ("images_alone", "C1")):
        d = result[key]
        bias = d["direction_bias_deg"]
        ax.plot(d["errors_deg"], colour, lw=0.8,
                label=f"{key.replace('_', ' ')}: median {d['median_deg']:.2f}, p95 "
                      f"{d['p95_deg']:.2f}, bias {'-' if bias is None else f'{bias:+.2f}'}")
    lim = max(5.0, 1.1 * max(max(abs(v) for v in result[key]["errors_deg"])
                             for key in ("with_odometry", "images_alone")))
    ax.set_ylim(-lim, lim)
    ax.set_xlim(0, max(len(k) - 1, 1))
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("training frame")
    ax.set_ylabel("heading error (deg)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper right")
    save_figure(fig, path)


def nearest_training_distance(hmap, poses) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(hmap.truth)[:, :2]).query(np.asarray(poses)[:, :2])[0]


# ---------------------------------------------------------------------------- one world
def _seed_of(task: Task, *keys: int) -> int:
    """An integer seed per measurement, from the run's seed and the task's coordinates."""
    fam = FAMILIES.index(task.family) if task.family in FAMILIES else 50 + sum(
        map(ord, task.family))
    cap = CAPTURES.index(task.capture)
    num = 0 if task.number is None else int(task.number)
    ss = np.random.SeedSequence(int(task.seed), spawn_key=(fam, num, cap, *keys))
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def _simulate_kwargs(simulate, capture: str) -> dict:
    return {"capture": capture} if "capture" in inspect.signature(simulate).parameters else {}


def simulate_capture(task: Task, kidnaps: int = 0, train: bool = True):
    """The task's simulated run (``hierloc.sim.simulate``).  A simulator without capture
    modes (or a named world it does not capture sparsely) gets them emulated from the dense
    run: ``sparse`` every k-th training frame (k = 1 m / the world's spacing), ``tour`` a
    seeded shuffle of that, without odometry."""
    from hierloc.sim import simulate

    size = tuple(task.protocol.size)
    kw = _simulate_kwargs(simulate, task.capture)
    frames = {k: v for k, v in (("n_train", task.protocol.n_train),
                                ("n_test", task.protocol.n_test)) if v is not None}
    if not train:
        frames["n_train"] = 2
    if kw or task.capture == "dense":
        if task.capture != "dense":
            frames = {}
        return simulate(task.world, seed=task.seed, size=size, kidnaps=kidnaps, **kw, **frames)
    from hierloc.sim import get_world

    run = simulate(task.world, seed=task.seed, size=size)
    k = max(1, int(round(1.0 / float(get_world(task.world).spacing))))
    tr = np.flatnonzero(run.train)[::k]
    te = np.flatnonzero(run.test)[::k]
    if task.capture == "tour":
        tr = as_generator(_seed_of(task, 9)).permutation(tr)
    sub = run.select(np.r_[tr, te])
    if task.capture == "tour":
        sub.odometry = None
    return sub


def write_run(run, path: Path) -> Path:
    if run.odometry is None:
        from hierloc.data import write_dataset

        return write_dataset(path, run.images, poses=run.poses, split=list(run.split),
                             meta=run.meta)
    return run.write(path)


def _same_positions(a, b, tol: float = 1e-3) -> bool:
    """The same set of positions (any order, within ``tol`` m)."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(a)[:, :2], np.asarray(b)[:, :2]
    return len(a) == len(b) and bool(cKDTree(b).query(a)[0].max() <= tol)


def _rate(s: dict, key: str):
    v = s.get(key)
    return None if v is None or not np.isfinite(v) else float(v)


class Clock:
    """Wall and CPU seconds (this process, ``time.process_time``) per stage: ``with
    clock("build"): ...``.  CPU seconds do not grow with other jobs on the machine, so the
    budget is reckoned in them."""

    def __init__(self):
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        w, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - w
            self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c


def measure_dense(task: Task, hmap, train, test, params: dict, out: Path,
                  clock: Clock) -> dict:
    """Compass, aspects, localization, kidnapping and online figures of a dense world."""
    from hierloc.compass import align_sequence
    from hierloc.data import read_dataset
    from hierloc.localize import Localizer, kidnap_report, score
    from hierloc.online import build_online

    res: dict = {}
    proto = task.protocol
    xy = train.poses[:, :2]

    # compass: the map's headings (align_sequence with the odometry's turns) and images alone
    with clock("compass_images_alone"):
        alone = align_sequence(train.images, params["build"].compass, _seed_of(task, 1))
    res["compass"] = {"with_odometry": compass_figures(hmap.headings, train.poses[:, 2], xy),
                      "images_alone": compass_figures(alone.headings, train.poses[:, 2], xy)}
    plot_compass(res["compass"], xy, out / "compass.png", f"{task.world}: compass error")

    # aspects
    aq = _load_sibling("aspects_quality")
    aof = np.asarray(hmap.aspect_of_frame)
    pairs, share_all, share_nt = aq.revisit_share(aof, train.poses)
    res["aspects"] = {"n_aspects": int(hmap.n_aspects), "transitional_share": float(
        np.mean(aof < 0)), "cross_pass_pairs": pairs, "cross_pass_share": share_all,
        "cross_pass_share_nontransitional": share_nt,
        "mean_dim": float(np.mean([a.dim for a in hmap.aspects]))}

    res["layouts"] = measure_layouts(hmap, out / "data")

    # localization on the (selected) test run
    sel = np.arange(0, len(test), proto.test_every)
    if proto.test_limit is not None:
        sel = sel[: proto.test_limit]
    ts = test.select(sel)
    nn = float(np.median(nearest_training_distance(hmap, ts.poses)))
    loc: dict = {"n_test": int(len(ts)), "median_nearest_training_m": nn}
    with clock("localize"):
        for mi, method in enumerate(("hierarchy", "filter")):
            d: dict = {}
            for oi, occ in enumerate(proto.occlusions):
                sd = _seed_of(task, 2, mi, oi)
                t1 = time.perf_counter()
                est = Localizer(hmap, method, rng=sd, params=params["localize"]).run(
                    ts, perturb=occlusion(occ, "const", sd + 1))
                dt = time.perf_counter() - t1
                s = score(hmap, est, ts.poses)
                d[f"occ{int(round(100 * occ))}"] = {
                    "correct_aspect_rate": s["correct_aspect_rate"],
                    "correct_aspect_rate_clear": _rate(s, "correct_aspect_rate_clear"),
                    "median_position_error": s["median_position_error"],
                    "median_heading_error_deg": _rate(s, "median_heading_error_deg"),
                    "kidnap_flags": s["n_kidnap_flags"], "fps": len(est) / dt}
                if occ == 0:
                    d["position_error_ratio"] = (s["median_position_error"] / nn if nn > 0
                                                 else None)
            loc[method] = d
    res["localization"] = loc

    # kidnapping: a second test run with teleports (the training run is not re-rendered:
    # the simulator draws the test route independently of the training frames; checked)
    with clock("kidnap"):
        krun = simulate_capture(task, kidnaps=proto.kidnaps, train=False).select("test")
        if not _same_positions(krun.poses, test.poses):
            krun = simulate_capture(task, kidnaps=proto.kidnaps).select("test")
        write_run(krun, out / "kidnap_data")
        kds = read_dataset(out / "kidnap_data", size=tuple(hmap.image_shape), split="test")
        sd = _seed_of(task, 3)
        est = Localizer(hmap, "filter", rng=sd, params=params["localize"]).run(kds)
        rep = kidnap_report(hmap, est, kds.poses, kds.kidnapped)
    rec = rep["recovery_frames"]
    ok = [r is not None and r < 10 for r in rec]
    res["kidnapping"] = {
        "n_teleports": rep["n_teleports"], "recovered_within_10": int(sum(ok)),
        "recovered_share": float(np.mean(ok)) if ok else None,
        "recovery_frames": rec,
        "recovery_frames_max": max((r for r in rec if r is not None), default=None),
        "flags_away": len(rep["flags_away"]), "flags": len(rep["flags"]),
        "correct_rate_away": _rate(rep, "correct_rate_away"),
        "plain_run_flags": loc["filter"].get("occ0", {}).get("kidnap_flags")}

    # online mapping
    with clock("online"):
        oa = _load_sibling("online_accuracy")
        online, trace = build_online(train, params["online"], seed=task.seed)
        rv = oa.revisit_scores(trace, train.poses)
        mb = oa.model_bytes(online, out / "online.hmap", len(train))
    res["online"] = {"recall": rv["recall"], "precision": rv["precision"],
                     "revisits": rv["revisits"], "claims": rv["claims"],
                     "model_ratio": mb["ratio"], "model_bytes": mb["bytes"],
                     "n_aspects": int(online.n_aspects),
                     "median_ms_per_frame": oa.per_frame(trace)["median_ms"]}
    return res


LAYOUT_KEYS = ("top_residual", "bottom_residual_median", "bottom_residual_weighted",
               "aspects", "one_piece_rate", "aspects_split_places", "converged_rate",
               "merge_precision", "merge_recall", "cross_pass_pairs")


def measure_layouts(hmap, data: Path) -> dict:
    """The layouts' quality against the true positions of the training frames in the dataset
    folder ``data`` (Štivec et al. Sect. 2.3; the figures of ``hierloc evaluate layout``,
    :func:`hierloc.evaluate.layout.run_layout_quality`): similarity-aligned relative residuals
    of the top level and of the bottom level (median aspect, weighted by members), aspects in
    one piece, layouts converged, merges' precision and recall."""
    from hierloc.evaluate.layout import run_layout_quality

    q = run_layout_quality(hmap, data)[0]["summary"]
    return {k: q.get(k) for k in LAYOUT_KEYS}


def add_layouts(res: dict, out: Path) -> bool:
    """Give a stored dense result without a ``layouts`` section one, measured on the map and
    the dataset it saved (``model.hmap``, ``data``); True when it was added.  The layout
    figures read only those files, so an earlier run's results gain them without being
    recomputed (``layouts_commit`` records the commit that measured them)."""
    from hierloc.hmap import HierarchicalMap

    if res.get("capture") != "dense" or "layouts" in res or res.get("error"):
        return False
    if not (out / "model.hmap").exists() or not (out / "data").exists():
        return False
    res["layouts"] = measure_layouts(HierarchicalMap.load(out / "model.hmap"), out / "data")
    res["layouts_commit"] = git_commit()
    write_json_atomic(out / "result.json", _plain(res))
    return True


def run_world(task: Task) -> dict:
    """Simulate, build and measure one world-capture; writes ``result.json`` and returns it."""
    from hierloc.build import build_map
    from hierloc.data import read_dataset

    out = Path(task.out)
    out.mkdir(parents=True, exist_ok=True)
    params = task.parameters()
    clock = Clock()
    res: dict = {"world": task.world, "family": task.family, "number": task.number,
                 "capture": task.capture, "settings": task.settings(), "commit": git_commit()}
    with clock("total"):
        try:
            with clock("simulate"):
                write_run(simulate_capture(task), out / "data")
            size = tuple(task.protocol.size)
            train = read_dataset(out / "data", size=size, split="train")
            res["n_train"] = int(len(train))
            with clock("build"):
                hmap = build_map(train, params["build"], seed=task.seed, progress=False)
                hmap.save(out / "model.hmap")
            res["map"] = {"n_aspects": int(hmap.n_aspects),
                          "global_dim": int(np.asarray(hmap.global_basis).shape[1]),
                          "warnings": [str(w) for w in getattr(hmap, "warnings", None) or []]}
            if task.capture == "dense":
                test = read_dataset(out / "data", size=size, split="test")
                res["n_test"] = int(len(test))
                res.update(measure_dense(task, hmap, train, test, params, out, clock))
            with clock("reidentify"):
                reid = reidentify(hmap, train.images, METHODS, _seed_of(task, 4),
                                  params["localize"])
            res["reidentification"] = reid
            res["reidentification_by"] = "hierloc.localize.evaluate.reidentify"
        except Exception as exc:   # recorded, so one bad world does not stop the others
            res["error"] = f"{type(exc).__name__}: {exc}"
            res["traceback"] = traceback.format_exc(limit=8)
    res["timing_s"] = clock.wall
    res["cpu_s"] = clock.cpu
    write_json_atomic(out / "result.json", _plain(res))
    return res


def git_commit() -> str:
    """``git rev-parse --short HEAD`` of the project, ``-dirty`` when the tree has changes."""
    root = HERE.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                              capture_output=True, check=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, text=True,
                               capture_output=True, check=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


# ---------------------------------------------------------------------------- figures and goals
@dataclasses.dataclass(frozen=True)
class Figure:
    """One reported figure: where it sits in a world's results and its goal.

    capture, path : the value is ``result[capture][path[0]][path[1]]...``.
    goal : None, ``("<=", v)``, ``(">=", v)`` or ``("in", lo, hi)``.
    worse : which way is worse when there is no goal: ``"high"``, ``"low"`` or ``"abs"``.
    unit : ``"%"`` (a share, shown x100), ``"deg"``, ``"m"``, ``"s"``, ``""``.
    """

    key: str
    label: str
    capture: str
    path: tuple
    goal: tuple | None = None
    worse: str = "high"
    unit: str = ""

    def value(self, world: dict):
        v = world.get(self.capture)
        for p in self.path:
            if not isinstance(v, dict) or p not in v:
                return None
            v = v[p]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            return None
        return float(v)

    def meets(self, v: float) -> bool | None:
        if self.goal is None or v is None:
            return None
        op = self.goal[0]
        if op == "<=":
            return bool(v <= self.goal[1] + 1e-12)
        if op == ">=":
            return bool(v >= self.goal[1] - 1e-12)
        return bool(self.goal[1] <= v <= self.goal[2])

    def badness(self, v: float) -> float:
        """Larger is worse (for the worst world)."""
        if self.goal is not None:
            op = self.goal[0]
            if op == "<=":
                return v
            if op == ">=":
                return -v
            lo, hi = self.goal[1], self.goal[2]
            return max(lo - v, v - hi) / max(hi - lo, 1e-12)
        return {"high": v, "low": -v, "abs": abs(v)}[self.worse]

    def goal_text(self) -> str:
        if self.goal is None:
            return ""
        scale = 100.0 if self.unit == "%" else 1.0
        unit = "%" if self.unit == "%" else (f" {self.unit}" if self.unit else "")

        def f(x):
            return f"{x * scale:g}"
        if self.goal[0] == "in":
            return f"{f(self.goal[1])} to {f(self.goal[2])}{unit}"
        return f"{self.goal[0]} {f(self.goal[1])}{unit}"


def _figures() -> tuple[Figure, ...]:
    F = Figure
    out = [
        F("compass.odometry.median", "compass with odometry, median", "dense",
          ("compass", "with_odometry", "median_deg"), ("<=", 1.5), unit="deg"),
        F("compass.odometry.p95", "compass with odometry, p95", "dense",
          ("compass", "with_odometry", "p95_deg"), ("<=", 5.0), unit="deg"),
        F("compass.odometry.bias", "compass with odometry, direction bias", "dense",
          ("compass", "with_odometry", "direction_bias_deg"), worse="abs", unit="deg"),
        F("compass.images.median", "compass from images alone, median", "dense",
          ("compass", "images_alone", "median_deg"), ("<=", 3.0), unit="deg"),
        F("compass.images.p95", "compass from images alone, p95", "dense",
          ("compass", "images_alone", "p95_deg"), unit="deg"),
        F("compass.images.bias", "compass from images alone, direction bias", "dense",
          ("compass", "images_alone", "direction_bias_deg"), worse="abs", unit="deg"),
        F("aspects.n", "aspects", "dense", ("aspects", "n_aspects"), ("in", 4, 80)),
        F("aspects.transitional", "transitional frames", "dense",
          ("aspects", "transitional_share"), ("<=", 0.25), unit="%"),
        F("aspects.cross_pass", "cross-pass pairs within 0.25 m sharing an aspect", "dense",
          ("aspects", "cross_pass_share"), (">=", 0.80), unit="%"),
    ]
    for method, goals in (("hierarchy", (0.97, 0.90, 0.60)), ("filter", (None, 0.95, 0.95))):
        for occ, g in zip((0, 30, 60), goals, strict=True):
            out.append(F(f"localization.{method}.occ{occ}", f"{method}, correct aspect at "
                         f"{occ}% occlusion", "dense",
                         ("localization", method, f"occ{occ}", "correct_aspect_rate"),
                         None if g is None else (">=", g), worse="low", unit="%"))
    for method in ("hierarchy", "filter"):
        out.append(F(f"localization.{method}.ratio", f"{method}, position error ratio at 0%",
                     "dense", ("localization", method, "position_error_ratio"), ("<=", 1.2)))
    for key, label, field, goal, unit in (
            ("top", "layout residual, top level", "top_residual", ("<=", 0.15), ""),
            ("bottom_median", "layout residual, bottom level, median aspect",
             "bottom_residual_median", ("<=", 0.15), ""),
            ("bottom_weighted", "layout residual, bottom level, weighted by members",
             "bottom_residual_weighted", ("<=", 0.20), ""),
            ("one_piece", "aspects in one piece", "one_piece_rate", (">=", 0.90), "%"),
            ("converged", "layouts converged", "converged_rate", (">=", 0.95), "%"),
            ("merge_precision", "merges' precision (true revisits <= 0.5 m)",
             "merge_precision", (">=", 0.95), "%"),
            ("merge_recall", "merges' recall of cross-pass pairs <= 0.25 m", "merge_recall",
             (">=", 0.5), "%")):
        out.append(F(f"layouts.{key}", label, "dense", ("layouts", field), goal, unit=unit))
    out += [
        F("kidnapping.recovered", "teleports recovered within 10 frames", "dense",
          ("kidnapping", "recovered_share"), (">=", 1.0), unit="%"),
        F("kidnapping.recovery_max", "recovery frames, largest", "dense",
          ("kidnapping", "recovery_frames_max")),
        F("kidnapping.flags_away", "kidnappings reported away from teleports", "dense",
          ("kidnapping", "flags_away"), ("<=", 0)),
        F("kidnapping.plain_flags", "frames reported kidnapped, run without teleports",
          "dense", ("kidnapping", "plain_run_flags"), ("<=", 0)),
        F("online.recall", "online revisit recall", "dense", ("online", "recall"),
          (">=", 0.8), unit="%"),
        F("online.precision", "online revisit precision", "dense", ("online", "precision"),
          (">=", 0.95), unit="%"),
        F("online.model", "online model / raw 8-bit pixels", "dense",
          ("online", "model_ratio"), ("<=", 0.25), unit="%"),
    ]
    for cap in CAPTURES:
        for method in METHODS:
            out.append(F(f"reid.{cap}.{method}", f"re-identification, {cap}, {method}", cap,
                         ("reidentification", method, "both"), (">=", 0.99), unit="%"))
    for cap in CAPTURES:
        for method in METHODS:
            out.append(F(f"reid.{cap}.{method}.same_frame",
                         f"re-identification, {cap}, {method}: same frame", cap,
                         ("reidentification", method, "same_frame"), worse="low", unit="%"))
    for cap in CAPTURES:
        out.append(F(f"map.{cap}.aspects", f"aspects of the {cap} map", cap,
                     ("map", "n_aspects"), worse="low"))
        out.append(F(f"map.{cap}.global_dim", f"global eigenspace dimension, {cap}", cap,
                     ("map", "global_dim"), worse="low"))
    for stage in ("simulate", "build", "compass_images_alone", "localize", "kidnap", "online",
                  "reidentify", "total"):
        out.append(F(f"timing.dense.{stage}", f"CPU time, dense, {stage.replace('_', ' ')}",
                     "dense", ("cpu_s", stage), unit="s"))
    for cap in ("sparse", "tour"):
        out.append(F(f"timing.{cap}.total", f"CPU time, {cap}, total", cap,
                     ("cpu_s", "total"), unit="s"))
    for cap in CAPTURES:
        out.append(F(f"timing.{cap}.wall", f"wall time, {cap}, total", cap,
                     ("timing_s", "total"), unit="s"))
    return tuple(out)


FIGURES = _figures()


def summarize(values: list[tuple[str, float]], fig: Figure) -> dict:
    """Mean, standard error (std / sqrt(n), ddof=1; None for one world), worst world and the
    goal over ``(world, value)`` pairs; ``pass`` when the mean meets the goal, ``n_pass`` the
    worlds that meet it."""
    vals = [(w, v) for w, v in values if v is not None]
    if not vals:
        return {"n": 0, "mean": None, "sem": None, "worst": None, "pass": None,
                "n_pass": None}
    x = np.array([v for _, v in vals], dtype=np.float64)
    mean = float(x.mean())
    sem = float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else None
    k = int(np.argmax([fig.badness(v) for v in x]))
    out = {"n": int(x.size), "mean": mean, "sem": sem,
           "worst": {"world": vals[k][0], "value": float(x[k])},
           "pass": fig.meets(mean), "n_pass": None}
    if fig.goal is not None:
        out["n_pass"] = int(sum(bool(fig.meets(v)) for v in x))
    return out


def aggregate(results: list[dict], figures=FIGURES) -> dict:
    """Every figure over the worlds of each family and over all (:func:`summarize`).

    ``results``: per-task results (``world``, ``family``, ``capture`` and the measured
    sections); tasks of one world are joined by capture.  Errors are left out of the means and
    listed."""
    worlds: dict[str, dict] = {}
    family_of: dict[str, str] = {}
    errors = []
    for r in results:
        if r.get("error"):
            errors.append({"task": f"{r['world']}/{r['capture']}", "error": r["error"]})
            continue
        worlds.setdefault(r["world"], {})[r["capture"]] = r
        family_of[r["world"]] = r["family"]
    families = list(dict.fromkeys(family_of.values()))
    figs = {}
    for fig in figures:
        vals = [(w, fig.value(res)) for w, res in worlds.items()]
        if all(v is None for _, v in vals):
            continue
        by_family = {f: summarize([(w, v) for w, v in vals if family_of[w] == f], fig)
                     for f in families}
        figs[fig.key] = {"label": fig.label, "goal": fig.goal_text() or None,
                         "unit": fig.unit, "all": summarize(vals, fig), "by_family": by_family,
                         "values": {w: v for w, v in vals if v is not None}}
    goals = [f for f in figures if f.goal is not None and f.key in figs]
    return {"families": families, "worlds": sorted(worlds), "errors": errors, "figures": figs,
            "goals_passed": sum(bool(figs[f.key]["all"]["pass"]) for f in goals),
            "goals": len(goals)}


def _fmt(v, unit: str) -> str:
    if v is None:
        return "-"
    if unit == "%":
        return f"{100 * v:.1f}%"
    if unit == "s":
        return f"{v:.0f} s"
    if unit == "deg":
        return f"{v:.2f}"
    if unit == "m":
        return f"{v:.3f}"
    return f"{v:.2f}" if abs(v - round(v)) > 1e-9 else f"{v:.0f}"


def _cell(s: dict, unit: str, worst: bool = True) -> str:
    if not s or s["n"] == 0:
        return "-"
    text = _fmt(s["mean"], unit)
    if s["sem"] is not None:
        text += " ± " + _fmt(s["sem"], unit).replace(" s", "")
    if worst and s["worst"] is not None:
        text += f" (worst {s['worst']['world']} {_fmt(s['worst']['value'], unit)})"
    return text


def report_markdown(rep: dict) -> str:
    """The report as Markdown: the run's provenance, then one table row per figure."""
    agg = rep["aggregate"]
    fams = agg["families"]
    lines = [f"# hierloc generalization report: {rep['worlds_set']} worlds", "",
             f"- worlds set: **{rep['worlds_set']}**"
             f"{' (quick protocol)' if rep['quick'] else ''}; families "
             f"{', '.join(fams)}; numbers {', '.join(map(str, rep['numbers'])) or '-'}; "
             f"captures {', '.join(rep['captures'])}",
             f"- commit: `{rep['commit']}`"
             + (f" (results computed at {', '.join(rep['result_commits'])})"
                if rep["result_commits"] != [rep["commit"]] else ""),
             f"- seed {rep['seed']}; protocol {json.dumps(rep['protocol'])}"
             + (f"; settings {', '.join(rep['sets'])}" if rep["sets"] else ""),
             f"- total time: {rep['wall_time_s'] / 60:.1f} min wall for {rep['n_computed']} "
             f"tasks computed ({rep['n_resumed']} resumed); summed over all {rep['n_tasks']} "
             f"tasks {rep['task_time_s'] / 60:.1f} min wall, "
             f"{rep.get('task_cpu_s', 0.0) / 60:.1f} min CPU; executor {rep['executor']}",
             f"- goals met (by the mean over all worlds): {agg['goals_passed']} of "
             f"{agg['goals']}",
             "",
             "Each cell: mean ± standard error over the worlds (std / sqrt(n), ddof=1), and the "
             "worst world. *pass*: the mean meets the goal; *k/n*: worlds that meet it. "
             "Per-world results: `worlds/<world>/<capture>/result.json`; the compass error "
             "along each dense run: `worlds/<world>/dense/compass.png`.", ""]
    missed = [f"{f['label']} ({_fmt(f['all']['mean'], f['unit'])}, goal {f['goal']})"
              for f in agg["figures"].values() if f["goal"] and f["all"]["pass"] is False]
    if missed:
        lines += ["Goals not met: " + "; ".join(missed) + ".", ""]
    if agg["errors"]:
        lines += ["## Errors", ""] + [f"- {e['task']}: {e['error']}" for e in agg["errors"]]
        lines.append("")
    head = "| figure | goal | all | " + " | ".join(fams) + " | result |"
    sep = "|" + "---|" * (len(fams) + 4)
    section = None
    for key, f in agg["figures"].items():
        sec = key.split(".")[0]
        if sec != section:
            section = sec
            lines += ["", f"## {sec}", "", head, sep]
        a = f["all"]
        if f["goal"]:
            res = ("pass" if a["pass"] else "FAIL") + f" ({a['n_pass']}/{a['n']})"
        else:
            res = ""
        fam_cells = [_cell(f["by_family"].get(fm, {}), f["unit"]) for fm in fams]
        lines.append(f"| {f['label']} | {f['goal'] or ''} | {_cell(a, f['unit'])} | "
                     + " | ".join(fam_cells) + f" | {res} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- running
def _load_result(task: Task) -> dict | None:
    """The stored result of a task, None if there is none or it recorded an error (those are
    recomputed); refuses one computed with other settings."""
    path = Path(task.out) / "result.json"
    if not path.exists():
        return None
    try:
        res = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if res.get("error"):
        return None
    if res.get("settings") != task.settings():
        raise HierlocError(f"{path}: computed with other settings ({res.get('settings')}, "
                           f"this run: {task.settings()}); use another --out")
    add_layouts(res, path.parent)
    return res


def _completed(fn, tasks: list[Task], workers: int, dask: str | None):
    """Yield ``fn(task)`` as tasks finish: in this process, a process pool of ``workers``,
    or the Dask client of :func:`hierloc.evaluate.executor.make_executor`."""
    from hierloc.evaluate.executor import make_executor

    with make_executor(workers, dask) as ex:
        if dask is not None:
            from distributed import as_completed

            futures = [ex.client.submit(fn, t, pure=False) for t in tasks]
            for fut in as_completed(futures):
                yield fut.result()
        elif ex.workers == 1 or len(tasks) <= 1:
            for t in tasks:
                yield fn(t)
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=ex.workers) as pool:
                futures = [pool.submit(fn, t) for t in tasks]
                for fut in as_completed(futures):
                    yield fut.result()


def run_tasks(tasks: list[Task], workers: int = 1, dask: str | None = None,
              progress: bool = True) -> tuple[list[dict], int]:
    """Results of every task (stored ones reused, the others computed; dense tasks first, the
    longest); returns (results in task order, number computed)."""
    from tqdm import tqdm

    done = {t.name: r for t in tasks if (r := _load_result(t)) is not None}
    todo = sorted((t for t in tasks if t.name not in done),
                  key=lambda t: CAPTURES.index(t.capture))
    bar = tqdm(total=len(tasks), initial=len(done), desc="worlds", unit="task",
               disable=not progress)
    for res in _completed(run_world_entry, todo, workers, dask):
        done[f"{res['world']}/{res['capture']}"] = res
        bar.set_postfix_str(f"{res['world']}/{res['capture']}"
                            + (" ERROR" if res.get("error") else ""))
        bar.update(1)
    bar.close()
    return [done[t.name] for t in tasks], len(todo)


def run_world_entry(task: Task) -> dict:
    """The task function sent to the workers (looks :func:`run_world` up at call time)."""
    return sys.modules[__name__].run_world(task)


def run(out, worlds: str = "tune", families=FAMILIES, captures=None, numbers=None,
        quick: bool = False, workers: int = 1, dask: str | None = None, seed: int = 0,
        world_names=None, sets=(), protocol: Protocol | None = None,
        progress: bool = True, params: dict | None = None) -> dict:
    """The whole protocol: tasks, results, ``report.json`` and ``report.md`` in ``out``.

    ``params`` / ``sets``: parameter overrides (:func:`make_tasks`); ``protocol`` replaces
    the full / quick protocol (e.g. a smaller working size)."""
    t0 = time.perf_counter()
    out = Path(out)
    tasks = make_tasks(out, worlds, families, captures, numbers, quick, seed, world_names,
                       sets, params)
    if protocol is not None:
        tasks = [dataclasses.replace(t, protocol=protocol) for t in tasks]
    results, n_computed = run_tasks(tasks, workers, dask, progress)
    commit = git_commit()
    rep = {
        "worlds_set": "named" if world_names else worlds,
        "quick": bool(quick),
        "families": list(world_names) if world_names else list(families),
        "numbers": [] if world_names else list(world_numbers(worlds, numbers, quick)),
        "captures": list(dict.fromkeys(t.capture for t in tasks)),
        "commit": commit,
        "result_commits": sorted({r.get("commit", "unknown") for r in results}),
        "seed": int(seed), "protocol": tasks[0].settings()["protocol"], "sets": list(sets),
        "executor": f"dask {dask}" if dask else f"{workers} process(es)",
        "n_tasks": len(tasks), "n_computed": n_computed, "n_resumed": len(tasks) - n_computed,
        "wall_time_s": time.perf_counter() - t0,
        "task_time_s": float(sum(r.get("timing_s", {}).get("total", 0.0) for r in results)),
        "task_cpu_s": float(sum(r.get("cpu_s", {}).get("total", 0.0) for r in results)),
        "reidentification_by": sorted({r["reidentification_by"] for r in results
                                       if "reidentification_by" in r}),
        "aggregate": aggregate(results),
    }
    write_json_atomic(out / "report.json", _plain(rep))
    text = report_markdown(rep)
    from hierloc._util import atomic_file

    with atomic_file(out / "report.md", "w") as fh:
        fh.write(text)
    return rep


def _list(text: str | None, what: str) -> list[str] | None:
    if text is None:
        return None
    items = [v.strip() for v in text.split(",") if v.strip()]
    if not items:
        raise HierlocError(f"{what}: expected a comma-separated list, got {text!r}")
    return items


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", required=True, choices=sorted(SETS),
                    help="tune: worlds 0-9 of each family; report: worlds 100-109")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--captures", default=None,
                    help="default dense,sparse,tour (--quick: dense,sparse)")
    ap.add_argument("--numbers", default=None, help="world numbers within the set, e.g. 0,1")
    ap.add_argument("--quick", action="store_true",
                    help="2 worlds per family, dense + sparse, the first 150 test frames")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--dask", default=None, help="Dask scheduler address or 'local'")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default=None, help="working size HxW (default 48x192)")
    ap.add_argument("--test-every", type=int, default=None,
                    help="localize every k-th test frame (default 1; a slower machine's cut)")
    ap.add_argument("--test-limit", type=int, default=None,
                    help="at most N test frames (default: all; --quick: 150)")
    ap.add_argument("--set", action="append", default=[], dest="sets",
                    metavar="GROUP.FIELD=VALUE",
                    help="override a parameter, e.g. localize.filter.heading.kalman=false or "
                         "build.aspects.assign.knn=5 (repeatable)")
    ap.add_argument("--world-names", default=None,
                    help="debugging: named worlds (e.g. office,rooms) instead of the families")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        numbers = _list(a.numbers, "--numbers")
        try:
            numbers = None if numbers is None else [int(v) for v in numbers]
        except ValueError:
            raise HierlocError(f"--numbers: expected integers, got {a.numbers!r}") from None
        change: dict = {}
        if a.size is not None:
            change["size"] = parse_size(a.size)
        for name in ("test_every", "test_limit"):
            v = getattr(a, name)
            if v is not None:
                if v < 1:
                    raise HierlocError(f"--{name.replace('_', '-')}: expected a positive "
                                       f"integer, got {v}")
                change[name] = v
        protocol = dataclasses.replace(QUICK if a.quick else FULL, **change) if change \
            else None
        rep = run(a.out, a.worlds, _list(a.families, "--families"),
                  _list(a.captures, "--captures"), numbers, a.quick, a.workers, a.dask, a.seed,
                  _list(a.world_names, "--world-names"), a.sets, protocol,
                  progress=not a.no_progress)
    except HierlocError as exc:
        print(f"generalization: error: {exc}", file=sys.stderr)
        return 2
    agg = rep["aggregate"]
    print(f"{a.out}/report.md: {agg['goals_passed']} of {agg['goals']} goals met; "
          f"{len(agg['errors'])} task errors; {rep['wall_time_s'] / 60:.1f} min")
    return 1 if agg["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
