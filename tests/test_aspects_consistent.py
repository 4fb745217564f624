"""Final clusters of the multiple eigenspaces (hierloc.aspects.grow.consistent_clusters).

Štivec et al. Sect. 2.1: images at the same place on different passes fall into the same cluster.
Planted: a place X passed twice.  Pass 1 comes from region A, pass 2 from region C; the
eigenspace grown along pass 1 (the plane of A and X) and the one grown along pass 2 (the plane
of C and X) both hold X exactly, so giving every image to its own least-error eigenspace
splits X between them by the noise alone, image by image.  The consistent assignment must put
co-located images of the two passes into the same cluster, and keep A and C with their own
planes.
"""

from __future__ import annotations

import numpy as np
import pytest

from hierloc.aspects import AspectParams, AssignParams, NoiseScaleParams
from hierloc.aspects.grow import _Grower, consistent_clusters, make_workspace

D = 12


def _planted(seed=0, noise=0.01):
    rng = np.random.default_rng(seed)
    e = np.eye(D)
    t = np.linspace(-1.0, 1.0, 12)
    x1 = t[:, None] * e[0]                              # X on pass 1
    x2 = (t + 0.02)[:, None] * e[0]                     # X on pass 2, 2 cm along
    s = np.linspace(1.5, 3.0, 10)
    a = -1.0 * e[0] + s[:, None] * e[1]                 # A: only pass 1, plane {e0, e1}
    c = 1.0 * e[0] + s[:, None] * e[2]                  # C: only pass 2, plane {e0, e2}
    X = np.vstack([a, x1, c, x2]) + 0.5
    X = X + rng.normal(0.0, noise, X.shape)
    idx = {"A": np.arange(10), "X1": np.arange(10, 22), "C": np.arange(22, 32),
           "X2": np.arange(32, 44)}
    return X, idx


def _setup(X, idx, space="pixels"):
    ws = make_workspace(X, space)
    g = _Grower(ws, AspectParams(), 1e-4)
    m1 = g.fit(np.r_[idx["A"], idx["X1"]], 2)
    m2 = g.fit(np.r_[idx["C"], idx["X2"]], 2)
    return ws, g, [m1, m2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_place_passed_twice_becomes_one_cluster(seed):
    X, idx = _planted(seed)
    ws, g, models = _setup(X, idx)
    everyone = np.arange(X.shape[0])
    own = np.argmin(np.column_stack([g.err2(m, everyone) for m in models]), axis=1)
    # the premise: by its own least error, co-located images of the two passes (2 cm apart)
    # often land in different eigenspaces
    split_own = int(np.sum(own[idx["X1"]] != own[idx["X2"]]))
    assert split_own >= 3
    out, dims, lab, rounds, E2 = consistent_clusters(g, models, np.array([2, 2]), ws.dist2, 6,
                                                     30)
    assert lab.shape == (X.shape[0],) and len(out) == dims.size == 2
    # consistent: the two passes agree everywhere but at most at one place (where X is cut
    # between the clusters; both planes hold X exactly, so where it is cut is the noise's)
    assert int(np.sum(lab[idx["X1"]] != lab[idx["X2"]])) <= 1
    assert np.all(lab[idx["A"]] == lab[idx["A"][0]])
    assert np.all(lab[idx["C"]] == lab[idx["C"][0]])
    assert lab[idx["A"][0]] != lab[idx["C"][0]]          # A and C keep their own planes
    assert rounds < 30                                   # it settled
    everyone = np.arange(X.shape[0])
    np.testing.assert_allclose(E2, np.column_stack([g.err2(m, everyone) for m in out]))


def test_gram_space_gives_the_pixel_space_clusters():
    X, idx = _planted(1)
    ws_p, g_p, m_p = _setup(X, idx, "pixels")
    ws_g, g_g, m_g = _setup(X, idx, "gram")
    _, _, lab_p, _, _ = consistent_clusters(g_p, m_p, np.array([2, 2]), ws_p.dist2, 6, 30)
    _, _, lab_g, _, _ = consistent_clusters(g_g, m_g, np.array([2, 2]), ws_g.dist2, 6, 30)
    assert np.array_equal(lab_p, lab_g)


def test_an_emptied_eigenspace_is_dropped():
    X, idx = _planted(0)
    ws, g, models = _setup(X, idx)
    # a third eigenspace fit on two images of A is everywhere worse than A's own plane
    models.append(g.fit(idx["A"][:2], 0))
    out, dims, lab, _, _ = consistent_clusters(g, models, np.array([2, 2, 0]), ws.dist2, 6, 30)
    assert len(out) == dims.size == lab.max() + 1 == 2
    assert set(np.unique(lab)) == {0, 1}


def test_mes_members_are_disjoint_with_consistent_clusters():
    """multiple_eigenspaces with the default final clusters: every image in exactly one."""
    from hierloc.aspects import multiple_eigenspaces

    X, _ = _planted(0)
    res = multiple_eigenspaces(X, AspectParams(noise=NoiseScaleParams(sigma=0.01)))
    counts = np.bincount(np.concatenate(res.members), minlength=X.shape[0])
    assert np.all(counts == 1)
    res0 = multiple_eigenspaces(X, AspectParams(noise=NoiseScaleParams(sigma=0.01),
                                                assign=AssignParams(knn=0)))
    assert sum(m.size for m in res0.members) >= X.shape[0]
