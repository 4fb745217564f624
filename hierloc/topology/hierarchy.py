"""Hierarchical and flat topological layouts (Štivec et al., Section 2.3 "Hierarchical map
building",
Fig. 7 and Fig. 9; Section 3.1).

The top level is a graph of visual aspects: two aspects are joined when the robot went
from one to the other (transitional frames in between are skipped), and the edge heading
comes "from the orientation information of images that were captured during robot's
transitions between visual aspects": the circular mean of the motion directions from the
last frame of aspect a to the first frame of aspect b (a transition b -> a counts reversed).
The top-level layout lays every edge along its vector (``TopGraph.vectors``: from the
centroid of the visit of a to that of b in unit steps along the motion headings), heading
and rest length, so that the aspects lie as far apart as the robot travelled between them.
The bottom level is one layout per aspect over its member frames, with edges between
consecutive members (at most ``max_gap`` frames apart, heading the circular mean of the
motion in between) and loop-closure pairs from appearance (:class:`LoopParams`).  The bottom
layouts are independent and run on a process pool; each is seeded from the caller's
generator and its aspect id (``SeedSequence(root, spawn_key=(1, aspect))``), so the result
does not depend on the number of workers or the order they finish in.

``flat_layout`` lays out all frames at once with the same force model, the
non-hierarchical approach of Fig. 9, for comparison (with a time limit).
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.topology.anneal import (
    Layout,
    _distance_matrix,
    layout,
    loop_candidates,
    pass_candidates,
    piece_ties,
    shortest_per_pair,
)
from hierloc.topology.forces import ForceParams

__all__ = [
    "LoopParams",
    "TopGraph",
    "HierLayout",
    "top_level_graph",
    "layout_offsets",
    "top_level_layout",
    "bottom_graph",
    "hierarchical_layout",
    "flat_layout",
    "loops_and_lengths",
    "same_place",
    "claims_one_place",
    "bottom_springs",
]


@dataclass(frozen=True)
class LoopParams:
    """How loop-closure candidates are found from appearance.

    method: ``"passes"`` (default; :func:`~hierloc.topology.anneal.pass_candidates`: for
    every frame, the frame of each other pass of its aspect whose image is nearest, kept when
    at most ``ratio`` times the median consecutive distance apart) or ``"sequence"``
    (:func:`~hierloc.topology.anneal.loop_candidates`: pairs significantly more similar
    than consecutive images, with ``factor``, ``percentile``, ``min_separation`` and
    ``best_only``).
    ratio: the ``"passes"`` threshold, > 0 (default 3.0).
    rest_lengths: with ``"passes"``, give every loop-closing spring the distance its
    appearance suggests (the pair's ratio, in mean edge lengths) as rest length (default
    True): passes a few steps apart stay that far apart instead of being pulled onto each
    other; pairs that look closer than consecutive frames still come together and merge.
    False: every spring pulls its pair together (eq. 6 as printed).
    tie_pieces: with ``"passes"``, tie the pieces of a layout that the candidates leave
    apart (:func:`~hierloc.topology.anneal.piece_ties`: along the minimum spanning tree of
    their most alike images, every pair within this factor of the tree edge's ratio; >= 1,
    default 1.0: the most alike pair alone); 0 leaves them apart (each piece laid out on its
    own and centred on the others).
    factor: below this fraction (0 < factor < 1) of the ``percentile``-th percentile of the
    consecutive distances; min_separation: more than this many frames apart in time;
    best_only: one (most similar) partner per node; enabled: False gives no loop pairs.
    """

    method: str = "passes"
    ratio: float = 3.0
    rest_lengths: bool = True
    tie_pieces: float = 1.0
    factor: float = 0.5
    percentile: float = 10.0
    min_separation: int = 3
    best_only: bool = True
    enabled: bool = True

    def __post_init__(self):
        if self.method not in ("passes", "sequence"):
            raise HierlocError(f"LoopParams.method must be 'passes' or 'sequence', got "
                               f"{self.method!r}")
        if isinstance(self.ratio, bool) or not isinstance(self.ratio, (int, float)) or not (
                np.isfinite(self.ratio) and self.ratio > 0):
            raise HierlocError(f"LoopParams.ratio must be a finite number > 0, got "
                               f"{self.ratio!r}")
        if not isinstance(self.rest_lengths, bool):
            raise HierlocError(f"LoopParams.rest_lengths must be True or False, got "
                               f"{self.rest_lengths!r}")
        if isinstance(self.tie_pieces, bool) or not isinstance(
                self.tie_pieces, (int, float)) or not (
                self.tie_pieces == 0 or (np.isfinite(self.tie_pieces) and self.tie_pieces >= 1)):
            raise HierlocError(f"LoopParams.tie_pieces must be 0 or a finite number >= 1, got "
                               f"{self.tie_pieces!r}")
        if not (np.isfinite(self.factor) and 0 < self.factor < 1):
            raise HierlocError(f"LoopParams.factor must lie in (0, 1), got {self.factor!r}")
        if not (0 <= self.percentile <= 100):
            raise HierlocError(f"LoopParams.percentile must lie in [0, 100], "
                               f"got {self.percentile!r}")
        if not isinstance(self.min_separation, (int, np.integer)) or self.min_separation < 0:
            raise HierlocError(f"LoopParams.min_separation must be an integer >= 0, "
                               f"got {self.min_separation!r}")


@dataclass(frozen=True)
class TopGraph:
    """Top-level graph: nodes (a,) aspect ids (sorted), edges (m, 2) aspect ids a -> b,
    edge_index (m, 2) the same as indices into ``nodes``, headings (m,) radians (the
    direction of the transitions), n_transitions (m,) how often the robot went between the
    two aspects, vectors (m, 2) the mean displacement from a's visit to b's in unit steps
    along the motion headings (the top-level layout's preferred edge vectors)."""

    nodes: np.ndarray
    edges: np.ndarray
    edge_index: np.ndarray
    headings: np.ndarray
    n_transitions: np.ndarray
    vectors: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass(frozen=True)
class HierLayout:
    """Two-level layout: the top level over aspects, one bottom layout per aspect.

    top: Layout over ``graph.nodes`` (row i is aspect graph.nodes[i]); graph: TopGraph;
    bottom: aspect id -> Layout over that aspect's member frames; members: aspect id ->
    (n_a,) frame indices (row i of the bottom layout is frame members[a][i]); loops: aspect
    id -> (k, 2) loop pairs (member indices) used; timings: seconds per stage ("top",
    "loop_candidates", "bottom_wall", "bottom_sum", "total"); loop_lengths: aspect id ->
    (k,) rest lengths of the loop springs (mean edge lengths) or None.
    """

    top: Layout
    graph: TopGraph
    bottom: dict
    members: dict
    loops: dict = field(repr=False)
    timings: dict = field(default_factory=dict)
    loop_lengths: dict = field(default_factory=dict, repr=False)


def _circular_mean(angles, weights=None):
    c = np.average(np.cos(angles), weights=weights)
    s = np.average(np.sin(angles), weights=weights)
    return float(np.arctan2(s, c))


def _check_sequence(aspect_of_frame, motion_headings):
    lab = np.asarray(aspect_of_frame)
    if lab.ndim != 1 or lab.shape[0] < 1:
        raise HierlocError(f"aspect_of_frame must be a 1-D array of aspect ids, got shape "
                           f"{lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        if not (np.all(np.isfinite(lab)) and np.all(lab == np.round(lab))):
            raise HierlocError(f"aspect_of_frame must hold integers (-1 = transitional), "
                               f"got dtype {lab.dtype}")
    lab = lab.astype(np.int64)
    if lab.min() < -1:
        raise HierlocError(f"aspect_of_frame must be >= -1 (-1 = transitional), got {lab.min()}")
    hd = np.asarray(motion_headings, dtype=np.float64).reshape(-1)
    if hd.shape[0] != lab.shape[0] - 1:
        raise HierlocError(f"motion_headings must have n_frames - 1 = {lab.shape[0] - 1} "
                           f"entries (motion from frame i to i+1), got {hd.shape[0]}")
    if not np.all(np.isfinite(hd)):
        i = int(np.flatnonzero(~np.isfinite(hd))[0])
        raise HierlocError(f"motion_headings must be finite radians, got {hd[i]} at {i}")
    return lab, hd


def top_level_graph(aspect_of_frame, motion_headings, offsets=None) -> TopGraph:
    """Graph of aspects visited consecutively in time, with transition headings.

    aspect_of_frame (n,): aspect id per frame, -1 for transitional frames (skipped);
    motion_headings (n-1,): direction of motion from frame i to i+1 (common reference).
    Edge a -> b (a < b by id) heading: direction of the summed unit motion vectors of all
    transitions a -> b (from the last frame of a to the first frame of b) and, reversed, of
    all transitions b -> a.  Edge vector: the mean over those transitions of the
    displacement from the centroid of the visit of a to the centroid of the visit of b (a
    visit: the run of frames of one aspect, transitional frames skipped), in unit steps
    along the motion headings; the length of an edge between two aspects is then the
    distance between where the robot saw them, which a unit edge cannot express (a
    40-frame corridor and a 5-frame doorway would otherwise be one kappa long alike).
    offsets: None or (n, 2) every frame's position relative to its aspect's centroid, in
    unit steps (:func:`layout_offsets`, from the bottom-level layouts): each visit's
    centroid is then moved by minus its frames' mean offset, so that the vector runs from
    the centroid of aspect a to that of aspect b, the points the top-level layout places
    (a visit that only touches the end of a long aspect would otherwise pull the two
    aspects' nodes together).
    """
    lab, hd = _check_sequence(aspect_of_frame, motion_headings)
    off = np.zeros((lab.shape[0], 2))
    if offsets is not None:
        off = np.asarray(offsets, dtype=np.float64)
        if off.shape != (lab.shape[0], 2) or not np.all(np.isfinite(off)):
            raise HierlocError(f"offsets must be a finite ({lab.shape[0]}, 2) array, one row "
                               f"per frame, got shape {off.shape}")
    nodes = np.unique(lab[lab >= 0])
    if len(nodes) == 0:
        raise HierlocError("aspect_of_frame has no frame in an aspect (all are -1)")
    idx = np.flatnonzero(lab >= 0)                      # labelled frames in time order
    a, b = lab[idx[:-1]], lab[idx[1:]]
    change = np.flatnonzero(a != b)
    if len(change) == 0:
        z = np.zeros((0, 2), np.int64)
        return TopGraph(nodes, z, z.copy(), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 2)))
    src, dst = a[change], b[change]
    start, stop = idx[change], idx[change + 1]          # last frame of a, first frame of b
    # summed unit motion vectors of every transition (cumulative sums: vectorized)
    cs = np.concatenate([[0.0], np.cumsum(np.cos(hd))])
    sn = np.concatenate([[0.0], np.cumsum(np.sin(hd))])
    vx, vy = cs[stop] - cs[start], sn[stop] - sn[start]
    flip = src > dst
    lo, hi = np.where(flip, dst, src), np.where(flip, src, dst)
    sign = np.where(flip, -1.0, 1.0)
    key = lo * (int(nodes.max()) + 1) + hi
    uniq, inv = np.unique(key, return_inverse=True)
    sx = np.bincount(inv, sign * vx, minlength=len(uniq))
    sy = np.bincount(inv, sign * vy, minlength=len(uniq))
    count = np.bincount(inv, minlength=len(uniq))
    first = np.zeros(len(uniq), np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]        # first occurrence of each edge
    edges = np.stack([lo[first], hi[first]], axis=1)
    # centroids of the visits (runs of one aspect among the labelled frames), unit steps
    run = np.concatenate([[0], np.cumsum(a != b)])      # run id of every labelled frame
    px, py = cs[idx] - off[idx, 0], sn[idx] - off[idx, 1]
    n_run = int(run[-1]) + 1
    size = np.bincount(run, minlength=n_run)
    cx = np.bincount(run, px, n_run) / size
    cy = np.bincount(run, py, n_run) / size
    dx, dy = cx[run[change] + 1] - cx[run[change]], cy[run[change] + 1] - cy[run[change]]
    vx = np.bincount(inv, sign * dx, minlength=len(uniq)) / count
    vy = np.bincount(inv, sign * dy, minlength=len(uniq)) / count
    return TopGraph(nodes=nodes, edges=edges, edge_index=np.searchsorted(nodes, edges),
                    headings=np.arctan2(sy, sx), n_transitions=count.astype(np.int64),
                    vectors=np.stack([vx, vy], axis=1))


def layout_offsets(aspect_of_frame, members, layouts, edges) -> np.ndarray:
    """(n, 2) every frame's position in its aspect's bottom-level layout relative to the
    layout's centroid, in unit steps (the layout's median edge length); zero for
    transitional frames and for aspects without an edge.

    members: dict aspect -> (n_a,) its frames in member order; layouts: dict aspect ->
    (n_a, 2) positions; edges: dict aspect -> (m, 2) its consecutive edges.  The bottom
    layouts share the compass's reference (their steps turn to the headings), so these
    offsets are in the frame of the motion headings (:func:`top_level_graph`)."""
    lab = np.asarray(aspect_of_frame, dtype=np.int64).reshape(-1)
    off = np.zeros((lab.shape[0], 2))
    for a, mem in members.items():
        pos = np.asarray(layouts[a], dtype=np.float64).reshape(-1, 2)
        e = np.asarray(edges[a], dtype=np.int64).reshape(-1, 2)
        if len(e) == 0 or len(pos) != len(mem):
            continue
        scale = float(np.median(np.linalg.norm(pos[e[:, 1]] - pos[e[:, 0]], axis=1)))
        if scale > 0:
            off[np.asarray(mem, dtype=np.int64)] = (pos - pos.mean(axis=0)) / scale
    return off


def bottom_graph(members, motion_headings, max_gap=3):
    """Edges between consecutive member frames of one aspect.

    members (n_a,) sorted frame indices; consecutive members at most ``max_gap`` frames
    apart are joined (local indices k -> k+1), with the circular mean of the motion
    directions between them as heading.  Returns (edges (m, 2), headings (m,)).
    """
    m = np.asarray(members, dtype=np.int64)
    hd = np.asarray(motion_headings, dtype=np.float64)
    if len(m) < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    gap = np.diff(m)
    k = np.flatnonzero(gap <= max_gap)
    cs = np.concatenate([[0.0], np.cumsum(np.cos(hd))])
    sn = np.concatenate([[0.0], np.cumsum(np.sin(hd))])
    s, t = m[k], m[k + 1]
    heads = np.arctan2(sn[t] - sn[s], cs[t] - cs[s])
    return np.stack([k, k + 1], axis=1).astype(np.int64), heads


def _top_layout(graph: TopGraph, params: ForceParams, rng) -> Layout:
    """The top-level layout: edges along their vectors (heading and rest length, kappa per
    unit step) so that aspects lie as far apart as the robot travelled between them."""
    v = np.asarray(graph.vectors, dtype=np.float64).reshape(-1, 2)
    if len(v) != len(graph.edge_index):
        return layout(len(graph.nodes), graph.edge_index, graph.headings, None, params, rng)
    length = np.hypot(v[:, 0], v[:, 1])
    heads = np.where(length > 0, np.arctan2(v[:, 1], v[:, 0]), graph.headings)
    return layout(len(graph.nodes), graph.edge_index, heads, None, params, rng,
                  edge_lengths=length)


def top_level_layout(aspect_of_frame, motion_headings, members, positions, edges,
                     params: ForceParams, root: int):
    """The top level laid out after the bottom level, as :func:`hierarchical_layout` does:
    the graph's edges run between the aspects' centroids, which the bottom layouts
    ``positions`` (dict aspect -> (n_a, 2), member order; ``members`` and ``edges`` the
    same dicts of member frames and consecutive edges) locate within every visit
    (:func:`layout_offsets`), annealed with the top level's seed drawn from ``root``.
    Returns (TopGraph, Layout)."""
    graph = top_level_graph(aspect_of_frame, motion_headings,
                            layout_offsets(aspect_of_frame, members, positions, edges))
    rng = np.random.default_rng(np.random.SeedSequence(int(root), spawn_key=(0,)))
    return graph, _top_layout(graph, params, rng)


def _bottom_task(task):
    """Lay out one aspect (module level so a process pool can pickle it)."""
    aspect, n, edges, heads, loops, params, root, lengths = task
    rng = np.random.default_rng(np.random.SeedSequence(root, spawn_key=(1, int(aspect))))
    return aspect, layout(n, edges, heads, loops, params, rng, loop_lengths=lengths)


def _appearance_rows(appearance, aspect, members, n_frames):
    if appearance is None:
        return None
    if isinstance(appearance, dict):
        if aspect not in appearance:
            return None
        a = np.asarray(appearance[aspect], dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != len(members):
            raise HierlocError(f"appearance[{aspect}] must have one row per member frame "
                               f"({len(members)}), got shape {a.shape}")
        return a
    a = np.asarray(appearance, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != n_frames:
        raise HierlocError(f"appearance must be (n_frames={n_frames}, p) or a dict of "
                           f"per-aspect arrays, got shape {a.shape}")
    return a[members]


def same_place(pairs, lengths) -> np.ndarray:
    """The loop pairs that claim one place: those whose rest length is below one mean edge
    length (their images are more alike than consecutive frames, the paper's criterion;
    all of them when there are no rest lengths).  What a map stores as its loop-closing
    pairs (``BottomLevel.loop_pairs``): planners and the online mapper read a stored pair
    as two views of one place; the longer ties are recomputed from the map's appearance
    (:func:`bottom_springs`)."""
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if lengths is None or len(pr) == 0:
        return pr
    return pr[claims_one_place(lengths)]


def claims_one_place(lengths) -> np.ndarray:
    """(k,) bool: which loop-closing springs of rest ``lengths`` (k,) (in mean edge lengths)
    claim that their two nodes are one place: a rest length below one edge
    (:func:`same_place`)."""
    return np.asarray(lengths, dtype=np.float64).reshape(-1) < 1.0


def bottom_springs(hmap, aspect: int):
    """The loop-closing springs of one aspect's bottom level of a built map: (pairs (k, 2)
    member indices, rest lengths (k,) or None), recomputed from the map's global
    coefficients and the loop parameters it was built with (``params["loop"]``); for a map
    built before the ``"passes"`` candidates, its stored loop pairs without rest lengths."""
    stored = hmap.params.get("loop") if isinstance(hmap.params, dict) else None
    bl = hmap.bottom[int(aspect)]
    own = np.asarray(bl.loop_pairs, dtype=np.int64).reshape(-1, 2)
    if not isinstance(stored, dict) or stored.get("method") != "passes":
        return own, None
    names = set(LoopParams.__dataclass_fields__)
    try:
        # stored loop parameters without tie_pieces: a map whose pieces were not tied
        loop = LoopParams(**{"tie_pieces": 0.0,
                             **{k: v for k, v in stored.items() if k in names}})
    except (HierlocError, TypeError):
        return own, None
    pos_of = {int(f): k for k, f in enumerate(hmap.frames)}
    rows = np.array([pos_of[int(f)] for f in hmap.aspects[int(aspect)].members], np.int64)
    app = np.asarray(hmap.global_coeffs, dtype=np.float64)
    if app.ndim != 2 or app.shape[0] != len(pos_of) or len(rows) == 0:
        return own, None
    return loops_and_lengths(app[rows], bl.edges, hmap.aspects[int(aspect)].members, loop)


def _loops_for(app, edges, order, loop: LoopParams):
    """Loop-closure candidates (k, 2) of one layout (see :func:`loops_and_lengths`)."""
    return loops_and_lengths(app, edges, order, loop)[0]


def loops_and_lengths(app, edges, order, loop: LoopParams):
    """Loop-closure candidates of one layout and the rest lengths of their springs.

    app: (n, p) appearance of the nodes or None; edges: the consecutive edges; order: the
    sequence position of every node (frame indices).  Returns (pairs (k, 2), lengths (k,)
    in mean edge lengths, or None when the springs have no rest length).
    """
    none = np.zeros((0, 2), np.int64), None
    if app is None or not loop.enabled or len(edges) == 0 or len(order) < 3:
        return none
    if loop.method == "passes":
        # the appearance distances once, for the candidates and the ties
        dist = _distance_matrix(app, False)
        pairs, lengths = pass_candidates(dist, edges, ratio=loop.ratio, precomputed=True)
        if loop.tie_pieces:
            tp, tl = piece_ties(dist, edges, pairs, slack=loop.tie_pieces, precomputed=True)
            if len(tp):
                pairs, lengths = shortest_per_pair(np.concatenate([pairs, tp]),
                                                   np.concatenate([lengths, tl]))
        return pairs, (lengths if loop.rest_lengths and len(pairs) else None)
    return loop_candidates(app, edges, factor=loop.factor, min_separation=loop.min_separation,
                           percentile=loop.percentile, order=order,
                           best_only=loop.best_only), None


def hierarchical_layout(aspect_of_frame, motion_headings, appearance=None,
                        params: ForceParams | None = None, rng=None, workers=1, executor=None,
                        loop: LoopParams | None = None, max_gap=3) -> HierLayout:
    """One bottom-level layout per aspect (in parallel), then the top-level layout of the
    aspects, whose edge vectors run between the aspects' centroids as the bottom layouts
    place them (:func:`layout_offsets`, :func:`top_level_graph`).

    aspect_of_frame (n,) int (-1 = transitional), motion_headings (n-1,) radians;
    appearance: None, an (n, p) array of per-frame coefficients, or a dict aspect -> (n_a, p)
    rows in member order (for loop candidates); params: ForceParams for both levels;
    rng: seed or Generator; workers: processes for the bottom level (1 = in this process);
    executor: any object with ``.map`` (e.g. a concurrent.futures executor) used instead;
    loop: LoopParams; max_gap: largest frame gap joined by a bottom-level edge.
    """
    t_all = time.perf_counter()
    params = ForceParams() if params is None else params
    loop = LoopParams() if loop is None else loop
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise HierlocError(f"workers must be a positive integer, got {workers!r}")
    lab, hd = _check_sequence(aspect_of_frame, motion_headings)
    rng = as_generator(rng)
    root = int(rng.integers(0, 2**63 - 1))
    nodes = np.unique(lab[lab >= 0])          # none: top_level_graph below says so

    t0 = time.perf_counter()
    tasks, members, loops, lengths, edges = [], {}, {}, {}, {}
    for aspect in nodes.tolist():
        mem = np.flatnonzero(lab == aspect)
        e, h = bottom_graph(mem, hd, max_gap)
        lp, ll = loops_and_lengths(_appearance_rows(appearance, aspect, mem, len(lab)), e, mem,
                                   loop)
        members[aspect], loops[aspect], lengths[aspect], edges[aspect] = mem, lp, ll, e
        tasks.append((aspect, len(mem), e, h, lp, params, root, ll))
    t_loops = time.perf_counter() - t0

    t0 = time.perf_counter()
    # the largest aspects first (a layout costs about its nodes squared per iteration): the
    # workers then finish together instead of one waiting on a large aspect started last;
    # every task has its own seed, so the order changes nothing in the layouts
    tasks.sort(key=lambda t: (-t[1], t[0]))
    if executor is not None:
        results = list(executor.map(_bottom_task, tasks))
    elif workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=int(workers)) as pool:
            results = list(pool.map(_bottom_task, tasks))
    else:
        results = [_bottom_task(t) for t in tasks]
    t_bottom = time.perf_counter() - t0
    done = dict(results)
    bottom = {a: done[a] for a in nodes.tolist()}                # in the graph's order

    t0 = time.perf_counter()
    graph, top = top_level_layout(lab, hd, members, {a: b.positions for a, b in bottom.items()},
                                  edges, params, root)
    t_top = time.perf_counter() - t0
    timings = {"top": t_top, "loop_candidates": t_loops, "bottom_wall": t_bottom,
               "bottom_sum": float(sum(b.seconds for b in bottom.values())),
               "total": time.perf_counter() - t_all}
    return HierLayout(top=top, graph=graph, bottom=bottom, members=members, loops=loops,
                      timings=timings, loop_lengths=lengths)


def flat_layout(motion_headings, appearance=None, params: ForceParams | None = None, rng=None,
                time_limit=None, loop: LoopParams | None = None, aspect_of_frame=None,
                max_gap=3) -> Layout:
    """Non-hierarchical layout of all frames at once with the same force model (Fig. 9).

    motion_headings (n-1,) radians: frame i -> i+1 edges; appearance (n, p) or None for loop
    candidates; time_limit (seconds) overrides ``params.anneal.time_limit``; a layout stopped
    by it has ``capped`` True.  With ``aspect_of_frame`` and ``loop.method="passes"`` the
    loop pairs (and rest lengths) are those of the hierarchical layout, every aspect's
    cross-pass candidates in frame indices, so that both layouts solve the same loop
    closures; otherwise the candidates of the one frame sequence (``"sequence"``).
    """
    params = ForceParams() if params is None else params
    loop = LoopParams() if loop is None else loop
    hd = np.asarray(motion_headings, dtype=np.float64).reshape(-1)
    n = hd.shape[0] + 1
    _check_sequence(np.zeros(n, np.int64), hd)
    if time_limit is not None:
        params = replace(params, anneal=replace(params.anneal, time_limit=float(time_limit)))
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    app = None if appearance is None else _appearance_rows(appearance, 0, np.arange(n), n)
    lengths = None
    if aspect_of_frame is not None and loop.method == "passes":
        lab, _ = _check_sequence(aspect_of_frame, hd)
        pairs, lens = [], []
        for aspect in np.unique(lab[lab >= 0]).tolist():
            mem = np.flatnonzero(lab == aspect)
            e, _ = bottom_graph(mem, hd, max_gap)
            lp, ll = loops_and_lengths(None if app is None else app[mem], e, mem, loop)
            pairs.append(mem[lp])
            lens.append(np.zeros(len(lp)) if ll is None else ll)
        lp = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
        if len(lp) and loop.rest_lengths:
            lengths = np.concatenate(lens)
    else:
        lp = _loops_for(app, edges, np.arange(n),
                        replace(loop, method="sequence") if loop.method == "passes" else loop)
    return layout(n, edges, hd, lp, params, as_generator(rng), loop_lengths=lengths)
