"""Soak test of the Bayesian tracker: a long synthetic stream with teleports (hierloc issue 9).

Štivec et al., Section 3.2 localizes test images of a run along the training path and treats every
frame as a kidnapped-robot problem; Jogan et al., Sections 2 and 3.2 asks for a "probabilistic
function for the momentary positional estimate" from short-range odometry, which the ``filter``
method of :class:`hierloc.localize.Localizer` implements (:mod:`hierloc.localize.tracker`,
:mod:`hierloc.bayes`).  A tool like that runs for hours, so this script checks that it stays
flat in memory, keeps its time per frame, never produces NaN and keeps re-localizing after
kidnappings over a long stream (default 100,000 frames):

* the map: ``--model`` (default the shipped ``models/office.hmap``), or, for ``--world`` other
  than office without ``--model``, a map built from that world's simulated training run
  (``hierloc simulate WORLD --seed 0`` and ``build_map(..., seed=0)``, as ``make models``);
* the cycle: the test run of ``hierloc.sim.simulate(world, seed=--sim-seed)`` (default 0, the
  run the shipped model was built from), its frames and their dead-reckoned odometry
  increments, played again and again.  The increment from the last frame back to the first
  (not in the run) is the true relative pose of the two (about 0.2 m on office) plus noise;
* per frame fresh noise from one seeded Generator (``--seed``): Gaussian pixel noise
  (``--noise``, default 0.02, clipped to [0, 1]) and odometry noise proportional to the step
  (2% of the distance, 2% of the turn plus 0.004 rad per metre);
* teleports: after gaps drawn uniformly from ``[2/3, 5/3] * --every`` frames (default every
  3,000: gaps of 2,000-5,000), the robot is carried to a random other frame of the cycle at
  least ``min_jump`` (1 m) from where it would have gone.  The odometry does not know: it
  reports the ordinary step of the frame the robot would have reached.

Per frame: the wall time of ``Localizer.step`` (ms), the resident set size (``/proc/self/
statm``; ``resource`` peak RSS where /proc is missing), whether the posterior and the estimate
are finite (posterior summing to one), whether the aspect is right (the true aspect of a test
pose is that of the nearest non-transitional training frame, :func:`hierloc.localize.
true_aspects`) and the kidnap flag.  A teleport at frame t is *recovered* when the aspect is
right for ``run`` (5) consecutive frames all inside ``[t, t + window)`` (window 20); its frames
to recovery is the offset from t of the first such run (searched up to the next teleport).
Secondary figures: the same with a run allowed to start anywhere in the window, and with a
boundary tolerance (the aspect of a cycle neighbour counts as right, :func:`boundary_tolerant`);
whether each teleport changed the true aspect; kidnap flags near and away from teleports.

Outputs in ``--out DIR``: ``soak.json`` (the figures), ``soak_frames.npz`` (the per-frame
records) and ``soak.png`` (RSS and ms/frame over frames, teleports marked); every
``--checkpoint`` frames (10,000) ``soak_partial.json`` / ``soak_partial_frames.npz`` of the
frames so far (removed at the end).  ``--refigure`` recomputes soak.json / soak.png from the
records.  ``--tracemalloc`` starts tracing the Python heap after the baseline frame and
reports the largest allocations still alive at the end, by line (slower; for finding a leak).
BLAS runs on ``--threads`` (1) threads.  Exit status 0 when memory stayed within 10%, no NaN
and every teleport was recovered, 1 otherwise, 2 on bad input.

    .venv/bin/python evaluation/soak.py --out out/soak [--frames 100000] [--seed 0]
        [--every 3000] [--model models/office.hmap] [--world office] [--noise 0.02]
        [--sim-seed 0] [--threads 1] [--checkpoint 10000] [--tracemalloc] [--refigure]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MODEL = ROOT / "models" / "office.hmap"

__all__ = ["SoakParams", "Cycle", "load_cycle", "load_map", "teleport_schedule", "make_stream",
           "recovery", "boundary_tolerant", "run_soak", "figures", "write_outputs", "refigure",
           "main"]


# ---------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class SoakParams:
    """Parameters of the soak.

    frames : frames in the stream (default 100,000).
    seed : seed of the stream (noise, teleport times and targets) and of the localizer.
    every : mean frames between teleports; gaps uniform in ``[2/3, 5/3] * every`` (default
        3000; 0 disables teleports).
    noise : standard deviation of the fresh pixel noise (default 0.02).
    odo_dist, odo_turn, odo_drift : fresh odometry noise per frame: std of 2% of the step's
        distance (both axes), 2% of its turn plus 0.004 rad per metre.
    min_jump : a teleport lands at least this far (m, true positions) from where the robot
        would have gone (default 1.0).
    window, run, radius : recovery: ``run`` frames in a row whose matched training frame is
        within ``radius`` m of the robot, inside ``window`` frames after the teleport (defaults
        3, 20 and 0.5 m: the robot is localized again; the aspect label is reported beside it
        but not required, since the true aspect of a frame flickers at aspect boundaries).
    baseline : the frame after which the reference RSS is taken (default 1000; at most a third
        of the stream).
    """

    frames: int = 100_000
    seed: int = 0
    every: int = 3000
    noise: float = 0.02
    odo_dist: float = 0.02
    odo_turn: float = 0.02
    odo_drift: float = 0.004
    min_jump: float = 1.0
    window: int = 20
    run: int = 3
    radius: float = 0.5
    baseline: int = 1000

    def __post_init__(self):
        def is_int(v, lo):
            return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= lo

        for name, lo in (("frames", 2), ("seed", 0), ("every", 0), ("window", 1), ("run", 1),
                         ("baseline", 1)):
            if not is_int(getattr(self, name), lo):
                raise HierlocError(f"SoakParams.{name}: expected an integer >= {lo}, got "
                                   f"{getattr(self, name)!r}")
        if self.every and self.every < 3 * self.window:
            raise HierlocError(f"SoakParams.every: teleports must be further apart than the "
                               f"recovery window ({self.window}); expected every >= "
                               f"{3 * self.window}, got {self.every}")
        if self.run > self.window:
            raise HierlocError(f"SoakParams.run ({self.run}) must not exceed window "
                               f"({self.window})")
        for name in ("noise", "odo_dist", "odo_turn", "odo_drift", "min_jump", "radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or \
                    not (np.isfinite(v) and v >= 0):
                raise HierlocError(f"SoakParams.{name}: expected a number >= 0, got {v!r}")

    @property
    def baseline_frame(self) -> int:
        return int(min(self.baseline, max(self.frames // 3, 1)))


# ---------------------------------------------------------------------------- the cycle


@dataclass(frozen=True, eq=False)
class Cycle:
    """The frames played in a loop: images (n, H, W) float32, true poses (n, 3), odometry
    increments into every frame (n, 3; row 0 from the last frame), true aspects (n,)."""

    images: np.ndarray
    poses: np.ndarray
    increments: np.ndarray
    true_aspect: np.ndarray

    def __len__(self) -> int:
        return int(self.images.shape[0])


def load_map(model=None, world: str = "office"):
    """The map: ``model`` (a path) if given, else the shipped office model for office, else a
    fresh build of ``simulate(world, seed=0)``'s training run with seed 0."""
    from hierloc.hmap import HierarchicalMap

    if model is not None:
        return HierarchicalMap.load(model)
    if world == "office":
        return HierarchicalMap.load(DEFAULT_MODEL)
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.sim import simulate

    with tempfile.TemporaryDirectory() as tmp:
        simulate(world, seed=0).write(Path(tmp) / world)
        return build_map(read_dataset(Path(tmp) / world, split="train"), seed=0,
                         progress=False)


def load_cycle(hmap, world: str = "office", sim_seed: int = 0) -> Cycle:
    """The test run of ``simulate(world, seed=sim_seed)`` at the map's panorama size."""
    from hierloc.localize import odometry_increments, true_aspects
    from hierloc.sim import simulate
    from hierloc.sim.paths import wrap_angle

    if hmap.truth is None:
        raise HierlocError("the map has no ground truth (truth) of its training frames; the "
                           "soak needs it to score the aspect")
    run = simulate(world, seed=sim_seed, size=tuple(int(v) for v in hmap.image_shape))
    te = run.select("test")
    if len(te) < 10:
        raise HierlocError(f"world {world!r}: the test run has {len(te)} frames, need >= 10")
    inc = odometry_increments(te.odometry)
    # the step from the last frame back to the first: their true relative pose
    p0, p1 = te.poses[-1], te.poses[0]
    c, s = np.cos(p0[2]), np.sin(p0[2])
    d = p1[:2] - p0[:2]
    inc[0] = (c * d[0] + s * d[1], -s * d[0] + c * d[1], float(wrap_angle(p1[2] - p0[2])))
    ta = true_aspects(hmap, te.poses)
    return Cycle(np.ascontiguousarray(te.images, dtype=np.float32), np.asarray(te.poses, float),
                 inc, np.asarray(ta, dtype=np.int64))


# ---------------------------------------------------------------------------- the stream


def teleport_schedule(frames: int, every: int, rng) -> np.ndarray:
    """Frames (sorted, >= 1) at which the robot is teleported: gaps uniform integers in
    ``[ceil(2 every / 3), floor(5 every / 3)]`` from frame 0 (none for ``every = 0``)."""
    rng = as_generator(rng)
    if every <= 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = int(np.ceil(2 * every / 3)), int(np.floor(5 * every / 3))
    out = []
    t = 0
    while True:
        t += int(rng.integers(lo, hi + 1))
        if t >= frames:
            break
        out.append(t)
    return np.asarray(out, dtype=np.int64)


def make_stream(n_cycle: int, frames: int, teleports, xy, rng,
                min_jump: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Cycle indices of the stream's frames and the ordinary successor of each frame.

    Frame k shows cycle frame ``idx[k]``; normally ``idx[k] = (idx[k-1] + 1) % n_cycle``
    (``succ[k]``); at a teleport frame the robot lands at a random cycle frame whose true
    position ``xy`` is at least ``min_jump`` from that of ``succ[k]`` (the farthest one if
    none is).  The odometry of frame k is the increment into ``succ[k]``: it never knows.
    """
    rng = as_generator(rng)
    xy = np.asarray(xy, dtype=float)[:, :2]
    tel = np.zeros(frames, dtype=bool)
    tel[np.asarray(teleports, dtype=np.int64)] = True
    idx = np.empty(frames, dtype=np.int64)
    succ = np.empty(frames, dtype=np.int64)
    idx[0] = succ[0] = 0
    for k in range(1, frames):
        nxt = (idx[k - 1] + 1) % n_cycle
        succ[k] = nxt
        if tel[k]:
            dist = np.hypot(*(xy - xy[nxt]).T)
            far = np.flatnonzero(dist >= min_jump)
            idx[k] = int(rng.choice(far)) if far.size else int(np.argmax(dist))
        else:
            idx[k] = nxt
    return idx, succ


def recovery(correct, teleports, window: int = 20, run: int = 5) -> list[dict]:
    """Per teleport t: ``frames`` = offset from t of the first ``run`` right frames in a row
    (searched up to the next teleport; None if never), ``recovered`` = that run lies inside
    ``[t, t + window)``."""
    ok = np.asarray(correct, dtype=bool)
    tel = [int(t) for t in teleports]
    out = []
    for i, t in enumerate(tel):
        end = tel[i + 1] if i + 1 < len(tel) else ok.size
        seg = ok[t:end].astype(np.int64)
        found = None
        if seg.size >= run:
            runs = np.convolve(seg, np.ones(run, dtype=np.int64), mode="valid")
            hit = np.flatnonzero(runs == run)
            found = int(hit[0]) if hit.size else None
        out.append({"frame": t, "frames": found,
                    "recovered": bool(found is not None and found + run <= window)})
    return out


# ---------------------------------------------------------------------------- memory


_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """Current resident set size of this process (bytes); the peak where /proc is missing."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _finite_estimate(est) -> bool:
    post = est.aspect_posterior
    if post is None:
        return False
    post = np.asarray(post, dtype=float)
    return bool(np.all(np.isfinite(post)) and np.all(post >= 0)
                and abs(float(post.sum()) - 1.0) < 1e-6
                and np.isfinite(est.heading) and np.isfinite(est.confidence)
                and np.all(np.isfinite(np.asarray(est.position, dtype=float))))


# ---------------------------------------------------------------------------- the soak


def run_soak(hmap, cycle: Cycle, params: SoakParams | None = None, progress: bool = True,
             trace: bool = False, checkpoint: int = 0, out=None, threads: int | None = 1
             ) -> dict:
    """Run the soak; returns ``{"figures": dict, "frames": dict of per-frame arrays}``.

    ``checkpoint`` > 0 with ``out``: every that many frames write the figures and records of
    the frames so far to ``out/soak_partial.json`` / ``soak_partial_frames.npz``.
    ``threads``: BLAS threads during the soak (default 1, threadpoolctl; None: leave as is).
    The per-frame matrices are small: on this 2-core machine, loaded by other jobs, threaded
    BLAS made a frame 10-25x slower (median 229 ms against 8.8 ms single-threaded)."""
    if threads is None:
        return _run_soak(hmap, cycle, params, progress, trace, checkpoint, out)
    with threadpool_limits(limits=int(threads), user_api="blas"):
        return _run_soak(hmap, cycle, params, progress, trace, checkpoint, out)


def _run_soak(hmap, cycle, params, progress, trace, checkpoint, out) -> dict:
    from hierloc.localize import Localizer

    p = SoakParams() if params is None else params
    if not isinstance(p, SoakParams):
        raise HierlocError(f"params: expected SoakParams, got {type(p).__name__}")
    n = p.frames
    root = as_generator(p.seed)
    g_sched, g_stream, g_noise, g_loc = root.spawn(4)
    teleports = teleport_schedule(n, p.every, g_sched)
    idx, succ = make_stream(len(cycle), n, teleports, cycle.poses, g_stream, p.min_jump)
    loc = Localizer(hmap, "filter", rng=g_loc)

    # per-frame records, written in full now so that their pages are resident from the start
    ms = np.full(n, np.nan)
    rss = np.full(n, -1, dtype=np.int64)
    finite = np.full(n, False)
    correct = np.full(n, False)
    pos_err = np.full(n, np.inf)
    truth_xy = np.asarray(hmap.truth)[:, :2]
    pos_of_row = {int(r): i for i, r in enumerate(hmap.frames)}
    flags = np.full(n, False)
    aspect = np.full(n, -1, dtype=np.int64)
    true_a = cycle.true_aspect[idx]
    h, w = cycle.images.shape[1:]
    base = p.baseline_frame
    snap0 = None
    it = range(n)
    if progress:
        it = tqdm(it, desc="soak (filter)", unit="frame", mininterval=1.0, smoothing=0.05)
    for k in it:
        img = cycle.images[idx[k]] + np.float32(p.noise) * \
            g_noise.standard_normal((h, w), dtype=np.float32)
        np.clip(img, 0.0, 1.0, out=img)
        od = None
        if k > 0:
            dx, dy, dth = cycle.increments[succ[k]]
            dist = float(np.hypot(dx, dy))
            e = g_noise.standard_normal(3)
            od = (dx + e[0] * p.odo_dist * dist, dy + e[1] * p.odo_dist * dist,
                  dth + e[2] * (p.odo_turn * abs(dth) + p.odo_drift * dist))
        t0 = time.perf_counter()
        est = loc.step(img, od)
        ms[k] = 1e3 * (time.perf_counter() - t0)
        rss[k] = rss_bytes()
        finite[k] = _finite_estimate(est)
        aspect[k] = est.aspect
        correct[k] = est.aspect == true_a[k]
        pos_err[k] = np.hypot(*(truth_xy[pos_of_row[int(est.matched_frame)]]
                                - cycle.poses[idx[k], :2]))
        flags[k] = est.kidnapped
        if checkpoint and out is not None and (k + 1) % checkpoint == 0 and k + 1 < n:
            part = truncate({"ms": ms, "rss": rss, "finite": finite, "correct": correct,
                             "pos_err": pos_err,
                             "kidnapped": flags, "aspect": aspect, "true_aspect": true_a,
                             "cycle_index": idx, "teleports": teleports,
                             "cycle_true_aspect": cycle.true_aspect}, k + 1)
            write_outputs({"figures": figures(part, p), "frames": part}, out,
                          stem="soak_partial", png=False)
        if trace and k + 1 == base:
            tracemalloc.start(5)
            snap0 = tracemalloc.take_snapshot()
    growth = None
    if snap0 is not None:
        snap1 = tracemalloc.take_snapshot()
        tracemalloc.stop()
        stats = snap1.compare_to(snap0, "lineno")
        growth = [{"where": str(s.traceback[0]), "size_diff": int(s.size_diff),
                   "count_diff": int(s.count_diff)} for s in stats[:15]]
    frames = {"ms": ms, "rss": rss, "finite": finite, "correct": correct, "kidnapped": flags,
              "pos_err": pos_err,
              "aspect": aspect, "true_aspect": true_a, "cycle_index": idx,
              "teleports": teleports, "cycle_true_aspect": cycle.true_aspect}
    return {"figures": figures(frames, p, growth), "frames": frames}


def truncate(frames: dict, m: int) -> dict:
    """The records of the first ``m`` frames (teleports before m)."""
    out = {k: v if k == "cycle_true_aspect" else v[:m] for k, v in frames.items()
           if k != "teleports"}
    out["teleports"] = frames["teleports"][frames["teleports"] < m]
    return out


def boundary_tolerant(aspect, cycle_index, cycle_true_aspect) -> np.ndarray:
    """(n,) the estimated aspect is the true aspect of the shown cycle frame or of one of its
    two neighbours along the cycle (one step, ~0.12 m on office): a lag of one frame at an
    aspect boundary, or a boundary the test run's lateral offset moves, is not counted wrong.
    A secondary figure only; the brief's criterion uses the exact true aspect."""
    ta = np.asarray(cycle_true_aspect)
    i = np.asarray(cycle_index)
    a = np.asarray(aspect)
    nc = ta.size
    return (a == ta[i]) | (a == ta[(i - 1) % nc]) | (a == ta[(i + 1) % nc])


def figures(fr: dict, p: SoakParams, growth=None) -> dict:
    """The soak's figures from its per-frame records."""
    n = fr["ms"].size
    base = min(p.baseline_frame, n)
    tel = fr["teleports"]
    rec = recovery(fr["pos_err"] <= p.radius, tel, p.window, p.run)
    rec_aspect = recovery(fr["correct"], tel, p.window, p.run)
    for r, ra in zip(rec, rec_aspect, strict=True):
        r["frames_aspect"] = ra["frames"]
        r["recovered_aspect"] = ra["recovered"]
    tol = boundary_tolerant(fr["aspect"], fr["cycle_index"], fr["cycle_true_aspect"])
    rec_tol = recovery(tol, tel, p.window, p.run)
    for r, rt in zip(rec, rec_tol, strict=True):
        r["frames_tolerant"] = rt["frames"]
        r["recovered_tolerant"] = rt["recovered"]
    for r in rec:
        t = r["frame"]
        f = np.flatnonzero(fr["kidnapped"][t:t + p.window])
        r["flag_after"] = int(f[0]) if f.size else None
        r["true_aspect_before"] = int(fr["true_aspect"][t - 1])
        r["true_aspect_after"] = int(fr["true_aspect"][t])
    near = np.zeros(n, dtype=bool)
    for t in tel:
        near[t:t + p.window] = True
    rss_base = int(fr["rss"][base - 1])
    rss_end = int(fr["rss"][-1])
    ms = fr["ms"]
    rec_frames = [r["frames"] for r in rec]
    out = {
        "frames": int(n),
        "params": asdict(p),
        "baseline_frame": base,
        "rss_mb_after_baseline": rss_base / 2 ** 20,
        "rss_mb_end": rss_end / 2 ** 20,
        "rss_mb_max_after_baseline": float(fr["rss"][base - 1:].max()) / 2 ** 20,
        "rss_change_pct": 100.0 * (rss_end - rss_base) / rss_base,
        "rss_within_10pct": bool(abs(rss_end - rss_base) <= 0.1 * rss_base),
        "ms_per_frame_median": float(np.median(ms)),
        "ms_per_frame_p95": float(np.percentile(ms, 95)),
        "ms_per_frame_max": float(ms.max()),
        "ms_per_frame_median_first_baseline": float(np.median(ms[:base])),
        "ms_per_frame_median_last_baseline": float(np.median(ms[-base:])),
        "total_step_seconds": float(ms.sum() / 1e3),
        "non_finite_frames": int((~fr["finite"]).sum()),
        "no_nan": bool(fr["finite"].all()),
        "correct_aspect_rate": float(fr["correct"].mean()),
        "localized_rate": float(np.mean(fr["pos_err"] <= p.radius)),
        "position_error_median_m": float(np.median(fr["pos_err"])),
        "teleports_recovered_with_right_aspect": int(sum(r["recovered_aspect"] for r in rec)),
        "correct_aspect_rate_away_from_teleports": float(fr["correct"][~near].mean())
        if (~near).any() else None,
        "n_teleports": len(rec),
        "teleports_recovered": int(sum(r["recovered"] for r in rec)),
        "all_teleports_recovered": bool(all(r["recovered"] for r in rec)),
        "frames_to_recovery": rec_frames,
        "frames_to_recovery_max": max((f for f in rec_frames if f is not None), default=None),
        "teleports_recovered_if_run_starts_in_window": int(sum(
            f is not None and f < p.window for f in rec_frames)),
        "correct_aspect_rate_boundary_tolerant": float(tol.mean()),
        "teleports_recovered_boundary_tolerant": int(sum(r["recovered_tolerant"] for r in rec)),
        "frames_to_recovery_boundary_tolerant": [r["frames_tolerant"] for r in rec],
        "teleports": rec,
        "n_kidnap_flags": int(fr["kidnapped"].sum()),
        "kidnap_flags_away_from_teleports": int((fr["kidnapped"] & ~near).sum()),
        "teleports_flagged": int(sum(r["flag_after"] is not None for r in rec)),
        "teleports_changing_aspect": int(sum(r["true_aspect_before"] != r["true_aspect_after"]
                                             for r in rec)),
        "teleports_changing_aspect_recovered": int(sum(
            r["recovered"] for r in rec if r["true_aspect_before"] != r["true_aspect_after"])),
    }
    if growth is not None:
        out["tracemalloc_top_growth"] = growth
    return out


# ---------------------------------------------------------------------------- outputs


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(fd)
    try:
        write(tmp)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)          # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def plot(result: dict, path: Path) -> None:
    """RSS (MB) and ms/frame over frames, teleports marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fr, fg = result["frames"], result["figures"]
    n = fr["ms"].size
    x = np.arange(n)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    a1.plot(x, fr["rss"] / 2 ** 20, lw=1.0, color="C0")
    rb = fg["rss_mb_after_baseline"]
    a1.axhline(rb, color="0.4", lw=0.8, ls=":")
    a1.axhspan(0.9 * rb, 1.1 * rb, color="0.85", alpha=0.4, lw=0,
               label=f"RSS after frame {fg['baseline_frame']} +-10%")
    a1.set_ylabel("resident memory (MB)")
    a1.set_ylim(0.85 * rb, 1.15 * rb)
    a1.legend(loc="lower right", fontsize=8)
    a2.plot(x, fr["ms"], lw=0.3, color="0.7", label="per frame")
    k = max(1, min(501, n // 20) | 1)
    if n >= k:
        from scipy.ndimage import median_filter

        a2.plot(x, median_filter(fr["ms"], size=k, mode="nearest"), lw=1.2, color="C1",
                label=f"running median ({k} frames)")
    a2.set_ylim(0, float(np.percentile(fr["ms"], 99.5)) * 1.3)
    a2.set_ylabel("ms / frame (Localizer.step)")
    a2.set_xlabel("frame")
    a2.legend(loc="upper right", fontsize=8)
    rec = {r["frame"]: r["recovered"] for r in fg["teleports"]}
    for ax in (a1, a2):
        for t, ok in rec.items():
            ax.axvline(t, color="C2" if ok else "C3", lw=0.7, alpha=0.7)
    n_ok = fg["teleports_recovered"]
    fig.suptitle(f"soak: {n} frames, {fg['n_teleports']} teleports (lines; {n_ok} recovered), "
                 f"RSS {fg['rss_change_pct']:+.2f}%, median {fg['ms_per_frame_median']:.1f} ms"
                 f", p95 {fg['ms_per_frame_p95']:.1f} ms, NaN frames {fg['non_finite_frames']}",
                 fontsize=10)
    fig.tight_layout()
    _atomic_write(path, lambda t: fig.savefig(t, dpi=110, format="png"))
    plt.close(fig)


def write_outputs(result: dict, out, stem: str = "soak", png: bool = True) -> dict:
    """Write STEM.json, STEM_frames.npz and STEM.png into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / f"{stem}.json", "frames": out / f"{stem}_frames.npz",
             "png": out / f"{stem}.png"}
    text = json.dumps(result["figures"], indent=2)

    def wj(t):
        with open(t, "w") as f:
            f.write(text + "\n")

    def wn(t):
        with open(t, "wb") as f:
            np.savez_compressed(f, **result["frames"])

    _atomic_write(paths["json"], wj)
    _atomic_write(paths["frames"], wn)
    if png:
        plot(result, paths["png"])
    return paths


# ---------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0, help="stream and localizer seed")
    ap.add_argument("--every", type=int, default=3000,
                    help="mean frames between teleports (gaps 2/3..5/3 of it; 0: none)")
    ap.add_argument("--model", default=None, help="model file (default models/office.hmap "
                    "for office, else a fresh build of the world)")
    ap.add_argument("--world", default="office", help="simulated world of the test run")
    ap.add_argument("--sim-seed", type=int, default=0, help="seed of the simulated run")
    ap.add_argument("--noise", type=float, default=0.02, help="pixel noise std per frame")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="report the largest heap growths after the baseline frame")
    ap.add_argument("--checkpoint", type=int, default=10_000,
                    help="write soak_partial.* every this many frames (0: never)")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS threads during the soak (0: leave the library default)")
    ap.add_argument("--refigure", action="store_true",
                    help="only recompute soak.json / soak.png of --out from its records")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def refigure(out) -> dict:
    """Recompute ``soak.json`` and ``soak.png`` in ``out`` from its ``soak_frames.npz`` and the
    parameters in its ``soak.json`` (after a change of the figures, without re-running)."""
    out = Path(out)
    try:
        old = json.loads((out / "soak.json").read_text())
        with np.load(out / "soak_frames.npz") as z:
            frames = {k: z[k] for k in z.files}
        params = SoakParams(**old["params"])
        missing = {"ms", "rss", "finite", "correct", "pos_err", "kidnapped", "aspect",
                   "true_aspect", "cycle_index", "teleports", "cycle_true_aspect"} - set(frames)
        if missing:
            raise KeyError(f"records lack {', '.join(sorted(missing))}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise HierlocError(f"--refigure {out}: not a soak output folder ({exc})") from None
    fig = figures(frames, params)
    for key in ("wall_seconds", "command", "cycle_frames"):
        if key in old:
            fig[key] = old[key]
    result = {"figures": fig, "frames": frames}
    write_outputs(result, out)
    return result


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.refigure:
        try:
            refigure(args.out)
        except HierlocError as exc:
            print(f"soak: {exc}", file=sys.stderr)
            return 2
        print(f"rewrote {Path(args.out) / 'soak.json'} and soak.png")
        return 0
    try:
        params = SoakParams(frames=args.frames, seed=args.seed, every=args.every,
                            noise=args.noise)
        from hierloc.sim import get_world

        get_world(args.world)
        if args.model is not None and not Path(args.model).is_file():
            raise HierlocError(f"--model: no model file {args.model}")
        hmap = load_map(args.model, args.world)
        cycle = load_cycle(hmap, args.world, args.sim_seed)
    except HierlocError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    result = run_soak(hmap, cycle, params, progress=not args.no_progress,
                      trace=args.tracemalloc, checkpoint=max(args.checkpoint, 0),
                      out=args.out, threads=args.threads if args.threads > 0 else None)
    result["figures"]["wall_seconds"] = time.perf_counter() - t0
    result["figures"]["command"] = " ".join(["evaluation/soak.py", *(argv if argv is not None
                                                                     else sys.argv[1:])])
    result["figures"]["cycle_frames"] = len(cycle)
    paths = write_outputs(result, args.out)
    for stale in ("soak_partial.json", "soak_partial_frames.npz"):
        Path(args.out, stale).unlink(missing_ok=True)
    f = result["figures"]
    print(f"frames {f['frames']}  RSS after {f['baseline_frame']}: "
          f"{f['rss_mb_after_baseline']:.1f} MB, end: {f['rss_mb_end']:.1f} MB "
          f"({f['rss_change_pct']:+.2f}%)  ms/frame median {f['ms_per_frame_median']:.2f} "
          f"p95 {f['ms_per_frame_p95']:.2f}  NaN frames {f['non_finite_frames']}  teleports "
          f"{f['teleports_recovered']}/{f['n_teleports']} recovered, frames to recovery "
          f"{f['frames_to_recovery']}  correct aspect {100 * f['correct_aspect_rate']:.1f}%")
    print(f"wrote {paths['json']}, {paths['frames']}, {paths['png']}")
    ok = f["rss_within_10pct"] and f["no_nan"] and f["all_teleports_recovered"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
