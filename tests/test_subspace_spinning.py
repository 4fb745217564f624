"""Eigenspace of spinning images (Jogan & Leonardis): oracle PCA of all rotations, matching."""

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.subspace import SpinningEigenspace, fit_eigenspace


def all_rotations(imgs):
    M, R, N = imgs.shape
    return np.stack([np.roll(im, s, axis=1) for im in imgs for s in range(N)]).reshape(M * N, -1)


@pytest.mark.parametrize("M,R,N", [(3, 4, 8), (6, 3, 7), (2, 5, 6)])
def test_spectrum_equals_direct_pca_of_all_rotations(M, R, N):
    imgs = np.random.default_rng(M * 100 + N).random((M, R, N))
    sp = SpinningEigenspace.fit(imgs)
    es = fit_eigenspace(all_rotations(imgs), dim=min(M * N - 1, R * N))
    k = sp.spectrum.size
    assert k == es.dim                    # generic data: full rank
    assert np.allclose(sp.spectrum, es.eigenvalues[:k], rtol=1e-9, atol=1e-12)
    # eigenspace distances at every rotation equal those of the direct eigenspace
    q = np.roll(imgs[1], 2, axis=1) + 0.01
    direct = np.array([[np.sum((es.project(np.roll(im, s, axis=1).ravel())
                                - es.project(q.ravel())) ** 2) for s in range(N)]
                       for im in imgs])
    assert np.allclose(sp.distances(q), direct, atol=1e-9)
    assert np.allclose(sp.reconstruct(sp.coefficients(imgs[0])), imgs[0], atol=1e-10)


def test_truncated_spectrum_and_dim():
    imgs = np.random.default_rng(5).random((4, 6, 16))
    sp = SpinningEigenspace.fit(imgs, dim=7)
    assert sp.dim in (6, 7)
    assert np.allclose(np.sort(np.repeat(sp.eigenvalues, sp.multiplicity))[::-1],
                       sp.spectrum[:sp.dim])


def test_rotated_query_matched_and_rotation_recovered():
    rng = np.random.default_rng(7)
    M, R, N = 20, 16, 64
    yy = np.linspace(0, 1, R)[:, None]
    xx = np.arange(N)[None, :] * 2 * np.pi / N
    imgs = np.zeros((M, R, N))
    for i in range(M):
        for _ in range(6):
            k = rng.integers(1, 6)
            imgs[i] += rng.normal() * np.cos(k * xx + rng.uniform(0, 2 * np.pi)) \
                * (1 + rng.normal() * yy)
    sp = SpinningEigenspace.fit(imgs, dim=30)
    for _trial in range(5):
        j = int(rng.integers(M))
        s = int(rng.integers(N))
        q = np.roll(imgs[j], s, axis=1) + rng.normal(0, 0.05, (R, N))
        for method in ("magnitude", "full"):
            idx, shift, dist = sp.match(q, method=method)
            assert idx == j
            assert min(abs(shift - s), N - abs(shift - s)) <= 1
            assert dist >= 0


def test_errors():
    with pytest.raises(HierlocError):
        SpinningEigenspace.fit(np.zeros((3, 4)))
    with pytest.raises(HierlocError):
        SpinningEigenspace.fit(np.zeros((2, 3, 4)), dim=100)
    bad = np.zeros((2, 3, 4))
    bad[0, 0, 0] = np.nan
    with pytest.raises(HierlocError):
        SpinningEigenspace.fit(bad)
    sp = SpinningEigenspace.fit(np.random.default_rng(0).random((2, 3, 4)))
    with pytest.raises(HierlocError):
        sp.match(np.zeros((3, 5)))
    with pytest.raises(HierlocError):
        sp.match(np.zeros((3, 4)), method="nearest")


def test_fit_in_chunks_equals_fit_at_once(monkeypatch):
    """The scatter matrices summed over chunks of images (bounded memory) give the same
    eigenspace as one pass over all images, and a float32 stack the same as float64; the
    direct PCA of all rotations of the images is the reference."""
    imgs = np.random.default_rng(11).random((23, 4, 10))
    whole = SpinningEigenspace.fit(imgs, dim=12)
    monkeypatch.setattr(SpinningEigenspace, "CHUNK", 5)
    parts = SpinningEigenspace.fit(imgs, dim=12)
    single = SpinningEigenspace.fit(imgs.astype(np.float32), dim=12)
    es = fit_eigenspace(all_rotations(imgs), dim=min(23 * 10 - 1, 40))
    for sp in (parts, single):
        np.testing.assert_array_equal(sp.freqs, whole.freqs)
        np.testing.assert_allclose(sp.spectrum, whole.spectrum, rtol=1e-6)
        assert np.allclose(np.abs(sp.train_coeffs), np.abs(whole.train_coeffs), atol=1e-5)
        np.testing.assert_allclose(sp.mean_rows, whole.mean_rows, rtol=1e-6)
    assert np.allclose(parts.spectrum, es.eigenvalues[:parts.spectrum.size], rtol=1e-9)
    q = imgs[3] + 0.01
    assert np.allclose(parts.distances(q), whole.distances(q), atol=1e-9)
