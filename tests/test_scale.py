"""The parts of the build and the localizer that keep their cost bounded on long runs, each
against a reference computed the plain way: the exact neighbour search without the distance
matrix, the streamed workspace, the inner products computed when asked for, the top
eigenpairs, the refits that reuse the last Gram matrix, the global eigenspace of a long run,
the seeding where the appearance is new, the laps of the simulator, and the recognition of the
map's own views among the frames near the view."""

from __future__ import annotations

import numpy as np
import pytest

import hierloc.aspects.grow as grow
import hierloc.build as build
from hierloc.aspects import AspectParams, multiple_eigenspaces
from hierloc.subspace import fit_eigenspace


def _route(seed=0, n=240, D=96, laps=3, noise=0.02):
    """A smooth route through appearance space driven ``laps`` times (planted revisits)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 6, n // laps)
    B = rng.normal(size=(6, D))
    one = np.column_stack([np.sin(t * (k + 1) / 2) for k in range(6)]) @ B
    X = np.vstack([one + rng.normal(0, noise, one.shape) for _ in range(laps)])
    return X + rng.normal(0, 0.3, D)


def _dense_knn(X, k):
    C = X - X.mean(axis=0)
    G = C @ C.T
    d = np.diag(G)
    D2 = np.maximum(d[:, None] + d[None, :] - 2 * G, 0) + np.diag(np.full(len(X), np.inf))
    return np.argsort(D2, axis=1, kind="stable")[:, :k], D2


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_knn_is_the_dense_argsort(seed, monkeypatch):
    X = _route(seed)
    monkeypatch.setattr(grow, "BOUND_DIM", 3)       # a poor bound: candidates get doubled
    ws = grow.stream_workspace(X, 12)
    ref, D2 = _dense_knn(X, 12)
    assert np.array_equal(ws.nn, ref)
    np.testing.assert_allclose(ws.nn_d2, np.take_along_axis(D2, ref, axis=1), rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(ws.seq_d2, D2[np.arange(len(X) - 1), np.arange(1, len(X))],
                               rtol=1e-9, atol=1e-9)
    dense = grow.make_workspace(X, "gram")
    iu = np.triu_indices(len(X), 1)
    assert ws.pairs_d2 == pytest.approx(float(np.median(dense.dist2[iu])), rel=1e-9)
    assert grow.estimate_noise(ws, "sequence") == pytest.approx(
        grow.estimate_noise(dense, "sequence"), rel=1e-9)
    assert grow.estimate_noise(ws, "neighbours") == pytest.approx(
        grow.estimate_noise(dense, "neighbours"), rel=1e-9)


def test_float32_rows_are_streamed_not_copied():
    X = _route(2).astype(np.float32)
    ws = grow.stream_workspace(X, 6)
    assert ws.X is X                                  # the caller's array itself
    ref, _ = _dense_knn(X.astype(np.float64), 6)
    assert np.array_equal(ws.nn, ref)


def test_local_gram_gives_the_entries_of_the_full_gram():
    X = _route(3)
    C = X - X.mean(axis=0)
    G = C @ C.T
    lg = grow._LocalGram(X, X.mean(axis=0))
    rng = np.random.default_rng(0)
    for _ in range(5):
        S = np.sort(rng.choice(len(X), 30, replace=False))
        J = np.sort(rng.choice(len(X), 17, replace=False))
        np.testing.assert_allclose(lg[np.ix_(S, J)], G[np.ix_(S, J)], rtol=1e-10, atol=1e-9)
    assert lg.size <= len(X)
    lg.reset()
    assert lg.size == 0 and np.all(lg.slot < 0)


@pytest.mark.parametrize("s", [30, 120, 400])
def test_top_eigenpairs_match_the_full_decomposition(s, monkeypatch):
    monkeypatch.setattr(grow, "LANCZOS_EIGH", 100)
    rng = np.random.default_rng(s)
    Z = rng.normal(size=(s, 3)) * [20, 8, 3] @ rng.normal(size=(3, 500)) + rng.normal(
        size=(s, 500))
    K = Z @ Z.T
    w, V = grow._eigh_top(K, 3)
    w0, V0 = np.linalg.eigh(K)
    np.testing.assert_allclose(w, w0[::-1][:3], rtol=1e-10)
    np.testing.assert_allclose(np.abs(V.T @ V0[:, ::-1][:, :3]), np.eye(3), atol=1e-8)


def test_streamed_mes_equals_the_pixel_space_reference():
    X = _route(4, laps=2)
    kw = dict(seed_stride=1, max_dim=2)
    g = multiple_eigenspaces(X, AspectParams(space="gram", **kw))
    p = multiple_eigenspaces(X, AspectParams(space="pixels", **kw))
    assert [m.tolist() for m in g.members] == [m.tolist() for m in p.members]
    np.testing.assert_allclose(g.errors, p.errors, rtol=1e-7, atol=1e-7)
    # seeds only where no hypothesis encodes the image yet
    st = g.stats
    assert st["n_seeds"] + st["n_seeds_skipped"] == len(X)
    assert st["n_seeds_skipped"] > len(X) // 2 and st["n_uncovered"] == 0


def test_refits_that_reuse_the_gram_matrix_equal_fresh_fits():
    X = _route(5)
    ws = grow.stream_workspace(X, 12)
    rm = grow._RowModels(ws)
    rng = np.random.default_rng(1)
    S0 = np.sort(rng.choice(len(X), 60, replace=False))
    rm.fit(S0, 2)                                       # keeps the Gram of S0
    S1 = np.sort(np.r_[S0[5:], rng.choice(np.setdiff1d(np.arange(len(X)), S0), 9,
                                            replace=False)])
    m_near = rm.fit(S1, 2, near=S0)
    m_fresh = grow._RowModels(ws).fit(S1, 2)
    np.testing.assert_allclose(m_near[0], m_fresh[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.abs(m_near[1].T @ m_fresh[1]), np.eye(2), atol=1e-9)
    everyone = np.arange(len(X))
    ref = grow._RowModels(ws)
    e_many = ref.err2_many([m_near, m_fresh], everyone)
    Z = X - ws.origin
    for j, (mean, U) in enumerate((m_near, m_fresh)):
        R = (Z - mean) - (Z - mean) @ U @ U.T
        np.testing.assert_allclose(e_many[:, j], np.einsum("ij,ij->i", R, R), rtol=1e-8,
                                   atol=1e-8)


def test_global_eigenspace_of_a_long_run_matches_the_batch_pca(monkeypatch):
    X = _route(6, n=600, D=80, laps=4)
    ref = fit_eigenspace(X, dim=5)
    monkeypatch.setattr(build, "GLOBAL_EXACT", 100)
    monkeypatch.setattr(build, "GLOBAL_SUBSAMPLE", 150)
    monkeypatch.setattr(build, "ROW_CHUNK", 64)
    es = build.global_eigenspace(X, 5)
    np.testing.assert_allclose(es.mean, ref.mean, atol=1e-12)
    np.testing.assert_allclose(es.eigenvalues, ref.eigenvalues, rtol=1e-6)
    np.testing.assert_allclose(np.abs(es.basis.T @ ref.basis), np.eye(5), atol=1e-6)
    np.testing.assert_allclose(es.coeffs, es.basis.T @ (X - es.mean).T, atol=1e-9)


def test_laps_drive_the_route_again():
    from hierloc.sim import get_world
    from hierloc.sim.paths import route_poses

    w = get_world("office")
    one, s1 = route_poses(w, 0.1)
    three, s3 = route_poses(w, 0.1, laps=3)
    join = float(np.hypot(*(w.route[-1] - w.route[0])))      # end back to the start
    L = float(np.sum(np.hypot(*np.diff(w.route, axis=0).T)))
    assert s3[-1] == pytest.approx(3 * L + 2 * join, abs=0.11)
    assert abs(len(three) - len(s3)) == 0 and len(three) >= 3 * len(one) - 3
    # the later laps pass the places of the first (all but the steps back to the start)
    d = np.hypot(*(three[len(one):, None, :2] - one[None, :, :2]).transpose(2, 0, 1)).min(1)
    assert np.mean(d < 0.1) > 1.0 - (2 * join / 0.1 + 4) / d.size
    with pytest.raises(Exception, match="laps"):
        route_poses(w, 0.1, laps=0)


def test_recognition_among_the_near_frames_is_the_full_match(office_map_and_run):
    from hierloc.localize.model import MapModel
    from hierloc.localize.params import LocalizeParams

    hmap, run = office_map_and_run
    views = MapModel(hmap, LocalizeParams()).views
    rng = np.random.default_rng(0)
    tr = np.flatnonzero(run.split == "train")
    te = np.flatnonzero(run.split == "test")
    queries = [np.roll(run.images[i], int(rng.integers(0, run.images.shape[2])), axis=1)
               for i in rng.choice(tr, 12, replace=False)]
    queries += [run.images[i] for i in rng.choice(te, 12, replace=False)]
    seen = 0
    for q in queries:
        full = views.match(q)
        fast = views.recognition(q)
        if not full.recognized:
            assert fast is None
            continue
        seen += 1
        assert (fast.shift, fast.frame, fast.identical) == (full.shift, full.frame,
                                                            full.identical)
        assert fast.distance == pytest.approx(full.distance, abs=1e-9)
        assert fast.offset == pytest.approx(full.offset, abs=1e-9)
        np.testing.assert_allclose(fast.distances, full.distances, rtol=1e-9, atol=1e-9)
    assert seen >= 12                                 # the training views at least


@pytest.mark.parametrize("method", ["hierarchy", "global"])
def test_batch_run_gives_the_estimates_of_step_by_step(office_map_and_run, method):
    from hierloc.data.dataset import Dataset
    from hierloc.evaluate.perturb import occlusion
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    te = np.flatnonzero(run.split == "test")[:20]
    tr = np.flatnonzero(run.split == "train")[::10]
    idx = np.r_[te, tr]                   # new views and the map's own (recognized) views
    n = idx.size
    ds = Dataset(root=__import__("pathlib").Path("q"), header=["image"],
                 columns={"image": [""] * n}, meta={}, index=np.arange(n),
                 images=run.images[idx], odometry=None, split=np.array(["test"] * n))
    for occ in (0.0, 0.3):
        a = Localizer(hmap, method, rng=5).run(ds, perturb=occlusion(occ, "const", 1))
        Localizer.BATCH = 7                   # several blocks
        try:
            b = Localizer(hmap, method, rng=5).run(ds, perturb=occlusion(occ, "const", 1),
                                                   batch=True)
        finally:
            Localizer.BATCH = 256
        assert len(a) == len(b) == n
        # the same aspect and frame; heading, confidence and position to the rounding of
        # the batch's single-precision products over many frames' rows at once
        for x, y in zip(a, b, strict=True):
            assert (x.aspect, x.matched_frame) == (y.aspect, y.matched_frame)
            assert x.heading == pytest.approx(y.heading, abs=1e-5)
            assert x.confidence == pytest.approx(y.confidence, abs=1e-5)
            np.testing.assert_allclose(x.position, y.position, atol=1e-5)
