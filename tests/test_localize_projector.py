"""hierloc.localize.projector.QueryProjector: the filter's errors of an occluded view are the
mean over independent robust projections (FilterParams.error_repeats,
hierloc.subspace.robust_fast.AveragedProjection); clean views and hierarchy project once."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.localize import LocalizeParams, Localizer
from hierloc.localize.params import FilterParams
from hierloc.subspace.robust_fast import (
    AveragedProjection,
    ProjectionResult,
    common_inlier_errors,
    robust_project,
)


def _occluded(img):
    return np.where(np.arange(img.shape[1]) < 80, 0.9, img).astype(np.float32)


def test_an_occluded_view_averages_independent_projections(rooms_train):
    hm, ds = rooms_train
    loc = Localizer(hm, "filter", rng=0,
                    params=LocalizeParams(filter=FilterParams(error_repeats=3)))
    m = loc.model
    x = m.aligner.align(_occluded(ds.images[4]))[0].reshape(-1)
    assert not m.is_clean_anywhere(x)
    state = loc.rng.bit_generator.state
    res, err = loc.projector.aspect_errors(x)
    assert isinstance(res, AveragedProjection)
    # the same three projections again, from the same random stream
    loc.rng.bit_generator.state = state
    ref = [robust_project(x, m.stack, loc.rng, loc.params.projection) for _ in range(3)]
    np.testing.assert_array_equal(res.coeffs, ref[0].coeffs)
    np.testing.assert_array_equal(res.residual, ref[0].residual)
    np.testing.assert_allclose(res.inlier_errors,
                               np.mean([r.inlier_errors for r in ref], axis=0), rtol=1e-12)
    want = np.mean([common_inlier_errors(r.residual, r.thetas) for r in ref], axis=0)
    np.testing.assert_allclose(err, want, rtol=1e-12)      # aspect_error "common" (default)
    # three draws differ: the mean is not any one projection's error
    assert not np.allclose(ref[0].inlier_errors, ref[1].inlier_errors)


def test_clean_views_and_hierarchy_project_once(rooms_train):
    hm, ds = rooms_train
    for method, img in (("filter", ds.images[4]), ("hierarchy", _occluded(ds.images[4]))):
        loc = Localizer(hm, method, rng=0,
                        params=LocalizeParams(filter=FilterParams(error_repeats=3)))
        m = loc.model
        x = m.aligner.align(img)[0].reshape(-1)
        assert m.is_clean_anywhere(x) == (method == "filter")
        state = loc.rng.bit_generator.state
        res, _ = loc.projector.aspect_errors(x)
        assert type(res) is ProjectionResult
        loc.rng.bit_generator.state = state
        one = robust_project(x, m.stack, loc.rng, loc.params.projection)
        np.testing.assert_array_equal(res.residual, one.residual)
        after = loc.rng.bit_generator.state
        loc.rng.bit_generator.state = state
        loc.projector.aspect_errors(x)
        assert loc.rng.bit_generator.state == after         # exactly one projection's draws


def test_the_filter_runs_with_repeats_and_the_option_is_checked(rooms_train):
    hm, ds = rooms_train
    loc = Localizer(hm, "filter", rng=0,
                    params=LocalizeParams(filter=FilterParams(error_repeats=2)))
    for k in range(6):
        e = loc.step(_occluded(ds.images[k]), None if k == 0 else np.array([0.1, 0.0, 0.0]))
        assert np.isfinite(e.aspect_posterior).all()
        assert e.aspect_posterior.sum() == pytest.approx(1.0)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(HierlocError, match="error_repeats"):
            LocalizeParams(filter=FilterParams(error_repeats=bad))
