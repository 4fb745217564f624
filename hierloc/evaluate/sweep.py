"""The occlusion sweep of Štivec et al. Sec. 3.2 (Fig. 15, 16, 17), with the filter as a 4th method.

For every occlusion level (default 0, 15, 30, 45, 60, 75 % of the image area) and trial, every
selected test frame is covered by random rectangles (:func:`hierloc.sim.occlude`; default fill
one grey level per rectangle, ``fill="noise"`` the paper's random pixels) and localized by
each method of :class:`hierloc.localize.Localizer`:

* Fig. 15: probability of the correct visual aspect (the aspect of the nearest
  non-transitional training frame by true position, :func:`hierloc.localize.score`);
* Fig. 16: localization error in metres (true distance from the test frame to the matched
  training frame), mean over frames (median also reported);
* Fig. 17: Euclidean distances between the projection of one test image and the projections of
  all training images at each level: global eigenspace with plain and robust projection, and
  the eigenspace of the correct aspect (robust);
* place recognition (:mod:`hierloc.evaluate.placerec`), per method and level over the frames
  of all trials: recall@1/5/10 at the ``radius`` (the matched frame first, then the training
  frames by the global-eigenspace distance of the query turned to the method's heading,
  :func:`~hierloc.evaluate.placerec.appearance_ranking`), the precision-recall curve over the
  localizer's confidence (correct: matched frame within ``radius``), its average precision
  (scikit-learn's step-wise definition) and the recall at 100% precision; ``pr_curves.png``.

Only positions are scored, so a position-only ground truth (``x, y`` without ``theta``) gives
the same report as the full one.

One task per (level, trial, method), seeded by :func:`~hierloc.evaluate.executor.task_seed`
from ``(seed, level, trial)`` for the occlusion (the same rectangles for every method) and
``(seed, level, trial, method)`` for the localizer, so results do not depend on the executor.
The filter runs over the selected frames in order with the odometry increments between them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError
from hierloc.evaluate.common import (
    check_levels,
    check_methods,
    check_selection,
    figure_data,
    jsonable,
    load_map,
    load_split,
    rng_of,
    select_positions,
)
from hierloc.evaluate.executor import Executor, LocalExecutor, level_key, task_seed

__all__ = ["SweepParams", "run_sweep", "sweep_task", "profile_task", "plot_correct_aspect",
           "plot_position_error", "plot_profiles", "plot_pr", "DEFAULT_LEVELS"]

DEFAULT_LEVELS = (0.0, 0.15, 0.3, 0.45, 0.6, 0.75)
_STYLE = {"global": ":", "global-robust": "-", "hierarchy": "--", "filter": "-."}
_MARK = {"global": "o", "global-robust": "s", "hierarchy": "^", "filter": "D"}


@dataclass(frozen=True)
class SweepParams:
    """Parameters of the occlusion sweep.

    levels : occlusion fractions in [0, 1) (default 0, 0.15, ..., 0.75 as in Fig. 15-17).
    methods : localization methods (default all four).
    trials : independent occlusion draws per level (default 1).
    seed : root seed of every task (default 0).
    fill : ``"const"`` (one grey per rectangle, default) or ``"noise"`` (random pixels).
    split : the dataset split localized (default ``"test"``).
    limit, stride : frames ``0, stride, 2 stride, ...`` of the split, at most ``limit``.
    radius : a match within this many metres counts as right in ``correct_rate`` (0.5).
    profile_frame : position (among the selected frames) of the Fig. 17 test image (default
        the middle one).
    """

    levels: tuple = DEFAULT_LEVELS
    methods: tuple = ("global", "global-robust", "hierarchy", "filter")
    trials: int = 1
    seed: int = 0
    fill: str = "const"
    split: str = "test"
    limit: int | None = None
    stride: int = 1
    radius: float = 0.5
    profile_frame: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "levels", check_levels(self.levels))
        object.__setattr__(self, "methods", check_methods(self.methods))
        if isinstance(self.trials, bool) or not isinstance(self.trials, (int, np.integer)) \
                or self.trials < 1:
            raise HierlocError(f"--trials: expected a positive integer, got {self.trials!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise HierlocError(f"--seed: expected a non-negative integer, got {self.seed!r}")
        if self.fill not in ("const", "noise"):
            raise HierlocError(f"--fill: expected const or noise, got {self.fill!r}")
        if self.split not in ("train", "test"):
            raise HierlocError(f"--split: expected train or test, got {self.split!r}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise HierlocError(f"radius must be > 0, got {self.radius!r}")
        check_selection(self.limit, self.stride)   # validates limit and stride


# ---------------------------------------------------------------------------- tasks


def _occluded(images: np.ndarray, level: float, fill: str, rng) -> np.ndarray:
    from hierloc.sim import occlude

    if level <= 0:
        return images
    return np.stack([occlude(im, level, rng, fill)[0] for im in images])


def sweep_task(task: dict) -> dict:
    """Localize the selected frames at one (level, trial) with one method (a picklable task)."""
    from hierloc.evaluate.placerec import DEFAULT_NS, appearance_ranking, ranked_correct
    from hierloc.localize import Localizer, odometry_increments, score
    from hierloc.localize.evaluate import position_errors, true_aspects

    hmap = load_map(task["model"])
    ds = load_split(task["dataset"], task["split"], hmap.image_shape)
    pos = np.asarray(task["positions"], dtype=np.int64)
    level, trial = float(task["level"]), int(task["trial"])
    from hierloc.localize import METHODS

    lk = level_key(level)
    occ_rng = rng_of(task_seed(task["seed"], 0, lk, trial))
    imgs = _occluded(ds.images[pos], level, task["fill"], occ_rng)
    loc_rng = rng_of(task_seed(task["seed"], 1, lk, trial, METHODS.index(task["method"])))
    loc = Localizer(hmap, task["method"], rng=loc_rng)
    inc = None if ds.odometry is None else odometry_increments(ds.odometry[pos])
    est = [loc.step(imgs[k], None if inc is None or k == 0 else inc[k]) for k in range(len(pos))]
    poses = ds.poses[pos]
    s = score(hmap, est, poses, radius=task["radius"])
    err = position_errors(hmap, est, poses)
    ok_a = np.array([e.aspect for e in est]) == true_aspects(hmap, poses)
    ranking = appearance_ranking(hmap, imgs, [e.heading for e in est],
                                 [e.matched_frame for e in est], k=max(DEFAULT_NS))
    corr, has_pos = ranked_correct(hmap.truth, ranking, poses, task["radius"])
    first = np.where(corr.any(axis=1), np.argmax(corr, axis=1), -1)
    return {"level": level, "trial": trial, "method": task["method"],
            "correct_aspect_rate": s["correct_aspect_rate"],
            "mean_position_error": s["mean_position_error"],
            "median_position_error": s["median_position_error"],
            "correct_rate": s["correct_rate"],
            "position_errors": err.tolist(), "correct_aspect": ok_a.tolist(),
            "confidence": [float(e.confidence) for e in est],
            "first_correct_rank": first.tolist(), "has_positive": has_pos.tolist()}


def profile_task(task: dict) -> dict:
    """Fig. 17 at one level: distances from one (occluded) test image's projections to the
    training projections: global plain, global robust, correct aspect robust."""
    from hierloc.localize import LocalizeParams, ProjectionParams, QueryAligner, robust_project
    from hierloc.localize.evaluate import true_aspects
    from hierloc.subspace.robust import EigenspaceStack

    hmap = load_map(task["model"])
    ds = load_split(task["dataset"], task["split"], hmap.image_shape)
    p = int(task["position"])
    level = float(task["level"])
    lk = level_key(level)
    rng = rng_of(task_seed(task["seed"], 2, lk))
    img = _occluded(ds.images[p:p + 1], level, task["fill"], rng)[0]
    lp = LocalizeParams()
    shape = tuple(hmap.image_shape)
    aligner = QueryAligner(hmap.global_mean, hmap.global_basis, shape, dim=lp.align.compass_dim,
                           robust=True, n_candidates=lp.align.align_candidates)
    aligned = aligner.align(img)[0]
    x = aligned.reshape(-1).astype(np.float32)
    mean = np.asarray(hmap.global_mean, np.float32)
    basis = np.ascontiguousarray(hmap.global_basis, np.float32)
    G = np.asarray(hmap.global_coeffs, np.float64)
    c_plain = ((x - mean) @ basis).astype(np.float64)
    gstack = EigenspaceStack(mean[None], basis[None], np.array([basis.shape[1]]))
    pp = ProjectionParams()
    c_rob = robust_project(x, gstack, rng, pp).coeffs[0]
    n = hmap.frames.size
    d_plain = np.linalg.norm(G - c_plain[None], axis=1)
    d_rob = np.linalg.norm(G - c_rob[None], axis=1)
    a = int(true_aspects(hmap, ds.poses[p:p + 1])[0])
    asp = hmap.aspects[a]
    astack = EigenspaceStack(np.asarray(asp.mean, np.float32)[None],
                             np.ascontiguousarray(asp.basis, np.float32)[None],
                             np.array([asp.dim]))
    c_a = robust_project(x, astack, rng, pp).coeffs[0][: asp.dim]
    d_a = np.full(n, np.nan)
    pos_of_row = {int(r): i for i, r in enumerate(hmap.frames)}
    mem = np.array([pos_of_row[int(r)] for r in asp.members], dtype=np.int64)
    d_a[mem] = np.linalg.norm(np.asarray(asp.coeffs, np.float64) - c_a[None], axis=1)
    truth = np.asarray(hmap.truth, float)
    nearest = int(np.argmin(np.hypot(*(truth[:, :2] - ds.poses[p, :2]).T)))
    return {"level": level, "frame": int(ds.index[p]), "true_aspect": a,
            "nearest_training": nearest,
            "global": d_plain.tolist(), "global-robust": d_rob.tolist(),
            "hierarchy": d_a.tolist()}


# ---------------------------------------------------------------------------- the sweep


def run_sweep(model, dataset, params: SweepParams | None = None,
              executor: Executor | None = None, progress=None) -> dict:
    """Run the sweep (module docstring) and return the report document (JSON types).

    ``model``: path of a ``.hmap``; ``dataset``: path of the dataset folder; ``executor``:
    where the tasks run (default in-process); ``progress``: None or a callable(str).
    """
    params = SweepParams() if params is None else params
    model, dataset = str(Path(model)), str(Path(dataset))
    hmap = load_map(model)
    if hmap.truth is None:
        raise HierlocError(f"{model}: the map has no ground truth of its training frames; the "
                           "sweep needs a dataset with x, y (theta optional)")
    ds = load_split(dataset, params.split, hmap.image_shape)
    pos = select_positions(len(ds), params.limit, params.stride)
    base = {"model": model, "dataset": dataset, "split": params.split,
            "positions": pos.tolist(), "seed": int(params.seed), "fill": params.fill,
            "radius": float(params.radius)}
    tasks = [dict(base, level=lv, trial=t, method=m)
             for lv in params.levels for t in range(params.trials) for m in params.methods]
    pf = len(pos) // 2 if params.profile_frame is None else int(params.profile_frame)
    if not 0 <= pf < len(pos):
        raise HierlocError(f"profile_frame {pf} is outside the {len(pos)} selected frames")
    ptasks = [dict(base, level=lv, position=int(pos[pf])) for lv in params.levels]
    ex = executor if executor is not None else LocalExecutor(1)
    if progress:
        progress(f"occlusion sweep: {len(tasks)} tasks ({len(params.levels)} levels x "
                 f"{params.trials} trials x {len(params.methods)} methods, {len(pos)} frames "
                 f"each) on {ex.describe()}")
    results = ex.map(sweep_task, tasks, desc="occlusion sweep" if progress else None)
    profiles = ex.map(profile_task, ptasks, desc="profiles" if progress else None)
    return _report(params, hmap, ds, pos, results, profiles, model, dataset)


def _report(params, hmap, ds, pos, results, profiles, model, dataset) -> dict:
    L, M = params.levels, params.methods
    curves = {k: {m: [] for m in M} for k in ("correct_aspect", "position_error_m",
                                              "position_error_median_m", "correct_rate")}
    spread = {k: {m: [] for m in M} for k in ("correct_aspect", "position_error_m")}
    for m in M:
        for lv in L:
            rs = [r for r in results if r["method"] == m and r["level"] == lv]
            ca = np.array([r["correct_aspect_rate"] for r in rs])
            pe = np.array([r["mean_position_error"] for r in rs])
            curves["correct_aspect"][m].append(float(ca.mean()))
            curves["position_error_m"][m].append(float(pe.mean()))
            curves["position_error_median_m"][m].append(
                float(np.mean([r["median_position_error"] for r in rs])))
            curves["correct_rate"][m].append(float(np.mean([r["correct_rate"] for r in rs])))
            spread["correct_aspect"][m].append(float(ca.std()))
            spread["position_error_m"][m].append(float(pe.std()))
    per_trial = [{k: r[k] for k in ("level", "trial", "method", "correct_aspect_rate",
                                    "mean_position_error", "median_position_error",
                                    "correct_rate")} for r in results]
    n_train = int(hmap.frames.size)
    prof = {"frame": profiles[0]["frame"], "true_aspect": profiles[0]["true_aspect"],
            "nearest_training": profiles[0]["nearest_training"],
            "x": list(range(n_train)), "levels": list(L),
            "distances": {str(p["level"]): {m: p[m] for m in ("global", "global-robust",
                                                              "hierarchy")}
                          for p in profiles}}
    return jsonable({
        "kind": "occlusion-sweep",
        "reproduces": "Štivec et al. Fig. 15, 16, 17 (filter added as a 4th method)",
        "model": model, "dataset": dataset, "params": asdict(params),
        "n_frames": int(len(pos)), "frames": [int(ds.index[p]) for p in pos],
        "n_training_frames": n_train, "n_aspects": int(hmap.n_aspects),
        "levels": list(L), "methods": list(M),
        "curves": curves, "spread": spread, "per_trial": per_trial, "profiles": prof,
        "place_recognition": _place_recognition(params, results),
    })


def _place_recognition(params, results) -> dict:
    """The place-recognition figures (module docstring) per method and level, over the frames
    of all trials pooled: ``{metric: {method: [value per level]}}`` for recall@N,
    average_precision and recall_at_100_precision, ``n_queries`` and ``n_without_positive``
    per level, and ``pr_curves[level][method]`` (threshold, precision, recall)."""
    from hierloc.evaluate.placerec import DEFAULT_NS, pr_summary, recall_at_n

    L, M = params.levels, params.methods
    keys = [f"recall@{n}" for n in DEFAULT_NS] + ["average_precision",
                                                   "recall_at_100_precision"]
    out = {"threshold_m": float(params.radius), "ns": list(DEFAULT_NS),
           "ranking": "the matched frame, then the training frames by the distance of their "
                      "global-eigenspace coefficients to the query's at the method's heading",
           "score": "the localizer's confidence (filter: posterior of the reported aspect; "
                    "hierarchy: aspect likelihood normalized over aspects; global*: 1 - d1/d2)",
           "average_precision_definition": "sum_k (R_k - R_{k-1}) P_k over the distinct "
                                           "scores, highest first (scikit-learn's "
                                           "average_precision_score)",
           "n_queries": [], "n_without_positive": [],
           **{k: {m: [] for m in M} for k in keys}, "pr_curves": {}}
    for lv in L:
        out["pr_curves"][str(float(lv))] = {}
        for m in M:
            rs = [r for r in results if r["method"] == m and r["level"] == lv]
            first = np.concatenate([np.asarray(r["first_correct_rank"], np.int64) for r in rs])
            has = np.concatenate([np.asarray(r["has_positive"], bool) for r in rs])
            conf = np.concatenate([np.asarray(r["confidence"], np.float64) for r in rs])
            k = max(DEFAULT_NS)
            corr = np.zeros((first.size, k), bool)
            hit = first >= 0
            corr[np.flatnonzero(hit), first[hit]] = True
            rec = recall_at_n(corr, has, DEFAULT_NS)
            pr = pr_summary(corr[:, 0], conf)
            for key in keys:
                out[key][m].append(rec.get(key, pr.get(key)))
            out["pr_curves"][str(float(lv))][m] = pr["curve"]
        out["n_queries"].append(rec["n_queries"])
        out["n_without_positive"].append(rec["n_without_positive"])
    return out


# ---------------------------------------------------------------------------- figures

FIG15_TITLE = "Fig. 15: probability of the correct visual aspect"
FIG16_TITLE = "Fig. 16: localization error"


def _curve_figure(report: dict, key: str, title: str, ylabel: str):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x = [100.0 * v for v in report["levels"]]
    for m in report["methods"]:
        ax.plot(x, report["curves"][key][m], linestyle=_STYLE.get(m, "-"),
                marker=_MARK.get(m, "o"), label=m)
    ax.set_xlabel("occlusion (% of the image)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig, ax


def plot_correct_aspect(report: dict):
    """Fig. 15 from a sweep report; returns the (unsaved) figure."""
    fig, ax = _curve_figure(report, "correct_aspect", FIG15_TITLE, "P(correct aspect)")
    ax.set_ylim(-0.03, 1.03)
    return fig


def plot_position_error(report: dict):
    """Fig. 16 (mean error in metres per level and method); returns the figure."""
    fig, _ = _curve_figure(report, "position_error_m", FIG16_TITLE, "mean position error (m)")
    return fig


def plot_profiles(report: dict):
    """Fig. 17: one panel per level, distance from the test projection to every training
    projection (global plain, global robust, correct aspect robust)."""
    import matplotlib.pyplot as plt

    pr = report["profiles"]
    L = pr["levels"]
    ncol = min(3, len(L))
    nrow = int(np.ceil(len(L) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.1 * nrow), squeeze=False)
    x = np.asarray(pr["x"], float)
    for k, lv in enumerate(L):
        ax = axes[k // ncol][k % ncol]
        d = pr["distances"][str(float(lv))]
        for m, col in (("global", "tab:blue"), ("global-robust", "tab:orange"),
                       ("hierarchy", "tab:green")):
            y = np.array([np.nan if v is None else v for v in d[m]], float)
            ax.plot(x, y, _STYLE[m], color=col, lw=0.9, label=m)
        ax.axvline(pr["nearest_training"], color="0.5", lw=0.8)
        ax.set_title(f"{100 * lv:.0f}% occlusion", fontsize=9)
        ax.set_xlabel("training frame", fontsize=8)
        ax.set_ylabel("distance", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=7)
    for k in range(len(L), nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    fig.suptitle(f"Fig. 17: distances between the projection of test frame {pr['frame']} and "
                 f"the training projections (grey: nearest training frame; aspect "
                 f"{pr['true_aspect']})", fontsize=10)
    fig.tight_layout()
    return fig


PR_TITLE = "Place recognition: precision-recall over the localizer's confidence"


def plot_pr(report: dict):
    """The precision-recall curves of every method, one panel per occlusion level (correct:
    matched frame within the radius); returns the figure."""
    from hierloc.evaluate.placerec import plot_pr_curves

    pr = report["place_recognition"]
    panels = {}
    for i, lv in enumerate(report["levels"]):
        curves = pr["pr_curves"][str(float(lv))]
        panels[f"{100 * lv:.0f}% occlusion"] = {
            m: {"average_precision": pr["average_precision"][m][i], "curve": curves[m]}
            for m in report["methods"]}
    return plot_pr_curves(panels, f"{PR_TITLE} (correct: matched frame within "
                                  f"{pr['threshold_m']:g} m)")


def write_sweep_figures(report: dict, out_dir) -> dict:
    """Write Fig. 15, 16, 17 and the precision-recall PNGs into ``out_dir``; returns {name:
    file, ...} and records in ``report["plotted"]`` the data of every drawn line
    (:func:`figure_data`)."""
    from hierloc.plots import save_figure

    out = Path(out_dir)
    files, plotted = {}, {}
    figs = [("fig15_correct_aspect.png", plot_correct_aspect),
            ("fig16_position_error.png", plot_position_error),
            ("fig17_distance_profiles.png", plot_profiles)]
    if "place_recognition" in report:
        figs.append(("pr_curves.png", plot_pr))
    for name, fn in figs:
        fig = fn(report)
        plotted[name] = figure_data(fig)
        save_figure(fig, out / name)
        files[name] = name
    report["plotted"] = plotted
    report["figures"] = files
    return files
