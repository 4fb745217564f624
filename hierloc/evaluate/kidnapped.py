"""The kidnapped-robot protocol (Štivec et al. Sec. 3.2, Jogan et al. Sec. 4) for a tracking
localizer.

Štivec et al. Sec. 3.2 poses localization as the kidnapped-robot problem frame by frame; a filter
that carries its belief over time (``method="filter"``) must notice a teleport and re-localize.
Per trial, seeded by ``(seed, trial)``:

1. the selected test frames are cut at ``teleports`` random places into pieces of at least
   ``min_piece`` frames and the pieces shuffled so that no cut joins consecutive pieces (each
   cut is a teleport of at least ``min_jump`` m when the path allows it);
2. odometry increments inside a piece are those of the recording; across a cut the increment
   is zero (odometry saw nothing);
3. the localizer runs over the shuffled sequence.

A frame is right when its aspect is the true aspect and its matched training frame is within
``radius`` (0.5) m.  A teleport at frame t is recovered at the first frame r >= t that starts
``run`` (3) right frames in a row inside the piece; it stays right when no ``run`` wrong frames
in a row follow before the piece ends.  A trial succeeds when every teleport is recovered and
stays right.  Frames to re-localize: r - t; metres: true path length travelled from t to r.
False kidnapping alarms: flags outside ``[t, t + window)`` of every teleport t and of the
start (frame 0).  The belief series around each teleport (posterior of the true aspect / max
posterior, kidnap flags) is drawn frame by frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError
from hierloc.evaluate.common import (
    check_methods,
    check_selection,
    figure_data,
    jsonable,
    load_map,
    load_split,
    rng_of,
    select_positions,
)
from hierloc.evaluate.executor import Executor, LocalExecutor, task_seed
from hierloc.sim.paths import cut_and_shuffle as sim_cut_and_shuffle

__all__ = ["KidnapParams", "run_kidnapped", "kidnap_task", "cut_and_shuffle", "shuffled_increments",
           "plot_belief", "write_kidnap_figures", "teleport_outcomes"]


@dataclass(frozen=True)
class KidnapParams:
    """Parameters of the kidnapped-robot protocol (module docstring).

    trials : independent shuffles (default 3).  teleports : cuts per trial (default 3).
    seed : root seed (default 0).  methods : localizers run (default ``("filter",)``).
    split, limit, stride : frames of the dataset used (default the test split, all frames).
    min_piece : shortest piece (frames, default 25).  min_jump : wanted teleport distance (m).
    run : right (wrong) frames in a row that re-localize (lose) the robot (default 3).
    radius : a matched frame within this many metres is right (default 0.5).
    window : frames after a teleport (and after the start) in which a flag is not a false
        alarm (default 10).  before, after : frames drawn around each teleport (10, 40).
    """

    trials: int = 3
    teleports: int = 3
    seed: int = 0
    methods: tuple = ("filter",)
    split: str = "test"
    limit: int | None = None
    stride: int = 1
    min_piece: int = 25
    min_jump: float = 1.0
    run: int = 3
    radius: float = 0.5
    window: int = 10
    before: int = 10
    after: int = 40

    def __post_init__(self):
        object.__setattr__(self, "methods", check_methods(self.methods))
        for name, lo in (("trials", 1), ("teleports", 1), ("min_piece", 2), ("run", 1),
                         ("window", 0), ("before", 0), ("after", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise HierlocError(f"--{name}: expected an integer >= {lo}, got {v!r}")
        if self.split not in ("train", "test"):
            raise HierlocError(f"--split: expected train or test, got {self.split!r}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise HierlocError(f"radius must be > 0, got {self.radius!r}")
        if not (np.isfinite(self.min_jump) and self.min_jump >= 0):
            raise HierlocError(f"min_jump must be >= 0, got {self.min_jump!r}")
        check_selection(self.limit, self.stride)


def cut_and_shuffle(n: int, k: int, rng, xy: np.ndarray, min_piece: int,
                    min_jump: float = 1.0, tries: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's cut-and-shuffle of a run (:func:`hierloc.sim.paths.cut_and_shuffle`)
    with an error that names this command's options.

    Returns (order (n,), teleport (n,) bool, True at the first frame after each cut).
    """
    if n < (k + 1) * min_piece:
        raise HierlocError(f"{k} teleports with pieces of >= {min_piece} frames need at least "
                           f"{(k + 1) * min_piece} frames, got {n}; use fewer teleports or a "
                           "smaller --stride")
    return sim_cut_and_shuffle(n, k, rng, xy, min_piece, min_jump, tries)


def shuffled_increments(inc: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Odometry increments (n, 3) of the frames in ``order``: the recorded increment where
    ``order`` continues the recording (frame k-1 then k), zero across a cut and at the start."""
    inc = np.asarray(inc, dtype=np.float64)
    order = np.asarray(order, dtype=np.int64)
    out = inc[order].copy()
    cont = np.r_[False, order[1:] == order[:-1] + 1]
    out[~cont] = 0.0
    return out


def _runs_of(mask: np.ndarray, run: int) -> np.ndarray:
    """Start positions s with mask[s:s+run] all True."""
    if mask.size < run:
        return np.zeros(0, dtype=np.int64)
    c = np.convolve(mask.astype(int), np.ones(run, int), mode="valid")
    return np.flatnonzero(c == run)


def teleport_outcomes(ok: np.ndarray, teleports: np.ndarray, xy: np.ndarray, run: int) -> list:
    """Recovery of every teleport (module docstring): list of dicts with frame, recovered,
    frames, metres, stays_right, success."""
    n = ok.size
    starts = np.flatnonzero(teleports)
    ends = np.r_[starts[1:], n]
    step = np.r_[0.0, np.hypot(*np.diff(xy, axis=0).T)]
    out = []
    for t, e in zip(starts, ends, strict=True):
        seg = ok[t:e]
        good = _runs_of(seg, run)
        if good.size == 0:
            out.append({"frame": int(t), "recovered": False, "frames": None, "metres": None,
                        "stays_right": False, "success": False})
            continue
        r = int(good[0])
        metres = float(step[t + 1: t + r + 1].sum())
        lost = _runs_of(~seg[r:], run)
        stays = bool(lost.size == 0)
        out.append({"frame": int(t), "recovered": True, "frames": r, "metres": metres,
                    "stays_right": stays, "success": stays})
    return out


def kidnap_task(task: dict) -> dict:
    """One trial with one method (a picklable task)."""
    from hierloc.localize import METHODS, Localizer, odometry_increments
    from hierloc.localize.evaluate import position_errors, true_aspects

    hmap = load_map(task["model"])
    ds = load_split(task["dataset"], task["split"], hmap.image_shape)
    pos = np.asarray(task["positions"], dtype=np.int64)
    trial = int(task["trial"])
    cut_rng = rng_of(task_seed(task["seed"], 3, trial))
    xy_sel = ds.poses[pos, :2]
    order, tele = cut_and_shuffle(len(pos), task["teleports"], cut_rng, xy_sel,
                                  task["min_piece"], task["min_jump"])
    p = pos[order]
    if ds.odometry is not None:
        inc = shuffled_increments(odometry_increments(ds.odometry[pos]), order)
    else:
        inc = None
    loc = Localizer(hmap, task["method"],
                    rng=rng_of(task_seed(task["seed"], 4, trial, METHODS.index(task["method"]))))
    est = [loc.step(ds.images[q], None if inc is None or k == 0 else inc[k])
           for k, q in enumerate(p)]
    poses = ds.poses[p]
    ta = true_aspects(hmap, poses)
    asp = np.array([e.aspect for e in est])
    err = position_errors(hmap, est, poses)
    ok = (asp == ta) & (err <= task["radius"])
    flags = np.array([bool(e.kidnapped) for e in est])
    belief = np.full(len(p), np.nan)
    for k, e in enumerate(est):
        if e.aspect_posterior is not None:
            post = np.asarray(e.aspect_posterior, float)
            belief[k] = post[ta[k]] / max(float(post.max()), 1e-300)
    outcomes = teleport_outcomes(ok, tele, poses[:, :2], task["run"])
    near = np.zeros(len(p), bool)
    for t in np.r_[0, np.flatnonzero(tele)]:
        near[t: t + task["window"]] = True
    series = []
    cuts = np.r_[0, np.flatnonzero(tele), len(p)]
    for k in range(1, cuts.size - 1):          # each window stays inside its two pieces
        t = cuts[k]
        lo, hi = max(cuts[k - 1], t - task["before"]), min(cuts[k + 1], t + task["after"])
        series.append({"teleport": int(t), "rel": list(range(lo - t, hi - t)),
                       "belief": belief[lo:hi].tolist(), "right": ok[lo:hi].tolist(),
                       "flags": [int(f - t) for f in np.flatnonzero(flags[lo:hi]) + lo]})
    return {"trial": trial, "method": task["method"], "n": int(len(p)),
            "order": [int(q) for q in ds.index[p]], "teleports": np.flatnonzero(tele).tolist(),
            "outcomes": outcomes, "success": bool(all(o["success"] for o in outcomes)),
            "flags": np.flatnonzero(flags).tolist(),
            "false_alarms": np.flatnonzero(flags & ~near).tolist(),
            "correct_rate": float(ok.mean()), "series": series}


def run_kidnapped(model, dataset, params: KidnapParams | None = None,
                  executor: Executor | None = None, progress=None) -> dict:
    """Run the protocol (module docstring); returns the report document (JSON types)."""
    params = KidnapParams() if params is None else params
    model, dataset = str(Path(model)), str(Path(dataset))
    hmap = load_map(model)
    if hmap.truth is None:
        raise HierlocError(f"{model}: the map has no ground truth of its training frames")
    ds = load_split(dataset, params.split, hmap.image_shape)
    pos = select_positions(len(ds), params.limit, params.stride)
    if len(pos) < (params.teleports + 1) * params.min_piece:
        raise HierlocError(f"{params.teleports} teleports with pieces of >= {params.min_piece} "
                           f"frames need {(params.teleports + 1) * params.min_piece} frames; "
                           f"{len(pos)} selected")
    base = {"model": model, "dataset": dataset, "split": params.split,
            "positions": pos.tolist(), **{k: getattr(params, k) for k in (
                "seed", "teleports", "min_piece", "min_jump", "run", "radius", "window",
                "before", "after")}}
    tasks = [dict(base, trial=t, method=m) for m in params.methods
             for t in range(params.trials)]
    ex = executor if executor is not None else LocalExecutor(1)
    if progress:
        progress(f"kidnapped robot: {len(tasks)} runs ({params.trials} trials x "
                 f"{len(params.methods)} methods, {len(pos)} frames, {params.teleports} "
                 f"teleports each) on {ex.describe()}")
    results = ex.map(kidnap_task, tasks, desc="kidnapped robot" if progress else None)
    summary = {}
    for m in params.methods:
        rs = [r for r in results if r["method"] == m]
        outs = [o for r in rs for o in r["outcomes"]]
        rec = [o for o in outs if o["recovered"]]
        frames = [o["frames"] for o in rec]
        metres = [o["metres"] for o in rec]
        n_frames = sum(r["n"] for r in rs)
        fa = sum(len(r["false_alarms"]) for r in rs)
        summary[m] = {
            "trials": len(rs), "success_rate": float(np.mean([r["success"] for r in rs])),
            "teleports": len(outs),
            "teleport_success_rate": float(np.mean([o["success"] for o in outs])),
            "recovered_rate": float(np.mean([o["recovered"] for o in outs])),
            "frames_to_relocalize_median": float(np.median(frames)) if frames else None,
            "frames_to_relocalize_mean": float(np.mean(frames)) if frames else None,
            "metres_to_relocalize_median": float(np.median(metres)) if metres else None,
            "metres_to_relocalize_mean": float(np.mean(metres)) if metres else None,
            "false_alarms": int(fa), "false_alarms_per_100_frames": 100.0 * fa / n_frames,
            "kidnap_flags": int(sum(len(r["flags"]) for r in rs)),
            "correct_rate": float(np.mean([r["correct_rate"] for r in rs])),
        }
    return jsonable({"kind": "kidnapped", "reproduces": "Štivec et al. Sec. 3.2 kidnapped robot; "
                     "Jogan et al. Sec. 4 (robot placed at an arbitrary position)",
                     "model": model, "dataset": dataset, "params": asdict(params),
                     "n_frames": int(len(pos)), "summary": summary, "trials": results})


BELIEF_TITLE = "belief around teleport"


def plot_belief(report: dict, method: str | None = None, max_panels: int = 12):
    """Posterior of the true aspect / max posterior and kidnap flags around every teleport
    (one panel each, frames relative to the teleport); returns the figure."""
    import matplotlib.pyplot as plt

    method = method or report["params"]["methods"][0]
    panels = [(r["trial"], s) for r in report["trials"] if r["method"] == method
              for s in r["series"]][:max_panels]
    ncol = min(3, max(1, len(panels)))
    nrow = int(np.ceil(max(1, len(panels)) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 2.6 * nrow), squeeze=False)
    outcomes = {(r["trial"], o["frame"]): o for r in report["trials"] if r["method"] == method
                for o in r["outcomes"]}
    for k, (trial, s) in enumerate(panels):
        ax = axes[k // ncol][k % ncol]
        rel = np.asarray(s["rel"], float)
        b = np.array([np.nan if v is None else v for v in s["belief"]], float)
        ax.plot(rel, b, "-", color="tab:blue", lw=1.2, label="P(true aspect) / max P")
        right = np.array(s["right"], bool)
        ax.plot(rel[right], np.full(right.sum(), -0.08), "|", color="tab:green", ms=5,
                label="right frame")
        fl = np.asarray(s["flags"], float)
        ax.plot(fl, np.full(fl.size, 1.08), "v", color="tab:red", ms=5, label="kidnap flag")
        ax.axvline(0, color="k", lw=0.8)
        o = outcomes.get((trial, s["teleport"]))
        if o and o["recovered"]:
            ax.axvline(o["frames"], color="tab:green", lw=0.8, ls="--")
        verdict = "" if o is None else (" ok" if o["success"] else " FAILED")
        ax.set_title(f"{BELIEF_TITLE} (trial {trial}, frame {s['teleport']}){verdict}",
                     fontsize=8)
        ax.set_ylim(-0.15, 1.15)
        ax.set_xlabel("frames since teleport", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=6, loc="lower right")
    for k in range(len(panels), nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    fig.suptitle(f"Kidnapped robot ({method}): belief in the true aspect around each teleport "
                 "(green dashed: re-localized)", fontsize=10)
    fig.tight_layout()
    return fig


def write_kidnap_figures(report: dict, out_dir) -> dict:
    from hierloc.plots import save_figure

    files, plotted = {}, {}
    for m in report["params"]["methods"]:
        name = f"kidnapped_belief_{m}.png"
        fig = plot_belief(report, m)
        plotted[name] = figure_data(fig)
        save_figure(fig, Path(out_dir) / name)
        files[name] = name
    report["figures"] = files
    report["plotted"] = plotted
    return files
