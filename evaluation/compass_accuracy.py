"""Heading accuracy of the visual compass on the simulated worlds (Štivec et al., Appendix A).

Štivec et al. (Section 2.3, Appendix A) obtains the orientation of every image with the
improved visual compass; this script measures how well :func:`hierloc.compass.align_sequence`
recovers the true headings of the simulated training runs of the named worlds
(:func:`hierloc.sim.simulate`, unaligned as simulated: the robot's heading follows its path
plus a smooth wander).  The compass's reference is free, so the signed error of frame ``i``
is ``wrap(h_i - theta_i - c)`` with ``c`` the circular mean of ``h - theta``; reported in
degrees: median, 95th percentile and maximum of its absolute value, and the **direction
bias**, for

* ``paper_eq_A1``: the paper's plain A.1 (uniform residual, argmin over all rotations,
  no motion prior);
* ``default_no_odometry``: the defaults without odometry;
* ``default_with_odometry``: the defaults given the run's dead-reckoned odometry
  (``odometry_motion``: heading increments and directions of travel);
* ``odometry_only``: the odometry's own heading, for comparison.

Direction bias: a frame's *way* along the route is forward when it moves within 90 deg of
the direction of the earliest frame within ``r`` metres of it (``r = max(0.5 m, 3 steps)``),
backward otherwise; among the frames at places driven both ways (with frames of both ways
within ``r``), ``direction_bias_deg`` is the mean signed error of the forward frames minus
that of the backward frames.  Translational parallax biases an image compass by an amount
whose sign flips with the direction of travel, so this isolates it from place-dependent
errors; it is None for a route driven one way only (fewer than 10 % of the frames each way).

Worlds: any name :func:`hierloc.sim.simulate` knows (``office``, ``outdoor``, ``campus``,
and the procedural families ``indoor-N``, ``outdoor-N``, ``mixed-N`` where available).
``--there-and-back`` drives each world's route forward and then back (a route driven both
ways; the procedural worlds' routes already are); ``--spacing 1`` samples a training frame
every metre, ``--capture sparse`` takes simulate's sparse capture (about 1 m).

Goal: median <= 1.5 deg, p95 <= 5 deg with odometry; median <= 3 deg without.

Run: ``.venv/bin/python evaluation/compass_accuracy.py [--quick] [--worlds a,b]
[--there-and-back] [--spacing M] [--plot DIR] [--set name=value ...]`` (prints JSON;
``--plot`` writes one PNG per world of the signed error of every frame, per variant).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields

import numpy as np

from hierloc._util import params_dict
from hierloc.angles import wrap_angle
from hierloc.compass import CompassParams, CompassTrackingParams, align_sequence, odometry_motion

WORLDS = ("office", "outdoor", "campus")
VARIANTS = ("paper_eq_A1", "default_no_odometry", "default_with_odometry")
#: least fraction of the frames at two-way places going each way for a direction bias
_MIN_WAY_FRACTION = 0.1


def signed_errors_deg(headings, true_theta) -> np.ndarray:
    """Signed heading errors (degrees) after removing the free reference offset."""
    d = wrap_angle(np.asarray(headings) - np.asarray(true_theta))
    offset = np.angle(np.mean(np.exp(1j * d)))
    return np.degrees(wrap_angle(d - offset))


def heading_errors_deg(headings, true_theta) -> np.ndarray:
    """Absolute heading errors (degrees) after removing the free reference offset."""
    return np.abs(signed_errors_deg(headings, true_theta))


def travel_ways(xy, radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Way along the route of every frame of a path ``xy (n, 2)``: ``(forward, two_way)``.

    ``forward[i]``: frame ``i`` moves within 90 deg of the earliest frame within ``radius``
    of it (default ``max(0.5, 3 * median step)`` metres).  ``two_way[i]``: frames of both
    ways lie within ``radius`` of frame ``i``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    if n < 3:
        return np.ones(n, bool), np.zeros(n, bool)
    v = np.gradient(xy, axis=0)
    v /= np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)[:, None]
    step = float(np.median(np.hypot(*np.diff(xy, axis=0).T)))
    r = max(0.5, 3.0 * step) if radius is None else float(radius)
    d2 = np.sum((xy[:, None, :] - xy[None, :, :]) ** 2, axis=-1)
    near = d2 <= r * r  # (n, n), the diagonal included
    first = np.argmax(near, axis=1)  # the earliest frame near each frame
    forward = np.sum(v * v[first], axis=1) >= 0.0
    n_fwd = near @ forward.astype(float)
    n_bwd = near @ (~forward).astype(float)
    return forward, (n_fwd > 0) & (n_bwd > 0)


def direction_bias(signed_err, forward, two_way) -> float | None:
    """Mean signed error of the forward minus the backward frames at two-way places."""
    f = two_way & forward
    b = two_way & ~forward
    n = len(signed_err)
    if f.sum() < _MIN_WAY_FRACTION * n or b.sum() < _MIN_WAY_FRACTION * n:
        return None
    return float(np.mean(signed_err[f]) - np.mean(signed_err[b]))


def _summary(signed: np.ndarray, forward, two_way) -> dict:
    err = np.abs(signed)
    return {
        "median_deg": float(np.median(err)),
        "p95_deg": float(np.percentile(err, 95)),
        "max_deg": float(np.max(err)),
        "direction_bias_deg": direction_bias(signed, forward, two_way),
    }


def training_run(name: str, seed: int = 0, there_and_back: bool = False,
                 spacing: float | None = None, capture: str = "dense"):
    """Images, true headings, odometry and true positions of a world's training run."""
    from hierloc.sim import World, get_world, simulate

    world = get_world(name, seed=0) if (there_and_back or spacing) else name
    n_train = None
    if there_and_back:
        w = world
        route = np.vstack([w.route, w.route[::-1][1:]])
        kw = {k: getattr(w, k) for k in ("walls", "objects", "name", "indoor", "ceiling_height",
                                         "regions", "texel", "camera", "seed", "spacing",
                                         "test_spacing", "light_azimuth", "fog_distance",
                                         "floor_tile", "floor_contrast", "layers")}
        kw["heading_wander_deg"] = float(np.degrees(w.heading_wander))
        world = World(route=route, dense_route=True, **kw)
    if spacing:
        length = float(np.sum(np.hypot(*np.diff(world.route, axis=0).T)))
        n_train = max(2, int(round(length / float(spacing))) + 1)
    sim = simulate(world, seed=seed, n_train=n_train, capture=capture)
    train = np.asarray(sim.split) == "train"
    return sim.images[train], sim.poses[train, 2], sim.odometry[train], sim.poses[train, :2]


def _parse_sets(items) -> dict:
    """``name=value`` overrides of CompassParams (values parsed as JSON, else strings); the
    tracking fields as ``tracking.name``."""
    known = {f.name for f in fields(CompassParams) if f.name != "tracking"}
    known |= {f"tracking.{f.name}" for f in fields(CompassTrackingParams)}
    out = {}
    for item in items or ():
        key, _, val = item.partition("=")
        if key not in known:
            raise SystemExit(f"--set: unknown CompassParams field {key!r}")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def _plot(path, name, curves, forward) -> None:
    from hierloc.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(10, 3.5))
    for label, signed in curves.items():
        ax.plot(signed, lw=0.8, label=label)
    back = np.flatnonzero(~forward)
    if back.size:
        ax.scatter(back, np.full(back.size, ax.get_ylim()[0]), s=2, c="k", marker="|",
                   label="moving backward")
    ax.axhline(0.0, c="0.5", lw=0.5)
    ax.set_xlabel("frame")
    ax.set_ylabel("signed heading error (deg)")
    ax.set_title(f"visual compass on {name}")
    ax.legend(fontsize=7, loc="upper right")
    save_figure(fig, path)


def _params(overrides: dict) -> CompassParams:
    """CompassParams with the ``_parse_sets`` overrides (``tracking.name`` into ``tracking``)."""
    top = {k: v for k, v in overrides.items() if not k.startswith("tracking.")}
    tr = {k.partition(".")[2]: v for k, v in overrides.items() if k.startswith("tracking.")}
    return CompassParams(**top, tracking=CompassTrackingParams(**tr))


def run(quick: bool = False, seed: int = 0, worlds=WORLDS, there_and_back: bool = False,
        spacing: float | None = None, variants=VARIANTS, overrides: dict | None = None,
        plot_dir=None, limit: int | None = None, capture: str = "dense") -> dict:
    """Align each world's training run; returns a JSON-ready dict of heading errors."""
    params = _params(overrides or {})
    table = {
        "paper_eq_A1": (CompassParams(weighting="uniform",
                                      tracking=CompassTrackingParams(enabled=False)), False),
        "default_no_odometry": (params, False),
        "default_with_odometry": (params, True),
    }
    out: dict = {
        "goal": {"median_deg": 1.5, "p95_deg": 5.0, "median_deg_no_odometry": 3.0},
        "quick": bool(quick), "there_and_back": bool(there_and_back), "spacing": spacing,
        "capture": capture, "seed": seed, "worlds": {},
    }
    for name in worlds:
        images, theta, odo, xy = training_run(name, seed, there_and_back, spacing, capture)
        n = 150 if quick else limit
        if n:
            images, theta, odo, xy = images[:n], theta[:n], odo[:n], xy[:n]
        forward, two_way = travel_ways(xy)
        dtheta, travel = odometry_motion(odo)
        res_w: dict = {"n_frames": int(len(images)), "n_two_way": int(two_way.sum())}
        curves = {}
        for label in variants:
            p, use_odo = table[label]
            kw = {"odometry_dtheta": dtheta, "travel_azimuth": travel} if use_odo else {}
            t0 = time.perf_counter()
            res = align_sequence(images, p, **kw)
            seconds = time.perf_counter() - t0
            curves[label] = signed_errors_deg(res.headings, theta)
            res_w[label] = {
                **_summary(curves[label], forward, two_way),
                "n_iter_initial": res.n_iter_initial,
                "converged": res.converged,
                "seconds": seconds,
            }
        curves["odometry_only"] = signed_errors_deg(odo[:, 2], theta)
        res_w["odometry_only"] = _summary(curves["odometry_only"], forward, two_way)
        if "default_no_odometry" in res_w:
            d = res_w["default_no_odometry"]
            res_w["meets_goal_default_no_odometry"] = bool(d["median_deg"] <= 3.0)
        if "default_with_odometry" in res_w:
            d = res_w["default_with_odometry"]
            res_w["meets_goal_default_with_odometry"] = bool(
                d["median_deg"] <= 1.5 and d["p95_deg"] <= 5.0)
        if plot_dir is not None:
            from pathlib import Path

            tag = ("-back" if there_and_back else "") + (f"-sp{spacing:g}" if spacing else "")
            tag += "" if capture == "dense" else f"-{capture}"
            _plot(Path(plot_dir) / f"compass_{name}{tag}.png", name, curves, forward)
        out["worlds"][name] = res_w
    out["params"] = {k: v for k, v in params_dict(params).items() if k != "robust_params"}
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="first 150 frames of each world")
    ap.add_argument("--limit", type=int, default=None, help="first N frames of each world")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--worlds", default=",".join(WORLDS), help="comma-separated world names")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma-separated subset of {','.join(VARIANTS)}")
    ap.add_argument("--there-and-back", action="store_true",
                    help="drive each world's route forward and then back")
    ap.add_argument("--spacing", type=float, default=None,
                    help="metres between training frames (default: the world's own)")
    ap.add_argument("--capture", choices=("dense", "sparse"), default="dense",
                    help="simulate's capture (sparse: about 1 m between frames)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a CompassParams field of the default variants")
    ap.add_argument("--plot", default=None, metavar="DIR",
                    help="write a per-frame signed-error plot of each world into DIR")
    ap.add_argument("--brief", action="store_true", help="one line per world and variant")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"--variants: unknown variant {v!r}")
    res = run(quick=args.quick, seed=args.seed, worlds=[w for w in args.worlds.split(",") if w],
              there_and_back=args.there_and_back, spacing=args.spacing, variants=variants,
              overrides=_parse_sets(args.set), plot_dir=args.plot, limit=args.limit,
              capture=args.capture)
    if not args.brief:
        print(json.dumps(res, indent=2))
        return
    for name, rw in res["worlds"].items():
        for label in (*variants, "odometry_only"):
            d = rw[label]
            b = d["direction_bias_deg"]
            print(f"{name:10s} {label:22s} med {d['median_deg']:5.2f} p95 {d['p95_deg']:5.2f} "
                  f"max {d['max_deg']:6.2f} bias {'  -  ' if b is None else f'{b:+5.2f}'}"
                  + (f"  {d['seconds']:.1f}s" if "seconds" in d else ""))


if __name__ == "__main__":
    main()
