"""The physical force model of a topological map (Štivec et al., Section 2.3, eqs. 2-7).

Implements the forces of "Physical force model" and "Loop closing" in Section 2.3 of
Štivec et al. (after Hafner's model and Fruchterman & Reingold 1991):

* repulsion between ALL node pairs, eq. (3) ``F_rep(v, w) = -kappa nu / d``;
* springs on the edges, eq. (3) ``F_attr(v, w) = d nu / kappa``;
* the rotational force, eq. (4) ``F_rot(v, w) = nu_perp d dtau`` that turns every edge
  toward its preferred orientation (the compass heading);
* the loop-closing force, eq. (6) ``F_lc(v, w) = gamma d nu / kappa`` between nodes whose
  images look alike (``0 < gamma < 1``).

Here ``nu(v, w) = p_w - p_v`` and ``d = |nu|``; a force "on v" is what moves node v.

Reading of eqs. (3) and (6) (``force_law``).  With ``nu`` the full vector, eq. (3) as
printed gives a repulsion of magnitude ``kappa`` whatever the distance (a far node pushes
as hard as a neighbour; the middle edges of a long path stretch like ``sqrt(n)``) and
springs of magnitude ``d**2 / kappa``.  The default ``force_law="unit"`` reads ``nu`` in
eqs. (3) and (6) as the unit direction, as eq. (4) does for ``nu_perp``: springs
``d / kappa`` (Hooke), repulsion ``kappa / d`` (the Fruchterman-Reingold form), loop closing
``gamma d / kappa``.  Then springs, loop closing and rotation (``d dtau``) are all linear in
the length, so the shape of the solution does not depend on how far repulsion stretches
the map, and a loop pair is a stable zero-length spring that merges (with the printed
reading the loop force ``gamma d**2`` vanishes faster than the repulsion of the partner's
neighbours grows, and revisits stay apart).  Also available: ``"printed"`` (eq. 3 and 6
with the full vector) and ``"fr"`` (Fruchterman & Reingold 1991: springs ``d**2 / kappa``,
repulsion ``kappa**2 / d``).  All three give the two-node equilibrium ``d = kappa``.

Rest lengths (an extension of eqs. 3 and 6 for two cases the paper's model cannot express).
A loop-closing spring may have a rest length ``l`` in units of the current mean edge length:
its magnitude's factor ``d`` becomes ``d - l`` (unit law: ``gamma (d - l) / kappa``).  Its
pair then settles at the distance the two images' likeness suggests (``LoopParams``: passes
through one place a few steps apart stay that far apart instead of being pulled onto each
other; pairs that look closer than consecutive frames still come together and merge).
Measured in mean edge lengths the rest length follows the scale the repulsion gives the map.
An edge spring may have a rest length in units of kappa (the top level: aspects as far apart
as the robot travelled between them).  ``l = 0`` is the printed model.

Loop-closure pairs do not repel each other: they are the model's hypothesis that the two
images were taken at the same place, and eq. (6) is their interaction (with the repulsion
kept, a pair could never come closer than about ``kappa / sqrt(gamma)`` and never merge).
With ``shield`` (default) a node of a loop pair is not repelled by the edge neighbours of
its partner either (they are consecutive to the same place); without it, where three
passes meet, the partners' neighbours push the pair apart by about one edge length.

Rotation: ``dtau`` is the wrapped difference (preferred heading - current edge angle) in
``(-pi, pi]``; the head node of the edge is pushed along the unit normal ``nu_perp`` (``nu``
turned by +90 degrees) by ``rot_weight * d * dtau`` and the tail node by the opposite
force, so the pair is antisymmetric, ``F_rot(v, w) = -F_rot(w, v)``, and the edge turns
toward the preferred direction.  ``rot_weight`` scales eq. (4) (the paper gives no weight).

All pairwise terms are numpy arrays over node pairs (``n x n`` blocks of at most
``block`` rows), or, with ``rep_cutoff`` set, over the pairs closer than the cutoff found
with a k-d tree (repulsion beyond the cutoff is dropped: faster for large maps, not the
paper's all-pairs model).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hierloc._util import HierlocError
from hierloc._validate import Checker
from hierloc.angles import wrap_angle

__all__ = [
    "AnnealParams",
    "ForceParams",
    "MergeParams",
    "attractive_forces",
    "repulsive_forces",
    "rotational_forces",
    "loop_closing_forces",
    "loop_rest_lengths",
    "total_forces",
    "check_graph",
    "repulsion_exclusions",
    "ForceModel",
]

_EPS = 1e-9
# force law -> (spring power: F = d**p nu_hat / kappa, repulsion (a, b): kappa**a / d**b)
_LAWS = {"unit": (1, (1, 1)), "printed": (2, (1, 0)), "fr": (2, (2, 1))}


@dataclass(frozen=True)
class AnnealParams:
    """The annealing of the force model (:func:`hierloc.topology.anneal.layout`): moves of
    Fruchterman & Reingold (1991) with a temperature that caps each step, preconditioned by
    the stiffness of every node, with heavy-ball momentum.

    t0 : initial temperature, the largest displacement of a node in one step, in units of the
        current mean edge length (at least kappa; default 0.5).
    cooling : the temperature is multiplied by this every iteration ("quench"; default 0.97)
        ...
    t_min : ... until it reaches this floor, where it stays ("simmer"; default 0.05).
    step : damping of the preconditioned step, displacement = step * F / stiffness
        (default 0.5).
    momentum : heavy-ball factor in [0, 1) of the moves (default 0.8; 0 = plain F&R moves),
        with a restart whenever the velocity points against the force.
    max_iter : iteration cap of every annealing (per merging round and piece; default
        10000: a bottom level whose passes several loop pairs of conflicting lengths tie
        settles slowly, and a cap it reaches leaves it unstable).
    tol : stable when the largest (uncapped) displacement is below tol times the current
        mean edge length (at least kappa, the unit of the temperature; default 1e-3) ...
    patience : ... for this many consecutive iterations (default 10).
    time_limit : wall-clock cap in seconds (default None: no cap).
    jitter : standard deviation of the seeded noise added to the initial layout, times kappa
        (default 0.01), so that coincident dead-reckoned nodes can separate.
    """

    t0: float = 0.5
    cooling: float = 0.97
    t_min: float = 0.05
    step: float = 0.5
    momentum: float = 0.8
    max_iter: int = 10000
    tol: float = 1e-3
    patience: int = 10
    time_limit: float | None = None
    jitter: float = 0.01

    def __post_init__(self):
        c = Checker("AnnealParams", self)
        c.number("t0", 0, lo_open=True)
        c.number("t_min", 0, lo_open=True)
        if self.t_min > self.t0:
            c.fail("t_min", f"<= t0 ({self.t0})")
        c.number("cooling", 0, 1, lo_open=True)
        c.number("step", 0, 1, lo_open=True)
        c.number("momentum", 0, 1, hi_open=True)
        c.integer("max_iter", 1)
        c.integer("patience", 1)
        c.number("tol", 0, lo_open=True)
        c.number("time_limit", 0, lo_open=True, optional=True)
        c.number("jitter", 0)


@dataclass(frozen=True)
class MergeParams:
    """Merging of loop pairs (Štivec et al. Sect. 2.3, "Loop closing"): a candidate pair is
    fused when the annealed layout brings it closer than ``ratio`` times the reference length
    of consecutive edges (:func:`hierloc.topology.anneal.merge_pairs`).

    ratio : merge below this many times the reference length (default 0.5: with the rest
        lengths of :class:`~hierloc.topology.hierarchy.LoopParams` a pair settles at the
        distance its appearance suggests, so this merges the pairs whose images are at least
        twice as alike as consecutive ones, the paper's "significantly closer";
        ``evaluation/layout_ablation.py``).
    ref : the reference, ``"median"`` of the consecutive edges (default; robust to one long
        edge) or ``"min"`` (the paper's "any two consecutive").
    rounds : how often merged pairs are fused and the contracted map re-annealed (default 5;
        0 = the merge test on the first stable solution only; see ``anneal.layout``).
    """

    ratio: float = 0.5
    ref: str = "median"
    rounds: int = 5

    def __post_init__(self):
        c = Checker("MergeParams", self)
        c.number("ratio", 0, lo_open=True)
        c.choice("ref", ("median", "min"))
        c.integer("rounds", 0)


@dataclass(frozen=True)
class ForceParams:
    """Parameters of the force model (all lengths in units of kappa), of its annealing and of
    the merging of loop pairs.

    kappa : preferred edge length (default 1; the paper uses 1, there is no distance
        information).
    gamma : loop-closing force factor of eq. (6), strictly between 0 and 1 (default 0.5).
    rot_weight : weight of the rotational force of eq. (4), which the paper does not give
        (default 20.0).
    rep_weight : weight of the repulsion (default 1 = eq. 3; 0 switches it off).
    force_law : ``"unit"`` (default: springs d/kappa, repulsion kappa/d, loop gamma d/kappa),
        ``"printed"`` (d^2/kappa, kappa, gamma d^2/kappa) or ``"fr"`` (d^2/kappa, kappa^2/d,
        ...); see the module docstring.
    rep_cutoff : if set, repulsion only between pairs closer than this many kappa (default
        None: all pairs, as the paper).
    shield : no repulsion between a node of a loop pair and the edge neighbours of its
        partner (besides none within the pair; default True); see ``repulsion_exclusions``.
    gravity : pull of constant magnitude gravity * kappa toward the centroid (default 0.05),
        applied only when a graph of several pieces (components over the edges and loop
        pairs) is annealed jointly (``pieces="joint"``); they would otherwise drift apart.
    pieces : ``"separate"`` (default: every piece annealed on its own and centred on the
        origin; nothing in the model places them relative to each other) or
        ``"joint"`` (all pieces in one annealing, held together by ``gravity``); see
        :func:`hierloc.topology.anneal.layout`.
    block : largest number of rows of a pairwise block (default 1024; memory ~ 40 * block * n
        bytes).
    anneal : the annealing, an :class:`AnnealParams`.
    merge : the merging of loop pairs, a :class:`MergeParams`.
    """

    kappa: float = 1.0
    gamma: float = 0.5
    rot_weight: float = 20.0
    rep_weight: float = 1.0
    force_law: str = "unit"
    rep_cutoff: float | None = None
    shield: bool = True
    gravity: float = 0.05
    pieces: str = "separate"
    block: int = 1024
    anneal: AnnealParams = field(default_factory=AnnealParams)
    merge: MergeParams = field(default_factory=MergeParams)

    def __post_init__(self):
        c = Checker("ForceParams", self)
        c.number("kappa", 0, lo_open=True)
        c.number("gamma", 0, 1, lo_open=True, hi_open=True)
        c.number("rot_weight", 0)
        c.number("rep_weight", 0)
        c.choice("force_law", sorted(_LAWS))
        c.number("rep_cutoff", 0, lo_open=True, optional=True)
        c.boolean("shield")
        c.number("gravity", 0)
        c.choice("pieces", ("separate", "joint"))
        c.integer("block", 1)
        c.instance("anneal", AnnealParams)
        c.instance("merge", MergeParams)


def check_graph(n_nodes, edges, headings=None, loop_pairs=None):
    """Validate and normalize a graph; return (n, edges (m,2) int64, headings (m,), loops).

    Raises HierlocError on a bad node count, edges out of range or self-loops, headings of
    the wrong length or not finite, loop pairs out of range.
    """
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, (int, np.integer)) or n_nodes < 1:
        raise HierlocError(f"n_nodes must be a positive integer, got {n_nodes!r}")
    n = int(n_nodes)

    def pairs(arr, name):
        a = np.asarray([] if arr is None else arr)
        if a.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        if a.ndim != 2 or a.shape[1] != 2:
            raise HierlocError(f"{name} must have shape (m, 2), got {a.shape}")
        if not np.issubdtype(a.dtype, np.integer):
            if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
                raise HierlocError(f"{name} must hold integer node indices, got dtype {a.dtype}")
        a = a.astype(np.int64)
        if a.min() < 0 or a.max() >= n:
            raise HierlocError(f"{name} refer to nodes outside 0..{n - 1}: "
                               f"range {a.min()}..{a.max()}")
        if np.any(a[:, 0] == a[:, 1]):
            i = int(np.flatnonzero(a[:, 0] == a[:, 1])[0])
            raise HierlocError(f"{name} row {i} joins node {a[i, 0]} to itself")
        return a

    e = pairs(edges, "edges")
    lc = pairs(loop_pairs, "loop_pairs")
    if headings is None:
        h = np.zeros(len(e))
    else:
        h = np.asarray(headings, dtype=np.float64).reshape(-1)
        if h.shape[0] != e.shape[0]:
            raise HierlocError(f"headings must have one entry per edge ({e.shape[0]}), "
                               f"got {h.shape[0]}")
        if not np.all(np.isfinite(h)):
            i = int(np.flatnonzero(~np.isfinite(h))[0])
            raise HierlocError(f"headings must be finite radians, got {h[i]} at edge {i}")
    return n, e, h, lc


def _edge_vectors(pos, pairs):
    nu = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    d = np.sqrt(np.einsum("ij,ij->i", nu, nu))
    return nu, d


def _scatter(n, pairs, f_head):
    """Sum forces f_head (on node pairs[:,1]) and -f_head (on pairs[:,0]) per node."""
    out = np.empty((n, 2))
    for c in range(2):
        out[:, c] = (np.bincount(pairs[:, 1], f_head[:, c], minlength=n)
                     - np.bincount(pairs[:, 0], f_head[:, c], minlength=n))
    return out


def attractive_forces(pos, edges, kappa=1.0, weight=1.0, law="unit", rest=None):
    """Spring forces of eq. (3) on every edge, summed per node.

    ``law="unit"``: ``weight * nu / kappa`` on the tail (magnitude d/kappa, energy
    ``weight d**2 / (2 kappa)``); ``"printed"``/``"fr"``: ``weight * d nu / kappa``
    (magnitude d**2/kappa, energy ``weight d**3 / (3 kappa)``).  ``rest`` (m,): rest lengths
    (absolute); the magnitude's factor ``d`` becomes ``d - rest`` (unit law: Hooke's spring
    ``weight (d - rest) / kappa``, energy ``weight (d - rest)**2 / (2 kappa)``; d**2 laws:
    ``weight (d - rest) d / kappa``, energy ``weight (d**3 / 3 - rest d**2 / 2) / kappa``).
    Returns (forces (n,2), energy).
    """
    pos = np.asarray(pos, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    nu, d = _edge_vectors(pos, edges)
    r = np.zeros(len(d)) if rest is None else np.asarray(rest, dtype=np.float64).reshape(-1)
    shrink = 1.0 - r / np.maximum(d, _EPS)              # (d - rest) / d
    if _LAWS[law][0] == 1:
        f_tail = weight * (shrink / kappa)[:, None] * nu  # on edges[:,0], toward the head
        energy = float(weight * np.sum((d - r) ** 2) / (2.0 * kappa))
    else:
        f_tail = weight * (shrink * d / kappa)[:, None] * nu
        energy = float(weight * np.sum(d ** 3 / 3.0 - r * d ** 2 / 2.0) / kappa)
    return _scatter(len(pos), edges, -f_tail), energy


def loop_closing_forces(pos, loop_pairs, kappa=1.0, gamma=0.5, law="unit", rest=None):
    """Loop-closing forces of eq. (6): gamma times the spring, with optional rest lengths
    (absolute, see :func:`attractive_forces`); returns (forces, energy)."""
    return attractive_forces(pos, loop_pairs, kappa=kappa, weight=gamma, law=law, rest=rest)


def loop_rest_lengths(pos, edges, loop_lengths):
    """Absolute rest lengths of the loop-closing springs: ``loop_lengths`` (k,) are in units
    of the current mean edge length (at least nothing: a graph without edges uses 1)."""
    if loop_lengths is None:
        return None
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    unit = 1.0
    if len(e):
        nu = pos[e[:, 1]] - pos[e[:, 0]]
        unit = float(np.mean(np.sqrt(np.einsum("ij,ij->i", nu, nu))))
    return np.asarray(loop_lengths, dtype=np.float64).reshape(-1) * unit


def rotational_forces(pos, edges, headings, weight=1.0):
    """Rotational forces of eq. (4) that turn edge i->j toward ``headings``.

    The head j gets ``weight * d * dtau * nu_perp`` and the tail i its negative, with
    ``dtau = wrap(heading - angle(nu))``.  Returns (forces (n,2), energy) with energy
    ``sum weight * d**2 * dtau**2 / 2``; eq. (4) is the tangential part of its negative
    gradient (the radial part, ``-weight d dtau**2``, would let a reversed edge shrink to
    nothing instead of turning, so it is left out as in the paper).
    """
    pos = np.asarray(pos, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    nu, d = _edge_vectors(pos, edges)
    angle = np.arctan2(nu[:, 1], nu[:, 0])
    dtau = np.angle(np.exp(1j * (np.asarray(headings, dtype=np.float64) - angle)))
    safe = np.maximum(d, _EPS)
    perp = np.stack([-nu[:, 1], nu[:, 0]], axis=1) / safe[:, None]
    f_head = (weight * d * dtau)[:, None] * perp
    energy = float(0.5 * weight * np.sum((d * dtau) ** 2))
    return _scatter(len(pos), edges, f_head), energy


def _exclusion_codes(n, exclude):
    if exclude is None or len(exclude) == 0:
        return None
    ex = np.asarray(exclude, dtype=np.int64).reshape(-1, 2)
    return np.unique(np.concatenate([ex[:, 0] * n + ex[:, 1], ex[:, 1] * n + ex[:, 0]]))


def repulsive_forces(pos, kappa=1.0, law="unit", weight=1.0, exclude=None, cutoff=None,
                     block=1024, want_stiffness=False):
    """Repulsion of eq. (3) between all node pairs except those in ``exclude``.

    Force on v from w: ``-kappa**a nu / d**(b+1)`` (magnitude ``kappa**a / d**b``) with
    (a, b) = (1, 1) for ``law="unit"`` (energy ``-kappa ln d`` per pair), (2, 1) for
    ``"fr"`` (``-kappa**2 ln d``), (1, 0) for ``"printed"`` (``-kappa d``).  With
    ``cutoff`` only pairs closer than ``cutoff`` (absolute length) interact.  Returns
    (forces (n,2), energy) and, with ``want_stiffness``, the per-node sum of the pair
    stiffness ``kappa**a / d**(b+1)`` (used to precondition the annealing step).
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    forces = np.zeros((n, 2))
    stiff = np.zeros(n)
    energy = 0.0
    if n < 2 or weight == 0:
        return (forces, energy, stiff) if want_stiffness else (forces, energy)
    codes = _exclusion_codes(n, exclude)
    pa, pb = _LAWS[law][1]
    ka = kappa ** pa

    def pair_terms(d2):
        """(force coefficient on nu, energy terms, stiffness) from squared distances."""
        if pb == 1:
            coef = ka / d2
            return coef, -0.5 * ka * np.log(d2), coef
        dd = np.sqrt(d2)
        coef = ka / dd
        return coef, -ka * dd, coef

    if cutoff is not None:
        from scipy.spatial import cKDTree

        pr = cKDTree(pos).query_pairs(float(cutoff), output_type="ndarray").astype(np.int64)
        if codes is not None and len(pr):
            pr = pr[~np.isin(pr[:, 0] * n + pr[:, 1], codes)]
        if len(pr) == 0:
            return (forces, energy, stiff) if want_stiffness else (forces, energy)
        nu, d = _edge_vectors(pos, pr)
        coef, en, kk = pair_terms(np.maximum(d * d, _EPS * _EPS))
        # force on the head (pr[:,1]) points away from the tail: +coef * nu
        forces = weight * _scatter(n, pr, coef[:, None] * nu)
        stiff = weight * (np.bincount(pr[:, 0], kk, minlength=n)
                          + np.bincount(pr[:, 1], kk, minlength=n))
        energy = float(weight * np.sum(en))
        return (forces, energy, stiff) if want_stiffness else (forces, energy)

    forces, total, stiff = _dense_repulsion(pos, ka, pb, int(block), codes=codes)
    energy = weight * (-0.25 if pb == 1 else -0.5) * ka * total
    forces *= weight
    stiff *= weight
    return (forces, energy, stiff) if want_stiffness else (forces, energy)


def _dense_repulsion(pos, ka: float, pb: int, rows: int, mask=None, codes=None):
    """The repulsion between every ordered node pair, ``rows`` rows of the n x n terms at a
    time in four reused buffers (they stay in the cache): returns the forces (n, 2) with the
    coefficient ``ka / d**(pb + 1)`` on ``nu``, the per-node stiffness (the sum of those
    coefficients) and the sum over the pairs of ``ln d**2`` (``pb = 1``) or ``d`` (``pb =
    0``), from which the energy follows.  Pairs that do not interact: a dense 0 / 1 ``mask``
    (n, n), or else the node itself and the ``codes`` ``i n + j`` of
    :func:`_exclusion_codes`."""
    n = len(pos)
    x, y = pos[:, 0], pos[:, 1]
    forces = np.empty((n, 2))
    stiff = np.empty(n)
    total = 0.0
    rows = max(1, min(n, int(rows)))
    dx, dy, d2, t = (np.empty((rows, n)) for _ in range(4))
    for s in range(0, n, rows):
        k = min(n, s + rows) - s
        X, Y, D2, T = dx[:k], dy[:k], d2[:k], t[:k]
        np.subtract(x[None, :], x[s:s + k, None], out=X)       # nu(v, w), v in the block
        np.subtract(y[None, :], y[s:s + k, None], out=Y)
        np.multiply(X, X, out=D2)
        np.multiply(Y, Y, out=T)
        np.add(D2, T, out=D2)
        np.maximum(D2, _EPS * _EPS, out=D2)
        if pb == 1:                         # coefficient ka / d^2, energy term ln d^2
            np.divide(ka, D2, out=T)
            np.log(D2, out=D2)
        else:                               # coefficient ka / d, energy term d
            np.sqrt(D2, out=D2)
            np.divide(ka, D2, out=T)
        if mask is not None:
            m = mask[s:s + k]
            np.multiply(m, T, out=T)
            np.multiply(m, D2, out=D2)
        else:
            own = np.arange(k)
            T[own, s + own] = 0.0           # no self-interaction
            D2[own, s + own] = 0.0
            if codes is not None:           # nor between the excluded pairs
                c = codes[(codes >= s * n) & (codes < (s + k) * n)]
                T[c // n - s, c % n] = 0.0
                D2[c // n - s, c % n] = 0.0
        stiff[s:s + k] = T.sum(axis=1)
        total += float(np.sum(D2))
        np.multiply(X, T, out=X)
        np.multiply(Y, T, out=Y)
        forces[s:s + k, 0] = -X.sum(axis=1)
        forces[s:s + k, 1] = -Y.sum(axis=1)
    return forces, total, stiff


def repulsion_exclusions(n, edges, loop_pairs, shield=True):
    """Node pairs that do not repel: the loop pairs and, with ``shield``, each node of a loop
    pair with the edge neighbours of its partner (they are consecutive to the same place).

    Returns (k, 2) int64 pairs i < j.
    """
    from scipy.sparse import coo_matrix

    lc = np.asarray(loop_pairs, dtype=np.int64).reshape(-1, 2)
    if len(lc) == 0:
        return lc

    def sym(p):
        r = np.concatenate([p[:, 0], p[:, 1]])
        c = np.concatenate([p[:, 1], p[:, 0]])
        return coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n)).tocsr()

    ex = sym(lc)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if shield and len(e):
        adj = sym(e)
        ex = ex + ex @ adj + adj @ ex
    ex = ex.tocoo()
    pr = np.stack([ex.row, ex.col], axis=1).astype(np.int64)
    pr = pr[pr[:, 0] < pr[:, 1]]
    return np.unique(pr, axis=0)


def total_forces(pos, edges, headings, loop_pairs, params: ForceParams, gravity=False,
                 want_stiffness=False, exclude=None, loop_lengths=None, edge_lengths=None):
    """Net force on every node, eq. (7): repulsion + springs + rotation + loop closing.

    ``exclude``: node pairs without repulsion (default: ``repulsion_exclusions`` of the
    graph with ``params.shield``).  ``loop_lengths`` (k,): rest lengths of the loop-closing
    springs in units of the current mean edge length (default None: zero, eq. 6);
    :func:`loop_rest_lengths`.  ``edge_lengths`` (m,): rest lengths of the edge springs in
    units of kappa (default None: zero, eq. 3).

    Returns (forces (n,2), energy) and with ``want_stiffness`` also a per-node stiffness
    estimate (roughly the diagonal of the Hessian) used as the annealing preconditioner.
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    k = params.kappa
    law = params.force_law
    f, energy, stiff = repulsive_forces(
        pos, kappa=k, law=law, weight=params.rep_weight,
        exclude=(repulsion_exclusions(n, edges, loop_pairs, params.shield)
                 if exclude is None else exclude),
        cutoff=None if params.rep_cutoff is None else params.rep_cutoff * k,
        block=params.block, want_stiffness=True)
    f_att, e_att = attractive_forces(pos, edges, kappa=k, law=law,
                                     rest=None if edge_lengths is None else
                                     k * np.asarray(edge_lengths, np.float64))
    f_rot, e_rot = rotational_forces(pos, edges, headings, weight=params.rot_weight)
    f += f_att + f_rot
    energy += e_att + e_rot
    if len(loop_pairs):
        f_lc, e_lc = loop_closing_forces(pos, loop_pairs, kappa=k, gamma=params.gamma, law=law,
                                         rest=loop_rest_lengths(pos, edges, loop_lengths))
        f += f_lc
        energy += e_lc
    if gravity and params.gravity > 0:
        g = pos.mean(axis=0) - pos
        dist = np.sqrt(np.einsum("ij,ij->i", g, g))
        f += params.gravity * k * g / np.maximum(dist, _EPS)[:, None]
        energy += float(params.gravity * k * dist.sum())
    if not want_stiffness:
        return f, energy
    # Diagonal stiffness per node: springs 1/kappa ("unit") or 2d/kappa (d**2 laws),
    # rotation rot_weight, loop closing gamma times the spring, repulsion sum kappa^a/d^(b+1).
    linear = _LAWS[law][0] == 1

    def spring_stiffness(pairs, w):
        if linear:
            return np.full(len(pairs), w / k)
        _, d = _edge_vectors(pos, pairs)
        return w * (2.0 * d / k + 1e-2)

    if len(edges):
        ke = spring_stiffness(edges, 1.0) + params.rot_weight
        stiff += np.bincount(edges[:, 0], ke, minlength=n) + np.bincount(edges[:, 1], ke,
                                                                          minlength=n)
    if len(loop_pairs):
        kl = spring_stiffness(loop_pairs, params.gamma)
        stiff += np.bincount(loop_pairs[:, 0], kl, minlength=n) + np.bincount(
            loop_pairs[:, 1], kl, minlength=n)
    return f, energy, stiff


class ForceModel:
    """The forces of eq. (7) on one graph, with everything that does not move precomputed.

    Same physics as ``total_forces`` (tests check they agree; ``loop_lengths`` and
    ``edge_lengths`` as there) but fused for the annealing loop: all springs (edges and
    loop pairs) in one pass, the per-node sums by one sparse incidence product, the
    repulsion mask (self, loop pairs, shield) built once for graphs of at most
    ``params.block`` nodes.  ``model(pos)`` returns (forces, energy, stiffness).
    """

    def __init__(self, n, edges, headings, loop_pairs, params: ForceParams, gravity=False,
                 loop_lengths=None, edge_lengths=None):
        from scipy.sparse import csr_matrix

        self.n, self.params, self.gravity = int(n), params, bool(gravity)
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        lc = np.asarray(loop_pairs, dtype=np.int64).reshape(-1, 2)
        self.rest = None
        if loop_lengths is not None and np.any(np.asarray(loop_lengths) > 0):
            self.rest = np.asarray(loop_lengths, dtype=np.float64).reshape(-1)
            if self.rest.shape[0] != len(lc):
                raise HierlocError(f"loop_lengths must have one entry per loop pair "
                                   f"({len(lc)}), got {self.rest.shape[0]}")
        self.edge_rest = None
        if edge_lengths is not None and np.any(np.asarray(edge_lengths) > 0):
            self.edge_rest = params.kappa * np.asarray(edge_lengths, np.float64).reshape(-1)
            if self.edge_rest.shape[0] != len(e):
                raise HierlocError(f"edge_lengths must have one entry per edge ({len(e)}), "
                                   f"got {self.edge_rest.shape[0]}")
        self.edges, self.loops = e, lc
        self.pairs = np.concatenate([e, lc])
        m_e, m = len(e), len(e) + len(lc)
        self.m_e = m_e
        self.w_spring = np.concatenate([np.ones(m_e), np.full(len(lc), params.gamma)])
        self.headings = np.asarray(headings, dtype=np.float64).reshape(-1)
        self.linear = _LAWS[params.force_law][0] == 1
        rows = np.concatenate([self.pairs[:, 1], self.pairs[:, 0]])
        cols = np.concatenate([np.arange(m), np.arange(m)])
        vals = np.concatenate([np.ones(m), -np.ones(m)])
        self.incidence = csr_matrix((vals, (rows, cols)), shape=(self.n, m))
        self.abs_incidence = abs(self.incidence)
        self.exclude = repulsion_exclusions(self.n, e, lc, params.shield)
        self.mask = None
        if params.rep_cutoff is None and self.n <= params.block and params.rep_weight > 0:
            mask = np.ones((self.n, self.n))
            np.fill_diagonal(mask, 0.0)
            if len(self.exclude):
                mask[self.exclude[:, 0], self.exclude[:, 1]] = 0.0
                mask[self.exclude[:, 1], self.exclude[:, 0]] = 0.0
            self.mask = mask
        pa, pb = _LAWS[params.force_law][1]
        self.ka, self.pb = params.rep_weight * params.kappa ** pa, pb

    ROWS = 64         # rows of the pairwise terms computed at once (a few hundred kB)

    def _repulsion(self, pos):
        p = self.params
        if p.rep_weight == 0 or self.n < 2:
            return np.zeros((self.n, 2)), 0.0, np.zeros(self.n)
        if self.mask is None:
            return repulsive_forces(
                pos, kappa=p.kappa, law=p.force_law, weight=p.rep_weight, exclude=self.exclude,
                cutoff=None if p.rep_cutoff is None else p.rep_cutoff * p.kappa,
                block=min(p.block, self.ROWS), want_stiffness=True)
        f, total, stiff = _dense_repulsion(pos, self.ka, self.pb, self.ROWS, mask=self.mask)
        return f, (-0.25 if self.pb == 1 else -0.5) * self.ka * total, stiff

    def __call__(self, pos):
        p = self.params
        k = p.kappa
        f, energy, stiff = self._repulsion(pos)
        if len(self.pairs):
            nu = pos[self.pairs[:, 1]] - pos[self.pairs[:, 0]]
            d2 = np.einsum("ij,ij->i", nu, nu)
            w = self.w_spring
            ne = self.m_e
            if self.rest is None and self.edge_rest is None:
                shrink, r = 1.0, 0.0
            else:                                       # rest lengths of the springs
                d = np.sqrt(d2)
                unit = float(np.mean(d[:ne])) if ne else 1.0
                r = np.concatenate([np.zeros(ne) if self.edge_rest is None else self.edge_rest,
                                    np.zeros(len(d) - ne) if self.rest is None else
                                    self.rest * unit])
                shrink = 1.0 - r / np.maximum(d, _EPS)
            if self.linear:
                f_head = -(w * shrink / k)[:, None] * nu
                if self.rest is None and self.edge_rest is None:
                    energy += float(np.sum(w * d2)) / (2.0 * k)
                else:
                    energy += float(np.sum(w * (d - r) ** 2)) / (2.0 * k)
                ks = w / k
            else:
                d = np.sqrt(d2)
                f_head = -(w * shrink * d / k)[:, None] * nu
                energy += float(np.sum(w * (d2 * d / 3.0 - r * d2 / 2.0))) / k
                ks = w * (2.0 * d / k + 1e-2)
            if ne and p.rot_weight > 0:
                ne_nu = nu[:ne]
                ang = np.arctan2(ne_nu[:, 1], ne_nu[:, 0])
                dtau = wrap_angle(self.headings - ang)
                wd = p.rot_weight * dtau                  # d * nu_perp_hat = (-nu_y, nu_x)
                f_head[:ne, 0] -= wd * ne_nu[:, 1]
                f_head[:ne, 1] += wd * ne_nu[:, 0]
                energy += 0.5 * p.rot_weight * float(np.sum(d2[:ne] * dtau * dtau))
                ks = ks.copy()
                ks[:ne] += p.rot_weight
            f += self.incidence @ f_head
            stiff = stiff + self.abs_incidence @ ks
        if self.gravity and p.gravity > 0:
            g = pos.mean(axis=0) - pos
            dist = np.sqrt(np.einsum("ij,ij->i", g, g))
            f += p.gravity * k * g / np.maximum(dist, _EPS)[:, None]
            energy += float(p.gravity * k * dist.sum())
        return f, energy, stiff
