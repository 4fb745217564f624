"""Online mapper (hierloc.online): memory, energy accounting, merges, revisits, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.online import (
    GlobalSpaceParams,
    OnlineMapper,
    OnlineParams,
    RevisitParams,
    build_online,
)
from hierloc.online.mapper import _add_tracked, _Aspect
from hierloc.subspace.incremental import IncrementalEigenspace
from tests.conftest import smooth_panoramas

SHAPE = (24, 96)


def _place_run(n_per: int = 30, seed: int = 0):
    """Three passes: place P (a slow blend of two panoramas), place Q, place P again (the same
    blend, new noise).  Returns the images (3 n_per, H, W) and the place of every frame."""
    rng = np.random.default_rng(seed)
    base = smooth_panoramas(4, SHAPE, seed=seed + 3)
    s = np.linspace(0.0, 1.0, n_per)[:, None, None]
    p = (1 - s) * base[0] + s * base[1]
    q = (1 - s) * base[2] + s * base[3]
    imgs = np.concatenate([p, q, p]).astype(np.float32)
    imgs += rng.normal(0, 0.004, imgs.shape).astype(np.float32)
    odo = np.zeros((imgs.shape[0], 3))
    odo[:, 0] = np.arange(imgs.shape[0]) * 0.1
    return imgs, odo, np.repeat([0, 1, 0], n_per)


def _arrays(obj, seen=None):
    """Every numpy array reachable from ``obj`` (attributes, dicts, lists, deques)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _arrays(v, seen)
    elif isinstance(obj, (list, tuple, set)) or type(obj).__name__ == "deque":
        for v in obj:
            yield from _arrays(v, seen)
    elif hasattr(obj, "__dict__") and not isinstance(obj, np.random.Generator):
        yield from _arrays(vars(obj), seen)


def test_mapper_holds_no_image_buffer():
    imgs, odo, _ = _place_run()
    params = OnlineParams(global_space=GlobalSpaceParams(dim=8, compass_dim=8))
    m = OnlineMapper(SHAPE, params, rng=0)
    for k, (img, o) in enumerate(zip(imgs, odo, strict=True)):
        m.add(img, o, k)
    D = SHAPE[0] * SHAPE[1]
    # an incremental eigenspace of dimension p keeps at most 2 (p + 1) + 9 orthonormal
    # storage directions (hierloc.subspace.incremental); the largest p is global_space.dim
    dims = [params.global_space.dim] + [A.inc.dim for A in m.aspects.values()]
    cap = 2 * (max(dims) + 1) + 9
    assert imgs.shape[0] > cap            # a stack of the run's images would exceed it
    for a in _arrays(m):
        # no stack of images, in either layout; bases have a bounded number of vectors
        if a.ndim == 3:   # (m, H, W) in any axis order
            s = a.shape
            assert D not in (s[0] * s[1], s[1] * s[2], s[0] * s[2]), s
        if a.ndim == 2 and D in a.shape:
            assert a.size // D <= cap, a.shape
        assert a.ndim <= 3
    # single images: the aspects' means, the global mean and the previous aligned frame
    assert sum(1 for a in _arrays(m) if a.ndim == 1 and a.size == D) <= len(m.aspects) + 2


def test_energy_accounting_matches_the_images():
    """Truncated incremental eigenspace: kept scatter + tracked loss = the true scatter."""
    rng = np.random.default_rng(4)
    X = smooth_panoramas(25, SHAPE, seed=9).reshape(25, -1).astype(np.float64)
    X += rng.normal(0, 0.01, X.shape)
    A = _Aspect(IncrementalEigenspace(max_dim=2), 1, 0.0)
    for x in X:
        _add_tracked(A, x)
    true = float(((X - A.inc.mean_) ** 2).sum())
    np.testing.assert_allclose(A.energy() + A.lost, true, rtol=1e-9)
    np.testing.assert_allclose(A.inc.mean_, X.mean(axis=0), atol=1e-12)
    # and xi at p is the scatter the model does not hold
    w = A.inc.eigenvalues_ * A.inc.n_seen_
    np.testing.assert_allclose(A.xi(0), true, rtol=1e-9)
    np.testing.assert_allclose(A.xi(1), true - w[0], rtol=1e-9)


def test_merge_of_two_halves_of_one_subspace():
    """Two aspects holding images of one affine line merge into one whose mean is the mean
    of all images and whose first eigenimage spans the line."""
    rng = np.random.default_rng(2)
    base = smooth_panoramas(2, SHAPE, seed=5).reshape(2, -1).astype(np.float64)
    t = rng.uniform(-1, 1, 40)
    X = base[0] + t[:, None] * (base[1] - base[0])[None] * 0.05
    X += rng.normal(0, 1e-4, X.shape)
    m = OnlineMapper(SHAPE, OnlineParams(), rng=0)
    for half in (X[:20], X[20:]):
        a = m._new_aspect()
        A = m.aspects[a]
        A.p, A.inc.max_dim = 1, 2
        for x in half:
            _add_tracked(A, x)
            m._place(a, len(m.rows), -1)
            m.rows.append(len(m.rows))
            m.aspect_of.append(a)
            m.source_of.append(0)
            m._cs.append(m._cs[-1])
            m._sn.append(m._sn[-1])
    sig2 = float(np.var(np.diff(X, axis=0)) / 2)
    gone = m._try_merge(0, 1, sig2)
    assert gone == 1 and list(m.aspects) == [0] and m.alias == {1: 0}
    A = m.aspects[0]
    np.testing.assert_allclose(A.inc.mean_, X.mean(axis=0), atol=1e-9)
    u = (base[1] - base[0]) / np.linalg.norm(base[1] - base[0])
    assert abs(float(A.inc.basis_[:, 0] @ u)) > 0.999
    assert A.members == list(range(40)) and A.inc.coeffs_.shape[1] == 40
    # coefficients are those of the images (in the merged basis)
    c = A.inc.basis_[:, :1].T @ (X - A.inc.mean_).T
    np.testing.assert_allclose(A.inc.coeffs_[:1], c, atol=1e-6)
    # two unrelated places do not merge
    m2 = OnlineMapper(SHAPE, OnlineParams(), rng=0)
    Y = smooth_panoramas(2, SHAPE, seed=11).reshape(2, -1).astype(np.float64)
    for y in Y:
        a = m2._new_aspect()
        for _ in range(3):
            _add_tracked(m2.aspects[a], y + rng.normal(0, 1e-3, y.shape))
            m2.aspects[a].members.append(len(m2.rows))
            m2.aspects[a].pos.append([0.0, 0.0])
            m2.rows.append(len(m2.rows))
            m2.aspect_of.append(a)
    assert m2._try_merge(0, 1, 1e-6) is None


def test_revisit_recognized_and_learned_into_the_same_aspect():
    imgs, odo, place = _place_run()
    m = OnlineMapper(SHAPE, OnlineParams(revisit=RevisitParams(gap=20)), rng=0)
    res = [m.add(img, o, k) for k, (img, o) in enumerate(zip(imgs, odo, strict=True))]
    n = imgs.shape[0] // 3
    claims = np.array([r.revisit_of for r in res])
    # nothing claimed on the first two passes (nothing old enough looks alike)
    assert np.all(claims[: 2 * n] == -1)
    third = np.arange(2 * n, 3 * n)
    got = claims[third]
    assert np.mean(got >= 0) >= 0.8
    # a claim names the same spot of the first pass (same blend weight, +-2 frames)
    ok = got >= 0
    assert np.all(np.abs(got[ok] - (third[ok] - 2 * n)) <= 2)
    # the third pass is learned into the first pass's aspect(s)
    final = [m.resolve(a) for a in m.aspect_of]
    first = {final[k] for k in range(n)}
    assert np.mean([final[k] in first for k in third]) >= 0.8
    assert not {final[k] for k in range(n, 2 * n)} & first


def _track(theta, step: float = 0.1) -> np.ndarray:
    """Odometry (x, y, theta) of a robot driving ``step`` metres per frame along ``theta``."""
    xy = np.zeros((theta.size, 2))
    xy[1:] = np.cumsum(step * np.column_stack([np.cos(theta[:-1]), np.sin(theta[:-1])]), axis=0)
    return np.column_stack([xy, theta])


def _turned(views, theta) -> np.ndarray:
    """The panoramas a robot facing ``theta`` captures of the (heading-0) views ``views``."""
    w = views.shape[2]
    return np.stack([np.roll(v, -int(round(th * w / (2 * np.pi))), axis=1)
                     for v, th in zip(views, theta, strict=True)])


def _there_and_back(n_per: int = 30, seed: int = 0, offset: float = 2.0):
    """Place P driven east (heading 0), place Q on which the robot turns round (heading 0 ->
    pi), then P again driven west (heading pi: every panorama turned by 180 deg), its views
    ``offset`` consecutive steps away from the first pass's in a direction of their own (a
    pass beside the first one, farther than consecutive frames are).  Returns the images and
    the odometry; frame ``2 n + i`` is back at frame ``n - 1 - i``."""
    rng = np.random.default_rng(seed)
    base = smooth_panoramas(5, SHAPE, seed=seed + 3)
    s = np.linspace(0.0, 1.0, n_per)[:, None, None]
    p = (1 - s) * base[0] + s * base[1]
    q = (1 - s) * base[2] + s * base[3]
    side = base[4] - base[4].mean()
    side *= offset * np.linalg.norm(p[1] - p[0]) / np.linalg.norm(side)
    theta = np.concatenate([np.zeros(n_per), np.linspace(0.0, np.pi, n_per),
                            np.full(n_per, np.pi)])
    imgs = _turned(np.concatenate([p, q, p[::-1] + side]), theta).astype(np.float32)
    imgs += rng.normal(0, 0.004, imgs.shape).astype(np.float32)
    return imgs, _track(theta)


def test_revisit_in_the_opposite_direction_beside_the_first_pass():
    """A return pass turned by 180 deg and farther from the first pass than consecutive frames
    are is recognized frame by frame, each claim naming the same spot of the first pass."""
    imgs, odo = _there_and_back()
    n = imgs.shape[0] // 3
    m = OnlineMapper(SHAPE, OnlineParams(revisit=RevisitParams(gap=20)), rng=0)
    res = [m.add(img, o, k) for k, (img, o) in enumerate(zip(imgs, odo, strict=True))]
    claims = np.array([r.revisit_of for r in res])
    assert np.all(claims[: 2 * n] == -1)
    back = claims[2 * n:]
    assert np.mean(back >= 0) >= 0.8
    ok = back >= 0
    assert np.all(np.abs(back[ok] - (n - 1 - np.arange(n))[ok]) <= 2)
    # the compass brought the return pass round: headings differ by pi from the first pass's
    h = np.asarray(m.headings)
    turn = np.angle(np.exp(1j * (h[2 * n:] - h[:n][::-1])))
    assert np.all(np.abs(np.abs(turn) - np.pi) <= np.radians(10))


def test_no_revisit_on_a_run_that_never_comes_back():
    """Four places driven through one after the other, turning between them: no claims."""
    rng = np.random.default_rng(5)
    base = smooth_panoramas(8, SHAPE, seed=21)
    s = np.linspace(0.0, 1.0, 30)[:, None, None]
    views = np.concatenate([(1 - s) * base[2 * k] + s * base[2 * k + 1] for k in range(4)])
    theta = np.concatenate([np.full(30, v) for v in (0.0, 0.5 * np.pi, np.pi, 0.5 * np.pi)])
    imgs = _turned(views, theta).astype(np.float32)
    imgs += rng.normal(0, 0.004, imgs.shape).astype(np.float32)
    m = OnlineMapper(SHAPE, OnlineParams(revisit=RevisitParams(gap=20)), rng=0)
    claims = [m.add(img, o, k).revisit_of for k, (img, o) in
              enumerate(zip(imgs, _track(theta), strict=True))]
    assert claims == [-1] * len(claims)
    # the test was run: every frame past the recent window was compared with older ones
    assert len(m.revisit_score) >= len(claims) - 21


def test_reference_point_along_the_track():
    """The revisit test's reference lies revisit_radius metres back by odometric path length,
    interpolated between the frames around it; frames back without odometry."""
    m = OnlineMapper(SHAPE, OnlineParams(revisit=RevisitParams(radius=0.35)), rng=0)
    odo = _track(np.zeros(8), step=0.1)
    out = []
    for k in range(8):
        out.append(m._ref_frames(odo[k]))
        m._prev_odom = odo[k]
        m.rows.append(k)
    assert out[0] == (-1, -1, 0.0)
    assert out[1][:2] == (0, 0) and out[2][:2] == (0, 1)      # the run is not 0.35 m long yet
    k, k1, a = out[7]                                          # 0.35 m back from 0.7 m
    assert (k, k1) == (3, 4) and a == pytest.approx(0.5)
    m2 = OnlineMapper(SHAPE, OnlineParams(revisit=RevisitParams(lag=3)), rng=0)
    got = []
    for k in range(6):
        got.append(m2._ref_frames(None))
        m2.rows.append(k)
    assert [g[0] for g in got] == [-1, 0, 0, 0, 1, 2]


def _dataset(imgs, odo):
    """A minimal in-memory dataset of the planted frames."""

    class DS:
        root = "planted"
        name = "planted"
        images = imgs
        odometry = odo
        poses = None
        index = np.arange(imgs.shape[0])
        raw_shape = None
        meta: dict = {}

        def __len__(self):
            return imgs.shape[0]

    return DS()


def test_loaded_online_map_regains_a_full_global_eigenspace():
    """An online model stores only ``global_space.stored_dim`` global eigenimages; a mapper
    that continues it rebuilds up to ``global_space.dim`` from the frames' aspect
    reconstructions, and then recognizes a third pass over the first place."""
    imgs, odo, _ = _place_run()
    n = imgs.shape[0] // 3
    params = OnlineParams(global_space=GlobalSpaceParams(stored_dim=2),
                          revisit=RevisitParams(gap=20))
    hmap, _ = build_online(_dataset(imgs[:2 * n], odo[:2 * n]), params, seed=0)
    assert hmap.global_basis.shape[1] == 2
    m = OnlineMapper(SHAPE, params, rng=0, init_map=hmap)
    g = m.glob
    assert 2 < g.dim <= params.global_space.dim
    # every old frame's global reconstruction is its reconstruction by its aspect's model
    rec = g.reconstruct_training()
    for asp in hmap.aspects:
        pos = np.flatnonzero(hmap.aspect_of_frame == asp.id)
        own = asp.mean.astype(np.float64) + asp.coeffs.astype(np.float64) @ \
            asp.basis.astype(np.float64).T
        scale = np.abs(own).max()
        assert np.abs(rec[pos] - own).max() <= 1e-6 * scale
    res = [m.add(img, o, 2 * n + k) for k, (img, o) in
           enumerate(zip(imgs[2 * n:], odo[2 * n:], strict=True))]
    got = np.array([r.revisit_of for r in res])
    assert np.mean(got >= 0) >= 0.8
    ok = got >= 0
    assert np.all(np.abs(got[ok] - np.arange(n)[ok]) <= 2)


def test_online_model_records_own_errors():
    """The online model's own_errors (each frame's plain error in its final aspect, from its
    global reconstruction and its arrival residual) are finite exactly on the frames in an
    aspect and close to the errors of the frames themselves."""
    from hierloc.compass import shift_from_heading

    imgs, odo, _ = _place_run()
    hmap, _ = build_online(_dataset(imgs, odo), OnlineParams(), seed=0)
    own = hmap.own_errors
    assert own.shape == (imgs.shape[0],)
    assert np.array_equal(np.isfinite(own), hmap.aspect_of_frame >= 0)
    w = SHAPE[1]
    true = np.full(own.shape, np.nan)
    for asp in hmap.aspects:
        pos = np.flatnonzero(hmap.aspect_of_frame == asp.id)
        X = np.stack([np.roll(imgs[k], int(round(shift_from_heading(hmap.headings[k], w))) % w,
                              axis=1).ravel() for k in pos]).astype(np.float64)
        U = asp.basis.astype(np.float64)
        d = X - asp.mean.astype(np.float64)
        true[pos] = ((d - (d @ U) @ U.T) ** 2).mean(axis=1)
    ok = np.isfinite(own)
    # the localizer uses the members' 0.95 quantile as the level of a clean view
    for q in (0.5, 0.95):
        ratio = np.quantile(own[ok], q) / np.quantile(true[ok], q)
        assert 0.5 <= ratio <= 2.0, (q, ratio)


def test_same_seed_same_map_and_errors():
    imgs, odo, _ = _place_run(n_per=15)
    a, ta = build_online(_dataset(imgs, odo), OnlineParams(), seed=3)
    b, tb = build_online(_dataset(imgs, odo), OnlineParams(), seed=3)
    for (ka, va), (kb, vb) in zip(a._arrays().items(), b._arrays().items(), strict=True):
        assert ka == kb
        np.testing.assert_array_equal(va, vb)
    assert [r[:3] for r in ta] == [r[:3] for r in tb]
    assert a.aspects[0].basis.dtype == np.float16 and a.global_coeffs.dtype == np.float32
    m = OnlineMapper(SHAPE, rng=0)
    with pytest.raises(HierlocError, match="expected a 24x96"):
        m.add(np.zeros((5, 5)), None, 0)
    with pytest.raises(HierlocError, match="NaN"):
        m.add(np.full(SHAPE, np.nan), None, 0)
    with pytest.raises(HierlocError, match="odometry"):
        m.add(imgs[0], [0, 1], 0)
    with pytest.raises(HierlocError, match="index"):
        m.add(imgs[0], None, -1)
    with pytest.raises(HierlocError, match=r"^RevisitParams\.factor must be a number > 0"):
        RevisitParams(factor=0)
    with pytest.raises(HierlocError, match=r"^RevisitParams\.radius must be"):
        RevisitParams(radius=-0.1)
    with pytest.raises(HierlocError, match=r"^RevisitParams\.lag must be an integer >= 1"):
        RevisitParams(lag=0)
    with pytest.raises(HierlocError, match=r"^RevisitParams\.factor_max must be >= factor"):
        RevisitParams(factor=2.0, factor_max=1.5)
    with pytest.raises(HierlocError, match=r"^GlobalSpaceParams\.compass_dim must be <= dim"):
        GlobalSpaceParams(dim=8)
    with pytest.raises(HierlocError, match=r"^OnlineParams\.store_dtype must be one of"):
        OnlineParams(store_dtype="int8")
    with pytest.raises(HierlocError, match=r"^OnlineParams\.revisit must be a RevisitParams"):
        OnlineParams(revisit={"gap": 20})


def test_online_layout_springs_get_the_rest_lengths_of_the_batch_build():
    """The revisits the mapper recognized join the batch candidates with the rest length
    appearance suggests (distance over the median consecutive distance), duplicates keep the
    shortest, self-pairs go, and without rest lengths none are invented."""
    from hierloc.online.mapper import _with_revisits

    app = np.array([[0.0], [1.0], [2.0], [3.0], [0.5]])     # consecutive steps of 1
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    pairs, lengths = np.array([[4, 0]]), np.array([0.7])
    extra = np.array([[0, 4], [3, 1], [2, 2]])
    pr, ln = _with_revisits(pairs, lengths, extra, app, edges)
    np.testing.assert_array_equal(pr, [[0, 4], [1, 3]])
    # median consecutive distance: |1-0|, |2-1|, |3-2|, |0.5-3| -> 1.0
    np.testing.assert_allclose(ln, [0.5, 2.0])               # min(0.7, 0.5); |3 - 1| / 1
    pr, ln = _with_revisits(pairs, None, extra, app, edges)
    np.testing.assert_array_equal(pr, [[0, 4], [1, 3]])
    assert ln is None
    pr, ln = _with_revisits(np.zeros((0, 2), np.int64), None, np.zeros((0, 2), np.int64),
                            app, edges)
    assert pr.shape == (0, 2) and ln is None
