"""Speed of the panoramic simulator (hierloc.sim): panoramas per second at 48x192.

The simulator stands in for the image sequences of Štivec et al. Sec. 3 and Jogan et al.
Sec. 4.  Rates are measured both by wall clock and by this process's CPU time
(``time.process_time``), which is the fairer number on a shared machine; rendering
uses one core (numpy element-wise operations).

    .venv/bin/python evaluation/bench_sim.py [--quick]
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from hierloc.sim import (
    Catadioptric,
    get_world,
    occlude,
    render_batch,
    render_catadioptric_batch,
    route_poses,
    simulate,
)


def _rate(fn, n: int, repeat: int) -> tuple[float, float]:
    fn()  # warm up (world build, caches)
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return n / min(wall), n / min(cpu)


WORLDS = ("office", "outdoor", "campus", "rooms")


def _appearance(name: str) -> dict:
    """Mean correlation of heading-aligned training panoramas by distance between them:
    high for neighbours, decaying with distance (places distinguishable, yet similar)."""
    r = simulate(name, seed=0, noise=False)
    x, p = r.panoramas[r.train], r.poses[r.train]
    w = x.shape[2]
    xa = np.stack([np.roll(im, int(round(th * w / (2 * np.pi))), axis=1)
                   for im, th in zip(x, p[:, 2], strict=True)]).reshape(len(x), -1)
    xa = xa - xa.mean(1, keepdims=True)
    xa /= np.linalg.norm(xa, axis=1, keepdims=True)
    c = xa @ xa.T
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    out = {}
    for lo, hi in ((0.05, 0.25), (0.25, 0.75), (0.75, 2.0), (2.0, 5.0), (5.0, np.inf)):
        m = (d > lo) & (d <= hi)
        if m.any():
            out[f"{lo:g}-{hi:g} m"] = round(float(c[m].mean()), 3)
    return out


def run(quick: bool = False) -> dict:
    n = 60 if quick else 300
    repeat = 2 if quick else 3
    out: dict = {"size": [48, 192], "frames_per_measure": n, "worlds": {}}
    for name in WORLDS:
        w = get_world(name)
        poses, _ = route_poses(w, w.spacing, heading_amp=0.5, rng=0)
        poses = poses[np.linspace(0, len(poses) - 1, n).astype(int)]
        wall, cpu = _rate(lambda w=w, p=poses: render_batch(w, p, (48, 192)), n, repeat)
        out["worlds"][name] = {"panoramas_per_s_wall": round(wall, 1),
                               "panoramas_per_s_cpu": round(cpu, 1),
                               "segments": w.n_segments, "cylinders": w.n_cylinders}
    w = get_world("office")
    poses, _ = route_poses(w, w.spacing)
    m = 10 if quick else 40
    wall, cpu = _rate(lambda: render_catadioptric_batch(w, poses[:m], Catadioptric()), m, 1)
    out["catadioptric_212px_per_s_cpu"] = round(cpu, 1)
    imgs = np.random.default_rng(0).random((m, 48, 192)).astype(np.float32)
    wall, cpu = _rate(lambda: occlude(imgs, 0.5, 0, fill="noise"), m, 1)
    out["occlude_50pct_per_s_cpu"] = round(cpu, 1)
    out["appearance_corr_vs_distance"] = {
        name: _appearance(name) for name in (("office",) if quick else WORLDS)}
    t0, c0 = time.perf_counter(), time.process_time()
    r = simulate("office", seed=0)
    out["simulate_office"] = {"frames": len(r), "n_train": int(r.train.sum()),
                              "wall_s": round(time.perf_counter() - t0, 2),
                              "cpu_s": round(time.process_time() - c0, 2)}
    return out


if __name__ == "__main__":
    print(json.dumps(run("--quick" in sys.argv[1:]), indent=2))
