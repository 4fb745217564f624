"""EM-PCA with missing pixels and robust PCA (Roweis 1998; Jogan et al. Sect. 3.1)."""

import numpy as np
import pytest
from scipy.linalg import subspace_angles

from hierloc._util import HierlocError
from hierloc.subspace import em_pca, fit_eigenspace, robust_em_pca


def planted(rng, n=60, D=1500, p=4, noise=0.002):
    U = np.linalg.qr(rng.normal(size=(D, p)))[0]
    a = rng.normal(size=(n, p)) * np.array([3, 2, 1.5, 1][:p]) * np.sqrt(D) * 0.05
    return 0.5 + a @ U.T + rng.normal(0, noise, (n, D)), U


def max_angle_deg(A, B):
    return float(np.rad2deg(subspace_angles(A, B)).max())


def test_complete_data_equals_batch_pca():
    rng = np.random.default_rng(0)
    X, _ = planted(rng)
    es = em_pca(X, 4, rng=rng)
    ref = fit_eigenspace(X, dim=4)
    assert max_angle_deg(es.basis, ref.basis) < 1e-3
    assert np.allclose(es.eigenvalues, ref.eigenvalues, rtol=1e-6)
    assert np.allclose(es.mean, ref.mean, atol=1e-8)
    assert np.allclose(es.basis.T @ es.basis, np.eye(4), atol=1e-10)


def test_recovers_planted_subspace_with_20pct_missing():
    rng = np.random.default_rng(1)
    X, U = planted(rng)
    mask = rng.random(X.shape) > 0.2
    Xm = np.where(mask, X, 0.0)          # missing values must not matter
    es = em_pca(Xm, 4, mask=mask, rng=rng)
    assert max_angle_deg(es.basis, U) < 1.0
    # the naive PCA of the zero-filled images is far off
    assert max_angle_deg(fit_eigenspace(Xm, dim=4).basis, U) > 5.0
    # the reconstructions fill the missing pixels
    rec = es.mean + es.coeffs.T @ es.basis.T
    assert np.sqrt(np.mean((rec - X)[~mask] ** 2)) < 0.01


def test_robust_handles_gross_outliers_better_than_plain():
    rng = np.random.default_rng(2)
    X, U = planted(rng, noise=0.005)
    out = rng.random(X.shape) < 0.1
    Xo = X.copy()
    Xo[out] = rng.uniform(0, 1, out.sum())
    es, keep = robust_em_pca(Xo, 4, rng=rng, return_mask=True)
    plain = fit_eigenspace(Xo, dim=4)
    a_rob, a_plain = max_angle_deg(es.basis, U), max_angle_deg(plain.basis, U)
    assert a_rob < 1.0 and a_plain > 5.0
    assert keep[out].mean() < 0.2 and keep[~out].mean() > 0.9


def test_reproducible_and_errors():
    rng = np.random.default_rng(3)
    X, _ = planted(rng, n=20, D=200)
    mask = rng.random(X.shape) > 0.1
    a = em_pca(X, 3, mask, rng=7)
    b = em_pca(X, 3, mask, rng=7)
    assert np.array_equal(a.basis, b.basis)
    assert em_pca(X, 0).dim == 0
    with pytest.raises(HierlocError):
        em_pca(X, 20)
    with pytest.raises(HierlocError):
        em_pca(X, 2, mask=mask[:5])
    with pytest.raises(HierlocError):
        em_pca(X, 2, mask=np.zeros(X.shape, bool))
    with pytest.raises(HierlocError):
        em_pca(X, 2, mask=mask.astype(int))
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(HierlocError):
        em_pca(bad, 2)
    with pytest.raises(HierlocError):
        robust_em_pca(X, 2, c_schedule=(3, -1))
