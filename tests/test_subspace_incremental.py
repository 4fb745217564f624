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
    # same sign rule, hence the same basis and coefficients for well separated eigenvalues
    assert np.allclose(inc.basis_[:, :10], es.basis[:, :10], atol=1e-6)
    assert np.allclose(inc.coeffs_[:10], es.coeffs[:10], atol=1e-6)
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
