"""Closed-loop point-to-point navigation in the simulator (Jogan et al. Sec. 4, Fig. 5).

Jogan et al. Sec. 4: the robot, placed at an arbitrary position, is sent to a goal given by a
previously acquired panorama; it "estimates his momentary position and orientation, then ...
the goal's position and determines the vector which points in its directions.  He then moves
for 70cm in the direction of the goal and again performs localization", in static and in
dynamic conditions (occlusions, illumination change), with the robust features off and on.

Here, per world: simulate its training run, build the hierarchical map, choose start-goal
pairs (goal = a training frame, its panorama the goal image; start = a pose near the training
path at least ``min_separation`` m away, facing anywhere) and loop:

1. render the panorama at the robot's true pose (:func:`hierloc.sim.render_panorama`, sensor
   noise); in the ``harsh`` condition cover ``harsh.occlusion`` of it with random rectangles and
   change its illumination (:func:`hierloc.sim.occlude`, :func:`hierloc.sim.illuminate`);
2. localize: :meth:`hierloc.localize.Localizer.step` with the (noisy) odometry increment of
   the last move; ``plain`` = global eigenspace, plain projection, plain compass; ``robust`` =
   the filter (robust projections into the aspects, robust compass, odometry);
3. the direction to the goal, from the map only: global route selection over the top level
   (:meth:`~hierloc.hmap.HierarchicalMap.route`), then the shortest path through the route's
   aspects over their bottom-level graphs (the graph of
   :meth:`~hierloc.hmap.HierarchicalMap.local_path`: consecutive and merged nodes, plus the
   loop candidates) joined by the training sequence between aspects; each hop's displacement
   is the training odometry step between its two frames rotated into the map frame by the
   compass heading (merged nodes: none); the homing vector points at the frame ``step``
   metres ahead on that path (or at the goal when it is nearer), relative to the estimated
   heading.  Where an aspect's bottom-level graph falls apart into visits that loop closing
   did not merge, each visit is linked to its nearest visit in appearance, but only where the
   two views look as alike as neighbouring training frames of the aspect do (90th percentile
   of its consecutive-frame distances; steps whose plan used such a link are counted as
   ``fallbacks``): an ungated link can join frames metres apart as one place, and the robot
   then shuttles between its two ends;
4. turn and move ``step`` (0.7) m, or the estimated remaining distance when it is shorter
   (true motion with noise, stopped short of walls); odometry reports it with noise;
5. the final approach (``approach``): the plan's positions are training frames, so it cannot see a
   robot beside the training path or on the neighbouring pass of a revisit.  So the current panorama
   is also compared directly with the goal panorama (:class:`GoalView`: the goal's coefficients in
   the global eigenspace against the current ones, plain or robust projection after the compass
   alignment), the distance converted into metres with the slope measured on the map around the goal
   (:func:`goal_slope`).  When that range is below ``approach.radius`` and the plan agrees that the
   goal is near, the robot leaves the plan: it moves toward the goal by the plan's direction, probes
   ``approach.probe`` m sideways, and from then on moves to the goal fitted to all ranges measured
   so far at their dead-reckoned (odometry) positions (:func:`fit_goal`), at most ``approach.jump``
   m a move, until it arrives (the range below ``approach.arrive``, or the fitted goal that near and
   the range below ``approach.close``), or has made ``approach.steps`` moves (stop there), or the
   range exceeds ``approach.exit`` (back to the plan);

Without the approach (or before it), the robot stops when it is localized at the goal frame or
the plan estimates the goal within ``arrive`` m; at most ``max_steps`` moves.  Reported: the
final true distance to the goal per run, why it stopped, and per stop the phase, the direct
range and (scored with the ground truth) the matched frame's error and the compass heading's
error; the path drawn like Fig. 5 (true stop points numbered, the matched training positions
with the same numbers).  Ground truth is used only to render, to score and to draw, never to
steer or to stop.
"""

from __future__ import annotations

import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError
from hierloc._validate import Checker
from hierloc.angles import wrap_angle
from hierloc.evaluate.common import jsonable, rng_of
from hierloc.evaluate.executor import Executor, LocalExecutor, task_seed
from hierloc.hmap import connected_components, shortest_path
from hierloc.subspace.learning import LEARNING_MODES

__all__ = ["HomingParams", "run_homing", "homing_task", "frame_path", "homing_vector",
           "goal_slope", "GoalView", "fit_goal", "plot_homing", "write_homing_figures"]

CONDITIONS = ("clean", "harsh")
MODES = ("plain", "robust")


@dataclass(frozen=True)
class HarshParams:
    """The harsh condition's perturbation of every rendered panorama (Jogan et al. Sec. 4,
    "dynamic conditions").

    occlusion : fraction covered by random rectangles (:func:`hierloc.sim.occlude`; default
        0.3).
    gain, gradient, shadows : the illumination change (:func:`hierloc.sim.illuminate`;
        defaults (0.85, 0.95), 0.1, 1).
    """

    occlusion: float = 0.3
    gain: tuple = (0.85, 0.95)
    gradient: float = 0.1
    shadows: int = 1

    def __post_init__(self):
        c = Checker("HarshParams", self)
        c.number("occlusion", 0, 1, hi_open=True)


@dataclass(frozen=True)
class MotionErrorParams:
    """The noise of the simulated robot's moves and of its odometry.

    turn : true turn noise, standard deviation in rad (default 0.03).
    dist : true distance noise, as a fraction of the commanded distance (default 0.03).
    odo : noise of the reported odometry increments (fraction of the distance, rad of the
        turn; default 0.02).
    """

    turn: float = 0.03
    dist: float = 0.03
    odo: float = 0.02

    def __post_init__(self):
        c = Checker("MotionErrorParams", self)
        for name in ("turn", "dist", "odo"):
            c.number(name, 0)


@dataclass(frozen=True)
class ApproachParams:
    """The final approach by direct comparison with the goal panorama (module docstring,
    step 5).

    enabled : approach the goal by direct comparison (default True; False: stop on the plan).
    radius : enter the approach when the direct estimate of the remaining distance is below
        this and the plan agrees the goal is near, m (default 0.6).
    exit : leave it (back to the plan) when the direct estimate exceeds this, m (default 1.2).
    arrive, close : arrived when the direct estimate is below ``arrive`` (default 0.05 m), or
        the fitted goal is that near and the direct estimate below ``close`` (default 0.12 m).
    jump : longest move of the approach, m (default 0.5).
    probe : the sideways probe, m (default 0.15).
    steps : moves of one approach at most (default 12).
    """

    enabled: bool = True
    radius: float = 0.6
    exit: float = 1.2
    arrive: float = 0.05
    close: float = 0.12
    jump: float = 0.5
    probe: float = 0.15
    steps: int = 12

    def __post_init__(self):
        c = Checker("ApproachParams", self)
        c.boolean("enabled")
        for name in ("radius", "exit", "arrive", "close", "jump", "probe"):
            c.number(name, 0, lo_open=True)
        c.integer("steps", 3)
        if self.exit <= self.radius:
            c.fail("exit", f"> radius ({self.radius})")


@dataclass(frozen=True)
class HomingParams:
    """Parameters of the homing runs (module docstring).

    seed : simulation, build, pairs and noise (default 0).
    pairs : start-goal pairs per condition (default 3).
    step : move length, m (default 0.7, Jogan et al. Sec. 4).
    max_steps : moves at most (default 40).
    success_radius : a run succeeds within this final distance, m (default 0.3).
    arrive : stop when the estimated remaining distance is below this, m (default 0.15).
    min_separation, max_separation : true start-goal distance, m (defaults 3 and 8).
    robust_method : localization with the robust features on (default ``"filter"``).
    learning : how the map built here learns its training images, ``"plain"`` (default) or
        ``"robust"`` (passers-by replaced by their reconstruction,
        :mod:`hierloc.subspace.learning`; Jogan et al. Sect. 3.1); a map given to
        :func:`run_homing` is used as it is.
    illumination : the robust localization's lighting correction: ``"model"`` (what the map
        records, ``hierloc build --illumination``; the default), ``"none"`` or ``"filtered"``
        (every view's light fitted robustly on the filtered view and divided out,
        :mod:`hierloc.localize.illumination`; Jogan et al. Sect. 3.2).
    conditions : of ``("clean", "harsh")`` (default both).
    modes : of ``("plain", "robust")`` (default both).
    harsh : the harsh condition's perturbation, a :class:`HarshParams`.
    motion : the noise of the moves and of the odometry, a :class:`MotionErrorParams`.
    approach : the final approach, an :class:`ApproachParams`.
    """

    seed: int = 0
    pairs: int = 3
    step: float = 0.7
    max_steps: int = 40
    success_radius: float = 0.3
    arrive: float = 0.15
    min_separation: float = 3.0
    max_separation: float = 8.0
    robust_method: str = "filter"
    learning: str = "plain"
    illumination: str = "model"
    conditions: tuple = field(default=CONDITIONS)
    modes: tuple = field(default=MODES)
    harsh: HarshParams = field(default_factory=HarshParams)
    motion: MotionErrorParams = field(default_factory=MotionErrorParams)
    approach: ApproachParams = field(default_factory=ApproachParams)

    def __post_init__(self):
        c = Checker("HomingParams", self)
        c.integer("seed", 0)
        c.integer("pairs", 1)
        c.integer("max_steps", 1)
        for name in ("step", "success_radius", "arrive", "min_separation", "max_separation"):
            c.number(name, 0, lo_open=True)
        if self.max_separation <= self.min_separation:
            c.fail("max_separation", f"> min_separation ({self.min_separation})")
        for name, known in (("conditions", CONDITIONS), ("modes", MODES)):
            v = getattr(self, name)
            if not isinstance(v, (tuple, list)) or not set(v) <= set(known):
                c.fail(name, "a tuple of " + ", ".join(repr(k) for k in known))
        if self.learning not in LEARNING_MODES:
            c.fail("learning", " or ".join(repr(m) for m in LEARNING_MODES))
        if self.illumination not in ("model", "none", "filtered"):
            c.fail("illumination", "'model', 'none' or 'filtered'")
        c.instance("harsh", HarshParams)
        c.instance("motion", MotionErrorParams)
        c.instance("approach", ApproachParams)

    @classmethod
    def from_dict(cls, d: dict) -> HomingParams:
        """The inverse of :func:`dataclasses.asdict` (a task's or a report's ``params``)."""
        parts = {"harsh": HarshParams, "motion": MotionErrorParams, "approach": ApproachParams}
        kw = {k: (parts[k](**v) if k in parts and isinstance(v, dict) else v)
              for k, v in d.items()}
        for k in ("conditions", "modes"):
            if isinstance(kw.get(k), list):
                kw[k] = tuple(kw[k])
        return cls(**kw)


# ---------------------------------------------------------------------------- planning


class _FrameGraph:
    """The map's planning graph at frame level, in metres (module docstring, step 3).

    Nodes: training frames (positions in ``hmap.frames``).  Edges: every aspect's bottom-level
    edges (the graph of ``HierarchicalMap.local_path``) and its merged and loop-candidate pairs,
    the training sequence through transitional frames between aspects, and, where an aspect's
    bottom-level graph falls apart into separate visits, one appearance link per visit to its
    nearest other visit (the pair of members with the closest coefficients).  Merged,
    loop-candidate and appearance links join two views of one place: no displacement.
    """

    APPEARANCE_QUANTILE = 0.9

    def __init__(self, hmap):
        self.hmap = hmap
        self.rejected = 0
        n = int(hmap.frames.size)
        self.n = n
        od = np.asarray(hmap.odometry, float)
        h = np.asarray(hmap.headings, float)
        rows = hmap.frames
        pos_of_row = {int(r): p for p, r in enumerate(rows)}
        self.adj: dict[int, list] = {k: [] for k in range(n)}
        self.zero: set = set()
        self.appearance: set = set()

        def disp(p, q):
            d = od[q, :2] - od[p, :2]
            r = h[p] - od[p, 2]
            c, s = np.cos(r), np.sin(r)
            return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])

        self.disp = disp

        def add(p, q, zero=False):
            p, q = int(p), int(q)
            if p == q:
                return
            w = 1e-6 if zero else float(np.hypot(*disp(p, q))) + 1e-6
            self.adj[p].append((q, w))
            self.adj[q].append((p, w))
            if zero:
                self.zero.add((min(p, q), max(p, q)))

        aof = np.asarray(hmap.aspect_of_frame)
        self.aof = aof
        for asp, bl in zip(hmap.aspects, hmap.bottom, strict=True):
            mem = np.array([pos_of_row[int(r)] for r in asp.members], dtype=np.int64)
            k = mem.size
            links = []
            for arr, zero in ((bl.edges, False), (bl.merged, True), (bl.loop_pairs, True)):
                for u, v in np.asarray(arr, dtype=np.int64).reshape(-1, 2):
                    add(mem[u], mem[v], zero)
                    links.append((int(u), int(v)))
            comp = connected_components(k, np.array(links, dtype=np.int64).reshape(-1, 2))
            labels = np.unique(comp)
            if labels.size > 1:
                C = np.asarray(asp.coeffs, float)
                e = np.asarray(bl.edges, dtype=np.int64).reshape(-1, 2)
                cons = np.linalg.norm(C[e[:, 0]] - C[e[:, 1]], axis=1) if e.size else None
                # a visit is linked to another only where two of their views look as alike
                # as neighbouring training frames do (the 90th percentile of the aspect's
                # consecutive-frame distances); otherwise the training sequence joins them
                gate = (float(np.quantile(cons, self.APPEARANCE_QUANTILE))
                        if cons is not None and cons.size else -np.inf)
                for lab in labels:
                    inside, outside = np.flatnonzero(comp == lab), np.flatnonzero(comp != lab)
                    d = np.linalg.norm(C[inside][:, None] - C[outside][None], axis=2)
                    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
                    if d[i, j] > gate:
                        self.rejected += 1
                        continue
                    p, q = int(mem[inside[i]]), int(mem[outside[j]])
                    add(p, q, zero=True)
                    self.appearance.add((min(p, q), max(p, q)))
        nt = np.flatnonzero(aof >= 0)
        for p, q in zip(nt[:-1], nt[1:], strict=True):
            if aof[p] != aof[q] or q - p > 1:
                for k in range(int(p), int(q)):
                    add(k, k + 1)

    def path(self, s: int, g: int, allowed=None) -> list[int] | None:
        try:
            return shortest_path(self.adj, s, g, "start to goal", allowed)
        except HierlocError:
            return None

    def hops(self, path: list[int]) -> np.ndarray:
        out = np.zeros((max(len(path) - 1, 0), 2))
        for k, (p, q) in enumerate(zip(path[:-1], path[1:], strict=True)):
            if (min(p, q), max(p, q)) not in self.zero:
                out[k] = self.disp(p, q)
        return out


_GRAPHS: dict = {}


def _graph(hmap) -> _FrameGraph:
    key = id(hmap)
    if key not in _GRAPHS or _GRAPHS[key].hmap is not hmap:
        _GRAPHS.clear()
        _GRAPHS[key] = _FrameGraph(hmap)
    return _GRAPHS[key]


def frame_path(hmap, start_pos: int, goal_pos: int) -> tuple[list[int], bool]:
    """Positions (into ``hmap.frames``) from ``start_pos`` to ``goal_pos``: global route
    selection over the top level (``HierarchicalMap.route``), then the shortest path in metres
    through the route's aspects on the frame graph (:class:`_FrameGraph`).  Returns (path,
    used_appearance_links)."""
    G = _graph(hmap)
    aof = G.aof
    s, g = int(start_pos), int(goal_pos)
    allowed = None
    if aof[s] >= 0 and aof[g] >= 0:
        try:
            route = set(hmap.route(int(aof[s]), int(aof[g])))
            allowed = (aof < 0) | np.isin(aof, list(route))
        except HierlocError:
            allowed = None
    path = G.path(s, g, allowed)
    if path is None:
        path = G.path(s, g, None)
    if path is None:
        raise HierlocError(f"no path from training frame {hmap.frames[s]} to "
                           f"{hmap.frames[g]} in the map")
    used = any((min(p, q), max(p, q)) in G.appearance for p, q in zip(path[:-1], path[1:],
                                                                       strict=True))
    return path, used


def homing_vector(hmap, start_pos: int, goal_pos: int, step: float) -> dict:
    """Direction (map frame, rad), move length (m) and estimated remaining distance (m) from
    the matched frame toward the goal frame."""
    path, fb = frame_path(hmap, start_pos, goal_pos)
    hops = _graph(hmap).hops(path)
    if hops.shape[0] == 0:
        return {"direction": 0.0, "move": 0.0, "remaining": 0.0, "path": path,
                "fallback": fb}
    cum = np.cumsum(hops, axis=0)
    length = np.cumsum(np.hypot(*hops.T))
    remaining = float(np.hypot(*cum[-1]))
    k = int(np.searchsorted(length, step))
    if k >= len(length):
        vec, move = cum[-1], remaining
    else:
        vec, move = cum[k], step
    return {"direction": float(np.arctan2(vec[1], vec[0])), "move": float(min(move, step)),
            "remaining": remaining, "path": path, "fallback": fb}


# ---------------------------------------------------------------------------- final approach


def goal_slope(hmap, goal_pos: int, window: int = 10, near=(0.1, 0.8)) -> float:
    """Appearance distance per metre around the goal, from the map alone: the median over the
    training frames within ``window`` frames of the goal and ``near`` metres of training
    odometry from it of ``|c_j - c_goal| / |odo_j - odo_goal|`` (global eigenspace
    coefficients); the median over consecutive frames of the whole run where none qualifies."""
    C = np.asarray(hmap.global_coeffs, float)
    od = np.asarray(hmap.odometry, float)[:, :2]
    g = int(goal_pos)
    j = np.arange(max(g - window, 0), min(g + window + 1, C.shape[0]))
    dm = np.hypot(*(od[j] - od[g]).T)
    ok = (dm >= near[0]) & (dm <= near[1])
    if ok.any():
        return float(np.median(np.linalg.norm(C[j[ok]] - C[g], axis=1) / dm[ok]))
    dm = np.hypot(*np.diff(od, axis=0).T)
    dc = np.linalg.norm(np.diff(C, axis=0), axis=1)
    ok = dm > 1e-6
    if not ok.any():
        raise HierlocError("the map's training odometry does not move")
    return float(np.median(dc[ok] / dm[ok]))


class GoalView:
    """The goal panorama compared directly with the current one (module docstring, step 5).

    Both in the map's global eigenspace: the goal's training coefficients against the current
    panorama as the localizer saw it (:attr:`hierloc.localize.Localizer.view`, its lighting
    corrected when the localizer corrects it) rolled to the map's reference heading (the
    localizer's compass heading) and projected plainly (``robust=False``) or robustly
    (:func:`hierloc.subspace.robust_fast.robust_project`, the robust features on).
    :meth:`metres` turns the distance into metres with :func:`goal_slope`.
    """

    def __init__(self, localizer, goal_pos: int, robust: bool, rng):
        m = localizer.model
        self.model = m
        self.robust = bool(robust)
        self.rng = rng
        self.projection = localizer.params.projection
        self.goal = np.asarray(m.g_coeffs[int(goal_pos)], float)
        self.slope = max(goal_slope(localizer.map, goal_pos), 1e-9)

    def distance(self, image, heading: float) -> float:
        from hierloc.compass import shift_from_heading
        from hierloc.subspace.robust_fast import robust_project

        m = self.model
        shift = int(round(float(shift_from_heading(heading, m.shape[1]))))
        x = np.roll(np.asarray(image, np.float32), shift, axis=1).reshape(-1)
        if self.robust:
            c = robust_project(x, m.g_stack, self.rng, self.projection).coeffs[0]
        else:
            c = (x - m.g_mean) @ m.g_basis
        return float(np.linalg.norm(np.asarray(c, float) - self.goal))

    def metres(self, d: float) -> float:
        return float(d) / self.slope


def fit_goal(points, ranges, prior, prior_sigma: float = 0.5, floors=None,
             res: float = 0.02, margin: float = 0.4, reach: float = 1.5) -> np.ndarray:
    """Where the goal is, from ranges measured by appearance (module docstring, step 5).

    ``points`` (n, 2): where the robot compared its view with the goal (dead-reckoned, m);
    ``ranges`` (n,): the direct estimates of the distance to the goal there (m); ``prior``
    (2,): the first guess.  Model ``range_i = sqrt(|p_i - g|^2 + c^2)`` (a floor ``c`` from
    the noise of the comparison, one of ``floors``), weighted least squares with
    ``sigma_i = 0.03 + 0.15 range_i`` plus a Gaussian prior of ``prior_sigma`` on ``g``;
    minimized over a grid of ``res`` m around the last point (all candidates at once)."""
    P = np.asarray(points, float).reshape(-1, 2)
    r = np.asarray(ranges, float).reshape(-1)
    prior = np.asarray(prior, float).reshape(2)
    if P.shape[0] != r.size or r.size == 0:
        raise HierlocError(f"fit_goal: {P.shape[0]} points and {r.size} ranges")
    floors = np.linspace(0.0, 0.08, 5) if floors is None else np.asarray(floors, float)
    half = min(float(r[-1]) + margin, reach)
    ax = np.arange(-half, half + res / 2, res)
    G = P[-1] + np.stack(np.meshgrid(ax, ax, indexing="ij"), axis=-1).reshape(-1, 2)
    rho2 = ((G[:, None, :] - P[None]) ** 2).sum(-1)                       # (M, n)
    model = np.sqrt(rho2[:, None, :] + floors[None, :, None] ** 2)       # (M, F, n)
    sig = 0.03 + 0.15 * r
    sse = (((r[None, None] - model) / sig[None, None]) ** 2).sum(-1).min(axis=1)
    cost = sse + ((G - prior) ** 2).sum(-1) / prior_sigma ** 2
    return G[int(np.argmin(cost))]


class _Approach:
    """State of one final approach: dead-reckoned points (odometry, a frame anchored at the
    compass heading where it began), their direct range estimates and the goal's fit."""

    def __init__(self, direction: float, heading: float, p: ApproachParams):
        self.p = p
        self.u0 = float(direction)      # first direction (map frame at the start)
        self.phi = float(heading)       # robot heading in the approach frame
        self.xy = np.zeros(2)
        self.points: list = []
        self.ranges: list = []
        self.prior = None
        self.goal = None
        self.moves = 0

    def observe(self, r: float) -> None:
        self.points.append(self.xy.copy())
        self.ranges.append(float(r))
        if self.prior is None:
            self.prior = self.xy + r * np.array([np.cos(self.u0), np.sin(self.u0)])
        if len(self.points) >= 3:
            self.goal = fit_goal(self.points, self.ranges, self.prior)

    def arrived(self) -> bool:
        """The view matches the goal's (range below ``arrive``), or the fit puts the goal
        that near and the range is below ``close``."""
        p, r = self.p, self.ranges[-1]
        if r < p.arrive:
            return True
        return self.goal is not None and r < p.close and \
            float(np.hypot(*(self.goal - self.xy))) < p.arrive

    def next_move(self) -> tuple[float, float]:
        """(direction in the approach frame, length) of the next move."""
        p = self.p
        n = len(self.points)
        r = self.ranges[-1]
        if n == 1:
            return self.u0, float(np.clip(r, p.probe, p.jump))
        if n == 2:
            # sideways, to the side the ranges so far put the goal (left without evidence)
            d = self.points[1] - self.points[0]
            base = float(np.arctan2(d[1], d[0])) if np.hypot(*d) > 1e-9 else self.u0
            guess = fit_goal(self.points, self.ranges, self.prior) - self.xy
            side = np.sign(np.cos(base) * guess[1] - np.sin(base) * guess[0]) or 1.0
            return base + side * np.pi / 2, p.probe
        v = self.goal - self.xy
        return float(np.arctan2(v[1], v[0])), float(min(np.hypot(*v), p.jump))

    def moved(self, d_meas: float, t_meas: float) -> None:
        self.phi += t_meas
        self.xy = self.xy + d_meas * np.array([np.cos(self.phi), np.sin(self.phi)])
        self.moves += 1


# ---------------------------------------------------------------------------- one run


def _move(world, pose, turn, dist, rng, p: HomingParams):
    """True motion: turn, then ``dist`` m ahead (noisy), stopped 0.15 m short of walls."""
    th = pose[2] + turn + rng.normal(0, p.motion.turn)
    d = max(0.0, dist * (1 + rng.normal(0, p.motion.dist)))
    n = max(1, int(np.ceil(d / 0.05)))
    ts = np.linspace(0, d, n + 1)[1:]
    pts = pose[:2][None] + ts[:, None] * np.array([np.cos(th), np.sin(th)])[None]
    ok = world.clearance(pts) >= 0.15
    bad = np.flatnonzero(~ok)
    reach = d if bad.size == 0 else (0.0 if bad[0] == 0 else float(ts[bad[0] - 1]))
    new = np.array([pose[0] + reach * np.cos(th), pose[1] + reach * np.sin(th), wrap_angle(th)])
    true_turn = wrap_angle(th - pose[2])
    return new, reach, true_turn


def _map_offset(hmap) -> float | None:
    """Rotation of the map frame against the world (compass heading - true heading, circular
    mean over the training frames): for scoring heading errors only; None for a map whose
    ground truth is position only (no theta: the heading errors are then not measured)."""
    from hierloc.data.dataset import has_heading

    if not has_heading(hmap.truth):
        return None
    d = np.asarray(hmap.headings, float) - np.asarray(hmap.truth, float)[:, 2]
    return float(np.angle(np.mean(np.exp(1j * d))))


def homing_task(task: dict) -> dict:
    """One closed-loop run: condition, mode, pair (a picklable task)."""
    from hierloc.localize import AlignParams, LocalizeParams, Localizer
    from hierloc.sim import get_world, illuminate, occlude, render_panorama

    p = HomingParams.from_dict(task["params"])
    hmap = task["map"]
    world = get_world(task["world"])
    ci, mi, k = CONDITIONS.index(task["condition"]), MODES.index(task["mode"]), task["pair"]
    rng = rng_of(task_seed(p.seed, 6, ci, mi, k))
    r_render, r_perturb, r_motion, r_odo, r_loc = rng.spawn(5)
    robust = task["mode"] != "plain"
    if not robust:
        loc = Localizer(hmap, "global", rng=r_loc,
                        params=LocalizeParams(align=AlignParams(align_robust=False)))
    else:
        loc = Localizer(hmap, p.robust_method, rng=r_loc, params=LocalizeParams(),
                        illumination=p.illumination)
    pose = np.asarray(task["start"], float)
    goal_pos = int(task["goal_pos"])
    truth = np.asarray(hmap.truth, float)
    goal_xy = truth[goal_pos, :2]
    view = GoalView(loc, goal_pos, robust, r_loc.spawn(1)[0]) if p.approach.enabled else None
    offset = _map_offset(hmap)
    pos_of_row = {int(r): q for q, r in enumerate(hmap.frames)}
    inc = None
    stops, est_xy, matched, fallbacks = [], [], [], 0
    phases, direct, loc_err, head_err = [], [], [], []
    approach: _Approach | None = None
    approaches, approach_moves = 0, 0
    arrived, reason = False, "max_steps"
    for step in range(p.max_steps + 1):
        img = render_panorama(world, *pose, size=tuple(hmap.image_shape), rng=r_render)
        if task["condition"] == "harsh":
            img = occlude(img, p.harsh.occlusion, r_perturb, "const")[0]
            img = illuminate(img, r_perturb, gain=p.harsh.gain, gradient=p.harsh.gradient,
                             shadows=p.harsh.shadows)
        est = loc.step(img, inc)
        mpos = pos_of_row[int(est.matched_frame)]
        stops.append(pose.tolist())
        est_xy.append(truth[mpos, :2].tolist())
        matched.append(int(est.matched_frame))
        # scoring only (ground truth): the matched frame's and the compass's errors
        loc_err.append(float(np.hypot(*(truth[mpos, :2] - pose[:2]))))
        head_err.append(None if offset is None else wrap_angle(est.heading - offset - pose[2]))
        # the goal is compared with the view as the localizer saw it (its light corrected)
        r_dir = view.metres(view.distance(loc.view, est.heading)) if view is not None else None
        direct.append(r_dir)
        if approach is not None and (r_dir > p.approach.exit
                                     or approach.moves >= p.approach.steps):
            if r_dir <= p.approach.exit:       # out of moves near the goal: stop here
                arrived, reason = True, "approach_steps"
                phases.append("approach")
                break
            approach = None                    # lost the goal's view: back to the plan
        hv = None if mpos == goal_pos else homing_vector(hmap, mpos, goal_pos, p.step)
        if approach is None and r_dir is not None and r_dir < p.approach.radius and \
                (hv is None or hv["remaining"] < p.approach.radius + p.step):
            direction = est.heading if hv is None or hv["remaining"] <= 0 else hv["direction"]
            approach = _Approach(direction, est.heading, p.approach)
            approaches += 1
        phases.append("plan" if approach is None else "approach")
        if approach is not None:
            approach.observe(r_dir)
            if approach.arrived():
                arrived, reason = True, "approach"
                break
            if step == p.max_steps:
                break
            direction, length = approach.next_move()
            turn = wrap_angle(direction - approach.phi)
        else:
            if hv is None:
                arrived, reason = True, "goal_frame"
                break
            fallbacks += int(hv["fallback"])
            if hv["remaining"] < p.arrive:
                arrived, reason = True, "arrive"
                break
            if step == p.max_steps:
                break
            turn = wrap_angle(hv["direction"] - est.heading)
            length = hv["move"]
        pose_new, reach, true_turn = _move(world, pose, turn, length, r_motion, p)
        d_meas = reach * (1 + r_odo.normal(0, p.motion.odo))
        t_meas = true_turn + r_odo.normal(0, p.motion.odo)
        inc = (d_meas * np.cos(t_meas), d_meas * np.sin(t_meas), t_meas)
        if approach is not None:
            approach.moved(d_meas, t_meas)
            approach_moves += 1
        pose = pose_new
    final = float(np.hypot(*(pose[:2] - goal_xy)))
    return {"condition": task["condition"], "mode": task["mode"], "pair": k,
            "start": list(map(float, task["start"])), "goal_frame": int(hmap.frames[goal_pos]),
            "goal_xy": goal_xy.tolist(), "steps": len(stops) - 1, "arrived": arrived,
            "stop_reason": reason, "final_distance": final,
            "success": bool(final <= p.success_radius), "stops": stops, "estimated": est_xy,
            "matched": matched, "fallbacks": fallbacks, "phases": phases,
            "direct_range": direct, "approaches": approaches, "approach_moves": approach_moves,
            "matched_error": loc_err, "heading_error": head_err}


# ---------------------------------------------------------------------------- the runs


def _pairs(hmap, world, p: HomingParams) -> list[dict]:
    rng = rng_of(task_seed(p.seed, 5))
    truth = np.asarray(hmap.truth, float)
    aof = np.asarray(hmap.aspect_of_frame)
    sizes = np.bincount(aof[aof >= 0], minlength=hmap.n_aspects)
    goals = np.flatnonzero((aof >= 0) & (sizes[np.maximum(aof, 0)] >= 5))
    out = []
    for _ in range(200 * p.pairs):
        if len(out) == p.pairs:
            break
        g = int(rng.choice(goals))
        d = np.hypot(*(truth[:, :2] - truth[g, :2]).T)
        cand = np.flatnonzero((d >= p.min_separation) & (d <= p.max_separation))
        if cand.size == 0:
            continue
        s = int(rng.choice(cand))
        nb = truth[min(s + 1, len(truth) - 1), :2] - truth[max(s - 1, 0), :2]
        normal = np.array([-nb[1], nb[0]]) / max(np.hypot(*nb), 1e-9)
        xy = truth[s, :2] + rng.uniform(-0.25, 0.25) * normal
        if world.clearance(xy[None])[0] < 0.3:
            xy = truth[s, :2]
        out.append({"start": [float(xy[0]), float(xy[1]), float(rng.uniform(-np.pi, np.pi))],
                    "goal_pos": g})
    if len(out) < p.pairs:
        raise HierlocError(f"could not find {p.pairs} start-goal pairs {p.min_separation}-"
                           f"{p.max_separation} m apart on the training path")
    return out


def run_homing(world: str, params: HomingParams | None = None,
               executor: Executor | None = None, progress=None, hmap=None) -> dict:
    """Simulate, build (unless ``hmap`` is given: a map of the world's training run), and run
    every (condition, mode, pair); returns the report document."""
    from hierloc.build import BuildParams, build_map
    from hierloc.data import read_dataset
    from hierloc.sim import get_world, simulate
    from hierloc.subspace.learning import LearningParams

    params = HomingParams() if params is None else params
    say = progress or (lambda s: None)
    w = get_world(world)        # a named world or FAMILY-N; one line naming both otherwise
    if hmap is None:
        say(f"homing: simulating the {world} training run and building its map ...")
        run = simulate(world, seed=params.seed, n_test=2)
        with tempfile.TemporaryDirectory(prefix="hierloc-homing-") as tmp:
            run.select("train").write(Path(tmp) / world)
            ds = read_dataset(Path(tmp) / world)
            bp = BuildParams(learning=LearningParams(mode=params.learning))
            hmap = build_map(ds, bp, seed=params.seed, progress=False)
    if hmap.truth is None or hmap.odometry is None:
        raise HierlocError("homing needs a map with ground truth and odometry")
    pairs = _pairs(hmap, w, params)
    pd = asdict(params)
    tasks = [{"params": pd, "map": hmap, "world": world, "condition": c, "mode": m, "pair": k,
              **pr} for c in params.conditions for m in params.modes
             for k, pr in enumerate(pairs)]
    ex = executor if executor is not None else LocalExecutor(1)
    say(f"homing: {len(tasks)} runs ({len(params.conditions)} conditions x "
        f"{len(params.modes)} modes x {params.pairs} pairs) on {ex.describe()}")
    runs = ex.map(homing_task, tasks, desc="homing" if progress else None)
    summary = {}
    for c in params.conditions:
        for m in params.modes:
            rs = [r for r in runs if r["condition"] == c and r["mode"] == m]
            fd = [r["final_distance"] for r in rs]
            summary[f"{c}/{m}"] = {"runs": len(rs), "median_final_distance": float(np.median(fd)),
                                   "mean_final_distance": float(np.mean(fd)),
                                   "success_rate": float(np.mean([r["success"] for r in rs])),
                                   "mean_steps": float(np.mean([r["steps"] for r in rs]))}
    return jsonable({"kind": "homing", "reproduces": "Jogan et al. Sec. 4, Fig. 5",
                     "world": world, "params": pd, "n_training_frames": int(hmap.frames.size),
                     "n_aspects": int(hmap.n_aspects),
                     "heading_measured": _map_offset(hmap) is not None,
                     "training_xy": np.asarray(hmap.truth)[:, :2].round(4).tolist(),
                     "walls": [[list(x.start), list(x.end)] for x in w.walls],
                     "summary": summary, "runs": runs})


# ---------------------------------------------------------------------------- figures


def plot_homing(rep: dict, pair: int = 0):
    """Fig. 5: one panel per (condition, mode) for one start-goal pair: training positions
    (empty squares), true stop points (numbered circles), the matched training positions
    (filled squares, same numbers), start and goal."""
    import matplotlib.pyplot as plt

    runs = [r for r in rep["runs"] if r["pair"] == pair]
    fig, axes = plt.subplots(1, len(runs), figsize=(4.6 * len(runs), 4.4), squeeze=False)
    tr = np.asarray(rep["training_xy"], float)
    for ax, r in zip(axes[0], runs, strict=True):
        for a, b in rep["walls"]:
            ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="0.3", lw=1.2)
        ax.plot(tr[:, 0], tr[:, 1], "s", mfc="none", mec="0.7", ms=2.5, lw=0)
        st = np.asarray(r["stops"], float)
        es = np.asarray(r["estimated"], float)
        ax.plot(st[:, 0], st[:, 1], "-o", color="tab:blue", ms=4, lw=1, label="true path")
        ax.plot(es[:, 0], es[:, 1], "s", color="tab:orange", ms=4, lw=0,
                label="estimated (matched)")
        for i in range(len(st)):
            ax.annotate(str(i), st[i, :2], fontsize=6, color="tab:blue",
                        xytext=(2, 2), textcoords="offset points")
            ax.annotate(str(i), es[i], fontsize=6, color="tab:orange",
                        xytext=(2, -7), textcoords="offset points")
        g = r["goal_xy"]
        ax.plot([g[0]], [g[1]], "*", color="tab:red", ms=12, label="goal")
        ax.set_title(f"{r['condition']} / {r['mode']}: {r['steps']} moves, final "
                     f"{r['final_distance']:.2f} m", fontsize=9)
        ax.set_aspect("equal")
        lo = np.minimum(st[:, :2].min(0), np.asarray(g)) - 1.0
        hi = np.maximum(st[:, :2].max(0), np.asarray(g)) + 1.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Homing in {rep['world']} (Jogan et al. Fig. 5), start-goal pair {pair}: "
                 "numbers pair each stop with its estimate", fontsize=10)
    fig.tight_layout()
    return fig


def write_homing_figures(rep: dict, out_dir) -> dict:
    from hierloc.evaluate.common import figure_data
    from hierloc.plots import save_figure

    files, plotted, caps = {}, {}, {}
    pairs = sorted({r["pair"] for r in rep["runs"]})
    for k in pairs:
        name = f"fig5_homing_pair{k}.png"
        fig = plot_homing(rep, k)
        plotted[name] = figure_data(fig)
        save_figure(fig, Path(out_dir) / name)
        files[name] = name
        caps[name] = (f"Homing, start-goal pair {k}: true stops and estimates "
                      "(after Jogan et al., Fig. 5)")
    rep["figures"], rep["plotted"], rep["figure_captions"] = files, plotted, caps
    return files
