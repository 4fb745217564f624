"""Benchmark: all-rotation scoring by FFT vs rotate-and-project (Štivec et al., Appendix A.1).

Eq. A.1 of Štivec et al. scores every rotation of an image against an eigenspace.  The
compass (:mod:`hierloc.compass`) does it for all ``W`` column shifts at once by
FFT; the obvious alternative rolls the image ``W`` times (``np.roll``) and
projects each rotation.  This script runs both on identical inputs (planted
panoramas, rotated by random shifts, plus noise, against a 10-dimensional
eigenspace of 48x192 panoramas) and reports:

* the speed ratio per image for the single-image path, once with the
  eigenspace's FFT recomputed for every image (as in A.1, where the eigenspace
  changes after each image) and once with it precomputed (one reference
  eigenspace, queries one by one, as ``align_to``), and for the batch path;
* a second, vectorized baseline (all ``W`` rotations stacked, one matrix product)
  for a fair picture;
* that both choose the same rotation on every input, and the largest relative
  difference of the residual curves;
* the wall time of :func:`hierloc.compass.align_sequence` (defaults) on a 1,200-frame
  simulated campus run of 48x192 panoramas (``simulate("campus", n_train=1200)``), with
  and without odometry inputs (budget ~15 s; the whole map build has 60 s).

Goal: rotate-and-project >= 20x slower than the FFT with the eigenspace FFT prepared
once (``speed_ratio_loop_vs_fft_precomputed``, as a localization query scores many
images against one eigenspace).  In A.1 the eigenspace changes after every image, so
its FFT is redone per image: that case is ``speed_ratio_loop_vs_fft_single``.

Run: ``.venv/bin/python evaluation/bench_compass.py [--quick]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hierloc.compass import RotationScorer


def _smooth_panoramas(rng: np.random.Generator, n: int, h: int, w: int) -> np.ndarray:
    """Random smooth panoramas (low-pass noise, wrapping in azimuth), values ~[0, 1]."""
    from scipy.ndimage import gaussian_filter

    z = rng.standard_normal((n, h, w))
    z = gaussian_filter(z, (0, 2.0, 4.0), mode=("nearest", "nearest", "wrap"))
    z = (z - z.mean(axis=(1, 2), keepdims=True)) / z.std(axis=(1, 2), keepdims=True)
    return 0.5 + 0.15 * z


def _rotate_and_project(image: np.ndarray, mean: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Oracle: roll ``W`` times, project each rotation (the slow, obviously right loop)."""
    w = image.shape[1]
    out = np.empty(w)
    for s in range(w):
        d = np.roll(image, s, axis=1).ravel() - mean
        c = basis.T @ d
        out[s] = d @ d - c @ c
    return out


def _stacked_project(image: np.ndarray, mean: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Vectorized baseline: all ``W`` rotations stacked, then one matrix product."""
    h, w = image.shape
    idx = (np.arange(w)[None, :] - np.arange(w)[:, None]) % w  # row s: columns of roll by s
    rolled = image[:, idx].transpose(1, 0, 2).reshape(w, h * w) - mean
    c = rolled @ basis
    return np.einsum("sd,sd->s", rolled, rolled) - np.einsum("sp,sp->s", c, c)


def _timeit(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(quick: bool = False, seed: int = 0) -> dict:
    """Run the benchmark; returns a JSON-ready dict."""
    rng = np.random.default_rng(seed)
    h, w, p = 48, 192, 10
    n_inputs = 40 if quick else 300
    n_train = 40
    train = _smooth_panoramas(rng, n_train, h, w).reshape(n_train, -1)
    mean = train.mean(axis=0)
    u, _, _ = np.linalg.svd((train - mean).T, full_matrices=False)
    basis = u[:, :p]
    # queries: random points of the eigenspace (coefficients with its own spread),
    # rolled by random shifts, plus pixel noise
    coef = (train - mean) @ basis
    c = rng.standard_normal((n_inputs, p)) * coef.std(axis=0)
    clean = (mean + c @ basis.T).reshape(n_inputs, h, w)
    true_shift = rng.integers(0, w, n_inputs)
    queries = np.stack([np.roll(clean[k], -true_shift[k], axis=1) for k in range(n_inputs)])
    queries += 0.02 * rng.standard_normal(queries.shape)

    # correctness on every input
    scorer = RotationScorer(mean, basis, (h, w))
    fft_all = scorer.residuals_batch(queries)
    oracle_all = np.stack([_rotate_and_project(q, mean, basis) for q in queries])
    same = int(np.sum(np.argmin(fft_all, axis=1) == np.argmin(oracle_all, axis=1)))
    recovered = int(np.sum(np.argmin(fft_all, axis=1) == true_shift % w))
    rel = float(np.max(np.abs(fft_all - oracle_all)) / np.max(np.abs(oracle_all)))

    # timing, identical inputs
    n_time = min(n_inputs, 20 if quick else 100)
    qs = queries[:n_time]
    repeat = 2 if quick else 3
    t_fft_single = _timeit(
        lambda: [RotationScorer(mean, basis, (h, w), False).residuals(q) for q in qs], repeat
    )
    t_fft_pre = _timeit(lambda: [scorer.residuals(q) for q in qs], repeat)
    t_fft_batch = _timeit(lambda: RotationScorer(mean, basis, (h, w)).residuals_batch(qs), repeat)
    t_loop = _timeit(lambda: [_rotate_and_project(q, mean, basis) for q in qs], repeat)
    t_stack = _timeit(lambda: [_stacked_project(q, mean, basis) for q in qs], repeat)
    per = 1e3 / n_time
    seq = _sequence_timing(300 if quick else 1200)
    return {
        "benchmark": "compass_all_rotation_scoring",
        "image_shape": [h, w],
        "eigenspace_dim": p,
        "n_inputs_checked": n_inputs,
        "same_rotation_as_oracle": same,
        "planted_rotation_recovered": recovered,
        "max_relative_residual_difference": rel,
        "n_images_timed": n_time,
        "ms_per_image": {
            "fft_single_incl_eigenspace_fft": t_fft_single * per,
            "fft_single_eigenspace_fft_precomputed": t_fft_pre * per,
            "fft_batch": t_fft_batch * per,
            "rotate_and_project_loop": t_loop * per,
            "rotate_stacked_matmul": t_stack * per,
        },
        "speed_ratio_loop_vs_fft_single": t_loop / t_fft_single,
        "speed_ratio_loop_vs_fft_precomputed": t_loop / t_fft_pre,
        "speed_ratio_loop_vs_fft_batch": t_loop / t_fft_batch,
        "speed_ratio_stacked_vs_fft_single": t_stack / t_fft_single,
        "speed_ratio_stacked_vs_fft_batch": t_stack / t_fft_batch,
        "goal_speed_ratio": 20.0,
        "meets_goal_speed_ratio": bool(t_loop / t_fft_pre >= 20.0),
        "align_sequence": seq,
        "quick": bool(quick),
    }


def _sequence_timing(n: int) -> dict:
    """Wall time (and heading error) of ``align_sequence`` on ``n`` simulated campus frames."""
    from hierloc.compass import CompassParams, align_sequence, odometry_motion, wrap_angle
    from hierloc.sim import simulate

    sim = simulate("campus", seed=0, n_train=n, n_test=2)
    train = np.asarray(sim.split) == "train"
    images, theta, odo = sim.images[train], sim.poses[train, 2], sim.odometry[train]
    dtheta, travel = odometry_motion(odo)
    out: dict = {"world": "campus", "n_frames": int(len(images)),
                 "image_shape": list(images.shape[1:]), "budget_seconds": 15.0}
    for label, kw in (("no_odometry", {}),
                      ("with_odometry", {"odometry_dtheta": dtheta, "travel_azimuth": travel})):
        t0 = time.perf_counter()
        res = align_sequence(images, CompassParams(), **kw)
        out[f"seconds_{label}"] = time.perf_counter() - t0
        d = wrap_angle(res.headings - theta)
        d = wrap_angle(d - np.angle(np.mean(np.exp(1j * d))))
        out[f"median_heading_error_deg_{label}"] = float(np.degrees(np.median(np.abs(d))))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer inputs, for a smoke run")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(json.dumps(run(quick=args.quick, seed=args.seed), indent=2))


if __name__ == "__main__":
    main()
