"""hierloc.localize.model.MapModel and hierarchy's use of it: the nearest training projection
of clean views by plain projection (LocalizeParams.plain_match, Štivec et al. Sect. 3.2), of
occluded views by the robust coefficients, and the clean-view levels."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.localize import LocalizeParams, Localizer
from hierloc.localize.params import HierarchyParams


def test_clean_training_views_match_themselves(rooms_train):
    """A training image's plain coefficients are its stored ones: with plain_match every member
    whose own error is within the level matches itself (unless the query's compass rotation
    differs from the build's by a column); the robust coefficients, fitted without the pixels
    that change most with position, find the frame itself far less often."""
    hm, ds = rooms_train
    rows = [int(r) for r, a in zip(hm.frames, hm.aspect_of_frame, strict=True) if a >= 0]
    pick = rows[::2]
    hits = {}
    for q in (0.95, None):
        loc = Localizer(hm, "hierarchy", rng=0,
                        params=LocalizeParams(plain_match=q, recognize=False))
        pos = {int(r): i for i, r in enumerate(ds.index)}
        hits[q] = np.mean([loc.step(ds.images[pos[r]]).matched_frame == r for r in pick])
    assert hits[0.95] >= 0.6                  # measured 0.76 over all members
    assert hits[0.95] >= hits[None] + 0.3     # robust alone: 0.08


def test_occluded_view_keeps_the_robust_coefficients(rooms_train):
    """A clean view (plain error within its aspect's level) gets its plain coefficients for
    the nearest training projection; the same view half covered keeps the robust ones."""
    hm, ds = rooms_train
    loc = Localizer(hm, "hierarchy", rng=0, params=LocalizeParams(recognize=False))
    m = loc.model
    assert m.plain_level is not None and np.all(np.isfinite(m.plain_level))
    for k in range(len(ds.images)):                 # the first clean training view
        _, _, res, err = loc.projector.align_and_project(ds.images[k])
        a = int(np.argmin(err))
        if m.plain(a, loc.last_aligned)[1] <= m.plain_level[a]:
            break
    else:
        pytest.fail("no training view of the map is clean at its own aspect's level")
    img = ds.images[k].copy()
    clean = m.match_coeffs(a, res, loc.last_aligned)
    U = np.asarray(hm.aspects[a].basis, dtype=np.float64)
    plain = U.T @ (loc.last_aligned - np.asarray(hm.aspects[a].mean, dtype=np.float64))
    np.testing.assert_allclose(clean, plain)
    img[:, : img.shape[1] // 2] = 0.9                    # half the panorama one grey level
    _, _, res, err = loc.projector.align_and_project(img)
    a = int(np.argmin(err))
    got = m.match_coeffs(a, res, loc.last_aligned)
    np.testing.assert_array_equal(got, res.coeffs[a, : m.dims[a]])


def test_plain_errors_of_all_aspects_at_once(rooms_train):
    """MapModel.plain_errors (all aspects in one batch) against each aspect's residual after
    a least-squares fit in its own basis, and against the per-aspect plain()."""
    hm, ds = rooms_train
    m = Localizer(hm, "hierarchy", rng=0).model
    x = ds.images[3].reshape(-1).astype(np.float64)
    got = m.plain_errors(x)
    assert got.shape == (hm.n_aspects,)
    for a, asp in enumerate(hm.aspects):
        d = x - np.asarray(asp.mean, dtype=np.float64)
        U = np.asarray(asp.basis, dtype=np.float64)
        c, *_ = np.linalg.lstsq(U, d, rcond=None)
        ref = float(np.sum((d - U @ c) ** 2)) / d.size
        assert got[a] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        assert got[a] == pytest.approx(m.plain(a, x)[1], rel=1e-12, abs=1e-15)
    assert m.is_clean_anywhere(x) == (got.min() <= m.clean_level)


def test_plain_match_option_is_checked():
    for bad in (1.5, -0.1, "x", True):
        with pytest.raises(HierlocError, match="plain_match"):
            LocalizeParams(plain_match=bad)


def test_own_errors_of_transitional_frames_are_their_best_aspect():
    """build.own_errors: members in their own aspect, a frame of no aspect in the eigenspace
    that explains it best (checked against the residuals computed directly)."""
    from hierloc.build import own_errors
    from hierloc.subspace import fit_eigenspace

    rng = np.random.default_rng(2)
    X = rng.normal(size=(30, 50))
    members = [np.arange(0, 12), np.arange(12, 24)]         # frames 24..29: transitional
    spaces = [fit_eigenspace(X[m], dim=2) for m in members]
    got = own_errors(X, spaces, members)

    def err(es, x):
        d = x - es.mean
        c = es.basis.T @ d
        return (d @ d - c @ c) / X.shape[1]

    for i in range(30):
        own = [a for a, m in enumerate(members) if i in m]
        want = err(spaces[own[0]], X[i]) if own else min(err(es, X[i]) for es in spaces)
        assert got[i] == pytest.approx(want, rel=1e-9)


def test_a_clean_view_between_aspects_is_clean_anywhere(rooms_train):
    """A training frame is explained by the map as well as its own error says, so its own view
    passes the between-aspects test at the 100% level; covered by a grey rectangle it fails."""
    hm, ds = rooms_train
    loc = Localizer(hm, "hierarchy", rng=0, params=LocalizeParams(plain_match=1.0))
    m = loc.model
    assert np.isfinite(m.clean_level)
    pos = {int(r): i for i, r in enumerate(ds.index)}
    own = np.asarray(hm.own_errors, dtype=np.float64)
    passed = 0
    for r in hm.frames[::6]:
        img = ds.images[pos[int(r)]]
        loc.step(img)
        x = loc.last_aligned
        best = min(m.plain(a, x)[1] for a in range(m.A))
        assert m.is_clean_anywhere(x) == (best <= m.clean_level)
        passed += m.is_clean_anywhere(x)
        occ = img.copy()
        occ[:, : img.shape[1] // 2] = 0.0
        loc.step(occ)
        assert not m.is_clean_anywhere(loc.last_aligned)
    assert passed >= 0.8 * len(hm.frames[::6])
    assert m.clean_level == pytest.approx(float(np.nanmax(own)), rel=1e-6)


def test_hierarchy_judges_clean_views_by_the_full_error(rooms_train):
    """clean_full_error: a clean view's aspect is the argmin of the full residual of the robust
    coefficients (Štivec et al. Sect. 3.2), an occluded view's that of the truncated error (with
    the robust projection of every view, clean_plain=False)."""
    hm, ds = rooms_train
    loc = Localizer(hm, "hierarchy", rng=0,
                    params=LocalizeParams(recognize=False,
                                          hierarchy=HierarchyParams(clean_plain=False)))
    ref = Localizer(hm, "hierarchy", rng=0,
                    params=LocalizeParams(recognize=False, hierarchy=HierarchyParams(
                        clean_full_error=False, clean_plain=False)))
    m = loc.model
    n_clean = 0
    for k in range(0, len(ds.images), 7):
        for img in (ds.images[k], np.where(np.arange(ds.images.shape[2]) < 80, 0.9,
                                           ds.images[k]).astype(np.float32)):
            rng_state = loc.rng.bit_generator.state
            e = loc.step(img)
            x = loc.last_aligned
            loc.rng.bit_generator.state = rng_state      # the same robust hypotheses again
            _, _, res, err = loc.projector.align_and_project(img)
            full = np.einsum("ad,ad->a", res.residual, res.residual, dtype=np.float64)
            clean = m.is_clean_anywhere(x)
            n_clean += clean
            assert e.aspect == int(np.argmin(full if clean else err))
            ref.rng.bit_generator.state = rng_state
            assert ref.step(img).aspect == int(np.argmin(err))
    assert n_clean >= 5
    with pytest.raises(HierlocError, match="clean_full_error"):
        LocalizeParams(hierarchy=HierarchyParams(clean_full_error=1))


def test_plain_project_is_the_least_squares_fit(rooms_train):
    """plain_project: every aspect's least-squares coefficients and residual, and thresholds
    by robust_project's rule on the residual's fixed pixel sample."""
    from hierloc.subspace.robust_fast import ProjectionParams, _zq, plain_project

    hm, ds = rooms_train
    m = Localizer(hm, "hierarchy", rng=0).model
    x = ds.images[5].reshape(-1).astype(np.float32)
    pp = ProjectionParams(eval_pixels=100)
    res = plain_project(x, m.stack, pp)
    for a, asp in enumerate(hm.aspects):
        d = x.astype(np.float64) - np.asarray(asp.mean, dtype=np.float64)
        U = np.asarray(asp.basis, dtype=np.float64)
        c, *_ = np.linalg.lstsq(U, d, rcond=None)
        np.testing.assert_allclose(res.coeffs[a, : U.shape[1]], c, atol=1e-4)
        assert np.all(res.coeffs[a, U.shape[1]:] == 0)
        np.testing.assert_allclose(res.residual[a], d - U @ c, atol=1e-4)
        r = np.abs(res.residual[a][:: x.size // 100])
        want = max(pp.theta_scale * float(np.quantile(r, pp.scale_quantile)) /
                   _zq(pp.scale_quantile), pp.theta_min)
        assert res.thetas[a] == pytest.approx(want, rel=1e-5)
    with pytest.raises(HierlocError, match="pixels"):
        plain_project(x[:-1], m.stack)


def test_hierarchy_localizes_clean_views_by_plain_projection(rooms_train):
    """clean_plain: a view clean at the compass's rotation gets the aspect of least plain error
    and the training frame nearest to its plain coefficients, without a robust projection (no
    random number drawn); an occluded view is localized exactly as without the option."""
    hm, ds = rooms_train
    loc = Localizer(hm, "hierarchy", rng=0, params=LocalizeParams(recognize=False))
    ref = Localizer(hm, "hierarchy", rng=0,
                    params=LocalizeParams(recognize=False,
                                          hierarchy=HierarchyParams(clean_plain=False)))
    m = loc.model
    n_clean = n_occ = 0
    for k in range(0, len(ds.images), 5):
        img = ds.images[k]
        occ = np.where(np.arange(img.shape[1]) < 80, 0.9, img).astype(np.float32)
        for view in (img, occ):
            x = m.aligner.align(view)[0].reshape(-1)
            state = loc.rng.bit_generator.state
            ref.rng.bit_generator.state = state
            e, e_ref = loc.step(view), ref.step(view)
            if m.is_clean_anywhere(x):
                n_clean += 1
                assert loc.rng.bit_generator.state == state
                a = int(np.argmin(m.plain_errors(x)))
                assert e.aspect == a
                frames = np.asarray(hm.aspects[a].members)
                near = frames[np.argmin(m.views.member_distances(x, a))]
                assert e.matched_frame == int(near)
                assert 0.0 <= e.confidence <= 1.0
            else:
                n_occ += 1
                assert (e.aspect, e.matched_frame, e.heading, e.confidence) == \
                    (e_ref.aspect, e_ref.matched_frame, e_ref.heading, e_ref.confidence)
    assert n_clean >= 0.5 * len(range(0, len(ds.images), 5)) and n_occ >= n_clean
    with pytest.raises(HierlocError, match="clean_plain"):
        LocalizeParams(hierarchy=HierarchyParams(clean_plain='yes'))
