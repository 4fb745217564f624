"""Hierarchical vs flat force layout: time to a stable layout (Štivec et al., Section 2.3, Fig. 9).

Synthetic looping path: a rounded rectangle of ``perimeter`` unit steps driven ``laps``
times (headings with compass noise), so every place is visited ``laps`` times.  Places are
cut into aspects of ``place_len`` consecutive steps (the aspect holds every visit: ``laps *
place_len`` frames), with one transitional frame (-1) at each aspect boundary.  Appearance
is a smooth function of the place plus noise, so loop candidates join the visits.

The hierarchical layout (top level, then every aspect, on ``workers`` processes) is timed
to its stable solution; the flat layout of all frames (same force model) runs until it is
stable or hits ``flat_limit = max(min_flat, 100 x the hierarchical time)`` seconds (reported
as capped: then the speed-up is at least the ratio shown, the paper's "did not converge
in 100 times the time" criterion).

    python evaluation/bench_layout.py            # 1,200 frames, 40 aspects of 30 frames
    python evaluation/bench_layout.py --quick    # 300 frames, < 30 s
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np

from hierloc.topology import ForceParams, LoopParams, flat_layout, hierarchical_layout


def synthetic_path(perimeter=600, laps=2, place_len=15, heading_noise_deg=2.0,
                   appearance_noise=0.02, p=8, rng=None):
    """(aspect_of_frame (n,), motion_headings (n-1,), appearance (n, p), place (n,))."""
    rng = np.random.default_rng(rng)
    w = perimeter * 0.3                                 # rectangle sides w and h, corners
    corner = 0.1 * perimeter                            # turned over quarter circles
    h_side = perimeter / 2 - w - corner
    seg = np.array([w, corner / 4, h_side, corner / 4, w, corner / 4, h_side, corner / 4])
    edges = np.cumsum(seg) / seg.sum() * perimeter
    n = perimeter * laps + 1
    s = np.arange(n - 1) % perimeter + 0.5
    k = np.searchsorted(edges, s)
    base = (k // 2) * (np.pi / 2)
    start = np.concatenate([[0.0], edges])[k]
    frac = np.clip((s - start) / (edges[k] - start), 0, 1)
    heading = np.where(k % 2 == 1, base + frac * np.pi / 2, base)
    heading = heading + np.deg2rad(heading_noise_deg) * rng.standard_normal(n - 1)
    place = np.arange(n) % perimeter
    aspect = place // place_len
    aspect[(place % place_len) == 0] = -1               # one transitional frame per boundary
    freq = rng.uniform(1.0, 4.0, size=p) * 2 * np.pi / perimeter * 8
    phase = rng.uniform(0, 2 * np.pi, size=p)
    app = np.sin(place[:, None] * freq[None, :] + phase[None, :])
    app = app + appearance_noise * rng.standard_normal(app.shape)
    return aspect.astype(np.int64), heading, app, place


def run(quick=False, workers=2, seed=0, min_flat=None):
    perimeter, laps, place_len = (150, 2, 15) if quick else (600, 2, 15)
    lab, hd, app, _ = synthetic_path(perimeter, laps, place_len, rng=seed)
    params = ForceParams()
    loop = LoopParams()
    t0 = time.perf_counter()
    hier = hierarchical_layout(lab, hd, app, params, rng=seed, workers=workers, loop=loop)
    t_hier = time.perf_counter() - t0
    if min_flat is None:
        min_flat = 5.0 if quick else 60.0
    limit = max(min_flat, 100.0 * t_hier)
    if quick:
        limit = min(limit, 20.0)
    t0 = time.perf_counter()
    # stopped by stability or the clock
    flat_params = replace(params, anneal=replace(params.anneal, max_iter=10**9))
    flat = flat_layout(hd, app, flat_params, rng=seed, time_limit=limit, loop=loop)
    t_flat = time.perf_counter() - t0
    bottoms = list(hier.bottom.values())
    out = {
        "quick": bool(quick),
        "n_frames": int(len(lab)),
        "n_aspects": int(len(hier.graph.nodes)),
        "mean_aspect_size": float(np.mean([len(m) for m in hier.members.values()])),
        "workers": int(workers),
        "hierarchical_seconds": t_hier,
        "hierarchical_timings": hier.timings,
        "hierarchical_all_converged": bool(hier.top.converged
                                           and all(b.converged for b in bottoms)),
        "bottom_iterations_median": float(np.median([b.n_iter for b in bottoms])),
        "bottom_loop_pairs": int(sum(len(v) for v in hier.loops.values())),
        "bottom_merged_pairs": int(sum(len(b.merged) for b in bottoms)),
        "flat_seconds": t_flat,
        "flat_time_limit": limit,
        "flat_capped": bool(flat.capped),
        "flat_stopped": flat.stopped,
        "flat_converged": bool(flat.converged),
        "flat_iterations": int(flat.n_iter),
        "flat_last_max_step": float(flat.max_step[-1]),
        "flat_loop_pairs_merged": int(len(flat.merged)),
        "ratio_flat_over_hier": t_flat / t_hier,
        "ratio_is_lower_bound": bool(flat.capped),
        "cpu_count": os.cpu_count(),
    }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small path, under 30 s")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-flat", type=float, default=None,
                    help="smallest time limit of the flat layout (seconds)")
    args = ap.parse_args(argv)
    json.dump(run(args.quick, args.workers, args.seed, args.min_flat), sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
