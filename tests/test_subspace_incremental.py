"""Incremental eigenspace (Artac, Jogan & Leonardis 2002) against the batch eigenspace."""

import numpy as np
import pytest
from scipy.linalg import subspace_angles

from hierloc._util import HierlocError
from hierloc.sim.planted import smooth_patterns
from hierloc.subspace import Eigenspace, IncrementalEigenspace, fit_eigenspace

H, W = 24, 64


def smooth_panoramas(rng, n, q=20, decay=0.7, noise=0.005):
    """Smooth structured panoramas: a mean plus q low-frequency patterns with decaying
    weights (wrapping in azimuth), plus a little noise."""
    pats = smooth_patterns(rng, q + 1, (H, W), terms=5, max_freq=5)
    a = rng.normal(size=(n, q)) * decay ** np.arange(q)
    return pats[0] + a @ (pats[1:] - pats[0]) + rng.normal(0, noise, (n, H * W))


def test_untruncated_equals_batch():
    rng = np.random.default_rng(0)
    X = smooth_panoramas(rng, 25)
    inc = IncrementalEigenspace()
    for i, x in enumerate(X):
        a = inc.add(x)
        assert a.shape == (min(i, 24),)
        assert inc.coeffs_.shape == (inc.dim, i + 1) and inc.n_seen_ == i + 1
    es = fit_eigenspace(X, dim=24)
    assert inc.dim == 24
    assert np.rad2deg(subspace_angles(inc.basis_, es.basis)).max() < 1e-6
    assert np.allclose(inc.mean_, X.mean(0), atol=1e-12)
    assert np.allclose(inc.eigenvalues_, es.eigenvalues, rtol=1e-8, atol=1e-12)
    assert np.allclose(inc.reconstruct_training(), X, atol=1e-9)
    # to_eigenspace applies the batch sign rule: the same basis and coefficients for well
    # separated eigenvalues
    out = inc.to_eigenspace()
    assert np.allclose(out.basis[:, :10], es.basis[:, :10], atol=1e-6)
    assert np.allclose(out.coeffs[:10], es.coeffs[:10], atol=1e-6)
    assert np.allclose(inc.basis_.T @ inc.basis_, np.eye(24), atol=1e-10)


def test_first_image_and_duplicates():
    x = np.random.default_rng(1).random(H * W)
    inc = IncrementalEigenspace()
    assert inc.add(x).shape == (0,)
    assert inc.dim == 0 and np.array_equal(inc.mean_, x)
    inc.add(x)                      # in the span: no new direction
    assert inc.dim == 0 and inc.coeffs_.shape == (0, 2)
    y = x + 0.1
    inc.add(y)
    assert inc.dim == 1
    assert np.allclose(inc.reconstruct_training(), [x, x, y])
    assert np.allclose(inc.eigenvalues_, fit_eigenspace(np.array([x, x, y]), dim=1).eigenvalues)


def test_cap_close_to_batch_of_same_dim():
    rng = np.random.default_rng(2)
    X = smooth_panoramas(rng, 120)
    for cap in (3, 6):
        inc = IncrementalEigenspace(max_dim=cap)
        inc.add_many(X)
        assert inc.dim == cap and inc.coeffs_.shape == (cap, 120)
        batch = fit_eigenspace(X, dim=cap).errors(X).sum()
        stored = ((inc.reconstruct_training() - X) ** 2).sum()
        reproj = inc.to_eigenspace().errors(X).sum()
        assert batch <= stored <= 1.05 * batch
        assert batch <= reproj <= 1.05 * batch


def test_cap_on_simulated_run():
    sim = pytest.importorskip("hierloc.sim")
    if not hasattr(sim, "simulate"):
        pytest.skip("hierloc.sim.simulate not available")
    run = sim.simulate("office", seed=0, n_train=60, n_test=2)
    X = np.asarray(run.images, dtype=np.float64).reshape(len(run.images), -1)
    inc = IncrementalEigenspace(max_dim=6)
    inc.add_many(run.images)
    batch = fit_eigenspace(X, dim=6).errors(X).sum()
    stored = ((inc.reconstruct_training() - X) ** 2).sum()
    assert batch <= stored <= 1.05 * batch


def test_max_dim_zero_is_running_mean_and_from_eigenspace():
    rng = np.random.default_rng(3)
    X = rng.random((6, 40))
    inc = IncrementalEigenspace(max_dim=0)
    inc.add_many(X)
    assert inc.dim == 0 and np.allclose(inc.mean_, X.mean(0))
    es = fit_eigenspace(X[:4], dim=3)
    cont = IncrementalEigenspace.from_eigenspace(es)
    cont.add_many(X[4:])
    full = fit_eigenspace(X, dim=5)
    assert np.rad2deg(subspace_angles(cont.basis_, full.basis)).max() < 1e-6
    assert np.allclose(cont.reconstruct_training(), X, atol=1e-10)
    out = cont.to_eigenspace()
    assert out.coeffs.shape == (5, 6)


def test_errors():
    with pytest.raises(HierlocError):
        IncrementalEigenspace(max_dim=-1)
    with pytest.raises(HierlocError):
        IncrementalEigenspace(n_pixels=0)
    inc = IncrementalEigenspace(n_pixels=10)
    with pytest.raises(HierlocError):
        inc.to_eigenspace()
    with pytest.raises(HierlocError):
        inc.add(np.zeros(9))
    bad = np.zeros(10)
    bad[3] = np.nan
    with pytest.raises(HierlocError):
        inc.add(bad)
    inc.add(np.zeros(10))
    with pytest.raises(HierlocError):
        inc.add_many(np.zeros((2, 11)))
    with pytest.raises(HierlocError):
        IncrementalEigenspace.from_eigenspace(Eigenspace(np.zeros(3), np.zeros((3, 0)),
                                                         np.zeros(0)))


def eager_reference(X, max_dim, start=None):
    """The update of Artac et al. applied literally (every coefficient rotated at every image),
    from the first image or from ``start`` = (mean, basis, coeffs): the oracle for the
    factored state."""
    if start is None:
        m, U, A, X = X[0].copy(), np.zeros((X.shape[1], 0)), np.zeros((0, 1)), X[1:]
    else:
        m, U, A = (np.array(v, dtype=np.float64) for v in start)
    w = np.zeros(0)
    for x in X:
        n, k = A.shape[1], U.shape[1]
        d = x - m
        a = U.T @ d
        r = d - U @ a
        a2 = U.T @ r
        a, r = a + a2, r - U @ a2
        rho = np.linalg.norm(r)
        Up = np.column_stack([U, r / rho])
        Ap = np.zeros((k + 1, n + 1))
        Ap[:k, :n], Ap[:k, n], Ap[k, n] = A, a, rho
        mpp = Ap.mean(axis=1)
        B = Ap - mpp[:, None]
        ev, V = np.linalg.eigh(B @ B.T)
        ev, V = np.clip(ev[::-1], 0, None), V[:, ::-1]
        keep = min(max_dim, k + 1)
        V = V[:, :keep]
        m = m + Up @ mpp
        U, A, w = Up @ V, V.T @ B, ev[:keep] / (n + 1)
    return m, U, A, w


def test_factored_state_equals_eager_update_with_truncation():
    """Hundreds of truncated updates (storage folded in many times) give the mean, basis,
    eigenvalues and coefficients of the literal update, and sq_distances equals the
    distances to the formed coefficients."""
    rng = np.random.default_rng(5)
    X = smooth_panoramas(rng, 300, q=30, decay=0.85)
    cap = 6
    m, U, A, w = eager_reference(X, cap)
    inc = IncrementalEigenspace(max_dim=cap)
    last = None
    for x in X:
        last = inc.add(x)
    assert inc.dim == cap and inc.n_seen_ == 300
    assert np.allclose(inc.mean_, m, atol=1e-9)
    assert np.allclose(inc.eigenvalues_, w, rtol=1e-7)
    # same subspace; the same coefficients up to the sign of each eigenimage
    assert np.rad2deg(subspace_angles(inc.basis_, U)).max() < 1e-5
    s = np.sign(np.sum(inc.basis_ * U, axis=0))
    assert np.allclose(inc.basis_ * s, U, atol=1e-7)
    assert np.allclose(inc.coeffs_ * s[:, None], A, atol=1e-7)
    assert np.allclose(last, inc.coeffs_[:, -1])
    assert np.allclose(inc.basis_.T @ inc.basis_, np.eye(cap), atol=1e-10)
    Y = inc.project_many(X[:7] + 0.01)
    assert np.allclose(Y[0], inc.project(X[0] + 0.01))
    brute = ((Y[:, :, None] - inc.coeffs_[None, :, :]) ** 2).sum(axis=1)
    assert np.allclose(inc.sq_distances(Y), brute, rtol=1e-9, atol=1e-9)
    assert np.allclose(inc.sq_distances(Y[2], upto=50), brute[2:3, :50], rtol=1e-9, atol=1e-9)
    with pytest.raises(HierlocError):
        inc.sq_distances(np.zeros(cap + 1))


def test_assigned_model_continues_like_the_eager_update():
    """basis_ and coeffs_ may be assigned (a map's eigenspace continued online); the next
    images update it as the literal update of that state would."""
    rng = np.random.default_rng(6)
    X = smooth_panoramas(rng, 40)
    es = fit_eigenspace(X[:30], dim=5)
    inc = IncrementalEigenspace(max_dim=5)
    inc.mean_ = es.mean.copy()
    inc.basis_ = es.basis
    inc.coeffs_ = es.coeffs
    inc.eigenvalues_ = es.eigenvalues.copy()
    inc.n_seen_ = 30
    ref = IncrementalEigenspace.from_eigenspace(es, max_dim=5)
    for x in X[30:]:
        inc.add(x)
        ref.add(x)
    assert np.allclose(inc.coeffs_, ref.coeffs_) and np.allclose(inc.basis_, ref.basis_)
    # against the eager update started from the same state
    m, U, A, _ = eager_reference(X[30:], 5, start=(es.mean, es.basis, es.coeffs))
    s = np.sign(np.sum(inc.basis_ * U, axis=0))
    assert np.allclose(inc.coeffs_ * s[:, None], A, atol=1e-7)
    assert np.allclose(inc.mean_, m, atol=1e-10)
