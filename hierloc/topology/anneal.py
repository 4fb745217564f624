"""Annealed force layout, merging and loop-closure candidates (Štivec et al., Section 2.3, Fig. 6,
8).

Finds a stable solution of the force model of eqs. (5) and (7) (see ``forces.py``) with the
force-directed placement of Fruchterman & Reingold (1991) under a simulated-annealing
temperature (Kirkpatrick et al. 1983; Štivec et al., Fig. 6):

* initial layout: dead reckoning, i.e. unit (kappa) steps along the preferred edge
  headings from a breadth-first traversal of every component (a component without edges to
  the placed ones starts at the node its first loop pair points to), plus seeded jitter;
* every iteration each node moves by ``anneal.step * F / S`` (F its net force, S a diagonal
  stiffness estimate: a Jacobi-preconditioned Fruchterman-Reingold move, so the step does
  not depend on how stretched the springs are), plus ``momentum`` times its previous move
  (heavy ball; the memory is dropped whenever it points against the force, the "gradient
  restart" of O'Donoghue & Candes 2015; ``momentum=0`` is the plain displacement), the
  whole move capped at the temperature ``t`` times the current mean edge length (at
  least kappa: the repulsion inflates the map, and a cap fixed in kappa would make that
  expansion take hundreds of iterations);
* ``t`` is multiplied by ``cooling`` each iteration ("quench") down to ``t_min`` where it
  stays ("simmer");
* stable when the largest uncapped displacement stays below ``tol`` times the current mean
  edge length (at least kappa, the unit of the temperature: a map the repulsion inflated
  moves in proportion) for ``patience`` iterations; otherwise stopped at ``max_iter`` or
  ``time_limit`` (these are the fields of :class:`~hierloc.topology.forces.AnnealParams`,
  ``ForceParams.anneal``).

Merging ("Loop closing", Fig. 8): in the stable solution a loop-closure pair is merged when
its distance is below ``merge.ratio`` times the median (``merge.ref="median"``, robust) or
the shortest (``"min"``, the paper's "any two consecutive nodes") edge length.  Merged
pairs are grouped with union-find (connected components).

Loop-closure candidates: pairs of images "significantly more similar in appearance than any
two consecutive images in the sequence".  ``loop_candidates`` reads it as printed: "any"
(the minimum) is fragile to one repeated frame, so the threshold is ``factor`` (< 1) times a
low percentile of the consecutive distances.  ``pass_candidates`` (the default of
:class:`~hierloc.topology.hierarchy.LoopParams`) looks across the passes of an aspect
instead: for every frame the most alike frame of each other pass, kept when at most a few
consecutive distances away, with that distance as the rest length of its spring; a revisit a
few decimetres beside the first pass is never "more similar than consecutive images" when the
frames are a decimetre apart, and would otherwise leave the passes as strands that never meet.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from hierloc._util import HierlocError, as_generator
from hierloc.topology.forces import ForceModel, ForceParams, check_graph

__all__ = [
    "Layout",
    "initial_layout",
    "layout",
    "merge_pairs",
    "merge_groups",
    "loop_candidates",
    "pass_candidates",
    "pass_labels_from_edges",
    "pair_lengths",
]


@dataclass(frozen=True)
class Layout:
    """A stable (or capped) solution of the force model.

    positions: (n, 2) node positions.
    merged: (q, 2) loop-closure pairs merged in the stable solution (i < j).
    groups: (n,) merge-group label per node (union-find over ``merged``; 0..g-1).
    n_iter: iterations run; converged: stable solution reached; stopped: "converged",
    "max_iter" or "time_limit"; seconds: wall time of the annealing;
    energy: (n_iter,) potential energy per iteration; max_step: (n_iter,) largest
    uncapped displacement per iteration.
    """

    positions: np.ndarray
    merged: np.ndarray
    groups: np.ndarray
    n_iter: int
    converged: bool
    stopped: str
    seconds: float
    energy: np.ndarray = field(repr=False)
    max_step: np.ndarray = field(repr=False)

    @property
    def capped(self) -> bool:
        """True when the annealing stopped at the time limit before becoming stable."""
        return self.stopped == "time_limit"


def _adjacency(n, pairs):
    if len(pairs) == 0:
        return coo_matrix((n, n)).tocsr()
    data = np.ones(2 * len(pairs))
    r = np.concatenate([pairs[:, 0], pairs[:, 1]])
    c = np.concatenate([pairs[:, 1], pairs[:, 0]])
    return coo_matrix((data, (r, c)), shape=(n, n)).tocsr()


def initial_layout(n_nodes, edges, headings, loop_pairs=None, kappa=1.0, jitter=0.0, rng=None,
                   lengths=None):
    """Dead-reckoning layout: kappa steps along the edge headings, plus seeded jitter.

    ``lengths`` (m,): the steps in units of kappa instead (default 1 for every edge).

    Each connected component (over the edges) is traversed breadth first; node j reached
    from i over edge i->j (heading h) goes to ``p_i + kappa (cos h, sin h)``, over edge j->i
    to ``p_i - kappa (cos h, sin h)``.  A later component starts at the position of the
    placed node its first loop pair names, or else beside the placed nodes.
    """
    n, e, h, lc = check_graph(n_nodes, edges, headings, loop_pairs)
    rng = as_generator(rng)
    pos = np.full((n, 2), np.nan)
    step = kappa * np.stack([np.cos(h), np.sin(h)], axis=1)
    if lengths is not None:
        step = step * np.asarray(lengths, dtype=np.float64).reshape(-1, 1)
    lookup: dict[tuple[int, int], np.ndarray] = {}
    for k in range(len(e)):
        a, b = int(e[k, 0]), int(e[k, 1])
        lookup.setdefault((a, b), step[k])
        lookup.setdefault((b, a), -step[k])
    adj = _adjacency(n, e)
    n_comp, labels = connected_components(adj, directed=False)
    placed = np.zeros(n, dtype=bool)
    for comp in range(n_comp):
        members = np.flatnonzero(labels == comp)
        root, start = int(members[0]), np.zeros(2)
        if placed.any():
            start = np.array([np.nanmax(pos[:, 0]) + 2.0 * kappa, 0.0])
            if len(lc):
                in_c = np.isin(lc, members)
                hit = np.flatnonzero(in_c[:, 0] & placed[lc[:, 1]]
                                     | in_c[:, 1] & placed[lc[:, 0]])
                if len(hit):
                    a, b = lc[hit[0]]
                    root, other = (int(a), int(b)) if in_c[hit[0], 0] else (int(b), int(a))
                    start = pos[other].copy()
        order, pred = breadth_first_order(adj, root, directed=False, return_predecessors=True)
        pos[root] = start
        for v in order[1:]:
            u = int(pred[v])
            pos[v] = pos[u] + lookup[(u, int(v))]
        placed[order] = True
    if jitter > 0:
        pos = pos + rng.normal(0.0, jitter * kappa, size=pos.shape)
    return pos


def merge_pairs(positions, edges, candidates=None, ratio=0.25, ref="median"):
    """Pairs closer than ``ratio`` times the reference edge length (median or min).

    ``candidates`` (k, 2): the pairs to test (loop-closure pairs); None tests every pair of
    nodes that is not an edge (found with a k-d tree).  Returns (q, 2) int64 pairs, i < j.
    """
    pos = np.asarray(positions, dtype=np.float64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(e) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    el = np.linalg.norm(pos[e[:, 1]] - pos[e[:, 0]], axis=1)
    thr = ratio * (np.median(el) if ref == "median" else np.min(el))
    if candidates is None:
        from scipy.spatial import cKDTree

        pr = cKDTree(pos).query_pairs(thr, output_type="ndarray").astype(np.int64)
        n = len(pos)
        if len(pr):
            codes = np.concatenate([e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]])
            pr = pr[~np.isin(pr[:, 0] * n + pr[:, 1], codes)]
    else:
        pr = np.asarray(candidates, dtype=np.int64).reshape(-1, 2)
        if len(pr):
            d = np.linalg.norm(pos[pr[:, 1]] - pos[pr[:, 0]], axis=1)
            pr = pr[d < thr]
    if len(pr) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pr = np.sort(pr, axis=1)
    return np.unique(pr, axis=0)


def merge_groups(n_nodes, merged):
    """Union-find over merged pairs: (n,) group labels 0..g-1 (connected components)."""
    m = np.asarray(merged, dtype=np.int64).reshape(-1, 2)
    return connected_components(_adjacency(int(n_nodes), m), directed=False)[1]


def _anneal(pos, e, h, lc, params: ForceParams, deadline, lengths=None, edge_lengths=None):
    """Anneal positions in place; returns (n_iter, stopped, energies, max_steps)."""
    n = len(pos)
    k = params.kappa
    n_comp = connected_components(_adjacency(n, np.concatenate([e, lc])), directed=False)[0]
    use_gravity = n_comp > 1
    an = params.anneal
    t = an.t0
    t_floor = an.t_min
    tol = an.tol
    model = ForceModel(n, e, h, lc, params, gravity=use_gravity, loop_lengths=lengths,
                       edge_lengths=edge_lengths)
    energies, steps = [], []
    stable, stopped, it = 0, "max_iter", 0
    vel = np.zeros_like(pos)
    beta = an.momentum
    for it in range(1, an.max_iter + 1):  # noqa: B007 (it is the count returned)
        f, energy, stiff = model(pos)
        move = an.step * f / (stiff + 1e-9)[:, None]
        mag = np.sqrt(np.einsum("ij,ij->i", move, move))
        biggest = float(mag.max())
        if beta > 0:
            if float(np.einsum("ij,ij->", vel, f)) < 0.0:
                vel[:] = 0.0                            # gradient restart
            vel = beta * vel + move
        else:
            vel = move
        vmag = np.sqrt(np.einsum("ij,ij->i", vel, vel))
        if len(e):                                      # temperature relative to the scale
            nu = pos[e[:, 1]] - pos[e[:, 0]]
            unit = max(k, float(np.mean(np.sqrt(np.einsum("ij,ij->i", nu, nu)))))
        else:
            unit = k
        scale = np.minimum(1.0, t * unit / np.maximum(vmag, 1e-300))
        vel *= scale[:, None]
        pos += vel
        energies.append(energy)
        steps.append(biggest)
        stable = stable + 1 if biggest < tol * unit else 0
        if stable >= an.patience:
            stopped = "converged"
            break
        t = max(t_floor, t * an.cooling)
        if deadline is not None and time.perf_counter() > deadline:
            stopped = "time_limit"
            break
    return it, stopped, energies, steps


def layout(n_nodes, edges, headings, loop_pairs=None, params: ForceParams | None = None,
           rng=None, initial=None, loop_lengths=None, edge_lengths=None) -> Layout:
    """Anneal the force model of eq. (7) on G = (V, E) to a stable layout, merging loops.

    n_nodes: number of nodes; edges (m, 2) int node pairs i->j; headings (m,) preferred
    direction (radians, map frame) of each edge i->j; loop_pairs (k, 2) node pairs pulled
    together by the loop-closing force; params: ForceParams; rng: seed or Generator (used
    for the initial jitter only); initial: optional (n, 2) start instead of dead reckoning;
    loop_lengths: optional (k,) rest lengths of the loop-closing springs in units of the
    mean edge length (default zero for every pair: eq. 6, the two images were taken at one
    place; :func:`pass_candidates` estimates them from appearance); edge_lengths: optional
    (m,) rest lengths of the edge springs in units of kappa (default zero: eq. 3, the
    repulsion sets the edge length; the top level of
    :func:`hierloc.topology.hierarchy.hierarchical_layout` gives each edge its length).

    Merging rounds (``params.merge.rounds``): after a stable solution, the loop pairs closer
    than the merge threshold are fused (each merge group becomes one node carrying the
    edges, loop pairs and a single charge of its members) and the contracted map is
    annealed again from where it stands, until no new pair merges.  Fused pairs zip their
    neighbours together (two parallel edges from one node with the same heading).  With
    ``merge.rounds = 0`` the merge test is applied once, to the first stable solution.

    Pieces (``params.pieces``): nothing in the model fixes where two pieces of the graph
    (connected components over the edges and loop pairs) lie relative to each other, only
    the repulsion between them and a pull toward the centroid, which creep for thousands
    of iterations without settling.  With ``"separate"`` (default) every piece is annealed
    on its own and centred on the origin (the pieces share one centre, where the pull
    toward the centroid brings them); ``"joint"`` anneals them together with the
    ``gravity`` pull.  The result is converged when every piece is;
    ``energy`` and ``max_step`` are the pieces' traces one after the other.
    """
    params = ForceParams() if params is None else params
    if not isinstance(params, ForceParams):
        raise HierlocError(f"params must be a ForceParams, got {type(params).__name__}")
    n, e, h, lc = check_graph(n_nodes, edges, headings, loop_pairs)
    rng = as_generator(rng)
    t_start = time.perf_counter()
    an = params.anneal
    deadline = None if an.time_limit is None else t_start + an.time_limit
    el = None
    if edge_lengths is not None:
        el = np.asarray(edge_lengths, dtype=np.float64).reshape(-1)
        if el.shape[0] != len(e) or not np.all(np.isfinite(el)) or np.any(el < 0):
            raise HierlocError(f"edge_lengths must hold one finite length >= 0 per edge "
                               f"({len(e)}), got {el.shape[0]} values")
    if initial is None:
        pos = initial_layout(n, e, h, lc, kappa=params.kappa, jitter=an.jitter, rng=rng,
                             lengths=el)
    else:
        pos = np.array(initial, dtype=np.float64)
        if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
            raise HierlocError(f"initial must be a finite ({n}, 2) array, got shape {pos.shape}")
    ll = np.zeros(len(lc))
    if loop_lengths is not None:
        ll = np.asarray(loop_lengths, dtype=np.float64).reshape(-1)
        if ll.shape[0] != len(lc) or not np.all(np.isfinite(ll)) or np.any(ll < 0):
            raise HierlocError(f"loop_lengths must hold one finite length >= 0 per loop pair "
                               f"({len(lc)}), got {ll.shape[0]} values")
    n_comp, label = connected_components(_adjacency(n, np.concatenate([e, lc])),
                                         directed=False)
    if params.pieces == "joint" or n_comp == 1:
        out = _layout_connected(pos, e, h, el, lc, ll, params, deadline)
        pos, groups, n_iter, stopped, energies, steps = out
    else:
        pos, groups, n_iter, stopped, energies, steps = _layout_pieces(
            pos, e, h, el, lc, ll, label, n_comp, params, deadline)
    seconds = time.perf_counter() - t_start
    if len(lc):
        merged = lc[groups[lc[:, 0]] == groups[lc[:, 1]]]
        merged = np.unique(np.sort(merged, axis=1), axis=0) if len(merged) else merged
    else:
        merged = np.zeros((0, 2), np.int64)
    return Layout(positions=pos, merged=merged.astype(np.int64), groups=groups, n_iter=n_iter,
                  converged=stopped == "converged", stopped=stopped, seconds=seconds,
                  energy=np.asarray(energies), max_step=np.asarray(steps))


_STOP_ORDER = {"converged": 0, "max_iter": 1, "time_limit": 2}


def _layout_pieces(pos, e, h, el, lc, ll, label, n_comp, params, deadline):
    """Anneal every piece (component ``label``) alone and centre it on the origin."""
    n = len(pos)
    out = pos.copy()
    groups = np.zeros(n, np.int64)
    n_iter, stopped, energies, steps = 0, "converged", [], []
    first = np.full(n_comp, n)
    np.minimum.at(first, label, np.arange(n))
    local = np.empty(n, np.int64)
    next_group = 0
    for comp in np.argsort(first, kind="stable"):
        mem = np.flatnonzero(label == comp)
        local[mem] = np.arange(mem.size)
        in_e = label[e[:, 0]] == comp if len(e) else np.zeros(0, bool)
        ce, ch = (local[e[in_e]], h[in_e]) if len(e) else (e, h)
        cel = None if el is None else el[in_e]
        in_c = label[lc[:, 0]] == comp if len(lc) else np.zeros(0, bool)
        cl, cll = (local[lc[in_c]], ll[in_c]) if len(lc) else (lc, ll)
        if mem.size == 1:
            p_c, g_c, it, st, en, sp = pos[mem].copy(), np.zeros(1, np.int64), 0, "converged", \
                [], []
        else:
            p_c, g_c, it, st, en, sp = _layout_connected(pos[mem].copy(), ce, ch, cel, cl,
                                                         cll, params, deadline)
        n_iter += it
        energies.extend(en)
        steps.extend(sp)
        if _STOP_ORDER[st] > _STOP_ORDER[stopped]:
            stopped = st
        out[mem] = p_c
        groups[mem] = g_c + next_group
        next_group += int(g_c.max()) + 1
    for comp in range(n_comp):
        mem = label == comp
        out[mem] -= out[mem].mean(axis=0)
    return out, groups, n_iter, stopped, energies, steps


def _layout_connected(pos, e, h, el, lc, ll, params: ForceParams, deadline):
    """Anneal and merge (``layout``) from ``pos``; returns (positions, merge groups,
    iterations, stop reason, energies, largest steps)."""
    n = len(pos)
    groups = np.arange(n)
    energies: list[float] = []
    steps: list[float] = []
    n_iter, stopped = 0, "max_iter"
    for rnd in range(params.merge.rounds + 1):
        n_groups = int(groups.max()) + 1
        counts = np.bincount(groups, minlength=n_groups)[:, None]
        pg = np.stack([np.bincount(groups, pos[:, c], minlength=n_groups) for c in range(2)],
                      axis=1) / counts
        eg, hg, elg = _contract_edges(groups[e], h, el)
        lg, lgl = shortest_per_pair(groups[lc] if len(lc) else np.zeros((0, 2), np.int64), ll)
        it, stopped, en, st = _anneal(pg, eg, hg, lg, params, deadline,
                                      lgl if np.any(lgl > 0) else None, elg)
        n_iter += it
        energies.extend(en)
        steps.extend(st)
        pos = pg[groups]
        new = merge_pairs(pg, eg, lg, ratio=params.merge.ratio, ref=params.merge.ref)
        if len(new) == 0 or stopped == "time_limit" or rnd == params.merge.rounds:
            if len(new):
                groups = _merge_into(groups, new)
            break
        groups = _merge_into(groups, new)
    return pos, groups, n_iter, stopped, energies, steps


def shortest_per_pair(lg, ll):
    """Node pairs ``lg`` (k, 2) with rest lengths ``ll`` (k,) as loop-closing springs: the
    self-pairs dropped, each pair sorted (i < j) and kept once, with the shortest length
    given to it (the pairs of a contracted map, loop candidates found from both sides).
    Returns (pairs (m, 2), lengths (m,))."""
    keep = lg[:, 0] != lg[:, 1]
    lg, ll = np.sort(lg[keep], axis=1), ll[keep]
    if len(lg) == 0:
        return lg.reshape(0, 2), ll
    uniq, inv = np.unique(lg, axis=0, return_inverse=True)
    out = np.full(len(uniq), np.inf)
    np.minimum.at(out, inv.reshape(-1), ll)
    return uniq, out


def _contract_edges(eg, h, lengths=None):
    """The edges of a contracted map: (m, 2) group pairs ``eg`` with headings ``h`` (and
    optional rest lengths) become one edge per pair of groups (self-loops dropped), heading
    the circular mean of its members' (an edge b -> a counts reversed), length their mean.
    Parallel edges would otherwise add up to a spring k times as stiff where k passes were
    fused, and the repulsion would stretch the unfused parts of the map against the fused
    ones."""
    keep = eg[:, 0] != eg[:, 1]
    eg, h = eg[keep], h[keep]
    ln = None if lengths is None else lengths[keep]
    if len(eg) < 2:
        return eg, h, ln
    flip = eg[:, 0] > eg[:, 1]
    lo = np.where(flip, eg[:, 1], eg[:, 0])
    hi = np.where(flip, eg[:, 0], eg[:, 1])
    u = np.exp(1j * np.where(flip, h + np.pi, h))
    key = lo * (int(hi.max()) + 1) + hi
    uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
    if len(uniq) == len(key):
        return eg, h, ln
    mean = np.bincount(inv, u.real, len(uniq)) + 1j * np.bincount(inv, u.imag, len(uniq))
    if ln is not None:
        ln = np.bincount(inv, ln, len(uniq)) / np.bincount(inv, minlength=len(uniq))
    return np.stack([lo[first], hi[first]], axis=1), np.angle(mean), ln


def _merge_into(groups, new_pairs):
    """Union the current groups with group pairs ``new_pairs``; relabel 0..g-1."""
    n_groups = int(groups.max()) + 1
    lab = merge_groups(n_groups, new_pairs)
    return lab[groups]


def _distance_matrix(appearance, precomputed: bool) -> np.ndarray:
    """(n, n) Euclidean distances between the rows of ``appearance`` (n, p), or, with
    ``precomputed``, ``appearance`` itself checked to be a symmetric (n, n) matrix; one
    :class:`HierlocError` for a bad shape or a non-finite value."""
    a = np.asarray(appearance, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1:
        raise HierlocError(f"appearance must be an (n, p) array or (n, n) distance matrix, "
                           f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise HierlocError("appearance contains NaN or infinite values")
    n = a.shape[0]
    if precomputed:
        if a.shape != (n, n) or not np.allclose(a, a.T):
            raise HierlocError(f"a precomputed distance matrix must be square and symmetric, "
                               f"got shape {a.shape}")
        return a
    sq = np.einsum("ij,ij->i", a, a)
    return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * a @ a.T, 0.0))


def loop_candidates(appearance, consecutive_pairs=None, factor=0.5, min_separation=2,
                    percentile=10.0, precomputed=False, order=None, best_only=True):
    """Loop-closure candidate pairs from appearance (Štivec et al., Section 2.3, "Loop closing").

    appearance: (n, p) coefficient vectors (Euclidean distances), or with
        ``precomputed=True`` an (n, n) symmetric distance matrix.
    consecutive_pairs: (c, 2) pairs of consecutive nodes (default (i, i+1)).
    factor: a pair qualifies when its distance is below ``factor`` times the
        ``percentile``-th percentile of the consecutive distances (a robust "any").
    min_separation: the two nodes must lie more than this many steps apart in sequence
        (``order``: the sequence position of each node, default 0..n-1, e.g. frame indices).
    best_only: keep, for each node, only its most similar qualifying partner.
    Returns (k, 2) int64 pairs i < j (node indices), sorted.
    """
    dist = _distance_matrix(appearance, precomputed)
    if not (np.isfinite(factor) and 0 < factor < 1):
        raise HierlocError(f"factor must lie strictly between 0 and 1, got {factor!r}")
    if not (0 <= percentile <= 100):
        raise HierlocError(f"percentile must lie in [0, 100], got {percentile!r}")
    if min_separation < 0:
        raise HierlocError(f"min_separation must be >= 0, got {min_separation!r}")
    n = dist.shape[0]
    seq = np.arange(n) if order is None else np.asarray(order, dtype=np.int64).reshape(-1)
    if seq.shape[0] != n:
        raise HierlocError(f"order must have one entry per node ({n}), got {seq.shape[0]}")
    if consecutive_pairs is None:
        cons = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    else:
        _, cons, _, _ = check_graph(n, consecutive_pairs)
    if len(cons) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    thr = factor * np.percentile(dist[cons[:, 0], cons[:, 1]], percentile)
    eligible = np.abs(seq[:, None] - seq[None, :]) > min_separation
    eligible[cons[:, 0], cons[:, 1]] = False
    eligible[cons[:, 1], cons[:, 0]] = False
    np.fill_diagonal(eligible, False)
    d = np.where(eligible, dist, np.inf)
    if best_only:
        j = np.argmin(d, axis=1)
        i = np.arange(n)
        keep = d[i, j] < thr
        pairs = np.stack([i[keep], j[keep]], axis=1)
    else:
        pairs = np.argwhere(d < thr)
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.sort(pairs, axis=1), axis=0).astype(np.int64)


def pass_labels_from_edges(n_nodes, edges) -> np.ndarray:
    """(n,) pass of every node: the connected components of the consecutive edges, numbered
    in the order of their first node (a pass is a run of consecutive frames)."""
    n = int(n_nodes)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    lab = connected_components(_adjacency(n, e), directed=False)[1]
    first = np.full(int(lab.max()) + 1 if n else 0, n)
    np.minimum.at(first, lab, np.arange(n))
    order = np.empty_like(first)
    order[np.argsort(first, kind="stable")] = np.arange(len(first))
    return order[lab]


def pass_candidates(appearance, edges, ratio=3.0, precomputed=False):
    """Loop-closure candidates across passes, with the distance appearance suggests.

    appearance: (n, p) coefficient vectors (Euclidean distances; e.g. the global eigenspace
    of Štivec et al. Sect. 3.2) or, with ``precomputed``, an (n, n) distance matrix;
    edges: (m, 2) the consecutive edges, whose components are the passes.

    For every ordered pair of passes (p, q) and every node i of p, the node j of q whose
    image is nearest to i's is a candidate when ``d(i, j) <= ratio * c``, with ``c`` the
    median distance between consecutive nodes on the data at hand (a robust "any two
    consecutive images" of Štivec et al. Sect. 2.3; ``ratio`` > 0, default 3, chosen on the
    tune worlds: ``evaluation/layout_ablation.py``).  The ratio ``d(i, j) / c`` is
    also the distance of the two places estimated in consecutive steps (an image changes
    about in proportion to the displacement over a few steps), returned as the pair's rest
    length; why one frame of each other pass: a revisit is seen from the nearest place of
    the other pass, whichever frame that is.

    Returns (pairs (k, 2) int64 with i < j, sorted; lengths (k,) float, the smallest ratio
    of a pair found from both sides).
    """
    dist = _distance_matrix(appearance, precomputed)
    if not (np.isfinite(ratio) and ratio > 0):
        raise HierlocError(f"ratio must be a finite number > 0, got {ratio!r}")
    n = dist.shape[0]
    _, cons, _, _ = check_graph(n, edges)
    empty = np.zeros((0, 2), np.int64), np.zeros(0)
    if len(cons) == 0:
        return empty
    ref = float(np.median(dist[cons[:, 0], cons[:, 1]]))
    if ref <= 0:
        return empty
    lab = pass_labels_from_edges(n, cons)
    n_pass = int(lab.max()) + 1
    if n_pass < 2:
        return empty
    # nearest node of every other pass: mask the own pass, argmin per (node, pass)
    pairs, lengths = [], []
    for q in range(n_pass):
        cols = np.flatnonzero(lab == q)
        rows = np.flatnonzero(lab != q)
        sub = dist[np.ix_(rows, cols)]
        k = np.argmin(sub, axis=1)
        d = sub[np.arange(len(rows)), k] / ref
        ok = d <= ratio
        pairs.append(np.stack([rows[ok], cols[k[ok]]], axis=1))
        lengths.append(d[ok])
    pr, ln = np.concatenate(pairs), np.concatenate(lengths)
    if len(pr) == 0:
        return empty
    uniq, out = shortest_per_pair(pr, ln)
    return uniq.astype(np.int64), out


def piece_ties(appearance, edges, pairs, slack=1.0, precomputed=False):
    """Springs that tie the pieces of a layout graph that the loop candidates left apart.

    appearance: (n, p) coefficient vectors or, with ``precomputed``, an (n, n) distance
    matrix; edges: (m, 2) the consecutive edges; pairs: (k, 2) the loop pairs already found
    (e.g. :func:`pass_candidates`).  The pieces are the connected components of
    ``edges`` + ``pairs``; for every two pieces P, Q the distance of their most alike images,
    ``r(P, Q) = min d(i, j) / c`` over i in P, j in Q (``c`` the median consecutive
    distance, as in :func:`pass_candidates`), and the pieces are joined along the minimum
    spanning tree of ``r``.  Along a tree edge (P, Q) every node of either piece is tied to
    its nearest node of the other when their ratio is at most ``slack * r(P, Q)``
    (``slack`` >= 1; the default 1 ties the most alike pair alone), with that ratio as rest
    length.  Why: an aspect holds frames of one visual place, so its pieces are passes
    that the threshold of :func:`pass_candidates` missed, and a layout's pieces are laid out
    each on its own and centred on one another; in the tune worlds' aspects they were
    laterally offset passes 0.3-1.4 m apart whose most alike pair was the truly nearest
    one (in 33 of 34 pieces).  The rest length of a tie underestimates such an offset
    (appearance changes less than in proportion far from a place), so more ties than the
    most alike pair pull the passes too close along their whole length: on the tune
    worlds the bottom residual weighted by members rose with ``slack``
    (``evaluation/ablations/tie_pieces/``).

    Returns (pairs (t, 2) int64 with i < j, sorted; lengths (t,)), empty when the graph is
    in one piece.
    """
    from scipy.sparse.csgraph import minimum_spanning_tree

    dist = _distance_matrix(appearance, precomputed)
    if not (np.isfinite(slack) and slack >= 1):
        raise HierlocError(f"slack must be a finite number >= 1, got {slack!r}")
    n = dist.shape[0]
    _, cons, _, _ = check_graph(n, edges)
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    empty = np.zeros((0, 2), np.int64), np.zeros(0)
    n_pc, lab = connected_components(_adjacency(n, np.concatenate([cons, pr])), directed=False)
    if n_pc < 2:
        return empty
    ref = float(np.median(dist[cons[:, 0], cons[:, 1]])) if len(cons) else 0.0
    if not ref > 0:
        return empty
    ratio = dist / ref
    # the smallest ratio between every two pieces: per row the minimum over each piece's
    # columns, then per piece the minimum over its rows
    col = np.full((n, n_pc), np.inf)
    np.minimum.at(col.T, lab, ratio.T)
    best = np.full((n_pc, n_pc), np.inf)
    np.minimum.at(best, lab, col)
    np.fill_diagonal(best, np.inf)
    # minimum_spanning_tree reads 0 as "no edge": shift every weight by one
    tree = minimum_spanning_tree(np.where(np.isfinite(best), best + 1.0, 0.0)).tocoo()
    out, lengths = [], []
    for p, q in zip(tree.row.tolist(), tree.col.tolist(), strict=True):
        lim = slack * best[p, q]
        for a, b in ((p, q), (q, p)):
            rows, cols = np.flatnonzero(lab == a), np.flatnonzero(lab == b)
            sub = ratio[np.ix_(rows, cols)]
            k = np.argmin(sub, axis=1)
            d = sub[np.arange(len(rows)), k]
            ok = d <= lim
            out.append(np.stack([rows[ok], cols[k[ok]]], axis=1))
            lengths.append(d[ok])
    uniq, ln = shortest_per_pair(np.concatenate(out), np.concatenate(lengths))
    return uniq.astype(np.int64), ln


def pair_lengths(appearance, edges, pairs) -> np.ndarray:
    """The rest lengths :func:`pass_candidates` gives: for every node pair of ``pairs``
    (k, 2), the distance of its ``appearance`` rows over the median distance between the
    nodes of the consecutive ``edges`` (0 when there are no edges)."""
    a = np.asarray(appearance, dtype=np.float64)
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(pr) == 0 or len(e) == 0:
        return np.zeros(len(pr))
    ref = float(np.median(np.linalg.norm(a[e[:, 1]] - a[e[:, 0]], axis=1)))
    if ref <= 0:
        return np.zeros(len(pr))
    return np.linalg.norm(a[pr[:, 1]] - a[pr[:, 0]], axis=1) / ref
