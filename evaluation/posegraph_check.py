"""Benchmark of the pose-graph loop-closure check (hierloc.posegraph).

Štivec et al., Section 2.3 ("Loop closing") merges nodes by appearance; Section 3.1
shows multi-loop paths.  Here a synthetic multi-loop path (a 10 m x 6 m loop and
a 4 m x 4 m loop sharing a corner, driven alternately, each pass shifted
sideways by 0.15 m) gets noisy odometry and compass headings; the true closures
come from ground truth (frames <= 0.5 m apart on different passes, i.e. at
least ``min_sep`` frames apart in time), 20 false ones are injected (frames
>= 2 m apart in truth).  Reported: the fraction of true closures accepted, of
injected ones rejected, the precision of the accepted set, trajectory errors
(max / RMSE against ground truth after a similarity alignment) of dead
reckoning and of the optimized graph, and the run time.  Without --quick a
sweep follows: noise x {1, 2, 4} (odometry, compass and the sigmas the graph
assumes) x false closures >= {2, 1} m apart, 3 seeds each (each figure is the
mean over the seeds of the per-seed figure, e.g. chi2_injected_min is the mean of
the per-seed smallest chi2 of an injected closure).

    .venv/bin/python evaluation/posegraph_check.py [--quick] [--seed S] [--png out.png]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hierloc._util import as_generator
from hierloc.posegraph import (
    PoseGraphParams,
    align_similarity,
    check_closures,
    inject_false_closures,
    plot_comparison,
    simulate_odometry,
)

LOOP_A = [(0, 0), (10, 0), (10, 6), (0, 6), (0, 0)]
LOOP_B = [(0, 0), (0, -4), (-4, -4), (-4, 0), (0, 0)]


def multi_loop_path(n_passes: int, step: float = 0.25, shift: float = 0.15) -> np.ndarray:
    """(n, 3) true poses: loops A and B alternately, ``n_passes`` times each,
    every pass offset by ``shift`` metres; heading = direction of travel."""
    way = []
    for p in range(n_passes):
        off = shift * p
        for loop in (LOOP_A, LOOP_B):
            pts = np.array(loop, dtype=float) + off
            way.extend(pts[:-1] if way else pts[:-1])
    way.append(way[0])
    way = np.array(way)
    seg = np.diff(way, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-9
    way = np.concatenate([way[:1], way[1:][keep]])
    seg, seg_len = seg[keep], seg_len[keep]
    s_cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.arange(0.0, s_cum[-1], step)
    idx = np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - s_cum[idx]) / seg_len[idx]
    xy = way[idx] + frac[:, None] * seg[idx]
    theta = np.arctan2(seg[idx, 1], seg[idx, 0])
    return np.column_stack([xy, theta])


def true_closures(truth: np.ndarray, max_dist: float = 0.5, min_sep: int = 40,
                  every: int = 4) -> np.ndarray:
    """(k, 2) pairs (a, b), b >= a + min_sep, with the nearest such earlier frame a of
    b at most ``max_dist`` away; one b in ``every`` kept."""
    xy = truth[:, :2]
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
    n = len(xy)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    d[jj > ii - min_sep] = np.inf          # only a <= b - min_sep
    a = np.argmin(d, axis=1)
    ok = d[np.arange(n), a] <= max_dist
    b = np.flatnonzero(ok)[::every]
    return np.column_stack([a[b], b]).astype(np.int64)


def trial(n_passes: int, seed: int, noise: float = 1.0, false_min_dist: float = 2.0,
          n_false: int = 20, png: str | None = None) -> dict:
    """One synthetic run; ``noise`` scales the odometry and compass noise (and the
    sigmas the graph assumes for them)."""
    rng = as_generator(seed)
    truth = multi_loop_path(n_passes)
    odo, head = simulate_odometry(truth, rng, trans_sigma_per_m=0.03 * noise,
                                  rot_sigma=0.01 * noise, compass_sigma=0.03 * noise)
    params = PoseGraphParams(odom_sigma_per_m=0.05 * noise, odom_sigma_floor=0.01,
                             heading_sigma=0.03 * noise, closure_sigma_xy=0.5)
    good = true_closures(truth)
    bad = inject_false_closures(n_false, truth[:, :2], rng, min_sep_frames=40,
                                min_dist=false_min_dist)
    closures = np.concatenate([good, bad])
    sources = ["true"] * len(good) + ["injected"] * len(bad)
    t0 = time.perf_counter()
    chk = check_closures(odo, head, closures, sources, params)
    seconds = time.perf_counter() - t0
    acc = chk.accepted
    is_true = np.array([s == "true" for s in sources])
    n_acc = int(acc.sum())
    chi2 = np.array([v["chi2"] for v in chk.verdicts])

    def errors(est):
        rmse = align_similarity(est[:, :2], truth[:, :2])[3]
        return dict(max=float(np.linalg.norm(est[:, :2] - truth[:, :2], axis=1).max()),
                    rmse_similarity=float(rmse))

    out = dict(
        n_passes=n_passes, seed=seed, noise=noise, false_min_dist_m=false_min_dist,
        n_poses=int(len(truth)),
        path_length_m=float(np.hypot(*np.diff(truth[:, :2], axis=0).T).sum()),
        n_true=int(is_true.sum()), n_injected=int((~is_true).sum()),
        true_accepted=float(acc[is_true].mean()) if is_true.any() else None,
        injected_rejected=float((~acc[~is_true]).mean()) if (~is_true).any() else None,
        precision=float(acc[is_true].sum() / n_acc) if n_acc else None,
        chi2_true_median=float(np.median(chi2[is_true])) if is_true.any() else None,
        chi2_injected_min=float(chi2[~is_true].min()) if (~is_true).any() else None,
        dead_reckoning_error_m=errors(odo),
        compass_dead_reckoning_error_m=errors(chk.initial),
        optimized_error_m=errors(chk.poses),
        seconds=seconds,
    )
    if png:
        plot_comparison(chk.poses, truth, png, check=chk, layout_label="ground truth",
                        title="posegraph_check: optimized vs ground truth")
    return out


def run(quick: bool = True, seed: int = 0, png: str | None = None) -> dict:
    """The main trial (2 passes of each loop if quick, else 3) and, unless quick, a
    sweep over noise scale x distance of the false closures x 3 seeds."""
    out = dict(quick=quick, main=trial(2 if quick else 3, seed, png=png))
    if not quick:
        sweep = []
        for noise in (1.0, 2.0, 4.0):
            for dmin in (2.0, 1.0):
                runs = [trial(3, seed + 1 + r, noise, dmin) for r in range(3)]
                keys = ("true_accepted", "injected_rejected", "precision",
                        "chi2_true_median", "chi2_injected_min", "seconds")
                row = dict(noise=noise, false_min_dist_m=dmin, seeds=len(runs))
                for k in keys:
                    vals = [r[k] for r in runs if r[k] is not None]
                    row[k] = float(np.mean(vals)) if vals else None
                row["optimized_rmse_m"] = float(np.mean(
                    [r["optimized_error_m"]["rmse_similarity"] for r in runs]))
                row["dead_reckoning_rmse_m"] = float(np.mean(
                    [r["dead_reckoning_error_m"]["rmse_similarity"] for r in runs]))
                sweep.append(row)
        out["sweep"] = sweep
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None, help="write a comparison figure here")
    args = ap.parse_args()
    print(json.dumps(run(args.quick, args.seed, args.png), indent=2))
