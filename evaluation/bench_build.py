"""Map build cost: seconds per frame at about 300 and 1,200 frames and the cost exponent.

Štivec et al. Sec. 2.3 argues the hierarchy makes map building tractable for long paths; this
measures the whole build (compass, multiple eigenspaces, layouts, global eigenspace,
calibration) of ``hierloc.build.build_map`` on simulated campus runs of two lengths.
The exponent is log(t_1200 / t_300) / log(1200 / 300) (1 = linear).  The larger run is also
built with ``learning=robust`` (Jogan et al. Sect. 3.1, :mod:`hierloc.subspace.learning`):
``robust_learning`` gives its seconds beside the plain build's, the robust-learning stage's
seconds and the share of pixels replaced.

    .venv/bin/python evaluation/bench_build.py [--quick] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from hierloc.build import BuildParams, build_map
from hierloc.data.dataset import Dataset
from hierloc.sim import simulate


def _dataset(n: int, seed: int) -> Dataset:
    run = simulate("campus", seed=seed, n_train=n, n_test=2)
    tr = run.split == "train"
    return Dataset(root=__import__("pathlib").Path(f"campus-{n}"), header=["image"],
                   columns={"image": [""] * int(tr.sum())}, meta={"name": f"campus-{n}"},
                   index=np.arange(int(tr.sum())), images=run.images[tr],
                   poses=run.poses[tr], odometry=run.odometry[tr],
                   split=np.array(["train"] * int(tr.sum())))


def run(quick: bool = False, workers: int = 1, seed: int = 0) -> dict:
    sizes = (150, 300) if quick else (300, 1200)
    out = {"sizes": list(sizes), "workers": workers}
    times = []
    for n in sizes:
        ds = _dataset(n, seed)
        t0 = time.perf_counter()
        m = build_map(ds, seed=seed, workers=workers, progress=False)
        dt = time.perf_counter() - t0
        times.append(dt)
        out[f"frames_{n}"] = {"frames": len(ds), "seconds": dt, "ms_per_frame": 1e3 * dt / len(ds),
                              "aspects": m.n_aspects,
                              "stages": {k: round(v, 3) for k, v in m.timings.items()
                                         if k in ("compass", "aspects", "layout",
                                                  "global eigenspace", "calibration")}}
    out["cost_exponent"] = math.log(times[1] / times[0]) / math.log(sizes[1] / sizes[0])
    from hierloc.subspace.learning import LearningParams

    t0 = time.perf_counter()
    m = build_map(ds, BuildParams(learning=LearningParams(mode="robust")), seed=seed,
                  workers=workers, progress=False)
    dt = time.perf_counter() - t0
    out["robust_learning"] = {"frames": len(ds), "seconds": dt, "plain_seconds": times[-1],
                              "stage_seconds": round(m.timings.get("robust learning", 0.0), 3),
                              "replaced": m.info.get("learning_replaced")}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="150 and 300 frames")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(run(a.quick, a.workers, a.seed), indent=1))
