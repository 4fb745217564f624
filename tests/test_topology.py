"""Tests of hierloc.topology: the force model, annealing, merging, hierarchy (Štivec et al.,
2.3)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.topology import (
    AnnealParams,
    ForceModel,
    ForceParams,
    LoopParams,
    MergeParams,
    attractive_forces,
    bottom_graph,
    bottom_springs,
    flat_layout,
    hierarchical_layout,
    initial_layout,
    layout,
    layout_offsets,
    loop_candidates,
    loop_closing_forces,
    merge_pairs,
    pass_candidates,
    pass_labels_from_edges,
    piece_ties,
    repulsion_exclusions,
    repulsive_forces,
    rotational_forces,
    top_level_graph,
    total_forces,
)
from hierloc.topology.hierarchy import loops_and_lengths

SQUARE = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])


def path_edges(n):
    return np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)


def wrap(a):
    return np.angle(np.exp(1j * a))


def procrustes_rms(x, y):
    """RMS distance between x and y after the best similarity transform of x onto y."""
    x = x - x.mean(0)
    y = y - y.mean(0)
    u, s, vt = np.linalg.svd(y.T @ x)
    r = u @ vt
    scale = s.sum() / (x ** 2).sum()
    return float(np.sqrt(((scale * x @ r.T - y) ** 2).sum(1).mean()))


# --- (d) forces against hand-computed cases -------------------------------------------

def test_two_node_forces_by_hand():
    pos = np.array([[0.0, 0.0], [4.0, 0.0]])
    e = np.array([[0, 1]])
    # springs: "unit" nu/kappa, "printed"/"fr" d nu/kappa (kappa = 2, d = 4)
    f, en = attractive_forces(pos, e, kappa=2.0, law="unit")
    np.testing.assert_allclose(f, [[2.0, 0.0], [-2.0, 0.0]])
    assert en == pytest.approx(16 / 4)
    f, en = attractive_forces(pos, e, kappa=2.0, law="printed")
    np.testing.assert_allclose(f, [[8.0, 0.0], [-8.0, 0.0]])
    assert en == pytest.approx(64 / 6)
    # loop closing: gamma times the spring
    f, _ = loop_closing_forces(pos, e, kappa=2.0, gamma=0.25, law="unit")
    np.testing.assert_allclose(f, [[0.5, 0.0], [-0.5, 0.0]])
    # repulsion: unit kappa nu/d^2, fr kappa^2 nu/d^2, printed kappa nu/d (pushes apart)
    for law, mag in (("unit", 0.5), ("fr", 1.0), ("printed", 2.0)):
        f, _ = repulsive_forces(pos, kappa=2.0, law=law)
        np.testing.assert_allclose(f, [[-mag, 0.0], [mag, 0.0]], err_msg=law)
        fc, _ = repulsive_forces(pos, kappa=2.0, law=law, cutoff=5.0)
        np.testing.assert_allclose(fc, f)
        fo, _ = repulsive_forces(pos, kappa=2.0, law=law, cutoff=3.0)   # beyond the cutoff
        np.testing.assert_allclose(fo, 0.0)
    # excluded pairs do not repel
    f, _ = repulsive_forces(pos, exclude=e)
    np.testing.assert_allclose(f, 0.0)
    # two-node equilibrium d = kappa for every law
    for law in ("unit", "fr", "printed"):
        p2 = np.array([[0.0, 0.0], [1.5, 0.0]])
        f_a, _ = attractive_forces(p2, e, kappa=1.5, law=law)
        f_r, _ = repulsive_forces(p2, kappa=1.5, law=law)
        np.testing.assert_allclose(f_a + f_r, 0.0, atol=1e-12)


def test_rotational_force_turns_edge_and_is_antisymmetric():
    pos = np.array([[0.0, 0.0], [4.0, 0.0]])
    f, en = rotational_forces(pos, np.array([[0, 1]]), np.array([np.pi / 2]), weight=3.0)
    # head pushed along +y (counterclockwise, toward the preferred heading) by w d dtau
    np.testing.assert_allclose(f, [[0.0, -3 * 4 * np.pi / 2], [0.0, 3 * 4 * np.pi / 2]])
    assert en == pytest.approx(0.5 * 3 * 16 * (np.pi / 2) ** 2)
    # clockwise target turns it the other way
    f2, _ = rotational_forces(pos, np.array([[0, 1]]), np.array([-0.3]), weight=1.0)
    assert f2[1, 1] < 0 < f2[0, 1]
    rng = np.random.default_rng(0)
    p = rng.normal(size=(6, 2))
    e = np.array([[0, 1], [2, 3], [4, 5], [1, 4]])
    h = rng.uniform(-np.pi, np.pi, 4)
    f3, _ = rotational_forces(p, e, h)
    # antisymmetric per edge: no net force, and the reversed edge gives the same forces
    np.testing.assert_allclose(f3.sum(0), 0.0, atol=1e-12)
    f4, _ = rotational_forces(p, e[:, ::-1], wrap(h + np.pi))
    np.testing.assert_allclose(f4, f3, atol=1e-12)
    # aligned edge: no force
    f5, _ = rotational_forces(pos, np.array([[0, 1]]), np.array([0.0]))
    np.testing.assert_allclose(f5, 0.0, atol=1e-12)


@pytest.mark.parametrize("law", ["unit", "fr", "printed"])
def test_total_forces_sum_of_terms_and_fused_model_agree(law):
    rng = np.random.default_rng(1)
    n = 9
    pos = rng.normal(size=(n, 2)) * 2
    e = path_edges(n)
    h = rng.uniform(-np.pi, np.pi, n - 1)
    lc = np.array([[0, 6], [2, 8]])
    p = ForceParams(force_law=law, gamma=0.3, rot_weight=4.0, shield=False)
    f, en = total_forces(pos, e, h, lc, p)
    fr_, er = repulsive_forces(pos, law=law, exclude=lc)
    fa, ea = attractive_forces(pos, e, law=law)
    ft, et = rotational_forces(pos, e, h, weight=4.0)
    fl, el = loop_closing_forces(pos, lc, gamma=0.3, law=law)
    np.testing.assert_allclose(f, fr_ + fa + ft + fl, atol=1e-10)
    assert en == pytest.approx(er + ea + et + el)
    fm, em, _ = ForceModel(n, e, h, lc, p)(pos)
    np.testing.assert_allclose(fm, f, atol=1e-10)
    assert em == pytest.approx(en)
    # blocked pairwise computation equals one block
    fb, eb = repulsive_forces(pos, law=law, exclude=lc, block=2)
    np.testing.assert_allclose(fb, fr_, atol=1e-12)
    assert eb == pytest.approx(er)


def test_springs_and_repulsion_are_gradients_of_the_energy():
    rng = np.random.default_rng(2)
    n = 6
    pos = rng.normal(size=(n, 2)) * 2
    e = path_edges(n)
    lc = np.array([[0, 4]])
    p = ForceParams(rot_weight=0.0)
    ex = repulsion_exclusions(n, e, lc, True)
    f, _ = total_forces(pos, e, np.zeros(n - 1), lc, p, exclude=ex)
    g = np.zeros_like(pos)
    for i in range(n):
        for c in range(2):
            q = pos.copy()
            q[i, c] += 1e-6
            ep = total_forces(q, e, np.zeros(n - 1), lc, p, exclude=ex)[1]
            q[i, c] -= 2e-6
            em = total_forces(q, e, np.zeros(n - 1), lc, p, exclude=ex)[1]
            g[i, c] = (ep - em) / 2e-6
    np.testing.assert_allclose(f, -g, atol=1e-6)


def test_shield_excludes_partner_neighbours():
    ex = repulsion_exclusions(6, path_edges(6), np.array([[0, 4]]), shield=True)
    assert {tuple(x) for x in ex} == {(0, 4), (0, 3), (0, 5), (1, 4)}
    ex0 = repulsion_exclusions(6, path_edges(6), np.array([[0, 4]]), shield=False)
    assert {tuple(x) for x in ex0} == {(0, 4)}


# --- (a) least-squares oracle ----------------------------------------------------------

def test_spring_rotation_equilibrium_matches_least_squares():
    # closed square loop with inconsistent (noisy) headings: the misclosure must be spread
    rng = np.random.default_rng(3)
    n = 12
    h = np.repeat(SQUARE, 3) + np.deg2rad(5.0) * rng.standard_normal(n)
    e = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
    # repulsion only between neighbours (cutoff) and rot_weight = radial stiffness (2/kappa):
    # locally the edge energy is |nu - kappa u|^2, so the equilibrium is the LS solution
    p = ForceParams(rep_cutoff=1.3, rot_weight=2.0, anneal=AnnealParams(max_iter=3000))
    lay = layout(n, e, h, None, p, rng=0)
    a = np.zeros((n, n))
    a[np.arange(n), e[:, 1]] = 1.0
    a[np.arange(n), e[:, 0]] = -1.0
    oracle = np.linalg.lstsq(a, np.stack([np.cos(h), np.sin(h)], 1), rcond=None)[0]
    err = procrustes_rms(lay.positions, oracle)
    dead = procrustes_rms(initial_layout(n, e, h), oracle)
    assert err < 0.05
    assert dead > 2.5 * err             # dead reckoning (open misclosure) is clearly worse


# --- (b) planted square ----------------------------------------------------------------

def test_square_path_laid_out_along_headings():
    h = np.repeat(SQUARE, 5)
    n = len(h) + 1
    lay = layout(n, path_edges(n), h, None, ForceParams(), rng=0)
    assert lay.converged and lay.stopped == "converged" and not lay.capped
    v = np.diff(lay.positions, axis=0)
    err = np.degrees(np.abs(wrap(np.arctan2(v[:, 1], v[:, 0]) - h)))
    assert err.max() < 10.0
    c = lay.positions[[0, 5, 10, 15]]
    # corners: east, then north, then west of the previous one
    assert c[1, 0] - c[0, 0] > 0 and c[2, 1] - c[1, 1] > 0 and c[3, 0] - c[2, 0] < 0
    assert len(lay.energy) == lay.n_iter and lay.energy[-1] < lay.energy[0]
    # a heading rotated by 90 degrees rotates the layout: same shape
    lay2 = layout(n, path_edges(n), h + np.pi / 2, None, ForceParams(), rng=0)
    rot = lay.positions @ np.array([[0, 1], [-1, 0]])
    assert procrustes_rms(lay2.positions, rot) < 0.05 * np.ptp(rot)


# --- (c) loop closing and merging --------------------------------------------------------

def _double_square(side=6):
    lead = [np.pi / 2] * 4
    h = np.array(lead + list(np.repeat(SQUARE, side)) * 2 + [np.pi] * 6)
    n = len(h) + 1
    s0, L = len(lead), 4 * side
    lc = np.array([[i, i + L] for i in range(s0, s0 + L + 1)] + [[s0, s0 + 2 * L]])
    return n, h, lc, s0, L


def test_revisited_square_merges_and_new_places_do_not():
    n, h, lc, s0, L = _double_square()
    e = path_edges(n)
    lay = layout(n, e, h, lc, ForceParams(), rng=0)
    assert lay.converged
    merged = {tuple(p) for p in lay.merged}
    junction = {s0, s0 + L, s0 + 2 * L}             # where three passes meet
    inner = [tuple(p) for p in lc if p[0] not in junction and p[1] not in junction]
    assert set(inner) <= merged                     # every revisit away from the junction
    assert len(merged) >= len(lc) - 3
    d_inner = np.linalg.norm(lay.positions[lc[:, 0]] - lay.positions[lc[:, 1]], axis=1)
    med = np.median(np.linalg.norm(np.diff(lay.positions, axis=0), axis=1))
    assert np.all(d_inner < 0.7 * med)              # the junction stays near (shortfall)
    fresh = list(range(s0)) + list(range(s0 + 2 * L + 1, n))   # lead-in and tail
    sizes = np.bincount(lay.groups)
    assert np.all(sizes[lay.groups[fresh]] == 1)
    close = merge_pairs(lay.positions, e, None, ratio=0.25)
    assert not np.isin(close, fresh).any()
    # without loop pairs nothing merges and the passes stay apart
    lay0 = layout(n, e, h, None, ForceParams(), rng=0)
    assert len(lay0.merged) == 0 and len(np.unique(lay0.groups)) == n
    d0 = np.linalg.norm(lay0.positions[lc[:, 0]] - lay0.positions[lc[:, 1]], axis=1)
    assert np.median(d0) > 0.3 * med


def test_loop_candidates_find_revisits():
    rng = np.random.default_rng(4)
    places = np.concatenate([np.arange(20), np.arange(20)])
    emb = np.cumsum(rng.normal(size=(20, 5)), axis=0)        # smooth-ish place signature
    app = emb[places] + 0.01 * rng.normal(size=(40, 5))
    pairs = loop_candidates(app, factor=0.5, min_separation=3)
    assert {tuple(p) for p in pairs} == {(i, i + 20) for i in range(20)}
    d = np.linalg.norm(app[:, None] - app[None], axis=2)
    same = loop_candidates(d, precomputed=True, factor=0.5, min_separation=3)
    np.testing.assert_array_equal(same, pairs)
    allp = loop_candidates(app, factor=0.5, min_separation=3, best_only=False)
    assert {tuple(p) for p in pairs} <= {tuple(p) for p in allp}
    assert np.all(allp[:, 1] - allp[:, 0] > 3)
    # nothing qualifies when no revisit exists
    assert len(loop_candidates(app[:20], factor=0.5, min_separation=3)) == 0


# --- hierarchy -----------------------------------------------------------------------------

def test_top_level_graph_planted():
    lab = np.array([0, 0, 0, -1, 1, 1, 1, -1, -1, 2, 2, 0, 0, 1])
    hd = np.zeros(13)
    hd[2:4] = [0.2, 0.4]                  # 0 -> 1 over frames 2..4
    hd[6:9] = [1.5, 1.6, 1.7]             # 1 -> 2 over frames 6..9
    hd[10] = np.pi                        # 2 -> 0
    hd[12] = 0.3 + np.pi                  # 0 -> 1 again, other way round: counted reversed
    g = top_level_graph(lab, hd)
    np.testing.assert_array_equal(g.nodes, [0, 1, 2])
    np.testing.assert_array_equal(g.edges, [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_array_equal(g.n_transitions, [2, 1, 1])
    v01 = np.exp(0.2j) + np.exp(0.4j) + np.exp(1j * (0.3 + np.pi))
    expect = [np.angle(v01), 0.0, 1.6]    # 2 -> 0 with heading pi is 0 -> 2 with heading 0
    np.testing.assert_allclose(wrap(g.headings - expect), 0.0, atol=1e-12)
    np.testing.assert_array_equal(g.edge_index, [[0, 1], [0, 2], [1, 2]])


def _small_world(perimeter=60, laps=2, place_len=15, seed=0):
    rng = np.random.default_rng(seed)
    n = perimeter * laps + 1
    side = perimeter // 4
    hd = np.tile(np.repeat(SQUARE, side), laps) + np.deg2rad(2) * rng.standard_normal(n - 1)
    place = np.arange(n) % perimeter
    lab = place // place_len
    lab[place % place_len == 0] = -1
    app = np.stack([np.sin(place * 2 * np.pi * f / perimeter) for f in (1, 2, 3, 5)], 1)
    return lab, hd, app + 0.01 * rng.standard_normal(app.shape)


def test_hierarchical_layout_deterministic_and_parallel_equal():
    lab, hd, app = _small_world()
    p = ForceParams(anneal=AnnealParams(max_iter=600))
    one = hierarchical_layout(lab, hd, app, p, rng=7, workers=1)
    again = hierarchical_layout(lab, hd, app, p, rng=7, workers=1)
    two = hierarchical_layout(lab, hd, app, p, rng=7, workers=2)
    with ThreadPoolExecutor(2) as ex:
        three = hierarchical_layout(lab, hd, app, p, rng=7, executor=ex)
    for other in (again, two, three):
        np.testing.assert_array_equal(other.top.positions, one.top.positions)
        assert other.bottom.keys() == one.bottom.keys()
        for a in one.bottom:
            np.testing.assert_array_equal(other.bottom[a].positions, one.bottom[a].positions)
            np.testing.assert_array_equal(other.bottom[a].merged, one.bottom[a].merged)
    other_seed = hierarchical_layout(lab, hd, app, p, rng=8, workers=1)
    assert not np.array_equal(other_seed.top.positions, one.top.positions)
    # structure: 4 aspects in a ring, each visited twice, visits merged by loop closing
    np.testing.assert_array_equal(one.graph.nodes, [0, 1, 2, 3])
    assert len(one.graph.edges) == 4
    for a, mem in one.members.items():
        assert np.all(lab[mem] == a) and len(one.bottom[a].positions) == len(mem)
        assert len(one.loops[a]) > 0 and len(one.bottom[a].merged) > 0
    assert set(one.timings) >= {"top", "bottom_wall", "bottom_sum", "total"}
    # top level: aspect 1 lies east of 0, 2 north of 1 (square ring)
    pos = one.top.positions
    assert pos[1, 0] > pos[0, 0] and pos[2, 1] > pos[1, 1]


def test_flat_layout_time_limit_reports_capped():
    lab, hd, app = _small_world()
    lay = flat_layout(hd, app, ForceParams(), rng=0, time_limit=0.05)
    assert lay.capped and not lay.converged and lay.stopped == "time_limit"
    assert lay.positions.shape == (len(hd) + 1, 2)


def test_same_seed_same_layout_bit_for_bit():
    n, h, lc, _, _ = _double_square(4)
    short = ForceParams(anneal=AnnealParams(max_iter=300))
    a = layout(n, path_edges(n), h, lc, short, rng=5)
    b = layout(n, path_edges(n), h, lc, short, rng=5)
    np.testing.assert_array_equal(a.positions, b.positions)
    c = layout(n, path_edges(n), h, lc, short, rng=6)
    assert not np.array_equal(a.positions, c.positions)


# --- (f) bad input -------------------------------------------------------------------------

@pytest.mark.parametrize("cls, kw", [
    (ForceParams, {"gamma": 0.0}), (ForceParams, {"gamma": 1.0}), (ForceParams, {"gamma": 1.5}),
    (ForceParams, {"gamma": float("nan")}), (ForceParams, {"kappa": 0.0}),
    (ForceParams, {"force_law": "x"}), (ForceParams, {"shield": 1}),
    (ForceParams, {"anneal": None}), (AnnealParams, {"cooling": 1.5}),
    (AnnealParams, {"max_iter": 0}), (AnnealParams, {"t_min": 2.0, "t0": 1.0}),
    (AnnealParams, {"momentum": 1.0}), (AnnealParams, {"time_limit": 0.0}),
    (MergeParams, {"ref": "mean"}), (MergeParams, {"rounds": -1}),
])
def test_bad_params(cls, kw):
    with pytest.raises(HierlocError, match=rf"^{cls.__name__}\.{next(iter(kw))} must be"):
        cls(**kw)


def test_bad_graph_input():
    e = path_edges(4)
    with pytest.raises(HierlocError, match="outside"):
        layout(4, np.array([[0, 1], [1, 4]]), [0.0, 0.0])
    with pytest.raises(HierlocError, match="finite"):
        layout(4, e, [0.0, np.nan, 0.0])
    with pytest.raises(HierlocError, match="one entry per edge"):
        layout(4, e, [0.0, 0.0])
    with pytest.raises(HierlocError):
        layout(4, e, [0.0] * 3, loop_pairs=np.array([[0, 9]]))
    with pytest.raises(HierlocError, match="itself"):
        layout(4, np.array([[0, 0]]), [0.0])
    with pytest.raises(HierlocError):
        layout(0, np.zeros((0, 2)), [])
    with pytest.raises(HierlocError, match="motion_headings"):
        top_level_graph([0, 0, 1], [0.0])
    with pytest.raises(HierlocError, match="finite"):
        top_level_graph([0, 0, 1], [0.0, np.nan])
    with pytest.raises(HierlocError, match=">= -1"):
        top_level_graph([0, -2, 1], [0.0, 0.0])
    with pytest.raises(HierlocError):
        hierarchical_layout([0, 0, 1], [0.0, 0.0], workers=0)
    with pytest.raises(HierlocError):
        hierarchical_layout([0, 0, 1], [0.0, 0.0], appearance=np.zeros((2, 3)))
    with pytest.raises(HierlocError):
        loop_candidates(np.zeros((5, 2)), factor=1.2)
    with pytest.raises(HierlocError):
        loop_candidates(np.array([[0.0, np.nan]]))
    with pytest.raises(HierlocError):
        LoopParams(factor=0.0)


# --- rest lengths, passes, pieces, top-level vectors ---------------------------------------

def test_rest_lengths_fused_model_agrees_and_edge_springs_are_gradients():
    rng = np.random.default_rng(5)
    n = 9
    pos = rng.normal(size=(n, 2)) * 3
    e = path_edges(n)
    h = rng.uniform(-np.pi, np.pi, n - 1)
    lc = np.array([[0, 5], [2, 8]])
    ll = np.array([0.5, 2.0])
    el = rng.uniform(0.5, 3.0, n - 1)
    for law in ("unit", "printed"):
        p = ForceParams(force_law=law, shield=False)
        f1, en1 = total_forces(pos, e, h, lc, p, loop_lengths=ll, edge_lengths=el)
        f2, en2, _ = ForceModel(n, e, h, lc, p, loop_lengths=ll, edge_lengths=el)(pos)
        np.testing.assert_allclose(f1, f2, atol=1e-9)
        assert en1 == pytest.approx(en2)
        # edge rest lengths are absolute: the spring forces are the energy's gradient
        fa, ea = attractive_forces(pos, e, law=law, rest=el)
        num = np.zeros_like(pos)
        for i in range(n):
            for c in range(2):
                d = np.zeros_like(pos)
                d[i, c] = 1e-6
                num[i, c] = -(attractive_forces(pos + d, e, law=law, rest=el)[1]
                              - attractive_forces(pos - d, e, law=law, rest=el)[1]) / 2e-6
        np.testing.assert_allclose(fa, num, atol=1e-5)
    # a two-node spring of rest length 3 kappa settles there (no repulsion)
    lay = layout(2, [[0, 1]], [0.0], None, ForceParams(rep_weight=0.0), rng=0,
                 edge_lengths=[3.0])
    assert np.linalg.norm(lay.positions[1] - lay.positions[0]) == pytest.approx(3.0, rel=1e-2)


def test_edge_lengths_reproduce_a_planted_polygon():
    # a closed loop with edges of different lengths: springs with rest lengths along the
    # headings give the least-squares oracle of the edge vectors
    vec = np.array([[4.0, 0], [0, 1.5], [-1, 1], [-3, 0], [0, -2.5]])
    n = len(vec)
    e = np.stack([np.arange(n), (np.arange(n) + 1) % n], 1)
    h = np.arctan2(vec[:, 1], vec[:, 0])
    lay = layout(n, e, h, None, ForceParams(), rng=0, edge_lengths=np.linalg.norm(vec, axis=1))
    truth = np.concatenate([[[0, 0]], np.cumsum(vec, 0)[:-1]])
    assert lay.converged
    assert procrustes_rms(lay.positions, truth) < 0.05 * np.ptp(truth)


def _two_passes(n=20, offset=3):
    """Two straight passes east, ``offset`` steps apart, with appearance = position."""
    x = np.arange(n, dtype=float)
    pos = np.concatenate([np.stack([x, np.zeros(n)], 1), np.stack([x, np.full(n, offset)], 1)])
    e = np.concatenate([path_edges(n), path_edges(n) + n])
    return pos, e, np.zeros(len(e))


def test_pass_candidates_pair_the_passes_with_their_distance():
    pos, e, _ = _two_passes(20, 2)
    pairs, lengths = pass_candidates(pos, e, ratio=3.0)
    assert {tuple(p) for p in pairs} == {(i, i + 20) for i in range(20)}
    np.testing.assert_allclose(lengths, 2.0)
    assert len(pass_candidates(pos, e, ratio=1.5)[0]) == 0      # 2 steps > 1.5 steps
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    same = pass_candidates(d, e, ratio=3.0, precomputed=True)
    np.testing.assert_array_equal(same[0], pairs)
    np.testing.assert_array_equal(pass_labels_from_edges(40, e), [0] * 20 + [1] * 20)
    assert len(pass_candidates(pos[:20], path_edges(20))[0]) == 0    # one pass: none
    with pytest.raises(HierlocError, match="ratio"):
        pass_candidates(pos, e, ratio=0.0)
    with pytest.raises(HierlocError, match="NaN"):
        pass_candidates(np.full((4, 2), np.nan), path_edges(4))


def _three_pieces():
    """Passes A (y = 0, x 0-19), B (y = 5 + 0.05 x, x 0-19) and C (y = 12, x 10-19), with
    appearance = position: A-B nearest at x = 0 (5 steps), B-C at x = 19 (6.05), A-C 12."""
    x = np.arange(20, dtype=float)
    pos = np.concatenate([np.stack([x, np.zeros(20)], 1), np.stack([x, 5 + 0.05 * x], 1),
                          np.stack([x[10:], np.full(10, 12.0)], 1)])
    e = np.concatenate([path_edges(20), path_edges(20) + 20, path_edges(10) + 40])
    return pos, e


def test_piece_ties_join_the_pieces_along_their_most_alike_images():
    pos, e = _three_pieces()
    assert len(pass_candidates(pos, e, ratio=3.0)[0]) == 0         # every pass > 3 apart
    pairs, lengths = piece_ties(pos, e, np.zeros((0, 2), np.int64))
    # the spanning tree A-B, B-C (not A-C), one most alike pair on each
    assert [tuple(p) for p in pairs] == [(0, 20), (39, 49)]
    np.testing.assert_allclose(lengths, [5.0, 6.05])
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    links = np.concatenate([e, pairs])
    adj = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(50, 50))
    assert connected_components(adj, directed=False)[0] == 1
    more, more_len = piece_ties(pos, e, np.zeros((0, 2), np.int64), slack=1.25)
    assert len(more) > len(pairs) and set(map(tuple, pairs)) <= set(map(tuple, more))
    ab = more[:, 1] < 40
    assert np.all(more_len[ab] <= 1.25 * 5.0 + 1e-9)
    # pairs already joining the passes leave nothing to tie
    joined = np.array([[0, 20], [20, 40]])
    assert len(piece_ties(pos, e, joined)[0]) == 0
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    np.testing.assert_array_equal(
        piece_ties(d, e, np.zeros((0, 2), np.int64), precomputed=True)[0], pairs)
    with pytest.raises(HierlocError, match="slack"):
        piece_ties(pos, e, np.zeros((0, 2), np.int64), slack=0.5)
    with pytest.raises(HierlocError, match="tie_pieces"):
        LoopParams(tie_pieces=0.5)


def test_loop_params_tie_the_pieces_and_old_maps_keep_their_springs():
    pos, e = _three_pieces()
    order = np.arange(50)
    tied, tl = loops_and_lengths(pos, e, order, LoopParams())
    assert [tuple(p) for p in tied] == [(0, 20), (39, 49)]
    np.testing.assert_allclose(tl, [5.0, 6.05])
    assert len(loops_and_lengths(pos, e, order, LoopParams(tie_pieces=0))[0]) == 0
    near = pos.copy()
    near[20:40, 1] -= 3.0                 # B now 2-2.95 steps from A: found by the ratio test
    found, _ = loops_and_lengths(near, e, order, LoopParams())
    plain, _ = loops_and_lengths(near, e, order, LoopParams(tie_pieces=0))
    assert len(plain) and set(map(tuple, plain)) < set(map(tuple, found))
    # the springs of a built map come from the loop parameters it stored; one stored before
    # tie_pieces existed gets none of the ties
    from dataclasses import asdict
    from types import SimpleNamespace

    def fake(loop):
        bl = SimpleNamespace(loop_pairs=np.zeros((0, 2), np.int64), edges=e)
        return SimpleNamespace(params={"loop": loop}, bottom=[bl], frames=order,
                               aspects=[SimpleNamespace(members=order)], global_coeffs=pos)
    assert len(bottom_springs(fake(asdict(LoopParams())), 0)[0]) == 2
    old = {k: v for k, v in asdict(LoopParams()).items() if k != "tie_pieces"}
    assert len(bottom_springs(fake(old), 0)[0]) == 0


def test_rest_length_loops_keep_passes_apart_and_zero_length_ones_merge():
    pos, e, h = _two_passes(20, 3)
    pairs, lengths = pass_candidates(pos, e, ratio=4.0)
    p = ForceParams()
    apart = layout(40, e, h, pairs, p, rng=0, loop_lengths=lengths)
    assert apart.converged and len(apart.merged) == 0
    step = np.median(np.linalg.norm(np.diff(apart.positions[:20], axis=0), axis=1))
    gap = np.linalg.norm(apart.positions[:20] - apart.positions[20:], axis=1)
    assert np.median(gap) == pytest.approx(3.0 * step, rel=0.25)
    assert procrustes_rms(apart.positions, pos) < 0.1 * np.ptp(pos)
    together = layout(40, e, h, pairs, p, rng=0)               # eq. (6): zero rest length
    assert len(together.merged) >= 15
    with pytest.raises(HierlocError, match="loop_lengths"):
        layout(40, e, h, pairs, p, rng=0, loop_lengths=lengths[:-1])


def test_pieces_are_laid_out_alone_and_centred():
    pos, e, h = _two_passes(12, 3)
    sep = layout(24, e, h, None, ForceParams(), rng=0)
    assert sep.converged
    for piece in (slice(0, 12), slice(12, 24)):
        np.testing.assert_allclose(sep.positions[piece].mean(0), 0.0, atol=1e-9)
        alone = layout(12, path_edges(12), h[:11], None, ForceParams(), rng=0)
        assert procrustes_rms(sep.positions[piece], alone.positions) < 1e-3 * np.ptp(
            alone.positions)
    joint = layout(24, e, h, None, ForceParams(pieces="joint"), rng=0)
    assert joint.positions.shape == (24, 2)
    with pytest.raises(HierlocError, match="pieces"):
        ForceParams(pieces="apart")


def test_parallel_edges_of_fused_nodes_become_one():
    from hierloc.topology.anneal import _contract_edges

    eg = np.array([[0, 1], [1, 0], [1, 2], [2, 2]])
    h = np.array([0.1, np.pi + 0.3, 1.0, 0.0])
    out, hd, ln = _contract_edges(eg, h, np.array([1.0, 3.0, 2.0, 9.0]))
    np.testing.assert_array_equal(out, [[0, 1], [1, 2]])
    np.testing.assert_allclose(wrap(hd - [0.2, 1.0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(ln, [2.0, 2.0])


def test_top_level_vectors_join_the_visits_centroids():
    # aspect 0 for 4 frames east, 2 transitional, aspect 1 for 4 frames north
    lab = np.array([0, 0, 0, 0, -1, -1, 1, 1, 1, 1])
    hd = np.array([0.0] * 5 + [np.pi / 2] * 4)
    g = top_level_graph(lab, hd)
    # frames 0-5 step east from (0, 0), then north: centroid of 0-3 (1.5, 0), of 6-9 (5, 2.5)
    np.testing.assert_allclose(g.vectors, [[3.5, 2.5]], atol=1e-12)
    lay = hierarchical_layout(lab, hd, None, ForceParams(), rng=0)
    v = lay.top.positions[1] - lay.top.positions[0]
    # the pair's repulsion kappa / d lengthens the spring by about kappa**2 / L
    assert np.linalg.norm(v) == pytest.approx(np.hypot(3.5, 2.5) + 1 / np.hypot(3.5, 2.5),
                                              rel=0.02)
    assert np.arctan2(v[1], v[0]) == pytest.approx(np.arctan2(2.5, 3.5), abs=0.05)


def _out_and_back():
    """East x = 0..29 (frames 0-29), one step north, west x = 28..17 (frames 31-42) at
    y = 1; aspect 0 where x < 20, else 1: the way back touches only aspect 0's east end."""
    xy = np.concatenate([np.stack([np.arange(30.0), np.zeros(30)], 1), [[29.0, 1.0]],
                         np.stack([np.arange(28.0, 16.0, -1), np.ones(12)], 1)])
    hd = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    lab = (xy[:, 0] >= 20).astype(np.int64)
    return xy, hd, lab


def test_top_level_vectors_join_the_aspects_centroids_with_the_layouts_offsets():
    xy, hd, lab = _out_and_back()
    cen = np.array([xy[lab == a].mean(0) for a in (0, 1)])
    plain = top_level_graph(lab, hd)
    # visit centroids: the way back's visit of aspect 0 (x 17-19) is 8 steps east of the
    # aspect's centroid, so the mean vector falls short of the centroids' distance
    assert plain.vectors[0, 0] < cen[1, 0] - cen[0, 0] - 3
    members = {a: np.flatnonzero(lab == a) for a in (0, 1)}
    edges = {a: bottom_graph(members[a], hd)[0] for a in (0, 1)}
    # a bottom layout at twice the scale, shifted: the offsets are in unit steps, centred
    layouts = {a: 2.0 * xy[members[a]] + 5.0 for a in (0, 1)}
    off = layout_offsets(lab, members, layouts, edges)
    np.testing.assert_allclose(off, xy - cen[lab], atol=1e-9)
    g = top_level_graph(lab, hd, off)
    np.testing.assert_allclose(g.vectors, [cen[1] - cen[0]], atol=1e-9)
    np.testing.assert_array_equal(g.edges, plain.edges)
    np.testing.assert_allclose(g.headings, plain.headings)          # headings unchanged
    with pytest.raises(HierlocError, match="offsets"):
        top_level_graph(lab, hd, off[:-1])
    # the hierarchical layout (the passes tied by appearance = position) places the nodes
    # the centroids' distance apart
    lay = hierarchical_layout(lab, hd, xy, ForceParams(), rng=0)
    d = np.linalg.norm(lay.top.positions[1] - lay.top.positions[0])
    true = np.linalg.norm(cen[1] - cen[0])
    assert abs(d - true) < 0.05 * true                     # repulsion lengthens it a little
    assert abs(np.linalg.norm(plain.vectors[0]) - true) > 0.2 * true
