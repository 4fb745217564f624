"""The within-aspect measure of evaluation/aspects_quality.py (Štivec et al. Sect. 2.1's storage
argument: when do multiple eigenspaces beat one of the same total dimension?) on planted
clusters whose variation is shared, or not, between the clusters."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from hierloc.subspace import fit_eigenspace

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("hierloc_eval_aspects_quality",
                                                  ROOT / "evaluation" / "aspects_quality.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


aq = _load()


def _clusters(directions, rng, n=60, D=40, noise=0.01):
    """One cluster per entry of ``directions`` (a list of (D,) unit vectors each cluster varies
    along, with standard deviations 1, 0.7, ...), far-apart means, a little isotropic noise;
    then three transitional rows of huge values (label -1) that the measure must ignore."""
    X, lab = [], []
    for k, dirs in enumerate(directions):
        mean = np.zeros(D)
        mean[k] = 50.0
        coef = rng.normal(size=(n, len(dirs))) * (0.7 ** np.arange(len(dirs)))
        X.append(mean + coef @ np.stack(dirs) + noise * rng.normal(size=(n, D)))
        lab += [k] * n
    X.append(np.full((3, D), 1e3))
    lab += [-1] * 3
    return np.concatenate(X), np.array(lab)


def _unit(D, i):
    e = np.zeros(D)
    e[i] = 1.0
    return e


def test_shared_variation_is_what_the_pooled_subspace_gains():
    rng = np.random.default_rng(0)
    D = 40
    u1, u2 = _unit(D, 10), _unit(D, 11)
    # both clusters vary along the same two directions; each aspect keeps one of them
    X, lab = _clusters([[u1, u2], [u1, u2]], rng, D=D)
    r = aq.within_aspect(X, lab, np.array([1, 1]), 2)
    # the aspects' own lines leave the second direction (0.49 of 1.49 of the energy)
    assert abs(r["own_dims_left"] - 0.49 / 1.49) < 0.05
    # one plane of total dimension 2 holds both directions of both clusters
    assert r["pooled_same_dim_left"] < 0.01


def test_distinct_variation_gains_nothing_from_pooling():
    rng = np.random.default_rng(1)
    D = 40
    # cluster 0 varies along one direction, cluster 1 along another: a line each suffices
    X, lab = _clusters([[_unit(D, 10)], [_unit(D, 20)]], rng, D=D)
    r = aq.within_aspect(X, lab, np.array([1, 1]), 2)
    assert r["own_dims_left"] < 0.01
    assert r["pooled_same_dim_left"] < 0.01
    assert abs(r["own_dims_left"] - r["pooled_same_dim_left"]) < 0.005


def test_own_share_matches_the_fitted_aspect_eigenspaces():
    # reference computed another way: the residual energy of each cluster's own fitted
    # eigenspace, over the energy of the deviations from the cluster means
    rng = np.random.default_rng(2)
    D = 40
    X, lab = _clusters([[_unit(D, 5), _unit(D, 6), _unit(D, 7)], [_unit(D, 8), _unit(D, 9)]],
                       rng, D=D, noise=0.05)
    dims = np.array([2, 1])
    r = aq.within_aspect(X, lab, dims, 3)
    left = total = 0.0
    for k, d in enumerate(dims):
        Y = X[lab == k]
        left += float(fit_eigenspace(Y, dim=int(d)).errors(Y).sum())
        total += float(((Y - Y.mean(axis=0)) ** 2).sum())
    assert np.isclose(r["own_dims_left"], left / total, rtol=1e-6)
    assert r["pooled_same_dim_left"] <= r["own_dims_left"] + 1e-9


def test_equal_storage_dim_is_the_largest_that_fits():
    """Brute force: one eigenspace of P dimensions stores its mean, P eigenimages and P
    coefficients per image; the answer is the largest P whose storage does not exceed the
    aspects' (means, eigenimages, and each image's coefficients in its best aspect)."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        A = int(rng.integers(1, 6))
        dims = rng.integers(0, 4, size=A)
        n = int(rng.integers(1, 40))
        best = rng.integers(0, A, size=n)
        N = int(rng.integers(1, 50))
        mes = int((dims + 1).sum()) * N + int(dims[best].sum())
        fits = [P for P in range(0, 10 * (int(dims.sum()) + A) + 10)
                if N + P * N + P * n <= mes]
        assert aq.equal_storage_dim(dims, best, N) == max(fits)
    # one aspect of dimension d is exactly one eigenspace of dimension d
    assert aq.equal_storage_dim(np.array([3]), np.zeros(7, int), 100) == 3
