"""Per-frame cost of online mapping (Jogan et al. Sect. 3.3; hierloc issue 8), section ``online``.

The mapper (:class:`hierloc.online.OnlineMapper`, default parameters, 48x192 panoramas) takes
the frames of a simulated run one at a time; per frame it aligns (compass), screens and
robust-projects into the candidate aspects, detects the revisit and learns the frame.  Reported:
median / p90 per-frame milliseconds, the medians of consecutive blocks of frames, and the slope
of a least-squares line through (frame number, ms) in ms per 1000 frames (flat = cost does not
grow with the frames seen), over all frames and after the first ``warmup`` (200) frames, in
which the eigenspaces reach their largest dimensions.  The final layout and the map's assembly
are timed apart.

    .venv/bin/python evaluation/bench_online.py [--quick] [--world campus] [--json]

Default: every frame of ``campus`` (train then test split, 1621 frames, one sequence);
``--quick``: the 461 training frames of ``outdoor``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def bench_online(world: str = "campus", split: str | None = None, seed: int = 0,
                 data: Path | None = None, block: int = 200, warmup: int = 200) -> dict:
    """Per-frame cost of the online mapper on a simulated run (module docstring)."""
    from hierloc.data import read_dataset
    from hierloc.online import OnlineMapper, OnlineParams, run_dataset, to_map
    from hierloc.sim import simulate

    tmp = None
    if data is None:
        tmp = tempfile.TemporaryDirectory(prefix="hierloc-bench-online-")
        data = Path(tmp.name)
    ds_dir = Path(data) / world
    if not (ds_dir / "frames.csv").exists():
        simulate(world, seed=seed).write(ds_dir)
    ds = read_dataset(ds_dir, split=split)
    mapper = OnlineMapper(ds.images.shape[1:], OnlineParams(), seed)
    t0 = time.perf_counter()
    res = run_dataset(mapper, ds)
    t_frames = time.perf_counter() - t0
    t0 = time.perf_counter()
    hmap, _ = to_map(mapper, ds.name, seed=seed)
    t_map = time.perf_counter() - t0
    ms = np.array([r.seconds for r in res]) * 1000.0
    k = np.arange(ms.size)
    slope = float(np.polyfit(k, ms, 1)[0] * 1000.0)
    # the eigenspaces reach their largest dimensions in the first frames (the global one has
    # global_dim = 60); the cost after that warm-up is the one that has to stay flat
    warm = min(warmup, ms.size - 2)
    slope_warm = float(np.polyfit(k[warm:], ms[warm:], 1)[0] * 1000.0)
    blocks = [float(np.median(ms[i:i + block])) for i in range(0, ms.size, block)]
    if tmp is not None:
        tmp.cleanup()
    return {"world": world, "split": split, "frames": int(ms.size),
            "image_shape": list(ds.images.shape[1:]),
            "median_ms": float(np.median(ms)), "p90_ms": float(np.quantile(ms, 0.9)),
            "max_ms": float(ms.max()), "slope_ms_per_1000_frames": slope,
            "warmup_frames": int(warm), "slope_ms_per_1000_frames_after_warmup": slope_warm,
            "median_ms_after_warmup": float(np.median(ms[warm:])),
            f"block_medians_ms_per_{block}_frames": blocks,
            "frames_seconds": t_frames, "to_map_seconds": t_map,
            "aspects": hmap.n_aspects, "revisits": int(hmap.info["n_revisits"])}


def run(quick: bool = False) -> dict:
    """Section ``online`` of evaluation/bench.py."""
    if quick:
        return bench_online("outdoor", split="train")
    return bench_online("campus")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--world", default=None)
    ap.add_argument("--split", default=None)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.world is None:
        res = run(a.quick) if a.data is None else bench_online(
            "outdoor" if a.quick else "campus", "train" if a.quick else None, data=a.data)
    else:
        res = bench_online(a.world, a.split, data=a.data)
    if a.json:
        print(json.dumps(res))
    else:
        for key, v in res.items():
            print(f"{key:32s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
