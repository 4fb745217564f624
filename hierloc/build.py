"""Building the hierarchical map from a training run (Štivec et al., Sec. 2 and Appendix A).

The stages in order, each in its own module:

1. visual compass (Appendix A, :mod:`hierloc.compass`): every panorama's heading and its
   aligned image (with the odometry's turn as a motion prior when the dataset has odometry);
   with ``learning.mode = "robust"`` (Jogan et al. Sect. 3.1, :mod:`hierloc.subspace.learning`)
   the outlying pixels of the aligned images (passers-by) are then found and replaced by
   their EM-PCA reconstruction, and every later stage (aspects, global eigenspace,
   calibration, spinning images) learns from the filled images; the compass itself aligns
   the images as captured;
2. edge headings (Sec. 2.3): the heading of the edge between consecutive frames is the
   robot's motion direction there, the compass heading plus the direction of the odometry
   step in the robot frame (straight ahead when the dataset has no odometry);
3. multiple eigenspaces and transitional fields (Sec. 2.1, 2.2, :mod:`hierloc.aspects`);
4. the force-model layouts (Sec. 2.3, :mod:`hierloc.topology`): top level over aspects,
   then one bottom-level layout per aspect (in parallel), or one flat layout for comparison;
5. the global eigenspace of all training images with the total dimension of the aspects'
   eigenspaces (the baseline of Sec. 3.2; at least ``min_global_dim``), and the robust
   reconstruction errors of every training image in every aspect (the calibration data of
   the Bayesian layer).

Degenerate maps
---------------
:func:`map_warnings` checks a finished map (batch or online) for the ways a map goes wrong
on data it does not suit, each as one ``"<cause>; <what to try>"`` string the map stores
(``HierarchicalMap.warnings``) and ``hierloc build`` prints: too few frames (< 10); one
aspect whose eigenspace leaves most frames unexplained (their median residual above
``theta1 = 5`` times the images' noise scale); aspect eigenspaces of fewer than 2
dimensions in total, or a global eigenspace of fewer than 2; more than half the frames in
transitional fields; a visual compass whose headings a second pass over the reversed
sequence does not reproduce (:func:`compass_consistency`: more than 20% of the frames off by
more than ``compass_tolerance_deg``), or, where that check was not run, whose Procedure 1
did not converge.  Procedure 1's own flag (a sweep that changed no shift) is not evidence
enough by itself: on captures a metre apart it often cycles between nearby shifts for all
its sweeps while the headings are right (the sparse capture of indoor-0: median heading
error 2 degrees, none above 10, Procedure 1 not converged).

Ground truth is never read here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator, one_blas_thread, params_dict
from hierloc.aspects import AspectParams, build_aspects
from hierloc.compass import CompassParams, align_sequence, odometry_motion, wrap_angle
from hierloc.hmap import Aspect, BottomLevel, HierarchicalMap
from hierloc.localize.spinning import build_spinning
from hierloc.subspace import Eigenspace, fit_eigenspace
from hierloc.subspace.eigenspace import fix_signs
from hierloc.subspace.learning import LearningParams, robust_fill
from hierloc.subspace.robust import EigenspaceStack
from hierloc.subspace.robust_fast import ProjectionParams, inlier_errors, robust_project
from hierloc.topology import ForceParams, LoopParams, bottom_graph, flat_layout, same_place
from hierloc.topology import hierarchical_layout as _hier_layout

__all__ = ["BuildParams", "MIN_FRAMES", "build_map", "compass_consistency", "global_eigenspace",
           "map_warnings", "motion_headings", "aspect_errors", "own_errors"]

MIN_FRAMES = 6            # fewer cannot seed two hypotheses of seed_size = 3 images
FEW_FRAMES = 10           # below this a map is built, with a warning
MAX_TRANSITIONAL = 0.5    # more than this fraction of transitional frames: a warning
MAX_COMPASS_DISAGREEMENT = 0.2   # more than this fraction of frames off: a warning
SPREAD_FACTOR = 5.0       # theta1: one aspect leaving its frames' residuals above this
GLOBAL_EXACT = 3000       # frames up to which the global eigenspace is the batch PCA
GLOBAL_SUBSAMPLE = 2000   # frames of the start of the global eigenspace of a longer run
GLOBAL_ITERATIONS = 3     # block power iterations over all frames from that start
ROW_CHUNK = 1024          # rows per chunk when the images are streamed


@dataclass(frozen=True)
class BuildParams:
    """Parameters of every stage; the map stores them (``params`` in ``hierloc info``).

    min_global_dim : the global eigenspace has the total dimension of the aspects'
        eigenspaces (Štivec et al. Sect. 3.2), but at least this many (default 2; capped at
        frames - 1): it is also the reference the localizer aligns queries to, and a map whose
        aspects are all 0- or 1-dimensional would leave it a single eigenimage.
    compass_check : run the compass a second time over the reversed sequence and record how
        often the two disagree (default True; :func:`compass_consistency`).
    compass_tolerance_deg : a frame whose two headings differ by more than this disagrees
        (default 10 degrees, about five columns of a 192-column panorama).
    learning : how the aligned training images are learned
        (:class:`hierloc.subspace.learning.LearningParams`): ``plain`` as they are (default),
        ``robust`` with their outlying pixels replaced by the EM-PCA reconstruction first
        (Jogan et al. Sect. 3.1).
    """

    compass: CompassParams = field(default_factory=CompassParams)
    aspects: AspectParams = field(default_factory=AspectParams)
    force: ForceParams = field(default_factory=ForceParams)
    loop: LoopParams = field(default_factory=LoopParams)
    projection: ProjectionParams = field(default_factory=ProjectionParams)
    max_gap: int = 3
    calibration_frames: int = 400
    flat: bool = False
    flat_time_limit: float = 60.0
    min_global_dim: int = 2
    compass_check: bool = True
    compass_tolerance_deg: float = 10.0
    learning: LearningParams = field(default_factory=LearningParams)

    def __post_init__(self):
        v = self.min_global_dim
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise HierlocError(f"BuildParams: min_global_dim must be an integer >= 0, got {v!r}")
        if not isinstance(self.compass_check, bool):
            raise HierlocError(f"BuildParams: compass_check must be True or False, got "
                               f"{self.compass_check!r}")
        t = self.compass_tolerance_deg
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < 180:
            raise HierlocError(f"BuildParams: compass_tolerance_deg must be a number in "
                               f"(0, 180), got {t!r}")
        if not isinstance(self.learning, LearningParams):
            raise HierlocError(f"BuildParams: learning must be a LearningParams, got "
                               f"{self.learning!r}")

    def to_dict(self) -> dict:
        return params_dict(self)


def _align(images, params: CompassParams, rng, odometry, keep_aligned: bool = True):
    if odometry is None:
        return align_sequence(images, params, rng, keep_aligned=keep_aligned)
    dtheta, travel = odometry_motion(odometry)
    return align_sequence(images, params, rng, odometry_dtheta=dtheta, travel_azimuth=travel,
                          keep_aligned=keep_aligned)


def _backward_pass(images, odometry, params: CompassParams, rng) -> tuple[np.ndarray, bool]:
    """The compass over the reversed sequence (:func:`compass_consistency`): its headings in
    the forward order and whether its Procedure 1 converged.  A picklable task; one BLAS
    thread, so that it gives the same numbers wherever it runs."""
    with one_blas_thread():
        back = _align(np.asarray(images)[::-1], params, rng,
                      None if odometry is None else np.asarray(odometry)[::-1],
                      keep_aligned=False)
    return np.asarray(back.headings[::-1], np.float64), bool(back.converged)


def _consistency(headings, back_headings, back_converged: bool,
                 tolerance_deg: float) -> dict:
    d = wrap_angle(np.asarray(headings, np.float64) - np.asarray(back_headings, np.float64))
    e = np.abs(wrap_angle(d - np.angle(np.mean(np.exp(1j * d)))))
    deg = np.degrees(e)
    return {"compass_disagreement": float(np.mean(deg > tolerance_deg)),
            "compass_disagreement_deg": float(np.median(deg)),
            "compass_backward_converged": bool(back_converged)}


def compass_consistency(images, headings, odometry, params: CompassParams, rng,
                        tolerance_deg: float = 10.0) -> dict:
    """How well a second compass pass over the reversed sequence reproduces ``headings``.

    The compass (Štivec et al. Appendix A) aligns the first frames jointly and then tracks
    the heading frame by frame, so an error it makes propagates forward.  Run on the frames in
    reverse order (with the reversed odometry) it starts from the other end; on a sequence it
    can follow, both passes give the same headings up to one constant rotation, and where it
    cannot (consecutive frames of different places) they part.  With
    ``e_i = wrap(h_i - h'_i - c)``, ``c`` the circular mean of ``h - h'``, returns
    ``compass_disagreement`` (the fraction of frames with ``|e_i| > tolerance_deg``),
    ``compass_disagreement_deg`` (the median ``|e_i|``, degrees) and
    ``compass_backward_converged`` (Procedure 1 of the reversed pass).
    """
    back, converged = _backward_pass(images, odometry, params, rng)
    return _consistency(headings, back, converged, tolerance_deg)


def _row_mean(X: np.ndarray) -> np.ndarray:
    total = np.zeros(X.shape[1])
    for a in range(0, X.shape[0], ROW_CHUNK):
        total += np.asarray(X[a:a + ROW_CHUNK], np.float64).sum(axis=0)
    return total / X.shape[0]


def _project(X: np.ndarray, mean: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``(X - mean) @ V`` in chunks of ``ROW_CHUNK`` rows (no float64 copy of ``X``)."""
    out = np.zeros((X.shape[0], V.shape[1]))
    for a in range(0, X.shape[0], ROW_CHUNK):
        out[a:a + ROW_CHUNK] = (np.asarray(X[a:a + ROW_CHUNK], np.float64) - mean) @ V
    return out


def global_eigenspace(X: np.ndarray, dim: int) -> Eigenspace:
    """The global eigenspace of the images ``X`` (n, D) with ``dim`` eigenimages (Štivec et
    al. Sect. 3.2's baseline, and the reference the localizer aligns queries to).

    Up to ``GLOBAL_EXACT`` frames the batch PCA (:func:`hierloc.subspace.fit_eigenspace`).
    A longer run: the top ``dim`` eigenimages of an evenly spaced subsample of
    ``GLOBAL_SUBSAMPLE`` frames as the start, ``GLOBAL_ITERATIONS`` block power iterations
    ``V <- orth(C^T C V)`` over all centred frames C, then the Rayleigh-Ritz rotation (the
    eigenvectors of ``(C V)^T (C V)``): eigenvalues ``/ n`` as in the batch PCA, the training
    coefficients ``C V``.  Every pass over C is streamed in chunks, so it costs O(n D dim)
    time and O(D dim) memory besides the images, where the batch PCA of n > D frames needs
    the (D, D) covariance and its eigendecomposition; deterministic (no random start)."""
    X = np.asarray(X).reshape(X.shape[0], -1)
    n, D = X.shape
    if n <= GLOBAL_EXACT:
        return fit_eigenspace(X, dim=dim)
    dim = int(min(dim, n - 1, D))
    mean = _row_mean(X)
    sub = np.unique(np.round(np.linspace(0, n - 1, GLOBAL_SUBSAMPLE)).astype(np.int64))
    Zs = np.asarray(X[sub], np.float64) - mean
    w, V = np.linalg.eigh(Zs @ Zs.T)
    k = int(min(dim, np.count_nonzero(w > 1e-12 * max(float(w[-1]), 1e-300))))
    V = (Zs.T @ V[:, ::-1][:, :k]) / np.sqrt(w[::-1][:k])
    del Zs
    for _ in range(GLOBAL_ITERATIONS):
        V, _ = np.linalg.qr(V)
        W = np.zeros_like(V)
        for a in range(0, n, ROW_CHUNK):
            Z = np.asarray(X[a:a + ROW_CHUNK], np.float64) - mean
            W += Z.T @ (Z @ V)
        V = W
    V, _ = np.linalg.qr(V)
    B = _project(X, mean, V)
    lam, R = np.linalg.eigh(B.T @ B)
    lam, R = np.clip(lam[::-1], 0.0, None), R[:, ::-1]
    U, coeffs = fix_signs(V @ R, (B @ R).T)
    if k < dim:   # a subsample of lower rank: complete as the batch PCA does
        from hierloc.subspace.eigenspace import complete_basis

        U = complete_basis(U, dim - k)
        coeffs = np.concatenate([coeffs, _project(X, mean, U[:, k:]).T], axis=0)
        lam = np.concatenate([lam, np.zeros(dim - k)])
    return Eigenspace(mean, U, lam / n, coeffs)


class _Pending:
    """A task started on an executor (``result()`` waits), or run here at once."""

    def __init__(self, fn, args, executor=None, workers: int = 1):
        self._pool = self._future = None
        client = getattr(executor, "client", None)
        if client is not None:
            big = [client.scatter(a) if isinstance(a, np.ndarray) and a.nbytes > 1 << 20
                   else a for a in args]
            self._future = client.submit(fn, *big, pure=False)
        elif executor is None and workers > 1:
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(max_workers=1)
            self._future = self._pool.submit(fn, *args)
        else:
            self._value = fn(*args)

    def result(self):
        if self._future is None:
            return self._value
        try:
            return self._future.result()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)


def _fmt_frac(v: float) -> str:
    return f"{100.0 * v:.0f}%"


def map_warnings(hmap: HierarchicalMap) -> list[str]:
    """The ways ``hmap`` is degenerate, one ``"<cause>; <what to try>"`` string each (module
    docstring); empty for a sound map.  Reads only the finished map (its arrays and
    ``info``), so batch and online maps are checked alike; a check whose inputs a map does not
    record (e.g. the compass of an online map) is skipped."""
    out: list[str] = []
    n = int(hmap.frames.size)
    info = hmap.info if isinstance(hmap.info, dict) else {}
    dims = [a.dim for a in hmap.aspects]
    A = len(dims)
    if n < FEW_FRAMES:
        out.append(f"only {n} frames, too few for the method (at least {FEW_FRAMES}: every "
                   "aspect is an eigenspace fitted to several images); capture more frames of "
                   "the route")
    s_ref = info.get("image_noise_sigma2", info.get("noise_sigma2"))
    own = None if hmap.own_errors is None else np.asarray(hmap.own_errors, np.float64)
    if A == 1 and own is not None and s_ref and np.isfinite(own).any():
        spread = float(np.nanmedian(own)) / float(s_ref)
        if spread > SPREAD_FACTOR:
            out.append(f"one visual aspect for frames whose median residual in it is "
                       f"{spread:.0f} times the images' noise scale (the run spans several "
                       "visually different places that no eigenspace grouped); capture frames "
                       "closer together (a continuous drive) or more frames per place")
    total = int(np.sum(dims))
    gdim = int(np.asarray(hmap.global_basis).shape[1])
    if total < 2:
        out.append(f"the aspects' eigenspaces have {total} dimension{'s' * (total != 1)} in "
                   "total, too few to tell places apart inside an aspect; capture more frames "
                   "per place, or frames of more places")
    if gdim < 2:
        out.append(f"the global eigenspace has {gdim} dimension{'s' * (gdim != 1)} (the "
                   "baseline and the query compass need at least 2); capture more frames of "
                   "visually different places")
    trans = float(np.mean(np.asarray(hmap.aspect_of_frame) < 0)) if n else 0.0
    if trans > MAX_TRANSITIONAL:
        out.append(f"{_fmt_frac(trans)} of the frames are in transitional fields (no aspect "
                   "explains them clearly better than another); capture frames closer "
                   "together, or the route more than once")
    conv = info.get("compass_converged")
    dis = info.get("compass_disagreement")
    # with the two-pass check, Procedure 1's flag alone is no evidence (module docstring)
    bad = float(dis) > MAX_COMPASS_DISAGREEMENT if dis is not None else conv is False
    if bad:
        why = []
        if dis is not None:
            why.append(f"a pass over the reversed sequence disagrees on "
                       f"{_fmt_frac(float(dis))} of the frames by more than "
                       f"{float(info.get('compass_tolerance_deg', 10.0)):g} degrees")
        if conv is False:
            why.append("Procedure 1 on the first frames did not converge")
        out.append(f"the visual compass headings are unreliable ({', and '.join(why)}: "
                   "consecutive frames are probably different places, and the aspects are "
                   "built on the aligned images); capture a continuous drive, frames a few "
                   "decimetres apart, or record odometry with the frames")
    return out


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
              progress: bool = True, executor=None) -> HierarchicalMap:
    """Build the hierarchical map of a dataset's frames (one split, capture order).

    ``workers`` > 1: the reversed compass pass of the consistency check runs in a second
    process while the build goes on, and the bottom-level layouts in ``workers`` processes.
    ``executor`` (a :class:`hierloc.evaluate.executor.DaskExecutor`, or anything with
    ``map``): the independent parts run there instead, the reversed compass pass and the
    bottom-level layouts.  Every part draws from
    its own seeded stream and BLAS runs on one thread throughout, so the map is the same,
    byte for byte, wherever the parts run."""
    with one_blas_thread():
        return _build_map(dataset, params, seed, workers, progress, executor)


def _build_map(dataset, params, seed, workers, progress, executor) -> HierarchicalMap:
    params = BuildParams() if params is None else params
    if dataset.images is None or len(dataset) == 0:
        raise HierlocError(f"{dataset.root}: no images to build a map from")
    if len(dataset) < MIN_FRAMES:
        raise HierlocError(f"{dataset.root}: {len(dataset)} frames are too few to build a map "
                           f"(need at least {MIN_FRAMES})")
    rng = as_generator(seed)
    r_compass, r_aspects, r_layout, r_calib = rng.spawn(4)
    (r_check,) = rng.spawn(1)
    images = dataset.images
    n, h, w = images.shape
    timings: dict[str, float] = {}
    robust = params.learning.mode == "robust"
    stages = ["compass"] + ["robust learning"] * robust + [
        "aspects", "global eigenspace", "layout", "calibration"]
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
    # the reversed pass of the consistency check does not depend on the forward one: it
    # runs beside the build (another process, or the executor) and is compared at the end
    backward = _Pending(_backward_pass, (images, dataset.odometry, params.compass, r_check),
                        executor, workers) if params.compass_check else None
    comp = _align(images, params.compass, r_compass, dataset.odometry)
    done("compass", t0)
    aligned = comp.aligned
    learned = {"learning": params.learning.mode}
    if robust:
        # the outlying pixels of the aligned images replaced by their reconstruction: the
        # aspects, the global eigenspace, the calibration and the spinning images learn the
        # filled images
        t0 = stage("robust learning")
        fill = robust_fill(aligned, params.learning, copy=False)
        aligned = fill.images
        learned["learning_replaced"] = fill.share
        done("robust learning", t0)

    t0 = stage("aspects")
    asp = build_aspects(aligned, params.aspects, r_aspects)
    done("aspects", t0)

    X = aligned.reshape(n, -1)
    t0 = stage("global eigenspace")
    total_dim = int(min(max(1, int(asp.dims.sum()), params.min_global_dim), n - 1))
    glob = global_eigenspace(X, total_dim)
    done("global eigenspace", t0)

    # the reversed compass pass has run beside the stages so far; it is waited for here, so
    # that the bottom-level layouts find every worker free
    check = {}
    if backward is not None:
        t0 = time.perf_counter()
        check = _consistency(comp.headings, *backward.result(), params.compass_tolerance_deg)
        timings["compass_check_wait"] = time.perf_counter() - t0

    t0 = stage("layout")
    motion = motion_headings(comp.headings, dataset.odometry)
    aof = asp.aspect_of_frame
    # loop-closing candidates compare frames in the global eigenspace, whose dimension is
    # the sum of the aspects' (evaluation/layout_ablation.py: more of its candidates
    # lie within 0.5 m than in an aspect's own two or three dimensions)
    appearance = np.asarray(glob.coeffs, np.float64).T
    A = asp.n_aspects
    top_pos = np.zeros((A, 2))
    bottoms: list[BottomLevel] = []
    layout_info: dict = {}
    if not params.flat:
        hl = _hier_layout(aof, motion, appearance, params.force, r_layout, workers=workers,
                          loop=params.loop, max_gap=params.max_gap, executor=executor)
        top_pos[hl.graph.nodes] = hl.top.positions
        top_edges, top_head = hl.graph.edges, hl.graph.headings
        for a in range(A):
            mem = np.flatnonzero(aof == a)
            e, hd = bottom_graph(mem, motion, params.max_gap)
            lay = hl.bottom[a]
            # stored: the pairs that claim one place (topology.same_place; the longer ties
            # are recomputed from the global coefficients by topology.bottom_springs)
            bottoms.append(BottomLevel(lay.positions, e, hd, lay.merged,
                                       same_place(hl.loops[a], hl.loop_lengths.get(a))))
        layout_info = {"top_converged": bool(hl.top.converged),
                       "bottom_converged": int(sum(b.converged for b in hl.bottom.values())),
                       "layout_converged": {"top": bool(hl.top.converged), "bottom": [
                           bool(hl.bottom[a].converged) for a in range(A)]},
                       **{f"layout_{k}": float(v) for k, v in hl.timings.items()}}
        top_graph = hl.graph
    else:
        from hierloc.topology import top_level_graph

        fl = flat_layout(motion, appearance, params.force, r_layout,
                         time_limit=params.flat_time_limit, loop=params.loop,
                         aspect_of_frame=aof, max_gap=params.max_gap)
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
    # the eigenspace of spinning images (Jogan et al. Sect. 3.1) for localize --method spinning
    t0 = time.perf_counter()
    if robust:        # the filled images as captured: rolled back in place, and forth again
        _roll_rows(aligned, -np.rint(comp.shifts))
        spinning = build_spinning(aligned, comp.shifts).to_arrays()
        _roll_rows(aligned, np.rint(comp.shifts))
    else:
        spinning = build_spinning(images, comp.shifts).to_arrays()
    timings["spinning"] = time.perf_counter() - t0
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
        **check, **({"compass_tolerance_deg": float(params.compass_tolerance_deg)}
                    if check else {}),
        **learned,
        **_noise_info(asp.mes),
        "eta": float(asp.eta), "n_top_edges": int(len(top_graph.edges)),
        **{k: v for k, v in layout_info.items() if not isinstance(v, float)},
    }
    hmap = HierarchicalMap(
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
    hmap.spinning = spinning
    hmap.warnings = map_warnings(hmap)
    return hmap


def _roll_rows(images: np.ndarray, shifts) -> None:
    """Roll every image ``images[i]`` (n, H, W) by ``shifts[i]`` columns, in place."""
    for i, s in enumerate(np.asarray(shifts, np.int64)):
        if s:
            images[i] = np.roll(images[i], int(s), axis=1)


def _noise_info(mes) -> dict:
    """The noise scales of the aspects stage for ``info``: ``noise_sigma2`` (the threshold
    scale), ``noise_source``, ``image_noise_sigma2`` (the rotation change, measured on every
    image alone, which :func:`map_warnings` compares the frames' residuals with, whatever
    scale the thresholds used), and for information ``sequence_sigma2`` (the frame-to-frame
    change) and ``sensor_sigma2`` (the sensor noise)."""
    st = mes.stats
    out = {"noise_sigma2": float(mes.sigma2), "noise_source": str(st.get("noise_source", ""))}
    for key, name in (("sigma2_rotation", "image_noise_sigma2"),
                      ("sigma2_sequence", "sequence_sigma2"), ("sigma2_sensor", "sensor_sigma2")):
        if key in st:
            out[name] = float(st[key])
    return out
