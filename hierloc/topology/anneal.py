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
* stable when the largest uncapped displacement stays below ``tol * kappa`` for
  ``patience`` iterations; otherwise stopped at ``max_iter`` or ``time_limit`` (these are
  the fields of :class:`~hierloc.topology.forces.AnnealParams`, ``ForceParams.anneal``).

Merging ("Loop closing", Fig. 8): in the stable solution a loop-closure pair is merged when
its distance is below ``merge.ratio`` times the median (``merge.ref="median"``, robust) or
the shortest (``"min"``, the paper's "any two consecutive nodes") edge length.  Merged
pairs are grouped with union-find (connected components).

Loop-closure candidates: pairs of images "significantly more similar in appearance than any
two consecutive images in the sequence".  "Any" (the minimum) is fragile to one repeated
frame, so the threshold is ``factor`` (< 1) times a low percentile of the consecutive
distances.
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


def initial_layout(n_nodes, edges, headings, loop_pairs=None, kappa=1.0, jitter=0.0, rng=None):
    """Dead-reckoning layout: kappa steps along the edge headings, plus seeded jitter.

    Each connected component (over the edges) is traversed breadth first; node j reached
    from i over edge i->j (heading h) goes to ``p_i + kappa (cos h, sin h)``, over edge j->i
    to ``p_i - kappa (cos h, sin h)``.  A later component starts at the position of the
    placed node its first loop pair names, or else beside the placed nodes.
    """
    n, e, h, lc = check_graph(n_nodes, edges, headings, loop_pairs)
    rng = as_generator(rng)
    pos = np.full((n, 2), np.nan)
    step = kappa * np.stack([np.cos(h), np.sin(h)], axis=1)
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


def _anneal(pos, e, h, lc, params: ForceParams, deadline):
    """Anneal positions in place; returns (n_iter, stopped, energies, max_steps)."""
    n = len(pos)
    k = params.kappa
    n_comp = connected_components(_adjacency(n, np.concatenate([e, lc])), directed=False)[0]
    use_gravity = n_comp > 1
    an = params.anneal
    t = an.t0
    t_floor = an.t_min
    tol = an.tol * k
    model = ForceModel(n, e, h, lc, params, gravity=use_gravity)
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
        stable = stable + 1 if biggest < tol else 0
        if stable >= an.patience:
            stopped = "converged"
            break
        t = max(t_floor, t * an.cooling)
        if deadline is not None and time.perf_counter() > deadline:
            stopped = "time_limit"
            break
    return it, stopped, energies, steps


def layout(n_nodes, edges, headings, loop_pairs=None, params: ForceParams | None = None,
           rng=None, initial=None) -> Layout:
    """Anneal the force model of eq. (7) on G = (V, E) to a stable layout, merging loops.

    n_nodes: number of nodes; edges (m, 2) int node pairs i->j; headings (m,) preferred
    direction (radians, map frame) of each edge i->j; loop_pairs (k, 2) node pairs pulled
    together by the loop-closing force; params: ForceParams; rng: seed or Generator (used
    for the initial jitter only); initial: optional (n, 2) start instead of dead reckoning.

    Merging rounds (``params.merge.rounds``): after a stable solution, the loop pairs closer
    than the merge threshold are fused (each merge group becomes one node carrying the
    edges, loop pairs and a single charge of its members) and the contracted map is
    annealed again from where it stands, until no new pair merges.  Fused pairs zip their
    neighbours together (two parallel edges from one node with the same heading).  With
    ``merge.rounds = 0`` the merge test is applied once, to the first stable solution.
    """
    params = ForceParams() if params is None else params
    if not isinstance(params, ForceParams):
        raise HierlocError(f"params must be a ForceParams, got {type(params).__name__}")
    n, e, h, lc = check_graph(n_nodes, edges, headings, loop_pairs)
    rng = as_generator(rng)
    t_start = time.perf_counter()
    an = params.anneal
    deadline = None if an.time_limit is None else t_start + an.time_limit
    if initial is None:
        pos = initial_layout(n, e, h, lc, kappa=params.kappa, jitter=an.jitter, rng=rng)
    else:
        pos = np.array(initial, dtype=np.float64)
        if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
            raise HierlocError(f"initial must be a finite ({n}, 2) array, got shape {pos.shape}")
    groups = np.arange(n)
    energies: list[float] = []
    steps: list[float] = []
    n_iter, stopped = 0, "max_iter"
    for rnd in range(params.merge.rounds + 1):
        n_groups = int(groups.max()) + 1
        counts = np.bincount(groups, minlength=n_groups)[:, None]
        pg = np.stack([np.bincount(groups, pos[:, c], minlength=n_groups) for c in range(2)],
                      axis=1) / counts
        eg = groups[e]
        keep = eg[:, 0] != eg[:, 1]
        eg, hg = eg[keep], h[keep]
        lg = groups[lc] if len(lc) else np.zeros((0, 2), np.int64)
        lg = lg[lg[:, 0] != lg[:, 1]]
        if len(lg):
            lg = np.unique(np.sort(lg, axis=1), axis=0)
        it, stopped, en, st = _anneal(pg, eg, hg, lg, params, deadline)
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
    seconds = time.perf_counter() - t_start
    if len(lc):
        merged = lc[groups[lc[:, 0]] == groups[lc[:, 1]]]
        merged = np.unique(np.sort(merged, axis=1), axis=0) if len(merged) else merged
    else:
        merged = np.zeros((0, 2), np.int64)
    return Layout(positions=pos, merged=merged.astype(np.int64), groups=groups, n_iter=n_iter,
                  converged=stopped == "converged", stopped=stopped, seconds=seconds,
                  energy=np.asarray(energies), max_step=np.asarray(steps))


def _merge_into(groups, new_pairs):
    """Union the current groups with group pairs ``new_pairs``; relabel 0..g-1."""
    n_groups = int(groups.max()) + 1
    lab = merge_groups(n_groups, new_pairs)
    return lab[groups]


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
    a = np.asarray(appearance, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1:
        raise HierlocError(f"appearance must be an (n, p) array or (n, n) distance matrix, "
                           f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise HierlocError("appearance contains NaN or infinite values")
    if not (np.isfinite(factor) and 0 < factor < 1):
        raise HierlocError(f"factor must lie strictly between 0 and 1, got {factor!r}")
    if not (0 <= percentile <= 100):
        raise HierlocError(f"percentile must lie in [0, 100], got {percentile!r}")
    if min_separation < 0:
        raise HierlocError(f"min_separation must be >= 0, got {min_separation!r}")
    n = a.shape[0]
    if precomputed:
        if a.shape != (n, n) or not np.allclose(a, a.T):
            raise HierlocError(f"a precomputed distance matrix must be square and symmetric, "
                               f"got shape {a.shape}")
        dist = a
    else:
        sq = np.einsum("ij,ij->i", a, a)
        dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * a @ a.T, 0.0))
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
