"""Online mapping against the batch map (hierloc issue 8; Jogan et al. Sect. 3.3, Štivec et al.
Sect. 4).

For each simulated world (``hierloc simulate WORLD DIR --seed S``), on its training run:

* revisits recognized as they happen: a frame is a *revisit* when it lies within 0.3 m of a
  frame more than 60 frames earlier (ground truth); a claimed revisit (``revisit_of`` of the
  trace) is right when the claimed earlier frame lies within 0.5 m.  Recall = revisits with a
  right claim / revisits; precision = right claims / claims;
* model bytes (the .hmap file) against the raw training pixels, counted as n * H * W bytes
  (8-bit pixels);
* aspect accuracy on the test split with :class:`hierloc.localize.Localizer` and
  :func:`hierloc.localize.score` (methods ``hierarchy`` and ``filter``, same seed) for the
  batch map and the online map of the same training run;
* per-frame cost: median and the slope of a least-squares line through (frame, seconds),
  in ms per 1000 frames, over all frames and after the first 200 (in which the eigenspaces
  grow to their full dimensions; the table's ``slope*``);
* extension: a map of the first half of the training frames (batch and online), extended
  online with the second half (``extend_map``; the halves are rows of the same dataset), against
  the maps built from the whole run at once.

    .venv/bin/python evaluation/online_accuracy.py --worlds outdoor campus --out /tmp/online

writes ``report.json`` in ``--out`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from hierloc.build import build_map
from hierloc.data import read_dataset
from hierloc.hmap import HierarchicalMap
from hierloc.localize import Localizer, score
from hierloc.online import OnlineParams, build_online, extend_map


def revisit_scores(trace, poses, gap: int = 60, near: float = 0.3, right: float = 0.5):
    """Recall and precision of the trace's revisit claims (module docstring)."""
    rows = np.array([r[0] for r in trace])
    claim = np.array([r[2] for r in trace])
    pos_of = {int(r): k for k, r in enumerate(rows)}
    xy = np.asarray(poses)[:, :2]
    n = len(rows)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    older = np.arange(n)[None, :] < np.arange(n)[:, None] - gap
    is_rev = ((d <= near) & older).any(axis=1)
    claimed = claim >= 0
    ok = np.zeros(n, bool)
    for k in np.flatnonzero(claimed):
        ok[k] = d[k, pos_of[int(claim[k])]] <= right
    n_claims = int(claimed.sum())
    return {"revisits": int(is_rev.sum()), "claims": n_claims,
            "right_claims": int(ok.sum()),
            "precision": float(ok.sum() / n_claims) if n_claims else None,
            "recall": float((ok & is_rev).sum() / is_rev.sum()) if is_rev.any() else None}


def per_frame(trace, warmup: int = 200) -> dict:
    s = np.array([r[3] for r in trace]) * 1000.0
    k = np.arange(s.size)
    slope = float(np.polyfit(k, s, 1)[0] * 1000.0) if s.size > 2 else 0.0
    # after the first frames, in which the eigenspaces grow to their full dimensions (the
    # figure evaluation/bench_online.py reports too)
    w = min(warmup, max(s.size - 3, 0))
    slope_w = float(np.polyfit(k[w:], s[w:], 1)[0] * 1000.0) if s.size - w > 2 else 0.0
    half = s.size // 2
    return {"median_ms": float(np.median(s)), "p90_ms": float(np.quantile(s, 0.9)),
            "max_ms": float(s.max()), "slope_ms_per_1000_frames": slope,
            "warmup_frames": int(w), "slope_ms_per_1000_frames_after_warmup": slope_w,
            "median_ms_first_half": float(np.median(s[:half])),
            "median_ms_second_half": float(np.median(s[half:]))}


def accuracy(hmap, test, seed: int) -> dict:
    out = {}
    for method in ("hierarchy", "filter"):
        est = Localizer(hmap, method, rng=seed).run(test)
        sc = score(hmap, est, test.poses)
        out[method] = {"correct_aspect_rate": sc["correct_aspect_rate"],
                       "median_position_error": sc["median_position_error"],
                       "correct_rate": sc["correct_rate"]}
    return out


def model_bytes(hmap, path: Path, n: int) -> dict:
    hmap.save(path)
    b = path.stat().st_size
    h, w = hmap.image_shape
    raw = int(n * h * w)
    return {"bytes": int(b), "raw_pixel_bytes": raw, "ratio": b / raw}


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def world_report(world: str, root: Path, out: Path, seed: int, params: OnlineParams) -> dict:
    ds_dir = root / world
    if not (ds_dir / "frames.csv").exists():
        from hierloc.sim import simulate

        simulate(world, seed=seed).write(ds_dir)
    train = read_dataset(ds_dir, split="train")
    test = read_dataset(ds_dir, split="test")
    n = len(train)
    rep: dict = {"world": world, "n_train": n, "n_test": len(test)}
    t0 = time.perf_counter()
    batch = build_map(train, seed=seed, progress=False)
    rep["batch_build_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    online, trace = build_online(train, params, seed=seed)
    rep["online_build_s"] = time.perf_counter() - t0
    rep["online_aspects"] = online.n_aspects
    rep["batch_aspects"] = batch.n_aspects
    rep["online_mean_dim"] = float(np.mean([a.dim for a in online.aspects]))
    rep["revisits"] = revisit_scores(trace, train.poses)
    rep["per_frame"] = per_frame(trace)
    rep["model"] = {"online": model_bytes(online, out / f"{world}_online.hmap", n),
                    "batch": model_bytes(batch, out / f"{world}_batch.hmap", n)}
    online = HierarchicalMap.load(out / f"{world}_online.hmap")
    batch = HierarchicalMap.load(out / f"{world}_batch.hmap")
    _log(json.dumps(rep))
    rep["accuracy"] = {"batch": accuracy(batch, test, seed),
                       "online": accuracy(online, test, seed)}
    _log(json.dumps(rep["accuracy"]))
    # extension: first half, then the second half
    half = n // 2
    first, second = train.select(np.arange(half)), train.select(np.arange(half, n))
    b1 = build_map(first, seed=seed, progress=False)
    o1, _ = build_online(first, params, seed=seed)
    eb, tb = extend_map(b1, second, params, seed=seed)
    eo, to = extend_map(o1, second, params, seed=seed)
    rep["extend"] = {
        "batch_first_half+extend": accuracy(eb, test, seed),
        "online_first_half+extend": accuracy(eo, test, seed),
        "aspects": {"batch_first_half": b1.n_aspects, "batch_extended": eb.n_aspects,
                    "online_first_half": o1.n_aspects, "online_extended": eo.n_aspects},
        "per_frame_extend_batch": per_frame(tb),
    }
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", nargs="+", default=["outdoor", "campus"])
    ap.add_argument("--data", type=Path, default=Path("/tmp/hierloc-online-data"),
                    help="folder with (or for) the simulated datasets")
    ap.add_argument("--out", type=Path, default=Path("/tmp/hierloc-online"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    args.data.mkdir(parents=True, exist_ok=True)
    reps = []
    for w in args.worlds:
        r = world_report(w, args.data, args.out, args.seed, OnlineParams())
        reps.append(r)
        print(json.dumps(r, indent=1), flush=True)
    (args.out / "report.json").write_text(json.dumps(reps, indent=1) + "\n")
    print(f"{'world':8s} {'recall':>6s} {'prec':>6s} {'bytes%':>7s} {'hier b/o':>11s} "
          f"{'filt b/o':>11s} {'ext hier':>8s} {'ext filt':>8s} {'med ms':>7s} {'slope*':>7s}")
    for r in reps:
        acc = r["accuracy"]
        ext = r["extend"]["batch_first_half+extend"]
        print(f"{r['world']:8s} {r['revisits']['recall'] or 0:6.3f} "
              f"{r['revisits']['precision'] or 0:6.3f} "
              f"{100 * r['model']['online']['ratio']:6.1f}% "
              f"{acc['batch']['hierarchy']['correct_aspect_rate']:5.3f}/"
              f"{acc['online']['hierarchy']['correct_aspect_rate']:5.3f} "
              f"{acc['batch']['filter']['correct_aspect_rate']:5.3f}/"
              f"{acc['online']['filter']['correct_aspect_rate']:5.3f} "
              f"{ext['hierarchy']['correct_aspect_rate']:8.3f} "
              f"{ext['filter']['correct_aspect_rate']:8.3f} "
              f"{r['per_frame']['median_ms']:7.2f} "
              f"{r['per_frame']['slope_ms_per_1000_frames_after_warmup']:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
