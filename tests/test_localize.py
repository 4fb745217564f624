"""Tests of hierloc.localize on a planted hierarchical map (exact structure, fast)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.build import aspect_errors, own_errors
from hierloc.data.dataset import Dataset
from hierloc.evaluate.perturb import Occlusion
from hierloc.hmap import Aspect, BottomLevel, HierarchicalMap
from hierloc.localize import (
    LocalizeParams,
    Localizer,
    QueryAligner,
    kidnap_report,
    odometry_increments,
    position_errors,
    robust_project,
    score,
    true_aspects,
    write_localize_csv,
)
from hierloc.localize.params import AlignParams, FilterParams, HeadingTrackParams, TeleportParams
from hierloc.localize.projector import QueryProjector
from hierloc.localize.tracker import NO_ODOMETRY_WARNING
from hierloc.sim import occlude
from hierloc.subspace import fit_eigenspace
from hierloc.subspace.robust import EigenspaceStack, RobustParams, pad_bases
from hierloc.subspace.robust_fast import ProjectionParams

SHAPE = (16, 64)
STEP = 0.1          # metres between training frames
PER = 24            # frames per aspect
A = 3


def _smooth(rng, shape=SHAPE, k=6):
    h, w = shape
    yy = np.linspace(0, 1, h)[:, None]
    xx = np.arange(w)[None, :] * 2 * np.pi / w
    img = np.zeros(shape)
    for _ in range(k):
        f = rng.integers(1, 6)
        img += rng.normal() * np.cos(f * xx + rng.uniform(0, 2 * np.pi)) * (1 + rng.normal() * yy)
    return img / (np.abs(img).max() + 1e-9)


class Planted:
    """Three aspects along a straight path; images = base_a + t * V1_a + t^2 * V2_a."""

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        self.base = [0.5 + 0.3 * _smooth(rng) for _ in range(A)]
        self.v1 = [0.15 * _smooth(rng) for _ in range(A)]
        self.v2 = [0.1 * _smooth(rng) for _ in range(A)]
        self.noise = 0.003

    def image(self, s, rng):
        """Image at path length s (m) (aspect = s // (PER * STEP)), plus noise."""
        a = int(np.clip(s // (PER * STEP), 0, A - 1))
        t = (s - a * PER * STEP) / (PER * STEP) * 2 - 1
        img = self.base[a] + t * self.v1[a] + t * t * self.v2[a]
        return (img + rng.normal(0, self.noise, SHAPE)).astype(np.float32), a


def planted_map(X, aof, s, top_edges, global_dim, own=False) -> HierarchicalMap:
    """A map of the images ``X`` (n, D) taken at path lengths ``s`` along a straight line,
    with aspect labels ``aof`` (every frame labelled): 2-D aspect eigenspaces, straight bottom
    layouts (0.05 m per layout unit), the robust calibration errors and, with ``own``, the
    members' own plain errors."""
    n = X.shape[0]
    A = int(aof.max()) + 1
    spaces = [fit_eigenspace(X[aof == a], dim=2) for a in range(A)]
    members = [np.flatnonzero(aof == a) for a in range(A)]
    glob = fit_eigenspace(X, dim=global_dim)
    errs = aspect_errors(X, spaces, RobustParams(), np.random.default_rng(3))
    aspects, bottom = [], []
    for a, es in enumerate(spaces):
        mem = members[a]
        aspects.append(Aspect(a, mem.astype(np.int64), es.mean, es.basis, es.eigenvalues,
                              np.asarray(es.coeffs).T))
        k = mem.size
        pos = np.stack([np.arange(k) * 2.0, np.zeros(k)], axis=1)
        e = np.stack([np.arange(k - 1), np.arange(1, k)], axis=1)
        bottom.append(BottomLevel(pos, e, np.zeros(k - 1), np.zeros((0, 2), np.int64),
                                  np.zeros((0, 2), np.int64)))
    poses = np.stack([s, np.zeros(n), np.zeros(n)], axis=1)
    top_edges = np.asarray(top_edges, np.int64).reshape(-1, 2)
    return HierarchicalMap(
        image_shape=SHAPE, frames=np.arange(n, dtype=np.int64), headings=np.zeros(n),
        aspect_of_frame=aof.astype(np.int64), aspects=aspects, top_edges=top_edges,
        top_headings=np.zeros(len(top_edges)),
        top_positions=np.stack([np.arange(A, dtype=float), np.zeros(A)], axis=1),
        bottom=bottom, global_mean=glob.mean, global_basis=glob.basis,
        global_coeffs=np.asarray(glob.coeffs).T, odometry=poses.copy(), aspect_errors=errs,
        own_errors=own_errors(X, spaces, members) if own else None, truth=poses.copy())


def _build_planted(seed=0, own=False, images=False):
    pl = Planted(seed)
    rng = np.random.default_rng(seed + 1)
    n = A * PER
    s = np.arange(n) * STEP
    X = np.stack([pl.image(v, rng)[0] for v in s]).reshape(n, -1).astype(np.float64)
    aof = np.repeat(np.arange(A), PER)
    hmap = planted_map(X, aof, s, [[0, 1], [1, 2]], global_dim=6, own=own)
    return (pl, hmap, X) if images else (pl, hmap)


@pytest.fixture(scope="module")
def planted():
    return _build_planted()


def _queries(pl, n=40, seed=5, offset=0.05, rotate=True, start=0.0):
    """Test run between the training frames, rotated by random headings."""
    rng = np.random.default_rng(seed)
    s = start + offset + np.arange(n) * (A * PER * STEP - 2 * offset - start) / n
    imgs, asp, shifts = [], [], []
    for v in s:
        img, a = pl.image(v, rng)
        sh = int(rng.integers(0, SHAPE[1])) if rotate else 0
        imgs.append(np.roll(img, -sh, axis=1))     # heading 2 pi sh / W
        asp.append(a)
        shifts.append(sh)
    poses = np.stack([s, np.zeros(n), 2 * np.pi * np.array(shifts) / SHAPE[1]], axis=1)
    return np.stack(imgs), np.array(asp), np.array(shifts), poses


def _dataset(imgs, poses, odometry=True):
    n = len(imgs)
    return Dataset(root=None, header=[], columns={}, meta={}, index=np.arange(n) + 1000,
                   images=imgs.astype(np.float32), poses=poses,
                   odometry=poses.copy() if odometry else None,
                   split=np.array(["test"] * n))


# ---------------------------------------------------------------------------- pieces


def test_odometry_increments_oracle():
    rng = np.random.default_rng(0)
    od = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    inc = odometry_increments(od)
    assert np.all(inc[0] == 0)
    for k in range(1, 6):
        th = od[k - 1, 2]
        d = od[k, :2] - od[k - 1, :2]
        # robot-frame step rotated back by the previous heading reproduces the world step
        world = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]) @ inc[k, :2]
        assert np.allclose(world, d)
        assert np.isclose(np.cos(inc[k, 2]), np.cos(od[k, 2] - th))
        assert -np.pi <= inc[k, 2] < np.pi


def test_aligner_recovers_every_rotation(planted):
    pl, hmap = planted
    al = QueryAligner(hmap.global_mean, hmap.global_basis, SHAPE, dim=6)
    img, _ = pl.image(1.23, np.random.default_rng(0))
    for s in (0, 1, 17, 32, 50, 63):
        q = np.roll(img, -s, axis=1)
        aligned, shift, heading = al.align(q)
        assert int(round(shift)) % SHAPE[1] == s
        assert np.allclose(aligned, np.roll(q, int(round(shift)), axis=1))
        assert np.isclose(np.cos(heading), np.cos(2 * np.pi * s / SHAPE[1]), atol=0.02)


def test_aligner_gate_keeps_prediction(planted):
    pl, hmap = planted
    al = QueryAligner(hmap.global_mean, hmap.global_basis, SHAPE, dim=6)
    img, _ = pl.image(0.6, np.random.default_rng(1))
    q = np.roll(img, -10, axis=1)
    # a prediction far from the truth with the gate closed wins inside its window
    _, shift, _ = al.align(q, predicted=30, window=2, gate=3)
    assert 28 <= int(round(shift)) % SHAPE[1] <= 32
    _, shift, _ = al.align(q, predicted=30, window=2, gate=None)
    assert int(round(shift)) % SHAPE[1] == 10


def test_projection_init_hypotheses(planted):
    """``robust_project(init=...)``: extra hypotheses given as coefficients compete with the
    random ones.  With a single random hypothesis, 60% of a view covered by grey rectangles
    often defeats it; the true coefficients as the extra hypothesis always win then.  A
    hypothesis that fits nothing loses the selection and changes nothing: the result is that
    of no extra hypothesis, to the bit (the random draws do not depend on it)."""
    pl, hmap = planted
    B, d = pad_bases([a.basis for a in hmap.aspects])
    st = EigenspaceStack(np.stack([a.mean for a in hmap.aspects]), B, d)
    a = hmap.aspects[1]
    prm = ProjectionParams(n_hypotheses=1)
    failed = 0
    for k in range(20):
        truth = a.coeffs[k]
        xo, _ = occlude((a.mean + a.basis @ truth).reshape(SHAPE), 0.6, rng=k, fill="const")
        plain = robust_project(xo.ravel(), st, np.random.default_rng(k), prm)
        failed += np.abs(plain.coeffs[1, :2] - truth).max() > 0.05
        init = plain.coeffs.copy()
        init[1, :2] = truth
        told = robust_project(xo.ravel(), st, np.random.default_rng(k), prm, init=init)
        assert np.abs(told.coeffs[1, :2] - truth).max() < 0.01
        junk = np.zeros((A, 2, B.shape[-1]))
        junk[:, :, :2] = 50.0
        same = robust_project(xo.ravel(), st, np.random.default_rng(k), prm, init=junk)
        assert np.array_equal(same.coeffs, plain.coeffs)
    assert failed >= 5                      # the planted case is hard without the prior
    with pytest.raises(HierlocError, match="init must be"):
        robust_project(xo.ravel(), st, np.random.default_rng(0), prm, init=np.zeros((A, 1)))


def test_fast_projection_matches_stack_robust(planted):
    pl, hmap = planted
    B, d = pad_bases([a.basis for a in hmap.aspects])
    st = EigenspaceStack(np.stack([a.mean for a in hmap.aspects]), B, d)
    a = hmap.aspects[1]
    x = (a.mean + a.basis @ a.coeffs[7]).reshape(SHAPE)
    xo, _ = occlude(x, 0.4, rng=3, fill="noise")
    fast = robust_project(xo.ravel(), st, np.random.default_rng(0))
    slow = st.robust(xo.ravel(), np.random.default_rng(0))
    plain = a.basis.T @ (xo.ravel() - a.mean)
    err_fast = np.abs(fast.coeffs[1, :2] - a.coeffs[7]).max()
    err_slow = np.abs(slow.coeffs[1, :2] - a.coeffs[7]).max()
    err_plain = np.abs(plain - a.coeffs[7]).max()
    assert err_fast < 0.05 * err_plain
    assert err_fast < max(5 * err_slow, 1e-3)
    # the residual returned is the whole-image residual of the returned coefficients
    r = xo.ravel() - a.mean - a.basis @ fast.coeffs[1, :2]
    assert np.allclose(fast.residual[1], r, atol=1e-4)
    # its inlier errors, computed once, are those of the residual, and read-only
    from hierloc.subspace.robust_fast import inlier_errors
    e = fast.inlier_errors
    assert e is fast.inlier_errors
    assert np.array_equal(e, inlier_errors(fast.residual, fast.thetas))
    with pytest.raises(ValueError):
        e[0] = 0.0


# ---------------------------------------------------------------------------- methods


@pytest.mark.parametrize("method", ["global", "global-robust", "hierarchy", "filter"])
def test_methods_localize_planted_run(planted, method):
    pl, hmap = planted
    imgs, asp, shifts, poses = _queries(pl)
    est = Localizer(hmap, method, rng=0).run(_dataset(imgs, poses))
    got = np.array([e.aspect for e in est])
    truth = true_aspects(hmap, poses)
    assert np.mean(truth == asp) >= 0.95          # differ only next to a boundary
    assert np.mean(got == truth) >= 0.95
    pe = position_errors(hmap, est, poses)
    assert np.median(pe) <= 0.1 + 1e-9
    h = np.array([e.heading for e in est])
    assert np.mean(np.abs(np.angle(np.exp(1j * (h - poses[:, 2])))) < 0.1) >= 0.95
    for e in est:
        assert e.position.shape == (2,)
        assert 0.0 <= e.confidence <= 1.0
        assert (e.aspect_posterior is not None) == (method == "filter")


def test_robust_beats_plain_under_occlusion(planted):
    pl, hmap = planted
    imgs, asp, _, poses = _queries(pl, n=30, seed=9)
    ds = _dataset(imgs, poses)
    res = {}
    for m in ("global", "global-robust", "hierarchy"):
        est = Localizer(hmap, m, rng=0).run(ds, perturb=Occlusion(0.45, "noise", 4))
        res[m] = score(hmap, est, poses)
    assert res["hierarchy"]["correct_aspect_rate"] >= 0.9
    assert res["global-robust"]["median_position_error"] < \
        res["global"]["median_position_error"]
    assert res["hierarchy"]["median_position_error"] < \
        res["global"]["median_position_error"]


def test_same_seed_same_result(planted):
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=12)
    ds = _dataset(imgs, poses)
    loc = Localizer(hmap, "filter", rng=7)
    a = loc.run(ds, perturb=Occlusion(0.2, rng=1))
    b = loc.run(ds, perturb=Occlusion(0.2, rng=1))
    c = Localizer(hmap, "filter", rng=7).run(ds, perturb=Occlusion(0.2, rng=1))
    for x, y, z in zip(a, b, c, strict=True):
        assert x.matched_frame == y.matched_frame == z.matched_frame
        assert np.array_equal(x.aspect_posterior, y.aspect_posterior)
        assert np.array_equal(x.aspect_posterior, z.aspect_posterior)


# ---------------------------------------------------------------------------- the filter


def test_filter_posterior_proper_for_black_and_occluded(planted):
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=10)
    loc = Localizer(hmap, "filter", rng=0)
    inc = odometry_increments(poses)
    rng = np.random.default_rng(0)
    frames = [imgs[0], np.zeros(SHAPE), imgs[1], np.full(SHAPE, 0.7),
              occlude(imgs[2], 0.99, rng, "noise")[0], np.zeros(SHAPE), imgs[3]]
    for k, img in enumerate(frames):
        e = loc.step(img, inc[min(k, 9)])
        post = e.aspect_posterior
        assert post.shape == (A,)
        assert np.all(np.isfinite(post)) and np.all(post >= 0)
        assert np.isclose(post.sum(), 1.0)
        assert np.isfinite(e.heading) and np.all(np.isfinite(e.position))


def _slow_sides(aof, j):
    """The aspects of the labelled frames at or before and at or after frame j (the other
    side where one is missing), by walking the sequence."""
    before = next((int(aof[i]) for i in range(j, -1, -1) if aof[i] >= 0), None)
    after = next((int(aof[i]) for i in range(j, len(aof)) if aof[i] >= 0), None)
    return (after if before is None else before), (before if after is None else after)


def test_labelled_sides_match_a_walk():
    from hierloc.localize.tracker import labelled_sides

    rng = np.random.default_rng(4)
    for _ in range(20):
        aof = rng.integers(0, 4, 40)
        aof[rng.random(40) < 0.4] = -1
        aof[rng.integers(0, 40)] = 2            # at least one labelled frame
        prev, nxt = labelled_sides(aof)
        want = np.array([_slow_sides(aof, j) for j in range(40)])
        assert np.array_equal(prev, want[:, 0]) and np.array_equal(nxt, want[:, 1])
        lab = aof >= 0
        assert np.array_equal(prev[lab], aof[lab]) and np.array_equal(nxt[lab], aof[lab])


def _slow_row(tr, params, a, w, near, d, od, x=None):
    """The particle-informed transition row before mixing, by loops over the particles (at
    layout positions ``x``, default the filter's)."""
    mem = tr.m.members_pos[a]
    s = tr.path_s
    x = tr.pf.particles if x is None else x
    direction = tr.heading + np.arctan2(od[1], od[0])
    row = np.zeros(tr.m.A)
    for i in range(w.size):
        f = mem[near[i]]
        fwd = 0.5 * (1 + np.cos(direction - tr.path_dir[f]))
        fl = params.filter.direction_floor
        fwd = float(np.clip(fwd, fl, 1 - fl)) if np.isfinite(fwd) else 0.5
        # the particle's own place on the path: past its nearest frame along the path's
        # direction there, in metres, at most two median steps
        t = tr.path_dir[f]
        lay = tr.m.layout[a][near[i]]
        off = ((x[i, 0] - lay[0]) * np.cos(t) + (x[i, 1] - lay[1]) * np.sin(t)) * tr.scales[a]
        lim = 2 * tr.median_step
        sp = s[f] + (min(max(off, -lim), lim) if np.isfinite(off) else 0.0)
        for target, share in ((sp + d, fwd), (sp - d, 1 - fwd)):
            j = int(np.argmin(np.abs(s - target)))
            for side in _slow_sides(tr.m.aof, j):
                row[side] += 0.5 * w[i] * share
    return row


def test_filter_prediction_matches_slow_loop(planted):
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=30)
    inc = odometry_increments(poses)
    loc = Localizer(hmap, "filter", rng=0)
    tr = loc._tracker
    prev = None
    for k in range(30):
        od = None if k == 0 else inc[k]
        if prev is not None:
            # the particle-informed row, by a slow loop over the particles
            a = tr.aspect
            w = tr.pf.weights
            near = tr.pf.nearest_frames
            d = float(np.hypot(od[0], od[1]))
            row = _slow_row(tr, loc.params, a, w, near, d, od)
            base = tr.walk.matrix(d)[a]             # the graph walk without the floor
        e = loc.step(imgs[k], od)
        if prev is not None:
            T = tr.transition_base(d).copy()
            r = (1 - tr.mix) * row / row.sum() + tr.mix * base + tr.transition.floor
            T[a] = r / r.sum()
            assert np.allclose(tr.transition.matrix(d), T)
            prior = np.zeros(A)
            for i in range(A):          # p'_i = sum_j p_j T[j, i]
                for j in range(A):
                    prior[i] += prev[j] * T[j, i]
            lik = tr.m.lik
            ll = lik.tempered_log_likelihood(tr.last_errors, loc.params.filter.occluded_outlier,
                                             loc.params.filter.relocalize_surprise)
            post = prior * np.exp(ll - ll.max())
            post /= post.sum()
            # the default kidnap test never flattens the belief: it is the plain prediction
            assert np.allclose(e.aspect_posterior, post, atol=1e-9)
        # the kidnap posterior's parts add up to the same belief
        assert np.allclose(tr.kidnap.belief, e.aspect_posterior, atol=1e-9)
        prev = e.aspect_posterior


def test_filter_kidnapping_flag_and_recovery(planted):
    pl, hmap = planted
    imgs, asp, _, poses = _queries(pl, n=60, seed=2)
    # teleport: play the last third first, then the first two thirds
    order = np.r_[np.arange(40, 60), np.arange(0, 40)]
    imgs, asp, poses = imgs[order], asp[order], poses[order]
    odo = poses.copy()
    odo[20:, 0] -= odo[20, 0] - odo[19, 0]          # the odometry sees no jump
    kid = np.zeros(60, bool)
    kid[20] = True
    ds = _dataset(imgs, poses)
    ds.odometry = odo
    est = Localizer(hmap, "filter", rng=0).run(ds)
    rep = kidnap_report(hmap, est, poses, kid, window=10)
    assert rep["all_recovered"], rep
    assert rep["correct_aspect_rate_away"] >= 0.95
    assert not any(e.kidnapped for e in est[:20])
    # the teleport (aspect 2 to aspect 0, not neighbours) is reported once, within three
    # frames: the posterior of an arrival crosses the level for one frame (the walk reaches
    # aspect 0 in two, so the next window's posterior falls at once), the report comes at
    # the next frame, by the flagged window's posterior given that frame
    flags = [k for k, e in enumerate(est) if e.kidnapped]
    assert len(flags) == 1 and 21 <= flags[0] <= 23, flags
    tr = Localizer(hmap, "filter", rng=0,
                   params=LocalizeParams(filter=FilterParams(kidnap=TeleportParams(confirm=False))))
    flags0 = [k for k, e in enumerate(tr.run(ds)) if e.kidnapped]
    assert flags0 == [flags[0] - 1]
    # a run without teleports raises no flag
    imgs2, _, _, poses2 = _queries(pl, n=60, seed=2)
    est2 = Localizer(hmap, "filter", rng=0).run(_dataset(imgs2, poses2))
    assert not any(e.kidnapped for e in est2)


def test_filter_without_odometry_warns(planted):
    pl, hmap = planted
    imgs, asp, _, poses = _queries(pl, n=30)
    loc = Localizer(hmap, "filter", rng=0)
    est = loc.run(_dataset(imgs, poses, odometry=False))
    assert loc.warning == NO_ODOMETRY_WARNING
    assert np.mean(np.array([e.aspect for e in est]) == asp) >= 0.9
    loc2 = Localizer(hmap, "filter", rng=0)
    loc2.run(_dataset(imgs, poses))
    assert loc2.warning is None


# ---------------------------------------------------------------------------- output, errors


def test_write_localize_csv(planted, tmp_path):
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=5)
    for method in ("hierarchy", "filter"):
        est = Localizer(hmap, method, rng=0).run(_dataset(imgs, poses))
        out = write_localize_csv(tmp_path / f"{method}.csv", np.arange(5) + 100, est, method)
        with open(out) as fh:
            rows = list(csv.DictReader(fh))
        cols = ["frame", "aspect", "matched_frame", "heading", "confidence"]
        if method == "filter":
            cols += ["aspect_posterior", "kidnapped"]
        assert list(rows[0].keys()) == cols
        assert [int(r["frame"]) for r in rows] == list(range(100, 105))
        assert [int(r["matched_frame"]) for r in rows] == [e.matched_frame for e in est]
        if method == "filter":
            assert all(np.isclose(float(r["aspect_posterior"]), e.aspect_posterior[e.aspect],
                                  atol=1e-6) for r, e in zip(rows, est, strict=True))
            assert {r["kidnapped"] for r in rows} <= {"0", "1"}
    with pytest.raises(HierlocError, match="frame rows"):
        write_localize_csv(tmp_path / "x.csv", np.arange(3), est, "filter")
    assert not (tmp_path / "x.csv").exists()


def test_bad_input(planted):
    pl, hmap = planted
    with pytest.raises(HierlocError, match="unknown localization method"):
        Localizer(hmap, "nearest")
    loc = Localizer(hmap, "hierarchy", rng=0)
    with pytest.raises(HierlocError, match="shape"):
        loc.step(np.zeros((16, 32)))
    with pytest.raises(HierlocError, match="NaN"):
        loc.step(np.full(SHAPE, np.nan))
    with pytest.raises(HierlocError, match="odometry"):
        loc.step(np.zeros(SHAPE), odometry=(1.0, 2.0))
    imgs, _, _, poses = _queries(pl, n=3)
    ds = _dataset(imgs, poses)
    for occ in (-0.1, 1.0, 1.5, "a"):
        with pytest.raises(HierlocError, match="occlusion"):
            Occlusion(occ)
    with pytest.raises(HierlocError, match="fill"):
        Occlusion(0.2, fill="zeros")
    with pytest.raises(HierlocError, match="perturb"):
        loc.run(ds, perturb=0.2)
    with pytest.raises(HierlocError, match="limit"):
        loc.run(ds, limit=0)
    with pytest.raises(HierlocError, match="AlignParams.compass_dim"):
        LocalizeParams(align=AlignParams(compass_dim=0))
    with pytest.raises(HierlocError):
        LocalizeParams(filter=FilterParams(outlier=1.0))
    with pytest.raises(HierlocError, match="kalman"):
        HeadingTrackParams(kalman={'noise_var': 4.0})
    no_cal = HierarchicalMap(**{**hmap.__dict__, "aspect_errors": None})
    with pytest.raises(HierlocError, match="aspect_errors"):
        Localizer(no_cal, "filter")
    Localizer(no_cal, "hierarchy").step(imgs[0])   # the per-frame methods do not need it


def _tracker_in_middle_aspect(planted):
    """A filter run 12 frames into the planted test run (in aspect 1), and its tracker."""
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=30)
    inc = odometry_increments(poses)
    loc = Localizer(hmap, "filter", rng=0)
    for k in range(12):
        loc.step(imgs[k], None if k == 0 else inc[k])
    assert loc._tracker.aspect == 1
    return loc, loc._tracker


def _checked_row(loc, tr, d, od):
    """The tracker's row for a step d (odometry od), checked against the slow loop."""
    a = tr.aspect
    got_a, got = tr._path_row(d, od)
    want = _slow_row(tr, loc.params, a, tr.pf.weights, tr.pf.nearest_frames, d, od)
    want = (1 - tr.mix) * want / want.sum() + tr.mix * tr.walk.matrix(d)[a]
    assert got_a == a and np.allclose(got, want)
    return got


def test_path_row_follows_the_direction_of_travel(planted):
    """The row against the slow loop when the robot drives with and against the training
    direction, and what it predicts in either case."""
    loc, tr = _tracker_in_middle_aspect(planted)
    # facing along the training path (heading 0, the planted map's), driving forwards moves
    # the belief on to the next aspect, backwards to the one before; across the path, half each
    tr.heading = 0.0
    d = 3.0
    rows = {}
    for name, od in (("fwd", [d, 0.0, 0.0]), ("back", [-d, 0.0, 0.0]), ("side", [0.0, d, 0.0])):
        rows[name] = _checked_row(loc, tr, d, np.array(od))
    fwd, back, side = rows["fwd"], rows["back"], rows["side"]
    assert fwd[2] > 0.5 > back[2] and back[0] > 0.5 > fwd[0]
    assert abs(side[0] - side[2]) < 0.1 * side[0]


def test_path_row_leaves_an_aspect_past_its_last_frame(planted):
    """Particles that have driven past the last frame of their aspect stand beyond it on the
    path: a short step then takes the belief into the next aspect, which particles at that
    last frame (their nearest frame either way) would not do."""
    from hierloc.localize.tracker import path_offsets

    loc, tr = _tracker_in_middle_aspect(planted)
    a = tr.aspect
    lay = tr.m.layout[a]
    last = int(np.argmax(tr.path_s[tr.m.members_pos[a]]))      # the aspect's last frame
    tr.heading = 0.0
    step = tr.median_step
    d = 0.5 * step
    od = np.array([d, 0.0, 0.0])
    rows = {}
    for name, past in (("at", 0.0), ("past", 0.9 * step)):
        # every particle at the last frame, or nearly a step further along the path (x)
        x = np.repeat(lay[last][None] + [past / tr.scales[a], 0.0], tr.pf.particles.shape[0],
                      axis=0)
        tr.pf._x = x
        tr.pf._assign()
        assert np.all(tr.pf.nearest_frames == last)
        off = path_offsets(x, lay[tr.pf.nearest_frames],
                           tr.path_dir[tr.m.members_pos[a][tr.pf.nearest_frames]],
                           tr.scales[a], 2 * step)
        assert np.allclose(off, past)
        rows[name] = _checked_row(loc, tr, d, od)
    assert rows["at"][a] > 0.5 > rows["past"][a]
    assert rows["past"][2] > 0.5 > rows["at"][2]


def test_path_offsets_by_hand():
    from hierloc.localize.tracker import path_offsets

    x = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0], [50.0, 0.0]])
    lay = np.zeros((4, 2))
    t = np.array([0.0, np.pi / 2, np.nan, np.pi])
    # along the path: 1 unit; 2 units (the path goes up); unknown direction: 0; clipped
    assert np.allclose(path_offsets(x, lay, t, 0.5, 10.0), [0.5, 1.0, 0.0, -10.0])


def test_global_robust_rotation_by_least_robust_error(planted):
    """Without templates ``global-robust`` projects the compass's rotation and
    ``global_candidates`` more and keeps the one whose recognized training view explains the
    query best; with templates (the default) the rotation of most compatible pixels against
    one of them.  Under structured occlusion the headings are right more often each way, and
    each choice is the one its rule makes, computed here the slow way."""
    from hierloc.compass import heading_from_shift
    from hierloc.localize.model import global_templates
    from hierloc.subspace.robust_fast import robust_project

    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=40, seed=31)
    occ_rng = np.random.default_rng(5)
    occluded = [occlude(im, 0.5, occ_rng, "const")[0] for im in imgs]
    right = {}
    for k, t in ((0, 0), (4, 0), (4, 128)):
        loc = Localizer(hmap, "global-robust", rng=0,
                        params=LocalizeParams(align=AlignParams(global_candidates=k,
                                                                global_templates=t)))
        h = np.array([loc.step(im).heading for im in occluded])
        right[k, t] = np.mean(np.abs(np.angle(np.exp(1j * (h - poses[:, 2])))) < 0.2)
    assert right[4, 128] >= right[4, 0] + 0.2 and right[4, 0] >= right[0, 0]
    w = SHAPE[1]
    G = np.asarray(hmap.global_coeffs, dtype=np.float64)
    V = np.asarray(hmap.global_basis, dtype=np.float64)
    mean = np.asarray(hmap.global_mean, dtype=np.float64)
    # without templates: the least truncated error (one common threshold) against the
    # reconstruction of the nearest training projection among the compass's rotation and
    # the deepest minima of the trimmed score, projected with the localizer's stream in order
    picked = []
    for im in occluded[:12]:
        loc = Localizer(hmap, "global-robust", rng=3,
                        params=LocalizeParams(align=AlignParams(global_templates=0)))
        c, heading = loc._global_robust(im)
        m = loc.model
        _, shift, _ = m.aligner.align(im)
        base = int(round(shift)) % w
        sc, _ = m.aligner.robust_scores(im, np.arange(w))
        mins = [s for s in range(w) if sc[s] <= sc[(s - 1) % w] and sc[s] <= sc[(s + 1) % w]]
        mins = sorted(mins, key=lambda s: sc[s])[:4]
        cand = [base] + [s for s in mins if s != base]
        rng = np.random.default_rng(3)
        res = [robust_project(np.roll(im, s, axis=1).reshape(-1), m.g_stack, rng,
                              loc.params.projection) for s in cand]
        theta = min(float(r.thetas[0]) for r in res)
        e = []
        for s, r in zip(cand, res, strict=True):
            j = int(np.argmin(np.linalg.norm(G - r.coeffs[0], axis=1)))
            x = np.roll(im, s, axis=1).reshape(-1).astype(np.float64)
            e.append(float(np.mean(np.minimum((x - mean - V @ G[j]) ** 2, theta ** 2))))
        k = int(np.argmin(e))
        assert np.allclose(c, res[k].coeffs[0])
        if k > 0:
            assert heading == pytest.approx(heading_from_shift(cand[k], w))
        picked.append(k)
    assert max(picked) > 0          # some query was decided by another rotation than the compass's
    # with templates: the rotation of most pixels in a template's grey-level bin, counted
    # directly; the heading within half a column of it; the coefficients those of the
    # robust projection there
    loc = Localizer(hmap, "global-robust", rng=3)
    tmpl = global_templates(loc.model, loc.params.align.global_templates)
    mc = loc.projector.global_matcher
    for im in occluded[:6]:
        count = np.array([[np.sum(mc._bins(np.roll(im, s, axis=1)[mc._rows])
                                  == mc._bins(t[mc._rows])) for s in range(w)] for t in tmpl])
        s = int(np.argmax(count.max(axis=0)))
        loc.rng = np.random.default_rng(4)
        c, heading = loc._global_robust(im)
        d = np.angle(np.exp(1j * (heading - heading_from_shift(s, w))))
        assert abs(d) <= np.pi / w + 1e-9
        r = robust_project(np.roll(im, s, axis=1).reshape(-1), loc.model.g_stack,
                           np.random.default_rng(4), loc.params.projection)
        assert np.allclose(c, r.coeffs[0])
    with pytest.raises(HierlocError, match="global_candidates"):
        LocalizeParams(align=AlignParams(global_candidates=-1))
    with pytest.raises(HierlocError, match="global_templates"):
        LocalizeParams(align=AlignParams(global_templates=1.5))


def test_global_templates_are_global_reconstructions_of_spread_training_frames(planted):
    """``global-robust``'s MatchCompass templates are ``mean + V g_j`` of training frames at
    regular steps of capture order (first and last included), at most one per frame; none
    with ``global_templates=0`` (or without MatchCompass candidates)."""
    from hierloc.localize.model import global_templates

    _, hmap = planted
    loc = Localizer(hmap, "global-robust", rng=0)
    m = loc.model
    n = m.g_coeffs.shape[0]
    t = global_templates(m, 5)
    assert t.shape == (5, *SHAPE)
    V = np.asarray(hmap.global_basis, dtype=np.float64)
    mean = np.asarray(hmap.global_mean, dtype=np.float64)
    for row, j in zip(t, (0, round((n - 1) / 4), round((n - 1) / 2), round(3 * (n - 1) / 4),
                          n - 1), strict=True):
        ref = mean + V @ np.asarray(hmap.global_coeffs, dtype=np.float64)[j]
        assert np.allclose(row.reshape(-1), ref, atol=1e-5)
    assert global_templates(m, 10 * n).shape[0] == n
    assert loc.projector.global_matcher is not None and loc.projector.global_matcher.shape == SHAPE
    assert Localizer(hmap, "global-robust", rng=0,
                     params=LocalizeParams(align=AlignParams(global_templates=0))
                     ).projector.global_matcher is None
    assert Localizer(hmap, "hierarchy", rng=0).projector.global_matcher is not None
    assert Localizer(hmap, "filter", rng=0).projector.global_matcher is None


@pytest.mark.ablation("global_templates")
def test_hierarchy_global_template_candidate_helps_occluded_headings(planted):
    """``hierarchy`` also tries the rotation of most compatible pixels against a global
    template for a view its compass's rotation does not explain like a training frame: under
    heavy structured occlusion its headings are right at least as often as without, and a
    clean view is localized exactly as without (the templates are not consulted)."""
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=40, seed=37)
    occ_rng = np.random.default_rng(6)
    occluded = [occlude(im, 0.6, occ_rng, "const")[0] for im in imgs]
    right = {}
    for t in (0, 128):
        loc = Localizer(hmap, "hierarchy", rng=0,
                        params=LocalizeParams(align=AlignParams(global_templates=t)))
        h = np.array([loc.step(im).heading for im in occluded])
        right[t] = np.mean(np.abs(np.angle(np.exp(1j * (h - poses[:, 2])))) < 0.2)
        loc = Localizer(hmap, "hierarchy", rng=1,
                        params=LocalizeParams(align=AlignParams(global_templates=t)))
        clean = [loc.step(im) for im in imgs[:10]]
        if t == 0:
            ref = clean
    # views explained like training frames (the training views, on a map with the members'
    # own errors) never build them, occluded ones do
    _, hmap_own, X = _build_planted(own=True, images=True)
    loc = Localizer(hmap_own, "hierarchy", rng=1)
    m = loc.model
    views = [x.reshape(SHAPE).astype(np.float32) for x in X[::3]]
    assert all(m.is_clean_anywhere(m.aligner.align(v)[0].reshape(-1)) for v in views)
    for v in views:
        loc.step(v)
    assert "global_matcher" not in vars(loc.projector)
    for im in occluded[:5]:
        loc.step(im)
    assert vars(loc.projector).get("global_matcher") is not None
    assert right[128] - right[0] > 0.04          # 38 of 40 right against 36
    for a, b in zip(ref, clean, strict=True):
        assert (a.aspect, a.matched_frame, a.heading) == (b.aspect, b.matched_frame, b.heading)


@pytest.mark.ablation("heading_filter")
def test_filter_heading_filter_steadies_occluded_headings(planted):
    """The heading filter (Kalman filter of the compass shift with the odometry turns) on an
    occluded run with exact odometry: the median heading error falls to less than half of the
    compass's alone (0.56 -> 0.14 columns here), big errors do not become more frequent, and
    clean views stay within a tenth of a column."""
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=60, seed=37)
    ds = _dataset(imgs, poses)
    w = SHAPE[1]
    med, big = {}, {}
    for name, hf in (("off", None), ("on", HeadingTrackParams().kalman)):
        prm = LocalizeParams(filter=FilterParams(heading=HeadingTrackParams(kalman=hf)))
        for occ in (0.0, 0.5):
            est = Localizer(hmap, "filter", rng=0, params=prm).run(
                ds, perturb=Occlusion(occ, rng=2))
            h = np.array([e.heading for e in est])
            err = np.abs(np.angle(np.exp(1j * (h - poses[:, 2])))) * w / (2 * np.pi)
            med[name, occ], big[name, occ] = np.median(err), np.mean(err > 2)
    assert med["on", 0.5] < 0.5 * med["off", 0.5]
    assert big["on", 0.5] <= big["off", 0.5]
    assert med["on", 0.0] < 0.1


@pytest.mark.ablation("heading_vote")
def test_filter_heading_vote_repairs_a_first_heading_half_a_turn_off(planted):
    """The startup heading vote (``LocalizeParams.heading_vote``): the first view is shown
    half a turn rotated (the compass gives it a heading 180 degrees off) and the gate is made
    hard (no rotation outside it may win), so the tracker alone stays locked half a turn off
    for the whole run and reports the wrong aspect on most of it.  The vote over the first
    frames outvotes that heading after the third frame: from the fourth on, the heading is
    right within a column and so is every aspect; no kidnapping is reported."""
    pl, hmap = planted
    w = SHAPE[1]
    imgs, asp, _, poses = _queries(pl, n=30, seed=41)
    q = imgs.copy()
    q[0] = np.roll(imgs[0], w // 2, axis=1)
    ds = _dataset(q, poses)
    out = {}
    for vote in (0, 6):
        prm = LocalizeParams(filter=FilterParams(heading=HeadingTrackParams(
            vote=vote, gate_margin=0.0, match_outside_gate=0.0)))
        est = Localizer(hmap, "filter", rng=0, params=prm).run(ds)
        h = np.array([e.heading for e in est])
        err = np.abs(np.angle(np.exp(1j * (h - poses[:, 2])))) * w / (2 * np.pi)
        wrong = np.array([e.aspect for e in est]) != asp
        out[vote] = err, wrong, [e.kidnapped for e in est]
    err, wrong, _ = out[0]
    assert np.all(err > w / 4) and wrong.sum() >= 10
    err, wrong, flags = out[6]
    assert np.all(err[3:] < 1.0) and not wrong.any() and not any(flags)
    with pytest.raises(HierlocError, match="HeadingTrackParams.vote"):
        LocalizeParams(filter=FilterParams(heading=HeadingTrackParams(vote=-1)))
    with pytest.raises(HierlocError, match="track_coefficients"):
        LocalizeParams(filter=FilterParams(track_coefficients=1))


def test_filter_tracks_the_coefficients_while_tracking(planted, monkeypatch):
    """``LocalizeParams.track_coefficients``: while tracking, every robust projection of a
    frame gets the previous frame's coefficients in every aspect as an extra hypothesis
    (the exact array the previous frame ended with); the first frame, a run without
    odometry, or the option off, gets none."""
    pl, hmap = planted
    imgs, _, _, poses = _queries(pl, n=8, seed=43)
    seen = []
    orig = QueryProjector.aspect_errors
    loc = None

    def spy(self, x, init=None):
        seen.append((loc._tracker.n_steps, None if init is None else init.copy()))
        return orig(self, x, init)

    monkeypatch.setattr(QueryProjector, "aspect_errors", spy)
    for on, odo in ((True, True), (False, True), (True, False)):
        seen.clear()
        loc = Localizer(hmap, "filter", rng=0,
                        params=LocalizeParams(filter=FilterParams(track_coefficients=on)))
        ends = []
        orig_step = loc._tracker.__class__.step

        def step(tr, img, od, _orig=orig_step, ends=ends):
            est = _orig(tr, img, od)
            ends.append(tr.prev_coeffs.copy())
            return est

        monkeypatch.setattr(loc._tracker.__class__, "step", step)
        loc.run(_dataset(imgs, poses, odometry=odo), perturb=Occlusion(0.4, rng=1))
        monkeypatch.setattr(loc._tracker.__class__, "step", orig_step)
        assert seen
        for k, init in seen:
            if on and odo and k > 0:
                assert init is not None and np.array_equal(init, ends[k - 1])
            else:
                assert init is None
