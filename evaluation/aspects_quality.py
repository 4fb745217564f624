"""Quality and speed of the visual aspects (Štivec et al., Sections 2.1 and 2.2) on simulated
worlds.

For every world: simulate (``hierloc.sim.simulate``), keep the training split, align every
panorama to heading 0 by its TRUE heading (a stand-in for the visual compass; ground truth is
used for nothing else but evaluation), build the aspects with the default ``AspectParams`` and
report, as JSON on stdout:

* n_aspects, mean dimension, fraction of frames in transitional fields, eta;
* revisits: pairs of frames within 0.25 m of each other and more than 30 frames apart in
  sequence; ``share_all`` = fraction in the same aspect (a transitional frame shares nothing),
  ``share_nontransitional`` = the same over pairs of two non-transitional frames;
* rooms world: ``frame_purity`` (fraction of non-transitional frames whose aspect's majority
  room is their own), per-aspect purity (minimum, and fraction of aspects >= 90% one room);
* representation: mean per-pixel squared reconstruction error of the training images, each in
  its best multiple eigenspace, against one global eigenspace of the same total dimension
  (sum of the aspects' dimensions), of the same storage (as many stored vectors, means
  included), and of the same storage with every image's coefficients counted too (the
  aspects store ``dim`` per image, one eigenspace its whole dimension);
* within_aspect: why the comparison goes one way or the other.  Over the non-transitional
  frames, each minus its aspect's mean: the share of that within-aspect energy the aspects'
  own eigenspaces leave unexplained, against the share one subspace of the same total
  dimension, fitted to all the within-aspect deviations together, leaves.  The more the
  pooled subspace gains over the aspects' own, the more the places vary along shared
  directions, which one eigenspace holds once and the aspects hold once each;
* timing: build_aspects on 300 and 1,200 campus frames, and the cost exponent
  log(t1200 / t300) / log(4);
* Gram-space and coefficient-space growth vs pixel space on the start of the rooms run:
  identical aspects?

Usage::

    .venv/bin/python evaluation/aspects_quality.py [--worlds office,outdoor,campus,rooms]
        [--seed 0] [--no-timing] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hierloc.aspects import AspectParams, build_aspects
from hierloc.sim import simulate
from hierloc.subspace import fit_eigenspace


def aligned_training(world: str, seed: int, n_train: int | None = None):
    run = simulate(world, seed=seed, n_train=n_train, n_test=2)
    tr = run.split == "train"
    imgs, poses = run.images[tr], run.poses[tr]
    W = imgs.shape[2]
    shifts = np.round(poses[:, 2] * W / (2 * np.pi)).astype(int)
    aligned = np.stack([np.roll(im, s, axis=1) for im, s in zip(imgs, shifts, strict=True)])
    regions = run.regions[tr] if run.regions is not None else None
    return aligned, poses, regions


def revisit_share(aspect, poses, radius=0.25, gap=30):
    n = len(aspect)
    xy = poses[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    idx = np.arange(n)
    i, j = np.nonzero((d < radius) & (np.abs(idx[:, None] - idx[None]) > gap))
    keep = i < j
    i, j = i[keep], j[keep]
    if i.size == 0:
        return 0, None, None
    same = (aspect[i] == aspect[j]) & (aspect[i] >= 0)
    both = (aspect[i] >= 0) & (aspect[j] >= 0)
    return int(i.size), float(same.mean()), float(same[both].mean()) if both.any() else None


def room_purity(aspect, regions):
    pur, majority_frames, total = [], 0, 0
    for k in range(aspect.max() + 1):
        r = regions[aspect == k]
        if r.size == 0:
            continue
        _, c = np.unique(r, return_counts=True)
        pur.append(c.max() / c.sum())
        majority_frames += int(c.max())
        total += int(c.sum())
    pur = np.array(pur)
    return {"frame_purity": majority_frames / max(total, 1),
            "min_aspect_purity": float(pur.min()),
            "aspects_at_least_90pct": float(np.mean(pur >= 0.9))}


def equal_storage_dim(dims, best, n_pixels: int) -> int:
    """Largest dimension P of one eigenspace whose storage, its mean and P eigenimages of
    ``n_pixels`` values plus P coefficients for each of the ``len(best)`` images, is at most that
    of the multiple eigenspaces: every aspect's mean and ``dims[k]`` eigenimages, plus
    ``dims[best[i]]`` coefficients for image i (each image coded in its best aspect)."""
    dims = np.asarray(dims, dtype=np.int64)
    mes = int((dims + 1).sum()) * n_pixels + int(dims[np.asarray(best)].sum())
    return max(int((mes - n_pixels) // (n_pixels + len(best))), 0)


def representation(X, asp):
    # every image in its best final aspect eigenspace (the eigenspaces the map stores)
    errs = np.stack([es.errors(X) for es in asp.eigenspaces], axis=1)
    mes = float(np.mean(errs.min(axis=1)) / X.shape[1])
    total_dim = int(asp.dims.sum())
    storage_dim = int(asp.dims.sum() + len(asp.dims) - 1)
    full_dim = equal_storage_dim(asp.dims, errs.argmin(axis=1), X.shape[1])
    out = {"mes_mean_sq_error_per_pixel": mes, "total_dim": total_dim}
    for name, p in (("same_total_dim", total_dim), ("same_storage", storage_dim),
                    ("same_storage_with_coefficients", full_dim)):
        p = min(p, X.shape[0] - 1)
        es = fit_eigenspace(X, dim=p)
        out[f"global_{name}_dim"] = p
        out[f"global_{name}_error"] = float(np.mean(es.errors(X)) / X.shape[1])
    out["within_aspect"] = within_aspect(X, asp.aspect_of_frame, asp.dims, total_dim)
    return out


def within_aspect(X, aspect_of_frame, dims, total_dim):
    a = np.asarray(aspect_of_frame)
    dev, own_left = [], 0.0
    for k in range(len(dims)):
        Xk = X[a == k]
        Y = Xk - Xk.mean(axis=0)
        s2 = np.linalg.svd(Y, compute_uv=False) ** 2
        own_left += float(s2[int(dims[k]):].sum())
        dev.append(Y)
    Y = np.concatenate(dev)
    s2 = np.linalg.svd(Y, compute_uv=False) ** 2
    total = float(s2.sum())
    return {"own_dims_left": own_left / total,
            "pooled_same_dim_left": float(s2[total_dim:].sum()) / total}


def evaluate_world(world: str, seed: int, params: AspectParams) -> dict:
    imgs, poses, regions = aligned_training(world, seed)
    t0 = time.perf_counter()
    asp = build_aspects(imgs, params, rng=seed)
    dt = time.perf_counter() - t0
    a = asp.aspect_of_frame
    pairs, share_all, share_nt = revisit_share(a, poses)
    out = {
        "frames": int(len(a)),
        "n_aspects": asp.n_aspects,
        "mean_dim": float(asp.dims.mean()),
        "transitional_fraction": float(np.mean(a < 0)),
        "eta": float(asp.eta),
        "sigma": float(np.sqrt(asp.mes.sigma2)),
        "revisit_pairs": pairs,
        "share_all": share_all,
        "share_nontransitional": share_nt,
        "uncovered_frames": asp.mes.stats["n_uncovered"],
        "seconds": dt,
        "n_hypotheses": asp.mes.stats["n_hypotheses"],
    }
    if regions is not None and len(set(regions.tolist())) > 1:
        out["rooms"] = room_purity(a, regions)
    out["representation"] = representation(imgs.reshape(len(imgs), -1).astype(np.float64), asp)
    checks = [4 <= out["n_aspects"] <= 80, out["transitional_fraction"] <= 0.25,
              share_all is not None and share_all >= 0.8]
    if "rooms" in out:
        checks.append(out["rooms"]["frame_purity"] >= 0.9)
    out["targets_met"] = bool(all(checks))
    return out


def timing(seed: int, params: AspectParams) -> dict:
    res = {}
    for n in (300, 1200):
        imgs, _, _ = aligned_training("campus", seed, n_train=n)
        t0 = time.perf_counter()
        asp = build_aspects(imgs, params, rng=seed)
        res[str(n)] = {"seconds": time.perf_counter() - t0, "n_aspects": asp.n_aspects,
                       "grow_seconds": asp.timings["grow"],
                       "workspace_seconds": asp.timings["workspace"]}
    res["cost_exponent"] = float(np.log(res["1200"]["seconds"] / res["300"]["seconds"])
                                 / np.log(4.0))
    return res


def coefficient_vs_pixel(seed: int) -> dict:
    """Gram-space (first 150 frames) and coefficient-space (first 100) growth against
    pixel-space growth, on the start of the rooms run."""
    imgs, _, _ = aligned_training("rooms", seed)
    out = {}
    for space, n in (("gram", 150), ("coefficients", 100), ("coefficients", 150)):
        a = build_aspects(imgs[:n], AspectParams(space=space), rng=seed)
        b = build_aspects(imgs[:n], AspectParams(space="pixels"), rng=seed)
        out[f"{space}_{n}"] = {
            "n_aspects": a.n_aspects, "n_aspects_pixels": b.n_aspects,
            "identical_aspects": bool(np.array_equal(a.aspect_of_frame, b.aspect_of_frame)),
            "identical_members": [m.tolist() for m in a.mes.members]
            == [m.tolist() for m in b.mes.members]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", default="office,outdoor,campus,rooms")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    params = AspectParams()
    report = {"params": {k: getattr(params, k) for k in params.__dataclass_fields__},
              "seed": args.seed, "worlds": {}}
    for w in args.worlds.split(","):
        report["worlds"][w] = evaluate_world(w, args.seed, params)
        print(f"{w}: done", file=sys.stderr)
    report["coefficient_vs_pixel"] = coefficient_vs_pixel(args.seed)
    if not args.no_timing:
        report["timing_campus"] = timing(args.seed, params)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
