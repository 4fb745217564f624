"""Batch eigenspace: oracles (direct SVD, scikit-learn), sign rule, dimension choice, errors."""

import numpy as np
import pytest
from scipy.linalg import subspace_angles

from hierloc._util import HierlocError
from hierloc.subspace import (
    Eigenspace,
    as_image_matrix,
    fit_eigenspace,
    mdl_description_length,
)

H, W = 12, 32


def planted(rng, n=40, p=4, noise=0.01, D=H * W):
    """Images on a p-dimensional affine subspace plus white noise."""
    U = np.linalg.qr(rng.normal(size=(D, p)))[0]
    scales = np.sqrt(D) * 0.05 * np.array([3.0, 2.0, 1.5, 1.0, 0.8, 0.6][:p])
    X = 0.5 + (rng.normal(size=(n, p)) * scales) @ U.T + rng.normal(0, noise, (n, D))
    return X, U


def test_matches_direct_svd_and_sklearn():
    rng = np.random.default_rng(0)
    X, _ = planted(rng, n=30)
    es = fit_eigenspace(X, dim=6)
    C = X - X.mean(0)
    _, s, Vt = np.linalg.svd(C, full_matrices=False)
    assert np.allclose(es.eigenvalues, s[:6] ** 2 / X.shape[0], rtol=1e-10)
    assert np.rad2deg(subspace_angles(es.basis, Vt[:6].T)).max() < 1e-6
    from sklearn.decomposition import PCA

    pca = PCA(n_components=6, svd_solver="full").fit(X)
    # same vectors up to sign, same spectrum up to the 1/n vs 1/(n-1) convention
    assert np.allclose(np.abs(es.basis.T @ pca.components_.T), np.eye(6), atol=1e-8)
    assert np.allclose(es.eigenvalues * 30 / 29, pca.explained_variance_, rtol=1e-10)
    assert np.allclose(es.basis.T @ es.basis, np.eye(6), atol=1e-12)
    assert np.allclose(es.coeffs @ es.coeffs.T, 30 * np.diag(es.eigenvalues), atol=1e-8)


def test_gram_and_covariance_paths_agree():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(50, 20)) @ np.diag(np.linspace(3, 0.1, 20))   # n > D: covariance
    a = fit_eigenspace(X, dim=5)
    _, s, Vt = np.linalg.svd(X - X.mean(0), full_matrices=False)
    assert np.allclose(np.abs(a.basis.T @ Vt[:5].T), np.eye(5), atol=1e-10)
    assert np.allclose(a.eigenvalues, s[:5] ** 2 / 50)
    c = fit_eigenspace(X[:19], dim=5)        # n < D: Gram
    C = X[:19] - X[:19].mean(0)
    _, s, _ = np.linalg.svd(C)
    assert np.allclose(c.eigenvalues, s[:5] ** 2 / 19)


def test_sign_rule_and_reproducible():
    rng = np.random.default_rng(2)
    X, _ = planted(rng)
    es = fit_eigenspace(X, dim=4)
    idx = np.argmax(np.abs(es.basis), axis=0)
    assert np.all(es.basis[idx, np.arange(4)] > 0)
    es2 = fit_eigenspace(X.copy(), dim=4)
    assert np.array_equal(es.basis, es2.basis)


def test_project_reconstruct_errors_shapes():
    rng = np.random.default_rng(3)
    X, _ = planted(rng, p=3, noise=0.0)
    es = fit_eigenspace(X, dim=3)
    a = es.project(X[0])
    assert a.shape == (3,)
    assert es.project(X[0].reshape(H, W)).shape == (3,)
    A = es.project(X[:5])
    assert A.shape == (3, 5)
    assert es.project(X[:5].reshape(5, H, W)).shape == (3, 5)
    assert np.allclose(es.reconstruct(A), X[:5], atol=1e-10)    # exact subspace
    assert np.allclose(es.reconstruct(a), X[0], atol=1e-10)
    assert es.errors(X[:5]).shape == (5,)
    assert es.errors(X[0]) < 1e-18
    y = X[0] + 0.1 * rng.normal(size=X.shape[1])
    r = es.residual(y)
    assert np.isclose(es.errors(y), r @ r)
    assert np.allclose(es.basis.T @ r, 0, atol=1e-12)
    assert np.allclose(A, es.coeffs[:, :5], atol=1e-10)
    with pytest.raises(HierlocError):
        es.project(np.zeros(7))
    with pytest.raises(HierlocError):
        es.reconstruct(np.zeros(2))


def test_truncate_and_dim_zero():
    rng = np.random.default_rng(4)
    X, _ = planted(rng)
    es = fit_eigenspace(X, dim=4)
    t = es.truncate(2)
    assert t.dim == 2 and t.coeffs.shape == (2, 40)
    assert np.array_equal(t.basis, es.basis[:, :2])
    z = fit_eigenspace(X, dim=0)
    assert z.dim == 0 and np.allclose(z.mean, X.mean(0))
    assert np.allclose(z.errors(X), ((X - X.mean(0)) ** 2).sum(1))
    with pytest.raises(HierlocError):
        es.truncate(5)


def test_energy_and_mdl_recover_planted_dimension():
    rng = np.random.default_rng(5)
    X, _ = planted(rng, n=60, p=4, noise=0.01)
    assert fit_eigenspace(X, criterion="mdl").dim == 4
    es = fit_eigenspace(X, energy=0.9)
    frac = np.cumsum(es.eigenvalues) / fit_eigenspace(X, dim=59).eigenvalues.sum()
    assert frac[-1] >= 0.9 and (es.dim == 1 or frac[-2] < 0.9)
    assert fit_eigenspace(X, energy=0.999999).dim > 4
    assert fit_eigenspace(X, energy=0.999999, max_dim=3).dim == 3
    assert fit_eigenspace(X, criterion="mdl", max_dim=2).dim == 2
    L = mdl_description_length(fit_eigenspace(X, dim=59).eigenvalues, 60, X.shape[1])
    assert np.argmin(L) == 4 and L.shape == (60,)


def test_dimension_beyond_rank_of_duplicates_is_completed():
    x = np.random.default_rng(6).random(50)
    X = np.stack([x, x, x + 0.1, x])      # rank 1 after centering
    es = fit_eigenspace(X, dim=3)
    assert es.dim == 3
    assert np.allclose(es.basis.T @ es.basis, np.eye(3), atol=1e-10)
    assert es.eigenvalues[1] == 0 and es.eigenvalues[2] == 0


@pytest.mark.parametrize("bad", [
    np.zeros((0, 10)), np.zeros((3, 0)), np.zeros(10), np.zeros((2, 2, 2, 2)),
    np.array([[0.0, np.nan], [1.0, 2.0]]), np.array([[0.0, np.inf], [1.0, 2.0]]),
    [["a", "b"]],
])
def test_bad_input_rejected(bad):
    with pytest.raises(HierlocError):
        fit_eigenspace(bad, dim=0)


def test_argument_errors():
    X = np.random.default_rng(7).random((5, 10))
    with pytest.raises(HierlocError):
        fit_eigenspace(X, dim=5)           # > n - 1
    with pytest.raises(HierlocError):
        fit_eigenspace(X, dim=-1)
    with pytest.raises(HierlocError):
        fit_eigenspace(X, dim=2, energy=0.9)
    with pytest.raises(HierlocError):
        fit_eigenspace(X, energy=1.5)
    with pytest.raises(HierlocError):
        fit_eigenspace(X, criterion="aic")
    with pytest.raises(HierlocError):
        as_image_matrix(X, n_pixels=11)
    assert isinstance(HierlocError("x"), ValueError)
    with pytest.raises(HierlocError):
        Eigenspace(np.zeros(4), np.zeros((3, 1)), np.zeros(1))
    assert as_image_matrix(np.zeros((2, 3, 4))).shape == (2, 12)


def test_fix_signs_matches_the_argmax_abs_definition():
    from hierloc.subspace.eigenspace import fix_signs

    rng = np.random.default_rng(3)
    for _ in range(100):
        B = rng.integers(-3, 4, size=(7, 4)).astype(float)   # small integers: many ties
        ref = np.sign(B[np.argmax(np.abs(B), axis=0), np.arange(4)])
        ref[ref == 0] = 1.0
        C = rng.normal(size=(4, 5))
        got_b, got_c = fix_signs(B, C)
        np.testing.assert_array_equal(got_b, B * ref)
        np.testing.assert_array_equal(got_c, C * ref[:, None])
