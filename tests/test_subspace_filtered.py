"""Filtered eigenspaces under illumination changes (Jogan et al. 2002)."""

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.sim.planted import smooth_patterns
from hierloc.subspace import FilterBank, filtered_basis, filtered_coefficients, fit_eigenspace

H, W = 48, 192


def setup(seed=0, p=5):
    rng = np.random.default_rng(seed)
    E = smooth_patterns(rng, p + 1, (H, W), terms=6, max_freq=5)
    X = E[0] + rng.normal(size=(40, p)) @ (E[1:] - E[0]) + rng.normal(0, 0.005, (40, H * W))
    x = (E[0] + rng.normal(size=p) @ (E[1:] - E[0])).reshape(H, W)
    return fit_eigenspace(X, dim=p), x, rng


def test_linear_filters_commute_with_the_model():
    es, x, _ = setup()
    bank = FilterBank()
    Fm, FB = filtered_basis(es, bank, (H, W))
    a = es.project(x)
    Fx = bank.apply(x).reshape(-1)
    Frec = bank.apply(es.reconstruct(a).reshape(H, W)).reshape(-1)
    assert np.allclose(Frec, Fm + FB @ a, atol=1e-10)
    assert filtered_basis(es, bank, (H, W))[1] is FB      # cached per eigenspace and bank
    # zero DC: a constant offset does not change any channel
    assert np.allclose(bank.apply(x + 0.3), bank.apply(x), atol=1e-12)
    assert np.linalg.norm(Fx - Frec) < 0.05 * np.linalg.norm(Fx)


def test_illumination_ramp_filtered_close_plain_not():
    es, x, rng = setup()
    ramp = np.linspace(0.0, 1.0, W)[None, :] * np.ones((H, 1))
    lit = x * (0.5 + ramp)
    c0 = es.project(x)
    scale = np.linalg.norm(c0)
    plain = np.linalg.norm(es.project(lit) - c0) / scale
    filt = np.linalg.norm(filtered_coefficients(lit, es) - c0) / scale
    rob = np.linalg.norm(filtered_coefficients(lit, es, robust=True, rng=rng) - c0) / scale
    clean = np.linalg.norm(filtered_coefficients(x, es) - c0) / scale
    assert clean < 1e-3
    assert plain > 0.3
    assert filt < 0.5 * plain
    assert rob < 0.1 and rob < 0.25 * plain


def test_tuple_model_identity_channel_and_errors():
    es, x, _ = setup(1, p=2)
    bank = FilterBank(sigma=1.0, include_identity=True)
    assert bank.n_channels == 3
    c1 = filtered_coefficients(x, (es.mean, es.basis, (H, W)), bank)
    c2, det = filtered_coefficients(x.ravel(), es, bank, shape=(H, W), return_details=True)
    assert np.allclose(c1, c2) and det["error"] >= 0
    assert np.allclose(c1, es.project(x), atol=1e-6)       # exact model image
    with pytest.raises(HierlocError):
        FilterBank(sigma=0)
    with pytest.raises(HierlocError):
        FilterBank(derivatives=("z",))
    with pytest.raises(HierlocError):
        FilterBank(derivatives=(), include_identity=False)
    with pytest.raises(HierlocError):
        filtered_coefficients(x.ravel(), es)                   # shape unknown
    with pytest.raises(HierlocError):
        filtered_coefficients(np.zeros((H, W - 1)), es)
