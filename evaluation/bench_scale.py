"""Build cost at scale: time and peak memory of ``build`` at 1,200 / 6,000 / 12,000 frames.

Two kinds of long run, both on the outdoor tune worlds (numbers 0-9, never the report
worlds 100-109):

* ``laps``: ``outdoor-0`` driven ``L`` times round its route (``hierloc.sim.simulate(...,
  laps=L)``), ``1,200 L`` training frames at 48 x 192: the same places seen again and
  again, the regime where a method whose hypotheses grow over every pass of a place costs
  the square of the number of passes;
* ``long``: the dense training runs of ``outdoor-0`` .. ``outdoor-(L-1)`` (1,200 frames
  each) one after another, the odometry of each run continuing from the end of the last:
  a single long run through ``L`` times as many different places.

Every build runs in a child process (``python bench_scale.py --child ...``), so that its peak
resident memory (``VmHWM`` of ``/proc/self/status``, the images it loads included) is its
own (``peak_child_mb``: the largest of its worker processes, e.g. the reversed compass pass
run beside the stages with ``--workers 2``; the two together bound the build's memory); wall
seconds per stage come from the map's ``timings``, CPU seconds are the build process's and
its ended workers'.  The cost exponent is
the least-squares slope of log(seconds) over log(frames), and the one from the smallest to
the largest run, ``log(t_L / t_S) / log(n_L / n_S)`` (1 = linear).  The simulated runs are
cached as ``.npz`` in ``--cache``.

With ``--localize`` the largest ``laps`` map also gets the localization rate against it,
one core, on clean views: ``hierarchy`` and ``filter`` frame by frame (``Localizer.run``)
and ``hierarchy`` as a batch (``Localizer.run_batch``), over the first ``--test-frames``
test frames of ``outdoor-0`` (``--localize-only`` measures just that, on the cached map).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/bench_scale.py [--sizes 1200,6000,12000]
        [--series laps,long] [--workers 2] [--dask local] [--localize] [--out scale.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

PER_RUN = 1200          # frames of one lap / one world
WORLD = "outdoor"       # the family of the runs (tune worlds only)


def _rigid(odo: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Odometry ``odo`` (m, 3) moved rigidly so that its first pose is ``start``."""
    th = start[2] - odo[0, 2]
    c, s = np.cos(th), np.sin(th)
    xy = (odo[:, :2] - odo[0, :2]) @ np.array([[c, s], [-s, c]]) + start[:2]
    return np.c_[xy, odo[:, 2] + th]


def simulate_series(series: str, frames: int, cache: Path, seed: int = 0) -> Path:
    """The cached run of ``series`` with ``frames`` training frames (module docstring)."""
    from hierloc.sim import simulate

    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"{series}-{frames}-s{seed}.npz"
    if path.exists():
        return path
    runs = max(1, int(round(frames / PER_RUN)))
    if series == "laps":
        run = simulate(f"{WORLD}-0", seed=seed, laps=runs, n_train=frames, n_test=2)
        tr = run.split == "train"
        images, odo, poses = run.images[tr], run.odometry[tr], run.poses[tr]
    elif series == "long":
        if runs > 10:
            raise SystemExit("the long series uses the tune worlds 0-9: at most 10 runs")
        im, od, po = [], [], []
        for k in range(runs):
            run = simulate(f"{WORLD}-{k}", seed=seed, n_train=PER_RUN, n_test=2)
            tr = run.split == "train"
            o = run.odometry[tr]
            if od:                  # continue 0.2 m ahead of where the last run ended
                last = od[-1][-1]
                ahead = last + np.r_[0.2 * np.cos(last[2]), 0.2 * np.sin(last[2]), 0.0]
                o = _rigid(o, ahead)
            im.append(run.images[tr])
            od.append(o)
            po.append(run.poses[tr])
        images, odo, poses = np.concatenate(im), np.concatenate(od), np.concatenate(po)
    else:
        raise SystemExit(f"unknown series {series!r} (laps, long)")
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, images=images.astype(np.float32), odometry=odo, poses=poses)
    tmp.replace(path)
    return path


def _dataset(path: Path):
    from hierloc.data.dataset import Dataset

    z = np.load(path)
    n = int(z["images"].shape[0])
    return Dataset(root=path, header=["image"], columns={"image": [""] * n},
                   meta={"name": path.stem}, index=np.arange(n), images=z["images"],
                   poses=z["poses"], odometry=z["odometry"], split=np.array(["train"] * n))


def _vmhwm_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _children() -> tuple[float, float]:
    """User + system CPU seconds of this process's ended child processes (the build's
    worker pool), which ``time.process_time`` does not count, and the largest one's peak
    resident memory in MB."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime, r.ru_maxrss / 1024.0


def child(path: Path, workers: int, dask: str | None, model: Path | None) -> dict:
    """One build in this (child) process: seconds, CPU seconds, peak memory, stages."""
    from hierloc.build import build_map

    ds = _dataset(path)
    ex = None
    if dask:
        from hierloc.evaluate.executor import DaskExecutor

        ex = DaskExecutor(dask, workers=workers)
    t, c, k = time.perf_counter(), time.process_time(), _children()[0]
    try:
        m = build_map(ds, seed=0, workers=workers, progress=False, executor=ex)
    finally:
        if ex is not None:
            ex.close()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    kid_cpu, kid_mb = _children()
    cpu += kid_cpu - k                      # the worker processes' share, once they ended
    if model is not None:
        m.save(model)
    aof = np.asarray(m.aspect_of_frame)
    return {"frames": len(ds), "seconds": wall, "cpu_seconds": cpu, "peak_mb": _vmhwm_mb(),
            "peak_child_mb": kid_mb,
            "images_mb": ds.images.nbytes / 2**20, "aspects": int(m.n_aspects),
            "transitional_share": float(np.mean(aof < 0)),
            "stages": {k: round(float(v), 2) for k, v in m.timings.items()},
            "aspect_stats": {k: v for k, v in m.info.items() if k in ("n_top_edges",)}}


def _run_child(path: Path, workers: int, dask: str | None, model: Path | None) -> dict:
    cmd = [sys.executable, __file__, "--child", str(path), "--workers", str(workers)]
    if dask:
        cmd += ["--dask", dask]
    if model is not None:
        cmd += ["--model", str(model)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"build of {path.name} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def exponents(frames, seconds) -> dict:
    """Least-squares slope of log t over log n, and the slope from the first to the last."""
    x, y = np.log(np.asarray(frames, float)), np.log(np.asarray(seconds, float))
    fit = float(np.polyfit(x, y, 1)[0]) if len(x) > 1 else float("nan")
    ends = float((y[-1] - y[0]) / (x[-1] - x[0])) if len(x) > 1 else float("nan")
    return {"fitted": fit, "first_to_last": ends}


def localize_rate(model: Path, test_frames: int, cache: Path, seed: int = 0) -> dict:
    """Frames per second of ``hierarchy`` and ``filter`` (frame by frame) and of the batch
    ``hierarchy`` on clean test views of ``outdoor-0`` against the map ``model``: by the wall
    clock (``*_fps``) and by this process's CPU time (``*_cpu_fps``, what one core gives
    when other processes share the machine).  Each rate is the run over all the views after
    a warm-up run of 5 (caches, FFT plans, the filter's tables of the map)."""
    from hierloc.data.dataset import Dataset
    from hierloc.hmap import HierarchicalMap
    from hierloc.localize import Localizer
    from hierloc.sim import simulate

    m = HierarchicalMap.load(model)
    path = cache / f"test-{test_frames}-s{seed}.npz"
    if not path.exists():
        run = simulate(f"{WORLD}-0", seed=seed, n_train=2).select("test")
        np.savez(path, images=run.images[:test_frames].astype(np.float32),
                 odometry=run.odometry[:test_frames], poses=run.poses[:test_frames])
    z = np.load(path)
    n = int(z["images"].shape[0])
    ds = Dataset(root=path, header=["image"], columns={"image": [""] * n}, meta={},
                 index=np.arange(n), images=z["images"], poses=z["poses"],
                 odometry=z["odometry"], split=np.array(["test"] * n))
    out = {"map_frames": int(m.frames.size), "map_aspects": int(m.n_aspects), "frames": n}
    for name, method, batch in (("hierarchy", "hierarchy", False), ("filter", "filter", False),
                                ("hierarchy_batch", "hierarchy", True)):
        loc = Localizer(m, method, rng=1)
        loc.run(ds, limit=min(5, n), batch=batch)     # warm up
        t, c = time.perf_counter(), time.process_time()
        loc.run(ds, batch=batch)
        out[f"{name}_fps"] = n / (time.perf_counter() - t)
        out[f"{name}_cpu_fps"] = n / max(time.process_time() - c, 1e-9)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1200,6000,12000", help="training frames per run")
    ap.add_argument("--series", default="laps,long", help="laps, long or both")
    ap.add_argument("--workers", type=int, default=1, help="build_map workers")
    ap.add_argument("--dask", default=None, help="Dask scheduler address or 'local'")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/hierloc-bench-scale"),
                    help="folder of the cached simulated runs and maps")
    ap.add_argument("--localize", action="store_true",
                    help="also the localization rate against the largest laps map")
    ap.add_argument("--localize-only", action="store_true",
                    help="only the localization rate (the largest laps map must be cached)")
    ap.add_argument("--test-frames", type=int, default=300, help="test frames localized")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--model", type=Path, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child is not None:
        print(json.dumps(child(a.child, a.workers, a.dask, a.model)))
        return 0
    sizes = [int(v) for v in a.sizes.split(",")]
    series = [s for s in a.series.split(",") if s]
    big = a.cache / f"laps-{max(sizes)}.hmap"
    res: dict = {"sizes": sizes, "workers": a.workers, "dask": a.dask, "series": {}}
    if not a.localize_only:
        for s in series:
            rows = []
            for n in sizes:
                path = simulate_series(s, n, a.cache)
                keep = big if (s == "laps" and n == max(sizes)) else None
                r = _run_child(path, a.workers, a.dask, keep)
                rows.append(r)
                print(f"{s:5s} {r['frames']:6d} frames  {r['seconds']:7.1f} s  "
                      f"cpu {r['cpu_seconds']:7.1f} s  peak {r['peak_mb']:6.0f} MB  "
                      f"aspects {r['aspects']}", file=sys.stderr, flush=True)
            res["series"][s] = {"runs": rows, "exponent": exponents(
                [r["frames"] for r in rows], [r["seconds"] for r in rows]),
                "cpu_exponent": exponents([r["frames"] for r in rows],
                                          [r["cpu_seconds"] for r in rows])}
    if a.localize or a.localize_only:
        res["localize"] = localize_rate(big, a.test_frames, a.cache)
    text = json.dumps(res, indent=1)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
    return 0 if all(math.isfinite(v["exponent"]["fitted"]) or len(sizes) < 2
                    for v in res["series"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
