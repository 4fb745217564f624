"""Speed of localization (frames per second, one core) for every method at 48x192.

Štivec et al. Sect. 3.2 localizes every momentary view; the budget here is >= 200 frames/s for
``hierarchy`` and >= 100 frames/s for ``filter``.  ``run(quick)`` returns a dict (printed as
JSON): frames/s per method on a simulated office map (the five methods, and ``hierarchy`` and
``filter`` with ``--illumination filtered``, the cost of Jogan et al.'s lighting correction),
plus the measured speed-ups of the
optimized parts (fast robust projection vs ``EigenspaceStack.robust``; the pixel-subsampled
trimmed re-scoring of compass candidates vs full resolution).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python evaluation/bench_localize.py [--quick] \
        [--map office.hmap --data office_dataset]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _timeit(fn, n):
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def _map_and_data(map_path, data_path, quick):
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.hmap import HierarchicalMap

    if map_path and data_path:
        hmap = HierarchicalMap.load(map_path)
        ds = read_dataset(data_path, size=tuple(hmap.image_shape), split="test")
        return hmap, ds
    import tempfile

    from hierloc.sim import simulate

    run = simulate("office", seed=0)
    tmp = tempfile.mkdtemp(prefix="bench_localize_")
    run.write(tmp)
    train = read_dataset(tmp, split="train")
    hmap = build_map(train, seed=0, progress=False)
    return hmap, read_dataset(tmp, split="test")


def run(quick: bool = False, map_path=None, data_path=None) -> dict:
    from hierloc.localize import Localizer
    from hierloc.localize.align import QueryAligner
    from hierloc.subspace.robust_fast import robust_project

    hmap, ds = _map_and_data(map_path, data_path, quick)
    n = 60 if quick else min(len(ds), 250)
    sub = ds.select(np.arange(n))
    # this machine is a shared virtual one: the same code reads up to ~30% apart from run to
    # run, so each method is timed `repeats` times; "fps" is the best run (as timeit
    # advises: slower runs are other processes' doing), "fps_median" the median
    repeats = 1 if quick else 3
    out = {"image_shape": list(hmap.image_shape), "n_aspects": hmap.n_aspects,
           "aspect_dims": [a.dim for a in hmap.aspects], "frames": n, "repeats": repeats,
           "fps": {}, "fps_median": {}}
    # the five methods, then hierarchy and filter with the filtered illumination correction
    # (hierloc build --illumination filtered; Jogan et al. Sect. 3.2) on the same views
    runs = [(m, m, None) for m in ("global", "global-robust", "hierarchy", "filter",
                                   "spinning")]
    runs += [(f"{m}+filtered", m, "filtered") for m in ("hierarchy", "filter")]
    for name, method, light in runs:
        if method == "spinning" and not hmap.spinning:
            continue                        # a map stored without the spinning eigenspace
        loc = Localizer(hmap, method, rng=0, illumination=light)
        loc.run(sub, limit=5)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            loc.run(sub)
            times.append(time.perf_counter() - t)
        out["fps"][name] = n / min(times)
        out["fps_median"][name] = n / float(np.median(times))
    # the optimized parts, against the reference implementations
    loc = Localizer(hmap, "hierarchy", rng=0)
    m = loc.model
    x, _, _ = m.aligner.align(sub.images[0])
    x = x.reshape(-1)
    rng = np.random.default_rng(0)
    reps = 5 if quick else 20
    t_fast = _timeit(lambda: robust_project(x, m.stack, rng), reps * 4)
    t_ref = _timeit(lambda: m.stack.robust(x, rng), reps)
    g_fast = _timeit(lambda: robust_project(x, m.g_stack, rng), reps * 2)
    g_ref = _timeit(lambda: m.g_stack.robust(x, rng), max(2, reps // 4))
    full = QueryAligner(hmap.global_mean, hmap.global_basis, hmap.image_shape, pixel_step=1)
    img = sub.images[0]
    a_full = _timeit(lambda: full.align(img), reps * 2)
    a_sub = _timeit(lambda: m.aligner.align(img), reps * 2)
    out["ms"] = {"robust_aspects_fast": 1e3 * t_fast, "robust_aspects_stack": 1e3 * t_ref,
                 "robust_global_fast": 1e3 * g_fast, "robust_global_stack": 1e3 * g_ref,
                 "align_step2": 1e3 * a_sub, "align_full": 1e3 * a_full}
    out["speedup"] = {"robust_aspects": t_ref / t_fast, "robust_global": g_ref / g_fast,
                      "align_subsampled": a_full / a_sub}
    out["targets_met"] = {"hierarchy>=200": out["fps"]["hierarchy"] >= 200,
                          "filter>=100": out["fps"]["filter"] >= 100}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default=None)
    ap.add_argument("--data", default=None)
    a = ap.parse_args(argv)
    print(json.dumps(run(a.quick, a.map, a.data), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
