"""Heading accuracy of the visual compass on the simulated worlds (Štivec et al., Appendix A).

Štivec et al. (Section 2.3, Appendix A) obtains the orientation of every image with the
improved visual compass; this script measures how well :func:`hierloc.compass.align_sequence`
recovers the true headings of the simulated training runs of the worlds ``office``,
``outdoor`` and ``campus`` (:func:`hierloc.sim.simulate`, unaligned as simulated: the
robot's heading follows its path plus a smooth wander).  The compass's reference is free,
so the error of frame ``i`` is ``wrap(h_i - theta_i - c)`` with ``c`` the circular mean of
``h - theta``; reported in degrees: median, 95th percentile and maximum, for

* ``paper_eq_A1``: the paper's plain A.1 (uniform residual, argmin over all rotations,
  no motion prior);
* ``default_no_odometry``: the defaults (travel-weighted residual, motion prior with the
  compass's own frame-to-frame increments, forward filter + backward smoothing);
* ``default_with_odometry``: the defaults given the run's dead-reckoned odometry
  (``odometry_motion``: heading increments as the prediction, directions of travel for
  the column weights);
* ``odometry_only``: the odometry's own heading, for comparison.

Goal: median <= 1.5 deg, p95 <= 5 deg.

Run: ``.venv/bin/python evaluation/compass_accuracy.py [--quick]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hierloc.compass import CompassParams, align_sequence, wrap_angle

WORLDS = ("office", "outdoor", "campus")


def heading_errors_deg(headings, true_theta) -> np.ndarray:
    """Absolute heading errors (degrees) after removing the free reference offset."""
    d = wrap_angle(np.asarray(headings) - np.asarray(true_theta))
    offset = np.angle(np.mean(np.exp(1j * d)))
    return np.degrees(np.abs(wrap_angle(d - offset)))


def _summary(err: np.ndarray) -> dict:
    return {
        "median_deg": float(np.median(err)),
        "p95_deg": float(np.percentile(err, 95)),
        "max_deg": float(np.max(err)),
    }


def run(quick: bool = False, seed: int = 0, worlds=WORLDS) -> dict:
    """Align each world's training run; returns a JSON-ready dict of heading errors."""
    from hierloc.compass import odometry_motion
    from hierloc.sim import simulate

    variants = {
        "paper_eq_A1": (CompassParams(weighting="uniform", motion_prior=False), False),
        "default_no_odometry": (CompassParams(), False),
        "default_with_odometry": (CompassParams(), True),
    }
    out: dict = {"goal": {"median_deg": 1.5, "p95_deg": 5.0}, "quick": bool(quick), "worlds": {}}
    for name in worlds:
        sim = simulate(name, seed=seed)
        train = np.asarray(sim.split) == "train"
        images, theta, odo = sim.images[train], sim.poses[train, 2], sim.odometry[train]
        if quick:
            images, theta, odo = images[:150], theta[:150], odo[:150]
        dtheta, travel = odometry_motion(odo)
        res_w: dict = {"n_frames": int(len(images))}
        for label, (params, use_odo) in variants.items():
            kw = {"odometry_dtheta": dtheta, "travel_azimuth": travel} if use_odo else {}
            t0 = time.perf_counter()
            res = align_sequence(images, params, **kw)
            seconds = time.perf_counter() - t0
            res_w[label] = {
                **_summary(heading_errors_deg(res.headings, theta)),
                "n_iter_initial": res.n_iter_initial,
                "converged": res.converged,
                "seconds": seconds,
            }
        res_w["odometry_only"] = _summary(heading_errors_deg(odo[:, 2], theta))
        for label in ("default_no_odometry", "default_with_odometry"):
            d = res_w[label]
            res_w[f"meets_goal_{label}"] = bool(d["median_deg"] <= 1.5 and d["p95_deg"] <= 5.0)
        out["worlds"][name] = res_w
    out["default_params"] = {
        k: v for k, v in CompassParams().__dict__.items() if k != "robust_params"
    }
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="first 150 frames of each world")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(json.dumps(run(quick=args.quick, seed=args.seed), indent=2))


if __name__ == "__main__":
    main()
