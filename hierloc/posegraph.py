"""Pose-graph check of loop closures (optional; needs gtsam).

The force model of Stivec, Jogan & Leonardis (Štivec et al., Section 2.3, "Loop
closing", eqs. 6-7) merges bottom-level nodes whose images are much more similar
than any two consecutive images; Section 3.1 shows such merges closing the loops
of the office and outdoor paths.  Appearance alone can merge two places that
only look alike (perceptual aliasing).  This module checks every candidate
closure against the *metric* evidence the robot also has: dead-reckoning
odometry and the compass headings of Appendix A, put together in a Pose2 pose
graph (gtsam) that is solved robustly; a closure that the odometry cannot
explain is rejected.

The graph (factor order is part of the API)
-------------------------------------------
* factor 0: a prior on pose 0 at ``(odometry[0, 0], odometry[0, 1], headings[0])``;
* factors 1..n-1: a between-factor for frames ``(i, i+1)``; its translation is
  the odometry increment expressed in the frame of odometry pose ``i``
  (``R(theta_i)^T (p_{i+1} - p_i)``, so only consecutive differences of the
  dead-reckoning poses matter), its rotation the compass heading increment
  ``wrap(h_{i+1} - h_i)``.  Noise: translation sigma
  ``odom_sigma_per_m * |step| + odom_sigma_floor``, rotation sigma
  ``sqrt(2) * heading_sigma`` (the difference of two compass readings);
* factors n..n+k-1: one robust between-factor per closure ``(a, b)``, measuring
  the pose of ``b`` in the frame of ``a``; by default zero translation (the two
  frames are claimed to be the same place) and the rotation
  ``wrap(h_b - h_a)`` from the compass;
* with ``heading_prior`` (default), factors n+k..n+k+n-2: a prior on the heading of
  poses 1..n-1 (the compass heading, sigma ``heading_sigma``; translation free).

Initial values are dead reckoning with compass headings: the odometry
increments chained with the compass headings instead of the odometry headings.

The check (``check_closures``)
------------------------------
1. Levenberg-Marquardt on the graph with the robust kernel (Huber, Cauchy or
   DCS) on the closures.
2. From that solution, graduated non-convexity (``GncLMOptimizer``, truncated
   least squares loss) on the same graph with the closures' base Gaussian noise
   models; the prior, odometry and heading-prior factors are known inliers.  The inlier
   cost threshold of a closure is ``0.5 * chi2inv(gnc_inlier_probability, 3)``.
3. Per closure: ``chi2``, the squared Mahalanobis distance of the closure's
   unwhitened error (gtsam's ``Logmap(measured^-1 * (x_a^-1 x_b))``) under its
   base noise model at the GNC solution, and its GNC weight.  A closure is
   **accepted iff weight > weight_threshold (0.5) and chi2 < chi2_threshold**
   (7.81 = chi-square 95% quantile with 3 dof).  The two tests agree on a
   converged TLS solution; requiring both guards against a GNC run that stopped
   before its weights became binary.

gtsam is imported lazily: without it every function that needs it raises
``HierlocError("the pose-graph check needs gtsam: pip install hierloc[posegraph]")``.
``inject_false_closures``, ``aliasing_closures``, ``align_similarity``,
``compare_to_layout`` and ``plot_comparison`` are pure numpy / matplotlib and work without
it.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, as_generator, atomic_file
from hierloc.angles import wrap_angle

__all__ = [
    "PoseGraphParams",
    "LoopCheck",
    "build_graph",
    "initial_poses",
    "simulate_odometry",
    "check_closures",
    "inject_false_closures",
    "aliasing_closures",
    "align_similarity",
    "compare_to_layout",
    "plot_comparison",
]

GTSAM_MISSING = "the pose-graph check needs gtsam: pip install hierloc[posegraph]"
KERNELS = ("huber", "cauchy", "dcs")
_KERNEL_DEFAULT = {"huber": 1.345, "cauchy": 2.3849, "dcs": 1.0}


def _gtsam():
    """Import gtsam on first use; a clear one-line error when it is missing."""
    try:
        return importlib.import_module("gtsam")
    except ImportError:
        raise HierlocError(GTSAM_MISSING) from None


@dataclass(frozen=True)
class PoseGraphParams:
    """Noise models, robust kernel and GNC settings of the pose-graph check.

    Lengths are in the units of the odometry (metres for the simulator and
    DATASET.md), angles in radians.

    odom_sigma_per_m: translation sigma of an odometry step per metre travelled (0.05).
    odom_sigma_floor: translation sigma added to every step (0.01), so standing still
        is not infinitely certain.
    heading_sigma: sigma of one compass heading (0.05 rad); a heading increment or a
        compass-derived closure rotation has sigma ``sqrt(2) * heading_sigma``.
    prior_sigma_xy, prior_sigma_theta: sigmas of the prior on pose 0 (1e-3, 1e-3).
    closure_sigma_xy: translation sigma of a closure (0.2 m): how far apart two frames
        claimed to be the same place may really be; with the 95% gate a closure is then
        accepted up to about sqrt(5.99) * 0.2 = 0.5 m, the project's "same place".
    closure_sigma_theta: rotation sigma of a closure; None (default) means
        ``sqrt(2) * heading_sigma`` (the rotation comes from two compass readings).
    kernel: robust kernel on the closures in the first (LM) stage: "huber" (default),
        "cauchy" or "dcs".
    kernel_param: the kernel's parameter; None means Huber 1.345, Cauchy 2.3849,
        DCS 1.0 (whitened units).
    chi2_threshold: acceptance bound on a closure's squared Mahalanobis distance
        (7.81: chi-square, 3 dof, 95%).
    weight_threshold: acceptance bound on a closure's GNC weight (0.5).
    gnc_inlier_probability: chi-square probability setting the GNC inlier cost
        threshold per factor (0.95, consistent with chi2_threshold).
    gnc_max_iterations, gnc_mu_step, gnc_relative_cost_tol, gnc_weights_tol: GNC
        settings (100, 1.4, 1e-5, 1e-4; the gtsam defaults).
    lm_max_iterations: Levenberg-Marquardt iterations per solve (100).
    heading_prior: a prior of sigma ``heading_sigma`` on the heading of every pose from its
        compass heading, translation free (default True): the compass of Appendix A is
        absolute, and with its increments alone the headings of a long stretch may turn as a
        random walk (``sqrt(2) * heading_sigma`` per step), which lets a coherent group of
        false closures bend the trajectory onto itself.
    """

    odom_sigma_per_m: float = 0.05
    odom_sigma_floor: float = 0.01
    heading_sigma: float = 0.05
    prior_sigma_xy: float = 1e-3
    prior_sigma_theta: float = 1e-3
    closure_sigma_xy: float = 0.2
    closure_sigma_theta: float | None = None
    kernel: str = "huber"
    kernel_param: float | None = None
    chi2_threshold: float = 7.81
    weight_threshold: float = 0.5
    gnc_inlier_probability: float = 0.95
    gnc_max_iterations: int = 100
    gnc_mu_step: float = 1.4
    gnc_relative_cost_tol: float = 1e-5
    gnc_weights_tol: float = 1e-4
    lm_max_iterations: int = 100
    heading_prior: bool = True

    def __post_init__(self):
        positive = ("odom_sigma_floor", "heading_sigma", "prior_sigma_xy", "prior_sigma_theta",
                    "closure_sigma_xy", "chi2_threshold", "gnc_relative_cost_tol",
                    "gnc_weights_tol")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise HierlocError(f"PoseGraphParams.{name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.odom_sigma_per_m) and self.odom_sigma_per_m >= 0):
            raise HierlocError(
                f"PoseGraphParams.odom_sigma_per_m must be >= 0, got {self.odom_sigma_per_m!r}")
        if self.closure_sigma_theta is not None and not (
                math.isfinite(self.closure_sigma_theta) and self.closure_sigma_theta > 0):
            raise HierlocError("PoseGraphParams.closure_sigma_theta must be a positive number "
                               f"or None, got {self.closure_sigma_theta!r}")
        if self.kernel not in KERNELS:
            raise HierlocError(f"PoseGraphParams.kernel must be one of {KERNELS}, "
                               f"got {self.kernel!r}")
        if self.kernel_param is not None and not (
                math.isfinite(self.kernel_param) and self.kernel_param > 0):
            raise HierlocError("PoseGraphParams.kernel_param must be a positive number or None, "
                               f"got {self.kernel_param!r}")
        if not 0.0 < self.weight_threshold < 1.0:
            raise HierlocError("PoseGraphParams.weight_threshold must be in (0, 1), "
                               f"got {self.weight_threshold!r}")
        if not 0.0 < self.gnc_inlier_probability < 1.0:
            raise HierlocError("PoseGraphParams.gnc_inlier_probability must be in (0, 1), "
                               f"got {self.gnc_inlier_probability!r}")
        if not self.gnc_mu_step > 1.0:
            raise HierlocError(f"PoseGraphParams.gnc_mu_step must be > 1, got {self.gnc_mu_step!r}")
        if not isinstance(self.heading_prior, bool):
            raise HierlocError(f"PoseGraphParams.heading_prior must be True or False, got "
                               f"{self.heading_prior!r}")
        for name in ("gnc_max_iterations", "lm_max_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise HierlocError(f"PoseGraphParams.{name} must be an integer >= 1, got {v!r}")

    @property
    def closure_sigmas(self) -> np.ndarray:
        """The closures' base sigmas ``(sx, sy, stheta)``."""
        st = (math.sqrt(2.0) * self.heading_sigma if self.closure_sigma_theta is None
              else self.closure_sigma_theta)
        return np.array([self.closure_sigma_xy, self.closure_sigma_xy, st])

    @property
    def kernel_value(self) -> float:
        """The robust kernel's parameter (the default of the kernel if None)."""
        return _KERNEL_DEFAULT[self.kernel] if self.kernel_param is None else self.kernel_param


@dataclass(frozen=True)
class LoopCheck:
    """Result of :func:`check_closures`.

    poses: (n, 3) optimized poses (x, y, theta) at the GNC solution.
    verdicts: one dict per closure, in input order: ``a``, ``b``, ``source``,
        ``accepted`` (bool), ``chi2`` (float), ``weight`` (GNC weight in [0, 1]).
    summary: JSON-ready counts (overall and per source), thresholds, kernel, and the
        graph error (robust kernel on the closures) after LM and at the GNC solution.
    initial: (n, 3) the initial values (dead reckoning with compass headings).
    """

    poses: np.ndarray
    verdicts: list
    summary: dict
    initial: np.ndarray = field(default=None, repr=False)

    @property
    def accepted(self) -> np.ndarray:
        """(k,) bool: the verdicts' ``accepted`` flags."""
        return np.array([v["accepted"] for v in self.verdicts], dtype=bool)


# ----------------------------------------------------------------------------- input checks

def _check_poses(odometry, headings) -> tuple[np.ndarray, np.ndarray]:
    odo = np.asarray(odometry, dtype=float)
    if odo.ndim != 2 or odo.shape[1] != 3 or odo.shape[0] < 2:
        raise HierlocError(f"odometry must be an (n, 3) array of poses (x, y, theta) with n >= 2, "
                           f"got shape {odo.shape}")
    hd = np.asarray(headings, dtype=float)
    if hd.shape != (odo.shape[0],):
        raise HierlocError(f"headings must be an ({odo.shape[0]},) array (one compass heading "
                           f"per odometry pose), got shape {hd.shape}")
    if not (np.all(np.isfinite(odo)) and np.all(np.isfinite(hd))):
        raise HierlocError("odometry and headings must be finite (found NaN or inf)")
    return odo, hd


def _check_closures(closures, n: int) -> np.ndarray:
    cl = np.asarray(closures if closures is not None else np.zeros((0, 2)))
    if cl.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if cl.ndim != 2 or cl.shape[1] != 2:
        raise HierlocError(f"closures must be a (k, 2) array of frame pairs, got shape {cl.shape}")
    if not (np.issubdtype(cl.dtype, np.integer) or np.all(np.mod(cl, 1) == 0)):
        raise HierlocError("closures must hold integer frame indices")
    cl = cl.astype(np.int64)
    bad = (cl < 0) | (cl >= n)
    if bad.any():
        r = int(np.flatnonzero(bad.any(axis=1))[0])
        raise HierlocError(f"closures row {r}: frame indices must be in [0, {n - 1}], "
                           f"got {cl[r].tolist()}")
    same = cl[:, 0] == cl[:, 1]
    if same.any():
        r = int(np.flatnonzero(same)[0])
        raise HierlocError(f"closures row {r}: a closure needs two different frames, "
                           f"got {cl[r].tolist()}")
    return cl


def _check_closure_poses(closure_poses, closures: np.ndarray, headings: np.ndarray) -> np.ndarray:
    k = closures.shape[0]
    if closure_poses is None:
        rel = np.zeros((k, 3))
        rel[:, 2] = wrap_angle(headings[closures[:, 1]] - headings[closures[:, 0]])
        return rel
    rel = np.asarray(closure_poses, dtype=float)
    if rel.shape != (k, 3):
        raise HierlocError(f"closure_poses must be a ({k}, 3) array (pose of b in a's frame, "
                           f"one row per closure), got shape {rel.shape}")
    if not np.all(np.isfinite(rel)):
        raise HierlocError("closure_poses must be finite (found NaN or inf)")
    return rel


# ----------------------------------------------------------------------------- graph

def _odometry_increments(odo: np.ndarray, hd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n-1, 3) relative poses (translation in odometry frame i, compass rotation); step lengths."""
    d = np.diff(odo[:, :2], axis=0)
    c, s = np.cos(odo[:-1, 2]), np.sin(odo[:-1, 2])
    inc = np.empty((odo.shape[0] - 1, 3))
    inc[:, 0] = c * d[:, 0] + s * d[:, 1]
    inc[:, 1] = -s * d[:, 0] + c * d[:, 1]
    inc[:, 2] = wrap_angle(np.diff(hd))
    return inc, np.hypot(d[:, 0], d[:, 1])


def initial_poses(odometry, headings) -> np.ndarray:
    """(n, 3) dead reckoning with compass headings: the odometry increments (each in
    the frame of its odometry pose) chained from ``odometry[0]`` with the compass
    headings in place of the odometry headings.  Pure numpy."""
    odo, hd = _check_poses(odometry, headings)
    inc, _ = _odometry_increments(odo, hd)
    c, s = np.cos(hd[:-1]), np.sin(hd[:-1])
    step = np.stack([c * inc[:, 0] - s * inc[:, 1], s * inc[:, 0] + c * inc[:, 1]], axis=1)
    out = np.empty_like(odo)
    out[0, :2] = odo[0, :2]
    out[1:, :2] = odo[0, :2] + np.cumsum(step, axis=0)
    out[:, 2] = wrap_angle(hd)
    return out


def simulate_odometry(truth, rng=None, trans_sigma_per_m: float = 0.02,
                      trans_sigma_floor: float = 0.0, rot_sigma: float = 0.01,
                      compass_sigma: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Noisy dead reckoning and compass headings along a ground-truth path (for tests
    and benchmarks).

    truth: (n, 3) true poses.  Every true increment, in the robot frame, gets Gaussian
    translation noise (sigma ``trans_sigma_per_m * |step| + trans_sigma_floor`` per
    axis) and rotation noise (``rot_sigma``); the noisy increments are chained from
    ``truth[0]`` (so the odometry heading drifts).  The compass headings are the true
    headings plus independent Gaussian noise (``compass_sigma``).
    Returns ``(odometry (n, 3), headings (n,))``.
    """
    tr = np.asarray(truth, dtype=float)
    if tr.ndim != 2 or tr.shape[1] != 3 or tr.shape[0] < 2 or not np.all(np.isfinite(tr)):
        raise HierlocError(f"truth must be a finite (n, 3) array with n >= 2, got shape {tr.shape}")
    rng = as_generator(rng)
    n = tr.shape[0]
    d = np.diff(tr[:, :2], axis=0)
    c, s = np.cos(tr[:-1, 2]), np.sin(tr[:-1, 2])
    loc = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    sig = trans_sigma_per_m * np.hypot(d[:, 0], d[:, 1]) + trans_sigma_floor
    loc = loc + rng.normal(size=loc.shape) * sig[:, None]
    dth = wrap_angle(np.diff(tr[:, 2])) + rng.normal(0.0, rot_sigma, n - 1)
    odo = np.empty_like(tr)
    odo[0] = tr[0]
    odo[1:, 2] = tr[0, 2] + np.cumsum(dth)
    c, s = np.cos(odo[:-1, 2]), np.sin(odo[:-1, 2])
    step = np.stack([c * loc[:, 0] - s * loc[:, 1], s * loc[:, 0] + c * loc[:, 1]], axis=1)
    odo[1:, :2] = tr[0, :2] + np.cumsum(step, axis=0)
    odo[:, 2] = wrap_angle(odo[:, 2])
    headings = wrap_angle(tr[:, 2] + rng.normal(0.0, compass_sigma, n))
    return odo, headings


def _build(odometry, headings, closures, closure_poses, params: PoseGraphParams):
    """Graph, initial values, the closure factors and the closures' base noise model."""
    gtsam = _gtsam()
    odo, hd = _check_poses(odometry, headings)
    n = odo.shape[0]
    cl = _check_closures(closures, n)
    rel = _check_closure_poses(closure_poses, cl, hd)
    inc, steps = _odometry_increments(odo, hd)
    init = initial_poses(odo, hd)

    graph = gtsam.NonlinearFactorGraph()
    prior_noise = gtsam.noiseModel.Diagonal.Sigmas(
        np.array([params.prior_sigma_xy, params.prior_sigma_xy, params.prior_sigma_theta]))
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*init[0]), prior_noise))
    sig_t = params.odom_sigma_per_m * steps + params.odom_sigma_floor
    sig_r = math.sqrt(2.0) * params.heading_sigma
    for i in range(n - 1):
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sig_t[i], sig_t[i], sig_r]))
        graph.add(gtsam.BetweenFactorPose2(i, i + 1, gtsam.Pose2(*inc[i]), noise))

    base = gtsam.noiseModel.Diagonal.Sigmas(params.closure_sigmas)
    est = gtsam.noiseModel.mEstimator
    kernel = {"huber": est.Huber, "cauchy": est.Cauchy, "dcs": est.DCS}[params.kernel]
    robust = gtsam.noiseModel.Robust.Create(kernel.Create(params.kernel_value), base)
    factors = []
    for (a, b), r in zip(cl, rel, strict=True):
        f = gtsam.BetweenFactorPose2(int(a), int(b), gtsam.Pose2(*r), robust)
        graph.add(f)
        factors.append(f)
    if params.heading_prior:
        # the compass is absolute: a prior on every heading, the translation left free
        free = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e6, 1e6, params.heading_sigma]))
        for i in range(1, n):
            graph.add(gtsam.PriorFactorPose2(i, gtsam.Pose2(*init[i, :2], float(hd[i])), free))

    values = gtsam.Values()
    for i in range(n):
        values.insert(i, gtsam.Pose2(*init[i]))
    return graph, values, factors, base, init


def build_graph(odometry, headings, closures=None, closure_poses=None,
                params: PoseGraphParams | None = None):
    """The Pose2 pose graph of odometry, compass headings and candidate closures.

    odometry: (n, 3) dead-reckoning poses (x, y, theta); only consecutive
        differences matter.
    headings: (n,) compass headings (radians) in a common reference.
    closures: (k, 2) int frame pairs ``(a, b)`` claimed to be the same place (or None).
    closure_poses: (k, 3) pose of ``b`` in ``a``'s frame; default zero translation and
        rotation ``wrap(headings[b] - headings[a])``.
    Returns ``(graph, initial)``: a ``gtsam.NonlinearFactorGraph`` (factor 0 the prior,
    factors 1..n-1 the odometry, then the k robust closure factors in input order, then
    with ``params.heading_prior`` the n-1 heading priors of poses 1..n-1; keys are the frame
    indices) and the ``gtsam.Values`` of :func:`initial_poses`.
    """
    params = PoseGraphParams() if params is None else params
    graph, values, _, _, _ = _build(odometry, headings, closures, closure_poses, params)
    return graph, values


def _values_to_array(values, n: int) -> np.ndarray:
    out = np.empty((n, 3))
    for i in range(n):
        p = values.atPose2(i)
        out[i] = (p.x(), p.y(), p.theta())
    return out


def check_closures(odometry, headings, closures, sources=None,
                   params: PoseGraphParams | None = None, closure_poses=None) -> LoopCheck:
    """Optimize the pose graph robustly and give a verdict on every closure.

    LM with the robust kernel, then GNC (TLS) from that solution with the prior,
    odometry and heading-prior factors as known inliers.  Closure ``j`` is accepted iff its GNC
    weight > ``params.weight_threshold`` and its chi2 (squared Mahalanobis distance
    of its unwhitened error under the base noise model, at the GNC solution)
    < ``params.chi2_threshold``.

    sources: (k,) strings naming where each closure came from (e.g. "force_model",
        "injected"); default "candidate".  Counted per source in the summary.
    """
    gtsam = _gtsam()
    params = PoseGraphParams() if params is None else params
    if not isinstance(params, PoseGraphParams):
        raise HierlocError(f"params must be a PoseGraphParams, got {type(params).__name__}")
    graph, values, factors, base, init = _build(odometry, headings, closures, closure_poses,
                                                params)
    n, k = init.shape[0], len(factors)
    if sources is None:
        src = ["candidate"] * k
    else:
        src = [str(s) for s in np.asarray(sources, dtype=object).reshape(-1)]
        if len(src) != k:
            raise HierlocError(f"sources must hold one string per closure ({k}), got {len(src)}")

    lm_params = gtsam.LevenbergMarquardtParams()
    if lm_params.getMaxIterations() != params.lm_max_iterations:
        lm_params.setMaxIterations(params.lm_max_iterations)
    lm_result = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params).optimize()
    lm_error = float(graph.error(lm_result))

    if k:
        gnc_params = gtsam.GncLMParams(lm_params)
        gnc_params.setLossType(gtsam.GncLossType.TLS)
        known = list(range(n))
        if params.heading_prior:                    # the heading priors follow the closures
            known += list(range(n + k, n + k + n - 1))
        gnc_params.setKnownInliers(known)
        if gnc_params.maxIterations != params.gnc_max_iterations:  # gtsam warns on a set
            gnc_params.setMaxIterations(params.gnc_max_iterations)
        gnc_params.setLambdaStep(params.gnc_mu_step)
        gnc_params.setRelativeCostTol(params.gnc_relative_cost_tol)
        gnc_params.setWeightsTol(params.gnc_weights_tol)
        gnc = gtsam.GncLMOptimizer(graph, lm_result, gnc_params)
        gnc.setInlierCostThresholdsAtProbability(params.gnc_inlier_probability)
        result = gnc.optimize()
        weights = np.asarray(gnc.getWeights(), dtype=float).reshape(-1)[n:n + k]
    else:
        result, weights = lm_result, np.zeros(0)

    cl = _check_closures(closures, n)
    chi2 = np.array([base.squaredMahalanobisDistance(f.unwhitenedError(result))
                     for f in factors], dtype=float)
    accepted = (weights > params.weight_threshold) & (chi2 < params.chi2_threshold)
    verdicts = [dict(a=int(a), b=int(b), source=s, accepted=bool(ok), chi2=float(c),
                     weight=float(w))
                for (a, b), s, ok, c, w in zip(cl, src, accepted, chi2, weights, strict=True)]
    by_source: dict = {}
    for v in verdicts:
        d = by_source.setdefault(v["source"], {"n": 0, "accepted": 0})
        d["n"] += 1
        d["accepted"] += int(v["accepted"])
    summary = dict(
        n_poses=n, n_closures=k, n_accepted=int(accepted.sum()),
        n_rejected=int(k - accepted.sum()), by_source=by_source,
        chi2_threshold=params.chi2_threshold, weight_threshold=params.weight_threshold,
        kernel=params.kernel, kernel_param=params.kernel_value,
        robust_error_lm=lm_error, robust_error_final=float(graph.error(result)),
    )
    return LoopCheck(poses=_values_to_array(result, n), verdicts=verdicts, summary=summary,
                     initial=init)


# ----------------------------------------------------------------------------- false closures

def _check_inject_count(n: int, n_inject: int) -> None:
    """One :class:`HierlocError` when ``n`` positions cannot give ``n_inject`` distinct
    frame pairs."""
    pairs = n * (n - 1) // 2
    if n_inject > pairs:
        raise HierlocError(f"cannot inject {n_inject} false closures: {n} positions make only "
                           f"{pairs} frame pairs")


def inject_false_closures(n_inject: int, positions, rng=None, min_sep_frames: int = 20,
                          min_dist: float = 2.0) -> np.ndarray:
    """``(n_inject, 2)`` random distinct frame pairs ``a < b`` that are far apart both
    in time (``b - a >= min_sep_frames``) and in space (distance between
    ``positions[a]`` and ``positions[b]`` >= ``min_dist``, in the units of
    ``positions``: a layout, odometry or ground truth).

    Pairs are drawn in vectorized batches by rejection (fixed number of rounds);
    a HierlocError says so when too few far-apart pairs exist.
    """
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] < 2 or pos.shape[0] < 2:
        raise HierlocError(f"positions must be an (n, 2) array with n >= 2, got shape {pos.shape}")
    pos = pos[:, :2]
    if not np.all(np.isfinite(pos)):
        raise HierlocError("positions must be finite (found NaN or inf)")
    if not (isinstance(n_inject, (int, np.integer)) and n_inject >= 0):
        raise HierlocError(f"n_inject must be an integer >= 0, got {n_inject!r}")
    if not (isinstance(min_sep_frames, (int, np.integer)) and min_sep_frames >= 1):
        raise HierlocError(f"min_sep_frames must be an integer >= 1, got {min_sep_frames!r}")
    if not (math.isfinite(min_dist) and min_dist >= 0):
        raise HierlocError(f"min_dist must be a number >= 0, got {min_dist!r}")
    rng = as_generator(rng)
    n = pos.shape[0]
    if n_inject == 0:
        return np.zeros((0, 2), dtype=np.int64)
    _check_inject_count(n, n_inject)
    found = np.zeros((0, 2), dtype=np.int64)
    batch = min(max(1024, 32 * n_inject), 1 << 21)     # bounded memory per draw
    for _ in range(64):
        ab = np.sort(rng.integers(0, n, size=(batch, 2)), axis=1)
        ok = (ab[:, 1] - ab[:, 0] >= min_sep_frames) & (
            np.linalg.norm(pos[ab[:, 1]] - pos[ab[:, 0]], axis=1) >= min_dist)
        found = np.concatenate([found, ab[ok]])
        _, first = np.unique(found[:, 0] * n + found[:, 1], return_index=True)
        found = found[np.sort(first)]
        if found.shape[0] >= n_inject:
            return found[:n_inject]
    raise HierlocError(f"could not find {n_inject} frame pairs at least {min_sep_frames} frames "
                       f"and {min_dist} units apart among {n} positions (found "
                       f"{found.shape[0]}); lower min_sep_frames or min_dist")


def aliasing_closures(n_inject: int, appearance, truth, min_dist: float = 2.0,
                      min_sep_frames: int = 30, suppress: int = 5) -> np.ndarray:
    """``(n_inject, 2)`` perceptual-aliasing false closures: the frame pairs ``a < b`` whose
    images look most alike (smallest Euclidean distance of their ``appearance`` rows, e.g.
    the coefficients in the global eigenspace) among the pairs that are truly far apart
    (``truth`` positions at least ``min_dist`` apart, in its units) and at least
    ``min_sep_frames`` apart in sequence.  Chosen greedily from the most alike, skipping a
    pair whose two frames both lie within ``suppress`` frames of a pair already chosen (so
    that one aliased stretch does not give every pair).  Deterministic (no random draw):
    these are the false closures a place-recognition front end is most likely to propose,
    unlike random far-apart pairs, which any check rejects.  Needs ground truth; a
    HierlocError says so when too few far-apart pairs exist.
    """
    app = np.asarray(appearance, dtype=float)
    pos = np.asarray(truth, dtype=float)
    if pos.ndim != 2 or pos.shape[1] < 2 or pos.shape[0] < 2:
        raise HierlocError(f"truth must be an (n, 2) array with n >= 2, got shape {pos.shape}")
    pos = pos[:, :2]
    n = pos.shape[0]
    if app.ndim != 2 or app.shape[0] != n:
        raise HierlocError(f"appearance must have one row per position ({n}), got shape "
                           f"{app.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(app))):
        raise HierlocError("truth and appearance must be finite (found NaN or inf)")
    if not (isinstance(n_inject, (int, np.integer)) and n_inject >= 0):
        raise HierlocError(f"n_inject must be an integer >= 0, got {n_inject!r}")
    if n_inject == 0:
        return np.zeros((0, 2), dtype=np.int64)
    _check_inject_count(n, n_inject)
    i, j = np.triu_indices(n, k=max(1, int(min_sep_frames)))
    far = np.linalg.norm(pos[i] - pos[j], axis=1) >= min_dist
    i, j = i[far], j[far]
    sq = np.einsum("ij,ij->i", app, app)
    d2 = sq[i] + sq[j] - 2.0 * np.einsum("ij,ij->i", app[i], app[j])
    order = np.lexsort((j, i, d2))
    chosen: list[tuple[int, int]] = []
    for k in order:
        a, b = int(i[k]), int(j[k])
        if any(abs(a - c) <= suppress and abs(b - d) <= suppress for c, d in chosen):
            continue
        chosen.append((a, b))
        if len(chosen) == n_inject:
            return np.array(chosen, dtype=np.int64)
    raise HierlocError(f"could not find {n_inject} perceptual-aliasing pairs at least "
                       f"{min_sep_frames} frames and {min_dist} units apart among {n} "
                       f"positions (found {len(chosen)}); inject fewer")


# ----------------------------------------------------------------------------- layout comparison

def _xy(X, name: str) -> np.ndarray:
    """The first two columns of an (n, 2) or (n, 3) array of positions or poses."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] not in (2, 3):
        raise HierlocError(f"{name} must be an (n, 2) array of positions or (n, 3) of poses, "
                           f"got shape {X.shape}")
    return X[:, :2]


def _check_pair(A, B, names=("A", "B")) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or A.shape[1] != 2 or A.shape[0] < 2:
        raise HierlocError(f"{names[0]} must be an (n, 2) array with n >= 2, got shape {A.shape}")
    if B.shape != A.shape:
        raise HierlocError(f"{names[1]} must have the shape of {names[0]} {A.shape}, "
                           f"got {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise HierlocError(f"{names[0]} and {names[1]} must be finite (found NaN or inf)")
    return A, B


def align_similarity(A, B, allow_reflection: bool = False):
    """Similarity ``B ~ scale * R @ a + t`` (Umeyama 1991) fitted by least squares.

    A, B: (n, 2) corresponding points.  Returns ``(scale, R (2, 2), t (2,), rmse)``
    with ``rmse = sqrt(mean ||B - (scale * A @ R.T + t)||^2)`` in B's units.  R is a
    proper rotation unless ``allow_reflection``.
    """
    A, B = _check_pair(A, B)
    mu_a, mu_b = A.mean(axis=0), B.mean(axis=0)
    a, b = A - mu_a, B - mu_b
    var_a = float(np.mean(np.sum(a * a, axis=1)))
    if var_a <= 1e-300:
        raise HierlocError("A has all points at one place; a similarity is not defined")
    cov = b.T @ a / A.shape[0]
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(2)
    if not allow_reflection and np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[1, 1] = -1.0
    R = U @ D @ Vt
    scale = float(np.trace(np.diag(S) @ D) / var_a)
    t = mu_b - scale * R @ mu_a
    res = B - (scale * A @ R.T + t)
    rmse = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    return scale, R, t, rmse


def compare_to_layout(optimized, layout) -> float:
    """RMSE between the optimized trajectory and the layout aligned onto it by a
    similarity (:func:`align_similarity`), in units of the optimized trajectory."""
    opt, lay = _check_pair(_xy(optimized, "optimized"), _xy(layout, "layout"),
                           ("optimized", "layout"))
    return align_similarity(lay, opt)[3]


def plot_comparison(optimized, layout, path_png, *, check: LoopCheck | None = None,
                    truth=None, title: str | None = None,
                    layout_label: str = "layout") -> Path:
    """PNG (matplotlib Agg, written atomically): the optimized trajectory, the layout
    aligned onto it by a similarity, optionally a ground truth aligned the same way,
    and the closures of ``check`` (green accepted, red rejected) on the optimized poses.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    opt = _xy(optimized, "optimized")
    lay, opt = _check_pair(_xy(layout, "layout"), opt, ("layout", "optimized"))
    s, R, t, rmse = align_similarity(lay, opt)
    fig = Figure(figsize=(6.4, 6.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if check is not None:
        for v in check.verdicts:
            pa, pb = opt[v["a"]], opt[v["b"]]
            ax.plot([pa[0], pb[0]], [pa[1], pb[1]], "-", lw=0.8, alpha=0.7,
                    color="tab:green" if v["accepted"] else "tab:red")
    if truth is not None:
        tr = _check_pair(_xy(truth, "truth"), opt, ("truth", "optimized"))[0]
        s2, R2, t2, rmse2 = align_similarity(tr, opt)
        tt = s2 * tr @ R2.T + t2
        ax.plot(tt[:, 0], tt[:, 1], "-", color="0.6", lw=2.5, label=f"truth (RMSE {rmse2:.3f})")
    al = s * lay @ R.T + t
    ax.plot(al[:, 0], al[:, 1], ".-", color="tab:orange", ms=2, lw=0.8,
            label=f"{layout_label}, aligned (RMSE {rmse:.3f})")
    ax.plot(opt[:, 0], opt[:, 1], ".-", color="tab:blue", ms=2, lw=0.8, label="pose graph")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "pose graph vs layout (closures: green accepted, red rejected)",
                 fontsize=9)
    path = Path(path_png)
    with atomic_file(path, "wb") as fh:
        fig.savefig(fh, format="png")
    return path
