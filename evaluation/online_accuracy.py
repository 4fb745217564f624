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

writes ``report.json`` in ``--out`` and prints a table.  Worlds are named worlds or family
worlds (``indoor-N``, ``outdoor-N``, ``mixed-N``; tune on N in 0-9, report on 100-109).
``--revisits-only`` maps the training run online and reports only the revisits (recall split
into revisits in the same and in the opposite direction: *opposite* when every earlier frame
within 0.3 m faced more than 90 degrees away), why revisits were missed (the test's ratios
of the missed ones and whether the rotation aligning them with their true old frame was
searched), the model bytes and the per-frame cost:

    .venv/bin/python evaluation/online_accuracy.py --revisits-only --worlds indoor-0 \
        outdoor-0 mixed-0 --data /tmp/h8/data --out /tmp/h8/tune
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
    """Recall and precision of the trace's revisit claims (module docstring).

    With headings in ``poses`` (columns x, y, theta) the revisits are split by direction: a
    revisit is *opposite* when every earlier frame within ``near`` faced more than 90 degrees
    away (the place passed the other way round), else *same*; ``recall_same`` /
    ``recall_opposite`` are the recalls of the two kinds.
    """
    rows = np.array([r[0] for r in trace])
    claim = np.array([r[2] for r in trace])
    pos_of = {int(r): k for k, r in enumerate(rows)}
    P = np.asarray(poses, dtype=np.float64)
    xy = P[:, :2]
    n = len(rows)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    older = np.arange(n)[None, :] < np.arange(n)[:, None] - gap
    cand = (d <= near) & older
    is_rev = cand.any(axis=1)
    claimed = claim >= 0
    ok = np.zeros(n, bool)
    for k in np.flatnonzero(claimed):
        ok[k] = d[k, pos_of[int(claim[k])]] <= right
    n_claims = int(claimed.sum())
    out = {"revisits": int(is_rev.sum()), "claims": n_claims,
           "right_claims": int(ok.sum()),
           "precision": float(ok.sum() / n_claims) if n_claims else None,
           "recall": float((ok & is_rev).sum() / is_rev.sum()) if is_rev.any() else None}
    if P.shape[1] >= 3:
        dth = np.abs(np.angle(np.exp(1j * (P[:, None, 2] - P[None, :, 2]))))
        same = (cand & (dth <= np.pi / 2)).any(axis=1)
        opp = is_rev & ~same
        for name, m in (("same", same), ("opposite", opp)):
            out[f"revisits_{name}"] = int(m.sum())
            out[f"recall_{name}"] = float((ok & m).sum() / m.sum()) if m.any() else None
    return out


def missed_revisits(mapper, poses, trace, window: int, gap: int = 60,
                    near: float = 0.3) -> dict:
    """Why revisits were missed: for every true revisit without a right claim, the mapper's
    test ratios (the nearest old frame's global distance over the consecutive distance and
    over the reference distance of the test, as recorded in ``mapper.revisit_score``; the
    test accepts at a reference ratio <= 1) and whether the rotation that aligns it with its
    nearest true old frame lay within ``window`` columns of the compass shift the search was
    centred on (the heading errors ``h - theta`` of the two frames differ by at most that)."""
    P = np.asarray(poses, dtype=np.float64)
    n = P.shape[0]
    w = mapper.shape[1]
    claim = np.array([r[2] for r in trace])
    d = np.linalg.norm(P[:, None, :2] - P[None, :, :2], axis=-1)
    older = np.arange(n)[None, :] < np.arange(n)[:, None] - gap
    dd = np.where(older, d, np.inf)
    nn = np.argmin(dd, axis=1)
    is_rev = dd[np.arange(n), nn] <= near
    ok = np.array([c >= 0 and d[k, c] <= 0.5 for k, c in enumerate(claim)])
    h = np.asarray(mapper.headings[-n:], dtype=np.float64)
    err = np.angle(np.exp(1j * (h - P[:, 2])))
    off = np.abs(np.angle(np.exp(1j * (err - err[nn])))) * w / (2 * np.pi)
    base = mapper.n_frames - n
    sc = [mapper.revisit_score.get(base + k, (-1, np.nan, np.nan)) for k in range(n)]
    ratio = np.array([v[1] for v in sc], dtype=np.float64)
    ref = np.array([v[2] if len(v) > 2 else np.nan for v in sc], dtype=np.float64)
    miss = is_rev & ~ok
    hit = is_rev & ok

    def q(v):
        return ([float(x) for x in np.nanquantile(v, (0.1, 0.5, 0.9))]
                if np.isfinite(v).any() else None)

    return {"missed": int(miss.sum()),
            "missed_ratio_q10_50_90": q(ratio[miss]),
            "hit_ratio_q10_50_90": q(ratio[hit]),
            "missed_ref_ratio_q10_50_90": q(ref[miss]),
            "missed_rotation_searched": float(np.mean(off[miss] <= window)) if miss.any()
            else None,
            "hit_rotation_searched": float(np.mean(off[hit] <= window)) if hit.any() else None,
            "missed_rotation_offset_q50_cols": float(np.median(off[miss])) if miss.any()
            else None}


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


def _dataset_dir(world: str, root: Path, seed: int) -> Path:
    ds_dir = root / world
    if not (ds_dir / "frames.csv").exists():
        from hierloc.sim import simulate

        simulate(world, seed=seed).write(ds_dir)
    return ds_dir


def revisit_report(world: str, root: Path, out: Path, seed: int, params: OnlineParams) -> dict:
    """The online map of the training run only: revisits (split by direction, with the
    diagnostics of the missed ones), model bytes and per-frame cost (``--revisits-only``)."""
    from hierloc.online.build import run_dataset, source_of_dataset, to_map
    from hierloc.online.mapper import OnlineMapper

    train = read_dataset(_dataset_dir(world, root, seed), split="train")
    n = len(train)
    mapper = OnlineMapper(train.images.shape[1:], params, seed,
                          source=source_of_dataset(train, "train"))
    t0 = time.perf_counter()
    res = run_dataset(mapper, train)
    hmap, final = to_map(mapper, str(train.name), seed=seed)
    trace = [(int(mapper.rows[k]), int(final[k]), int(r.revisit_of), float(r.seconds))
             for k, r in enumerate(res)]
    rep: dict = {"world": world, "n_train": n, "online_build_s": time.perf_counter() - t0,
                 "online_aspects": hmap.n_aspects,
                 "revisits": revisit_scores(trace, train.poses),
                 "missed": missed_revisits(mapper, train.poses, trace,
                                           params.revisit.shift_window),
                 "per_frame": per_frame(trace),
                 "model": {"online": model_bytes(hmap, out / f"{world}_online.hmap", n)}}
    _log(json.dumps(rep))
    return rep


def world_report(world: str, root: Path, out: Path, seed: int, params: OnlineParams) -> dict:
    ds_dir = _dataset_dir(world, root, seed)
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
    ap.add_argument("--worlds", nargs="+", default=["outdoor", "campus"],
                    help="named worlds or family worlds FAMILY-N (default: outdoor campus)")
    ap.add_argument("--data", type=Path, default=Path("/tmp/hierloc-online-data"),
                    help="folder with (or for) the simulated datasets")
    ap.add_argument("--out", type=Path, default=Path("/tmp/hierloc-online"),
                    help="folder for report.json and the models")
    ap.add_argument("--seed", type=int, default=0,
                    help="simulation, mapping and localization seed (default 0)")
    ap.add_argument("--revisits-only", action="store_true",
                    help="only the online map of the training run: revisit recall split by "
                         "direction, why revisits were missed, model bytes, per-frame cost")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    args.data.mkdir(parents=True, exist_ok=True)
    reps = []
    for w in args.worlds:
        report = revisit_report if args.revisits_only else world_report
        r = report(w, args.data, args.out, args.seed, OnlineParams())
        reps.append(r)
        print(json.dumps(r, indent=1), flush=True)
    (args.out / "report.json").write_text(json.dumps(reps, indent=1) + "\n")
    if args.revisits_only:
        print(f"{'world':11s} {'recall':>6s} {'prec':>6s} {'same':>6s} {'opp':>6s} "
              f"{'n rev':>5s} {'claims':>6s} {'bytes%':>7s} {'med ms':>7s}")
        for r in reps:
            v = r["revisits"]
            print(f"{r['world']:11s} {v['recall'] or 0:6.3f} {v['precision'] or 0:6.3f} "
                  f"{v.get('recall_same') or 0:6.3f} {v.get('recall_opposite') or 0:6.3f} "
                  f"{v['revisits']:5d} {v['claims']:6d} "
                  f"{100 * r['model']['online']['ratio']:6.1f}% "
                  f"{r['per_frame']['median_ms']:7.2f}")
        return 0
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
