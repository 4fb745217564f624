"""Tests of hierloc.aspects: multiple eigenspaces (Štivec et al. Sect. 2.1), transitional fields
(Sect. 2.2) and the aspects stage, on planted structure with known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.aspects import (
    AspectParams,
    AssignParams,
    NoiseScaleParams,
    TabuParams,
    build_aspects,
    build_q,
    estimate_noise,
    make_workspace,
    maximize_qubo,
    multiple_eigenspaces,
    relabel_by_first_appearance,
    savings,
    transitional_fields,
)
from hierloc.subspace import fit_eigenspace


def planted_subspaces(seed, D=64, dims=(2, 3, 1), n=30, noise=0.05):
    """Three affine subspaces of the given dimensions, n noisy points each, shuffled."""
    rng = np.random.default_rng(seed)
    X, lab = [], []
    for j, p in enumerate(dims):
        mu = rng.normal(0, 0.3, D)
        B, _ = np.linalg.qr(rng.normal(size=(D, p)))
        c = rng.normal(0, 1.0, (n, p))
        X.append(mu + c @ B.T + rng.normal(0, noise, (n, D)))
        lab += [j] * n
    X, lab = np.vstack(X), np.array(lab)
    perm = rng.permutation(len(X))
    return X[perm], lab[perm]


def planted_places(seed, H=12, W=48, n_per=25, noise=0.03, drift=1.0, order=(0, 1, 2, 3, 0, 1)):
    """A sequence through 4 distinct 'places' (mean image + a drift along one direction per
    place + noise), revisiting places 0 and 1."""
    rng = np.random.default_rng(seed)
    D = H * W
    mus = [rng.uniform(0.2, 0.8, D) for _ in range(4)]
    dirs = [np.linalg.qr(rng.normal(size=(D, 1)))[0][:, 0] for _ in range(4)]
    X, lab = [], []
    for j in order:
        a = np.linspace(-drift, drift, n_per) * 0.1 * np.sqrt(D)
        X.append(mus[j] + a[:, None] * dirs[j] + rng.normal(0, noise, (n_per, D)))
        lab += [j] * n_per
    return np.vstack(X).reshape(-1, H, W), np.array(lab)


NEIGHBOURS = NoiseScaleParams(estimate="neighbours")
UNORDERED = AspectParams(noise=NEIGHBOURS, seed_stride=1, max_dim=8)


# ------------------------------------------------------------------ planted subspaces
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_three_planted_subspaces_recovered(seed):
    X, lab = planted_subspaces(seed)
    res = multiple_eigenspaces(X, UNORDERED, rng=seed)
    assert len(res.eigenspaces) == 3
    groups = {frozenset(np.flatnonzero(lab == j)) for j in range(3)}
    assert {frozenset(m.tolist()) for m in res.members} == groups  # 100% membership
    true_dim = {frozenset(np.flatnonzero(lab == j)): p for j, p in enumerate((2, 3, 1))}
    assert [true_dim[frozenset(m.tolist())] for m in res.members] == list(res.dims)
    # least-error assignment is 100% right too
    best = np.argmin(res.errors, axis=1)
    for j, m in enumerate(res.members):
        assert np.all(best[m] == j)
    # the noise scale was estimated from the data, near the planted 0.05
    assert 0.04 < np.sqrt(res.sigma2) < 0.07


def test_coefficient_space_gives_same_clusters_as_pixel_space():
    X, _ = planted_subspaces(3)
    kw = dict(noise=NEIGHBOURS, seed_stride=1, max_dim=8)
    a = multiple_eigenspaces(X, AspectParams(space="coefficients", **kw))
    b = multiple_eigenspaces(X, AspectParams(space="pixels", **kw))
    g = multiple_eigenspaces(X, AspectParams(space="gram", **kw))
    assert [m.tolist() for m in g.members] == [m.tolist() for m in b.members]
    np.testing.assert_allclose(g.errors, b.errors, rtol=1e-9, atol=1e-9)
    assert a.stats["global_energy"] < 0.995  # a real truncation happened
    assert [m.tolist() for m in a.members] == [m.tolist() for m in b.members]
    np.testing.assert_array_equal(a.dims, b.dims)
    imgs, _ = planted_places(4, order=(0, 1, 2, 0))
    a = build_aspects(imgs, AspectParams(space="coefficients"), 0)
    b = build_aspects(imgs, AspectParams(space="pixels"), 0)
    np.testing.assert_array_equal(a.aspect_of_frame, b.aspect_of_frame)
    np.testing.assert_allclose(a.mes.errors, b.mes.errors, rtol=0.05)


@pytest.mark.parametrize("space", ["gram", "coefficients"])
def test_errors_are_exact_pixel_errors_of_the_lifted_eigenspaces(space):
    X, _ = planted_subspaces(5)
    res = multiple_eigenspaces(X, AspectParams(noise=NEIGHBOURS, seed_stride=1, max_dim=8,
                                               space=space))
    for j, es in enumerate(res.eigenspaces):
        np.testing.assert_allclose(es.basis.T @ es.basis, np.eye(es.dim), atol=1e-10)
        np.testing.assert_allclose(res.errors[:, j], np.sqrt(es.errors(X)), rtol=1e-8,
                                   atol=1e-10)
        # stored coefficients are the projections of the members
        np.testing.assert_allclose(es.coeffs, es.project(X[res.members[j]]), atol=1e-9)


def test_multiple_eigenspaces_represent_better_than_one_of_same_total_dim():
    X, _ = planted_subspaces(6)
    res = multiple_eigenspaces(X, UNORDERED)
    mes_err = np.mean(np.min(res.errors, axis=1) ** 2)
    total = int(res.dims.sum())  # 6 here; one eigenspace of dimension 6
    one = fit_eigenspace(X, dim=total)
    one_err = np.mean(one.errors(X))
    assert mes_err < 0.5 * one_err


# ------------------------------------------------------------------ planted places
@pytest.mark.parametrize("seed", [0, 1])
def test_planted_sequence_of_four_places_gives_four_aspects(seed):
    imgs, lab = planted_places(seed)
    asp = build_aspects(imgs, AspectParams(), rng=seed)
    assert asp.n_aspects == 4
    # aspects in order of first appearance; each holds one place, revisits included
    for j, m in enumerate(asp.members):
        assert np.all(lab[m] == j)
        assert m.size >= 0.9 * np.sum(lab == j)
    assert np.mean(asp.aspect_of_frame < 0) < 0.05
    assert asp.dims.max() >= 1  # the drift needs a dimension
    for es, m in zip(asp.eigenspaces, asp.members, strict=True):
        assert es.coeffs.shape == (es.dim, m.size)


def test_same_seed_identical_result():
    imgs, _ = planted_places(2)
    a = build_aspects(imgs, AspectParams(), rng=7)
    b = build_aspects(imgs, AspectParams(), rng=7)
    np.testing.assert_array_equal(a.aspect_of_frame, b.aspect_of_frame)
    np.testing.assert_array_equal(a.mes.errors, b.mes.errors)
    for ea, eb in zip(a.eigenspaces, b.eigenspaces, strict=True):
        np.testing.assert_array_equal(ea.basis, eb.basis)


# ------------------------------------------------------------------ noise scale
def test_noise_estimates_recover_planted_sigma():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1, 300)
    X = base + np.linspace(0, 0.2, 80)[:, None] * rng.normal(size=300) * 0.01 \
        + rng.normal(0, 0.04, (80, 300))
    ws = make_workspace(X, "coefficients", 0.99)
    assert np.sqrt(estimate_noise(ws, "sequence")) == pytest.approx(0.04, rel=0.05)
    assert np.sqrt(estimate_noise(ws, "neighbours")) == pytest.approx(0.04, rel=0.1)
    # identical images: a positive floor, and a single aspect holding all of them
    same = np.tile(base, (10, 1))
    res = multiple_eigenspaces(same, AspectParams())
    assert res.sigma2 > 0 and len(res.members) == 1 and res.members[0].size == 10


# ------------------------------------------------------------------ selection
def test_maximize_qubo_matches_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = 9
        q = rng.uniform(-1, 3, R)
        Q = -np.abs(rng.normal(0, 1.0, (R, R))) * (rng.uniform(size=(R, R)) < 0.5)
        Q = (Q + Q.T) / 2
        np.fill_diagonal(Q, q)
        best = max(np.array(m) @ Q @ np.array(m) for m in itertools.product([0, 1], repeat=R))
        m, st = maximize_qubo(Q, tabu_iters=300, tabu_patience=100)
        assert st["value"] == pytest.approx(best)
        assert m.astype(float) @ Q @ m.astype(float) == pytest.approx(best)
        assert st["greedy_value"] <= st["value"] + 1e-12


def test_build_q_counts_shared_images_once():
    P = AspectParams()
    D, s2 = 50, 0.01
    m1, m2 = np.array([0, 1, 2, 3]), np.array([2, 3, 4])
    e1, e2 = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, 0.05, 0.6])
    Q = build_q([m1, m2], [e1, e2], [1, 0], 5, D, s2, P)
    s1 = savings(4, 1, e1.sum(), D, s2, P)
    s_2 = savings(3, 0, e2.sum(), D, s2, P)
    assert Q[0, 0] == pytest.approx(s1) and Q[1, 1] == pytest.approx(s_2)
    K2 = P.k2 / (D * s2)
    xi12 = max(0.3 + 0.4, 0.5 + 0.05)
    both = np.ones(2) @ Q @ np.ones(2)
    assert both == pytest.approx(s1 + s_2 - P.k1 * 2 + K2 * xi12)
    # savings by hand: K1 n - K2 xi - K3 ((p + 1) D + p n)
    assert s1 == pytest.approx(4 - K2 * 1.0 - (2 * D + 4) / D)


# ------------------------------------------------------------------ transitional fields
def test_transitional_fields_by_hand():
    E = np.array([[1.0, 10.0, 20.0],
                  [9.0, 10.0, 5.0],
                  [2.0, 1.0, 8.0],
                  [3.0, 3.1, 9.0],
                  [0.5, 6.0, 7.0],
                  [7.0, 0.7, 8.0],
                  [0.4, 5.0, 6.0],
                  [9.0, 8.0, 1.0],
                  [6.0, 0.6, 9.0]])
    aspect, r, eta = transitional_fields(E)
    s = np.sort(E, axis=1)
    r_ref = s[:, 0] / s[:, 1]
    np.testing.assert_allclose(r, r_ref)
    q1, q3 = np.percentile(r_ref, [25, 75])
    assert eta == pytest.approx(r_ref.mean() + 1.5 * (q3 - q1))
    ref = np.argmin(E, axis=1)
    ref[r_ref > eta] = -1
    np.testing.assert_array_equal(aspect, ref)
    assert aspect[3] == -1 and aspect[0] == 0 and aspect[5] == 1


def test_transitional_fields_edge_cases():
    aspect, r, eta = transitional_fields(np.array([[1.0], [2.0], [0.0]]))
    np.testing.assert_array_equal(aspect, [0, 0, 0])
    np.testing.assert_array_equal(r, [0, 0, 0])
    assert eta == 0.0
    _, r, _ = transitional_fields(np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 2.0]]))
    np.testing.assert_allclose(r, [1.0, 0.0, 0.5])


def test_relabel_by_first_appearance():
    new, old = relabel_by_first_appearance([3, 3, -1, 1, 3, 0, -1, 1])
    np.testing.assert_array_equal(new, [0, 0, -1, 1, 0, 2, -1, 1])
    np.testing.assert_array_equal(old, [3, 1, 0])


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("X", [np.zeros(5), np.zeros((1, 10)), np.full((4, 3), np.nan),
                               [["a", "b"], ["c", "d"]]])
def test_bad_image_matrix_raises(X):
    with pytest.raises(HierlocError):
        multiple_eigenspaces(X)


def test_bad_inputs_raise():
    with pytest.raises(HierlocError):
        build_aspects(np.zeros((4, 10)))
    with pytest.raises(HierlocError):
        multiple_eigenspaces(np.zeros((4, 10)), params={"theta1": 3})
    with pytest.raises(HierlocError):
        transitional_fields(np.zeros((3, 0)))
    with pytest.raises(HierlocError):
        transitional_fields(np.array([[1.0, -1.0]]))
    with pytest.raises(HierlocError):
        maximize_qubo(np.zeros((2, 3)))


@pytest.mark.parametrize("cls, kw", [
    (AspectParams, dict(theta1=0)), (AspectParams, dict(theta2=-1.0)),
    (AspectParams, dict(space="voxels")), (AspectParams, dict(noise="bounded")),
    (AspectParams, dict(energy=1.5)), (AspectParams, dict(seed_dim=2)),
    (AspectParams, dict(knn=0)), (AspectParams, dict(seed_size=True)),
    (AspectParams, dict(growth_fraction=2.0)), (AspectParams, dict(k2=float("nan"))),
    (AspectParams, dict(assign=12)), (NoiseScaleParams, dict(estimate="magic")),
    (NoiseScaleParams, dict(sigma=-0.1)), (AssignParams, dict(knn=-1)),
    (AssignParams, dict(rounds=0)), (TabuParams, dict(patience=0)),
])
def test_bad_params_raise(cls, kw):
    with pytest.raises(HierlocError, match=rf"^{cls.__name__}\.{next(iter(kw))} must be"):
        cls(**kw)
