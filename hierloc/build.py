"""Building the hierarchical map from a training run (Štivec et al., Sec. 2 and Appendix A).

The stages in order, each in its own module:

1. visual compass (Appendix A, :mod:`hierloc.compass`): every panorama's heading and its
   aligned image (with the odometry's turn as a motion prior when the dataset has odometry);
2. edge headings (Sec. 2.3): the heading of the edge between consecutive frames is the
   robot's motion direction there, the compass heading plus the direction of the odometry
   step in the robot frame (straight ahead when the dataset has no odometry);
3. multiple eigenspaces and transitional fields (Sec. 2.1, 2.2, :mod:`hierloc.aspects`);
4. the force-model layouts (Sec. 2.3, :mod:`hierloc.topology`): top level over aspects,
   then one bottom-level layout per aspect (in parallel), or one flat layout for comparison;
5. the global eigenspace of all training images with the total dimension of the aspects'
   eigenspaces (the baseline of Sec. 3.2), and the robust reconstruction errors of every
   training image in every aspect (the calibration data of the Bayesian layer).

Ground truth is never read here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator, params_dict
from hierloc.aspects import AspectParams, build_aspects
from hierloc.compass import CompassParams, align_sequence, odometry_motion, wrap_angle
from hierloc.hmap import Aspect, BottomLevel, HierarchicalMap
from hierloc.subspace import fit_eigenspace
from hierloc.subspace.robust import EigenspaceStack
from hierloc.subspace.robust_fast import ProjectionParams, inlier_errors, robust_project
from hierloc.topology import ForceParams, LoopParams, bottom_graph, flat_layout
from hierloc.topology import hierarchical_layout as _hier_layout

__all__ = ["BuildParams", "build_map", "motion_headings", "aspect_errors", "own_errors"]


@dataclass(frozen=True)
class BuildParams:
    """Parameters of every stage; the map stores them (``params`` in ``hierloc info``)."""

    compass: CompassParams = field(default_factory=CompassParams)
    aspects: AspectParams = field(default_factory=AspectParams)
    force: ForceParams = field(default_factory=ForceParams)
    loop: LoopParams = field(default_factory=LoopParams)
    projection: ProjectionParams = field(default_factory=ProjectionParams)
    max_gap: int = 3
    calibration_frames: int = 400
    flat: bool = False
    flat_time_limit: float = 60.0

    def to_dict(self) -> dict:
        return params_dict(self)


def motion_headings(headings: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
    """Direction of motion (map frame) from frame i to i+1, (n-1,) radians.

    The compass gives the robot's heading in the map frame; the odometry step, rotated into
    the robot's frame at frame i, gives the direction of motion relative to the robot.
    Without odometry (or for a zero step) the robot is taken to move straight ahead.
    """
    h = np.asarray(headings, dtype=np.float64)
    if odometry is None:
        return h[:-1].copy()
    od = np.asarray(odometry, dtype=np.float64)
    d = np.diff(od[:, :2], axis=0)
    rel = np.arctan2(d[:, 1], d[:, 0]) - od[:-1, 2]
    moved = np.hypot(d[:, 0], d[:, 1]) > 1e-9
    return wrap_angle(h[:-1] + np.where(moved, rel, 0.0))


def aspect_errors(X: np.ndarray, spaces, params: ProjectionParams, rng,
                  max_frames: int | None = None) -> np.ndarray:
    """Robust reconstruction error (mean squared residual over inliers) of the images (rows
    of ``X`` (n, D)) in every aspect eigenspace: (n, A).  Computed with the same robust
    projection the localizer applies to queries, so that the Bayesian layer is calibrated on
    the error it will see.  With ``max_frames`` only that many evenly spaced frames are
    scored (a calibration sample; the cost is otherwise n x A, quadratic in the path
    length since the number of aspects grows with it); the other rows are NaN."""
    stack = EigenspaceStack.from_eigenspaces(spaces)
    n = X.shape[0]
    out = np.full((n, len(spaces)), np.nan)
    rows = np.arange(n) if max_frames is None or max_frames >= n else np.unique(
        np.round(np.linspace(0, n - 1, int(max_frames))).astype(int))
    for i in rows:
        res = robust_project(X[i], stack, rng, params)
        out[i] = inlier_errors(res.residual, res.thetas)
    return out


def own_errors(X: np.ndarray, spaces, members) -> np.ndarray:
    """Plain reconstruction error (mean squared residual per pixel) of every training image in
    its own aspect's eigenspace, (n,); a transitional frame (no aspect) gets its error in the
    eigenspace that explains it best.  How well the map explains clean views of its places:
    the localizer's test of whether a query's plain projection can be trusted for the nearest
    training projection (Štivec et al. Sect. 3.2), inside an aspect (members) and between aspects
    (all frames: a clean view between two aspects is explained like a transitional frame)."""
    out = np.full(X.shape[0], np.nan)
    for es, idx in zip(spaces, members, strict=True):
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size:
            out[idx] = es.errors(X[idx]) / X.shape[1]
    rest = np.flatnonzero(np.isnan(out))
    if rest.size and len(spaces):
        out[rest] = np.min([es.errors(X[rest]) for es in spaces], axis=0) / X.shape[1]
    return out


def build_map(dataset, params: BuildParams | None = None, seed: int = 0, workers: int = 1,
              progress: bool = True) -> HierarchicalMap:
    """Build the hierarchical map of a dataset's frames (one split, capture order)."""
    params = BuildParams() if params is None else params
    if dataset.images is None or len(dataset) == 0:
        raise HierlocError(f"{dataset.root}: no images to build a map from")
    if len(dataset) < 10:
        raise HierlocError(f"{dataset.root}: {len(dataset)} frames are too few to build a map "
                           "(need at least 10)")
    rng = as_generator(seed)
    r_compass, r_aspects, r_layout, r_calib = rng.spawn(4)
    images = dataset.images
    n, h, w = images.shape
    timings: dict[str, float] = {}
    stages = ["compass", "aspects", "global eigenspace", "layout", "calibration"]
    bar = tqdm(total=len(stages), desc="building map", unit="stage", disable=not progress,
               leave=False)

    def stage(name):
        bar.set_postfix_str(name)
        return time.perf_counter()

    def done(name, t0):
        timings[name] = time.perf_counter() - t0
        bar.update(1)

    t_all = time.perf_counter()
    t0 = stage("compass")
    if dataset.odometry is not None:
        dtheta, travel = odometry_motion(dataset.odometry)
        comp = align_sequence(images, params.compass, r_compass, odometry_dtheta=dtheta,
                              travel_azimuth=travel)
    else:
        comp = align_sequence(images, params.compass, r_compass)
    done("compass", t0)

    t0 = stage("aspects")
    asp = build_aspects(comp.aligned, params.aspects, r_aspects)
    if asp.n_aspects == 0:
        raise HierlocError("no visual aspect emerged from the images")
    done("aspects", t0)

    X = comp.aligned.reshape(n, -1)
    t0 = stage("global eigenspace")
    total_dim = int(min(max(1, int(asp.dims.sum())), n - 1))
    glob = fit_eigenspace(X, dim=total_dim)
    done("global eigenspace", t0)

    t0 = stage("layout")
    motion = motion_headings(comp.headings, dataset.odometry)
    aof = asp.aspect_of_frame
    # loop-closing candidates compare members in their aspect's eigenspace (measured on the
    # office run: 41 candidates, 98% within 0.5 m, against 3 from the global eigenspace)
    appearance = {a: np.asarray(asp.eigenspaces[a].coeffs).T for a in range(asp.n_aspects)}
    A = asp.n_aspects
    top_pos = np.zeros((A, 2))
    bottoms: list[BottomLevel] = []
    layout_info: dict = {}
    if not params.flat:
        hl = _hier_layout(aof, motion, appearance, params.force, r_layout, workers=workers,
                          loop=params.loop, max_gap=params.max_gap)
        top_pos[hl.graph.nodes] = hl.top.positions
        top_edges, top_head = hl.graph.edges, hl.graph.headings
        for a in range(A):
            mem = np.flatnonzero(aof == a)
            e, hd = bottom_graph(mem, motion, params.max_gap)
            lay = hl.bottom[a]
            bottoms.append(BottomLevel(lay.positions, e, hd, lay.merged, hl.loops[a]))
        layout_info = {"top_converged": bool(hl.top.converged),
                       "bottom_converged": int(sum(b.converged for b in hl.bottom.values())),
                       **{f"layout_{k}": float(v) for k, v in hl.timings.items()}}
        top_graph = hl.graph
    else:
        from hierloc.topology import top_level_graph

        fl = flat_layout(motion, np.asarray(glob.coeffs, np.float64).T, params.force, r_layout,
                         time_limit=params.flat_time_limit, loop=params.loop)
        top_graph = top_level_graph(aof, motion)
        top_edges, top_head = top_graph.edges, top_graph.headings
        for a in range(A):
            mem = np.flatnonzero(aof == a)
            e, hd = bottom_graph(mem, motion, params.max_gap)
            local = {int(f): k for k, f in enumerate(mem)}
            merged = np.array([[local[i], local[j]] for i, j in fl.merged
                               if i in local and j in local], dtype=np.int64).reshape(-1, 2)
            bottoms.append(BottomLevel(fl.positions[mem], e, hd, merged,
                                       np.zeros((0, 2), np.int64)))
            top_pos[a] = fl.positions[mem].mean(axis=0)
        layout_info = {"flat_converged": bool(fl.converged), "flat_stopped": fl.stopped,
                       "flat_seconds": float(fl.seconds)}
    done("layout", t0)

    t0 = stage("calibration")
    errors = aspect_errors(X, asp.eigenspaces, params.projection, r_calib,
                           params.calibration_frames)
    own = own_errors(X, asp.eigenspaces, asp.members)
    done("calibration", t0)
    bar.close()
    timings["total"] = time.perf_counter() - t_all
    for k, v in asp.timings.items():
        timings[f"aspects_{k}"] = float(v)
    timings.update({k: v for k, v in layout_info.items() if isinstance(v, float)})

    aspects = [
        Aspect(a, dataset.index[asp.members[a]], np.asarray(es.mean, np.float64),
               np.asarray(es.basis, np.float64), np.asarray(es.eigenvalues, np.float64),
               np.asarray(es.coeffs, np.float64).T)
        for a, es in enumerate(asp.eigenspaces)
    ]
    info = {
        "dataset": str(dataset.name), "n_frames": int(n), "seed": int(seed),
        **({} if dataset.raw_shape is None else {"source": {
            "projection": str(dataset.meta.get("projection", "panoramic")),
            "image_size": [int(v) for v in dataset.raw_shape]}}),
        "layout": "flat" if params.flat else "hierarchical",
        "compass_iterations": int(comp.n_iter_initial), "compass_converged": bool(
            comp.converged),
        "eta": float(asp.eta), "n_top_edges": int(len(top_graph.edges)),
        **{k: v for k, v in layout_info.items() if not isinstance(v, float)},
    }
    return HierarchicalMap(
        image_shape=(h, w), frames=dataset.index.astype(np.int64),
        headings=np.asarray(comp.headings, np.float64), aspect_of_frame=aof.astype(np.int64),
        aspects=aspects, top_edges=np.asarray(top_edges, np.int64).reshape(-1, 2),
        top_headings=np.asarray(top_head, np.float64), top_positions=top_pos, bottom=bottoms,
        global_mean=np.asarray(glob.mean, np.float64),
        global_basis=np.asarray(glob.basis, np.float64),
        global_coeffs=np.asarray(glob.coeffs, np.float64).T,
        odometry=None if dataset.odometry is None else np.asarray(dataset.odometry, float),
        aspect_errors=errors, own_errors=own, params=params.to_dict(), timings=timings,
        info=info,
        # kept for figures and evaluation only; nothing above read it
        truth=None if dataset.poses is None else np.asarray(dataset.poses, float),
    )
