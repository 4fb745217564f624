"""Localization whose per-frame cost does not grow with the map, and the batch path.

``Localizer.run(batch=True)`` gives the estimates of ``step`` frame by frame; the recognition
near the compass's rotation (``ViewMatcher.recognition(near=...)``) is the full ``match``
wherever ``MapModel.recognize`` could accept it; the sub-linear pieces (the first-coordinate
screen, the filter's overlap match, the quantile of the plain projection) give what the scans
of every stored frame give.
"""

from __future__ import annotations

import numpy as np
import pytest

from hierloc.compass import wrap_shift


def _queries(run, rng, k=8):
    """Test views, test views turned, and training views turned (recognized) mixed."""
    tr = np.flatnonzero(run.split == "train")
    te = np.flatnonzero(run.split == "test")
    w = run.images.shape[2]
    q = [run.images[i] for i in te[:k]]
    q += [np.roll(run.images[i], int(rng.integers(1, w)), axis=1) for i in te[k:2 * k]]
    q += [np.roll(run.images[i], int(rng.integers(0, w)), axis=1)
          for i in rng.choice(tr, k, replace=False)]
    return np.stack(q).astype(np.float32)


def _dataset(images, odometry=None):
    from hierloc.data.dataset import Dataset

    n = len(images)
    return Dataset(root=__import__("pathlib").Path("q"), header=["image"],
                   columns={"image": [""] * n}, meta={}, index=np.arange(n), images=images,
                   odometry=odometry, split=np.array(["test"] * n))


@pytest.mark.parametrize("method", ["hierarchy", "global", "global-robust"])
def test_batch_gives_the_estimates_of_step_by_step(office_map_and_run, method, monkeypatch):
    from hierloc.evaluate.perturb import occlusion
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    ds = _dataset(_queries(run, np.random.default_rng(3)))
    monkeypatch.setattr(Localizer, "BATCH", 5)          # several blocks, one short
    for occ in (0.0, 0.25):
        a = Localizer(hmap, method, rng=4).run(ds, perturb=occlusion(occ, "const", 2))
        b = Localizer(hmap, method, rng=4).run(ds, perturb=occlusion(occ, "const", 2),
                                               batch=True)
        assert len(a) == len(b) == len(ds.images)
        # the batch takes its single-precision products over many frames' rows at once
        # (the compass's trimmed re-scoring, the clean views' plain residuals), which round
        # otherwise than one frame's: the same aspect and frame, the heading, confidence
        # and position to that rounding
        for x, y in zip(a, b, strict=True):
            assert (x.aspect, x.matched_frame) == (y.aspect, y.matched_frame)
            assert x.heading == pytest.approx(y.heading, abs=1e-5)
            assert x.confidence == pytest.approx(y.confidence, abs=1e-5)
            np.testing.assert_allclose(x.position, y.position, atol=1e-5)


def test_recognition_near_the_compass_is_the_full_match_there(office_map_and_run):
    """recognition(near=shift) is match() when that is recognized and is the training image
    itself or lies within 2 columns of the shift, None otherwise; recognition_many gives
    the same for all images at once."""
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    model = Localizer(hmap, "hierarchy").model
    views, w = model.views, hmap.image_shape[1]
    qs = _queries(run, np.random.default_rng(5))
    shifts = [model.aligner.align(q)[1] for q in qs]
    # the compass's shift, and one half a turn away from it
    for turn in (0.0, w / 2):
        near = [float(wrap_shift(s + turn, w)) for s in shifts]
        many = views.recognition_many(qs, near=near)
        kinds = set()
        for q, sh, got in zip(qs, near, many, strict=True):
            full = views.match(q)
            one = views.recognition(q, near=sh)
            close = abs(wrap_shift(full.shift - sh, w)) <= 2.0
            if full.recognized and (full.identical or close):
                kinds.add("identical" if full.identical else "near")
                for vm in (one, got):
                    assert vm is not None
                    assert (vm.shift, vm.frame, vm.identical) == (full.shift, full.frame,
                                                                  full.identical)
                    assert vm.distance == pytest.approx(full.distance, abs=1e-9)
                    assert vm.offset == pytest.approx(full.offset, abs=1e-9)
                    # the row from expanded products: the training view's own bound is
                    # the rounding of ||g||^2 (about 1e-7 of a distance)
                    np.testing.assert_allclose(vm.distances, full.distances, atol=1e-6)
            else:
                assert one is None and got is None
        assert "identical" in kinds                      # the turned training views


def test_screen_finds_every_pair_within_the_radius(office_map_and_run, monkeypatch):
    """ViewMatcher._screen: the pairs within r of the first q coordinates, by the slab of the
    sorted first coordinate (few pairs) and by the k-d tree (many), equal a scan."""
    from hierloc.localize import Localizer

    hmap, _ = office_map_and_run
    views = Localizer(hmap, "hierarchy").model.views
    _, q, tau, _ = views._index()
    rng = np.random.default_rng(0)
    G = views.g[rng.choice(views.n, 30), :q] + rng.normal(0, tau / 3, (30, q))
    for r in (1e-3, 0.3 * tau, tau):
        d = np.sqrt(((G[:, None, :] - views.g[None, :, :q]) ** 2).sum(-1))
        want = set(zip(*np.nonzero(d <= r), strict=True))
        for limit in (10 ** 9, 0):                       # slab, then always the tree
            monkeypatch.setattr(type(views), "SLAB_PAIRS", limit)
            i, j = views._screen(G, r)
            got = set(zip(i.tolist(), j.tolist(), strict=True))
            # pairs at the rim may fall either side by rounding; none other
            rim = {p for p in want ^ got if abs(d[p] - r) > 1e-9 * (1 + r)}
            assert not rim


def _overlap_by_scan(m, a, k, x, reach):
    """MapModel.overlap_match as a scan of every stored frame (its definition)."""
    g = ((x - m.g_mean) @ m.g_basis).astype(np.float64)
    d2 = m.g_sq - 2.0 * (m.g_coeffs @ g) + float(g @ g)
    nt = m.nontrans
    near = np.sum((m.g_coeffs[nt] - m.g_coeffs[k]) ** 2, axis=1) <= \
        reach * reach * max(float(d2[k]), 0.0)
    cand = nt[near]
    if cand.size == 0:
        return None
    j = int(cand[np.argmin(d2[cand])])
    if j == k or not d2[j] < d2[k]:
        return None
    b = int(m.aof[j])
    if not (m.is_clean(a, x) or (b != a and m.is_clean(b, x)) or m.is_clean_anywhere(x)):
        return None
    return b, j


def test_overlap_match_is_the_scan_of_every_frame(office_map_and_run):
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    m = Localizer(hmap, "filter").model
    rng = np.random.default_rng(1)
    qs = _queries(run, rng)
    seen = 0
    for q in qs:
        x = m.aligner.align(q)[0].reshape(-1)
        for k in rng.choice(m.nontrans, 6, replace=False):
            a = int(m.aof[k])
            for reach in (0.5, 1.0, 2.0, 3.0):
                want = _overlap_by_scan(m, a, int(k), x, reach)
                assert m.overlap_match(a, int(k), x, reach) == want
                seen += want is not None
    assert seen > 0


def test_row_quantiles_is_numpy_quantile_bit_for_bit():
    from hierloc.subspace.robust_fast import row_quantiles

    rng = np.random.default_rng(0)
    for t in range(400):
        n = int(rng.integers(1, 300))
        a = np.abs(rng.standard_normal((int(rng.integers(1, 5)), n)) * 3.0)
        a = a.astype(np.float32 if t % 2 else np.float64)
        if t % 5 == 0:
            a = np.round(a, 1)                           # ties
        q = float(rng.choice([0.0, 0.25, 0.5, 0.9, 1.0, float(rng.uniform())]))
        want = np.quantile(a, q, axis=1)
        got = row_quantiles(a, q)
        assert got.dtype == want.dtype
        assert np.array_equal(got, want)


def test_the_tracker_tables_are_built_once_per_map(office_map_and_run):
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    te = np.flatnonzero(run.split == "test")[:12]
    ds = _dataset(run.images[te].astype(np.float32), run.odometry[te])
    loc = Localizer(hmap, "filter", rng=2)
    t = loc.model.tables["tracker"]
    a = loc.run(ds)
    assert loc.model.tables["tracker"] is t and loc._tracker.hops is t["hops"]
    assert not t["path_s"].flags.writeable
    b = loc.run(ds)                                      # a reset: the same tables, estimates
    assert [e.matched_frame for e in a] == [e.matched_frame for e in b]
    assert [e.confidence for e in a] == [e.confidence for e in b]


def test_a_frame_remembers_its_views_and_forgets_them(office_map_and_run):
    """Inside MapModel.frame(): the projections of the compass's view from the recognition's
    FFT products give the plain errors and member distances computed directly (to
    rounding); outside it nothing is remembered."""
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    m = Localizer(hmap, "hierarchy").model
    q = run.images[np.flatnonzero(run.split == "test")[3]].astype(np.float32)
    compass = m.aligner.align(q)
    x = compass[0].reshape(-1)
    direct = m.plain_errors(x)
    dist = [m.views.member_distances(x, a) for a in range(m.A)]
    parts = m.views.prepare(q)
    with m.frame():
        m.remember_frame(q, parts)
        view = m.view_of(compass[0].reshape(-1))         # another view of the same memory
        assert view is not None
        np.testing.assert_allclose(m.plain_errors(x), direct, rtol=1e-9, atol=1e-12)
        for a in range(m.A):
            np.testing.assert_allclose(m.views.member_distances(x, a, view=view), dist[a],
                                       rtol=1e-9, atol=1e-9)
        # a view that is no whole-column turn of the frame's image has none
        assert m.view_of((compass[0] + 1e-3).reshape(-1)) is None
        m.remember_view(x + 0.0, errors=np.zeros(m.A))
    assert m._seen(x) is None and m.view_of(x) is None
    m.remember_view(x, errors=np.zeros(m.A))              # outside a frame: ignored
    np.testing.assert_array_equal(m.plain_errors(x), direct)


def test_the_filter_searches_every_rotation_or_near_the_compass_alike(office_map_and_run,
                                                                     monkeypatch):
    """On a small map the filter's recognition searches every rotation (no compass needed);
    searched near the compass's rotation instead it gives the same estimates."""
    from hierloc.localize import Localizer
    from hierloc.localize.model import MapModel

    hmap, run = office_map_and_run
    tr = np.flatnonzero(run.split == "train")
    te = np.flatnonzero(run.split == "test")
    idx = np.r_[te[:10], tr[20:30]]                      # new views, then the map's own
    ds = _dataset(run.images[idx].astype(np.float32), run.odometry[idx])
    a = Localizer(hmap, "filter", rng=3).run(ds)
    monkeypatch.setattr(MapModel, "NEAR_SEARCH_FRAMES", 0)
    b = Localizer(hmap, "filter", rng=3).run(ds)
    for x, y in zip(a, b, strict=True):
        assert (x.aspect, x.matched_frame, x.kidnapped) == (y.aspect, y.matched_frame,
                                                            y.kidnapped)
        assert x.heading == pytest.approx(y.heading, abs=1e-9)
        assert x.confidence == pytest.approx(y.confidence, abs=1e-9)


def test_align_many_is_align_frame_by_frame(office_map_and_run):
    """QueryAligner.align_many (every frame's candidates re-scored as one array operation)
    gives align()'s rotation and shift frame by frame, and robust_scores_many the scores and
    thresholds of robust_scores, to single-precision rounding."""
    from hierloc.evaluate.perturb import occlusion
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    al = Localizer(hmap, "hierarchy").model.aligner
    qs = _queries(run, np.random.default_rng(7))
    occ = occlusion(0.4, "const", 1)
    qs = np.concatenate([qs, np.stack([occ(k, q) for k, q in enumerate(qs[:8])])])
    qs = qs.astype(np.float32)
    many = al.align_many(qs)
    w = qs.shape[2]
    for q, (a2, s2, h2) in zip(qs, many, strict=True):
        a1, s1, h1 = al.align(q)
        assert np.array_equal(a1, a2)
        assert abs(wrap_shift(s1 - s2, w)) < 1e-5 and abs(h1 - h2) < 1e-5
    rng = np.random.default_rng(2)
    shifts = [rng.choice(w, int(rng.integers(1, 6)), replace=False) for _ in qs]
    sc, th = al.robust_scores_many(qs, shifts)
    for q, s, got, t in zip(qs, shifts, sc, th, strict=True):
        want, t1 = al.robust_scores(q, s)
        assert t == pytest.approx(t1, rel=1e-6)
        np.testing.assert_allclose(got, want, rtol=1e-4)
    # with given thresholds: those are used
    sc2, th2 = al.robust_scores_many(qs, shifts, th * 2.0)
    np.testing.assert_array_equal(th2, (th * 2.0).astype(np.float32))
    for q, s, got, t in zip(qs, shifts, sc2, th2, strict=True):
        np.testing.assert_allclose(got, al.robust_scores(q, s, float(t))[0], rtol=1e-4)


@pytest.mark.parametrize("given", [False, True])
def test_plain_errors_many_is_plain_project_frame_by_frame(office_map_and_run, given):
    """plain_errors_many's coefficients, thresholds and common-inlier errors are those of
    plain_project and common_inlier_errors view by view (to single-precision rounding),
    with the coefficients computed or taken from the recognition's FFT products, and the
    truncated fallback below min_pixels common inliers."""
    from hierloc.localize import Localizer
    from hierloc.subspace.robust_fast import (
        common_inlier_errors,
        plain_errors_many,
        plain_project,
    )

    hmap, run = office_map_and_run
    m = Localizer(hmap, "hierarchy").model
    qs = _queries(run, np.random.default_rng(8))
    X = np.stack([m.aligner.align(q)[0].reshape(-1) for q in qs]).astype(np.float32)
    coeffs = None
    if given:
        coeffs = np.zeros((len(X), m.A, m.stack.pmax))
        for i, x in enumerate(X):
            for a in range(m.A):
                y = x.astype(np.float64) - m.a_mean64[a]
                coeffs[i, a, : m.dims[a]] = m.a_basis64[a, : m.dims[a]] @ y
    for min_pixels in (16, X.shape[1] + 1):
        c, th, err = plain_errors_many(X, m.stack, coeffs=coeffs, min_pixels=min_pixels,
                                       chunk=3)
        for i, x in enumerate(X):
            r = plain_project(x, m.stack)
            np.testing.assert_allclose(c[i], r.coeffs, atol=1e-5)
            np.testing.assert_allclose(th[i], r.thetas, rtol=1e-4)
            want = common_inlier_errors(r.residual, r.thetas, min_pixels=min_pixels)
            np.testing.assert_allclose(err[i], want, rtol=1e-4)


def test_stacked_projections_are_the_inverse_fft_of_every_rotation(office_map_and_run):
    """prepare_many's rows, each from the inverse DFT at its rotation alone (asked for in any
    order, few and many images at once), are prepare()'s projections of that image at that
    rotation (a full inverse FFT); the first q global coefficients of every row too."""
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    views = Localizer(hmap, "hierarchy").model.views
    qs = _queries(run, np.random.default_rng(9), k=3)
    B, w = len(qs), qs.shape[2]
    parts, yy = views.prepare_many(qs)
    np.testing.assert_allclose(yy, [float((q.astype(np.float64) ** 2).sum()) for q in qs])
    q = views._index()[1]
    rng = np.random.default_rng(0)
    # one row of a few images, then many rows of every image (both products), repeated rows
    asks = [rng.choice(w * B, 3, replace=False), rng.choice(w * B, 5 * B),
            np.arange(w * B)[::-1]]
    full = [views.prepare(x) for x in qs]
    for ask in asks:
        g, cs, e, cat = views.take(parts, ask)
        for k, r in enumerate(ask.tolist()):
            s, b = divmod(r, B)
            fg, fcs, fe, fcat = full[b]
            np.testing.assert_allclose(g[k], fg[s], atol=1e-9)
            np.testing.assert_allclose(e[k], fe[s], rtol=1e-9, atol=1e-7)
            np.testing.assert_allclose(cat[k], fcat[s], atol=1e-9)
            for a in range(views.A):
                np.testing.assert_allclose(cs[a][k], fcs[a][s], atol=1e-9)
    for b in range(B):
        np.testing.assert_allclose(parts.gq[b::B], full[b][0][:, :q], atol=1e-9)
        one = views.take(views._slice(parts, b, B), np.arange(w))
        np.testing.assert_array_equal(one[0], views.take(parts, np.arange(w) * B + b)[0])


def _best_by_scan(views, parts, rows, owner):
    """The best pair of every owner by a scan of every frame at every row of it: the least
    bound within tau (ties: first rotation, then aspect-block order), and whether it lies
    within its frame's upper bound on the gap (ubt)."""
    _, _, tau, _ = views._index()
    ub = views._ubt
    B = views._n_rows(parts) // views.shape[1]
    out = {}
    for b in np.unique(owner):
        rb = rows[owner == b]
        i = np.repeat(rb, views.n)
        fr = np.tile(np.arange(views.n), rb.size)
        d2 = views._bounds_at(parts, i, fr)
        ok = d2 <= tau * tau * (1.0 + 1e-9) + 1e-12
        if not ok.any():
            continue
        i, fr, d2 = i[ok], fr[ok], d2[ok]
        k = views._first(d2, i // B, fr)
        out[int(b)] = (int(i[k]), int(fr[k]), float(d2[k]),
                       bool(np.sqrt(max(d2[k], 0.0)) <= ub[fr[k]]))
    return out


def test_near_best_is_the_least_bound_of_a_scan(office_map_and_run):
    """_near_best (the frames within their own upper bound on the gap from one ball, then
    the ball of the least such bound) gives the best pair of a scan of every frame at every
    row of an image wherever that pair lies within that bound of its frame (a recognized
    match can lie nowhere else), for new views, turned views and turned training views."""
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    m = Localizer(hmap, "hierarchy").model
    views = m.views
    qs = _queries(run, np.random.default_rng(11), k=4)
    B, w = len(qs), qs.shape[2]
    parts, _ = views.prepare_many(qs)
    near = [int(round(m.aligner.align(q)[1])) for q in qs]
    rows = np.concatenate([((near[b] + np.arange(-2, 3)) % w) * B + b for b in range(1, B)]
                          + [np.arange(w) * B])          # image 0 at every rotation
    owner = rows % B
    want = _best_by_scan(views, parts, rows, owner)
    got = views._near_best(parts, rows, owner)
    found = {int(b): (int(r), int(f), float(d)) for b, r, f, d in zip(*got, strict=True)}
    assert {b for b, v in want.items() if v[3]} <= set(found)
    for b, v in found.items():                           # found: the scan's best pair
        assert v == want[b][:3]
    assert sum(v[3] for v in want.values()) >= 3 and len(found) < len(want)


def test_the_tight_gap_bounds_hold_and_the_batch_member_match_is_member_distances(
        office_map_and_run):
    """_tight_ub bounds every frame's gap from above (and is at most ub); member_match_many
    is the argmin of member_distances view by view; _confidences of many frames is that of
    each frame."""
    from hierloc.localize import Localizer

    hmap, run = office_map_and_run
    loc = Localizer(hmap, "hierarchy")
    m = loc.model
    views = m.views
    _, _, _, ub = views._index()
    near = np.array([views._gap_near(j) for j in range(views.n)])   # the recognition's
    assert np.all(near <= views._ubt) and np.all(views._ubt <= ub)
    # the full scan's gaps: the same sums, rounded otherwise (stage A's margin is 1e-6)
    fresh = Localizer(hmap, "hierarchy").model.views          # nothing cached
    gaps = np.array([fresh.gap(j) for j in range(views.n)])
    assert np.all(gaps <= views._ubt * (1.0 + 1e-12))
    assert np.median(views._ubt / ub) < 0.9
    qs = _queries(run, np.random.default_rng(12))
    B, w = len(qs), qs.shape[2]
    parts, _ = views.prepare_many(qs)
    rng = np.random.default_rng(1)
    rows = rng.integers(0, w, B) * B + np.arange(B)
    g, cs, e, _ = views.take(parts, rows)
    a = rng.integers(0, m.A, B)
    got = views.member_match_many(g, cs, e, a)
    for k in range(B):
        vp = views.view_at(parts, int(rows[k]))
        want = int(np.argmin(views.member_distances(None, int(a[k]), view=vp)))
        assert got[k] == want
    err = np.abs(rng.normal(size=(B, m.A))) * 1e-3
    many = loc._confidences(a, err)
    for k in range(B):
        assert many[k] == pytest.approx(loc._confidences(int(a[k]), err[k]), abs=1e-12)
