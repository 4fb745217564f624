"""Property-based tests (hypothesis) of the numerical core and the dataset reader (issue 9,
item 4).

* The Bayes filter of hierloc.bayes.aspect_filter (this project's design of Jogan et al. Sec. 3.2's
  "probabilistic function" on Štivec et al. Sec. 3.2's aspects): whatever the likelihoods --
  zeros, denormals, 1e-300..1e300, all-zero rows, +inf -- the posterior stays a finite
  distribution summing to one, and where plain float64 arithmetic is exact enough it equals
  prior x likelihood, normalized.
* The visual compass (Štivec et al. Appendix A, hierloc.compass): a circular shift of the input by
  k columns rolls the residuals of all rotations by k and moves the heading by exactly
  -2 pi k / W (the project's convention: turning by +a shifts content by -a W / 2 pi).
* Robust coefficients (Jogan et al. Sec. 3, hierloc.subspace.robust_fast.robust_project) equal
  the plain projection U^T (x - m) on clean images.
* The dataset reader (docs/DATASET.md, hierloc.data) round-trips arbitrary valid datasets and
  meets arbitrary corruptions with HierlocError only.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hierloc import HierlocError
from hierloc.bayes import AspectFilter, ErrorLikelihood, TransitionModel
from hierloc.compass import (
    CompassParams,
    RotationScorer,
    align_to,
    column_weights,
    heading_from_shift,
    wrap_angle,
)
from hierloc.data import read_dataset, write_dataset
from hierloc.subspace.robust import EigenspaceStack
from hierloc.subspace.robust_fast import robust_project

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- Bayes filter

LIKELIHOODS = st.one_of(
    st.sampled_from([0.0, 5e-324, 2.2e-308, 1e-300, 1e-200, 1.0, 1e200, 1e300,
                     1.7976931348623157e308]),
    st.floats(min_value=1e-300, max_value=1e300),
)


@st.composite
def filter_setup(draw):
    a = draw(st.integers(1, 7))
    adj = np.array(draw(st.lists(st.booleans(), min_size=a * a, max_size=a * a))).reshape(a, a)
    extent = np.array(draw(st.lists(st.floats(0.01, 100.0), min_size=a, max_size=a)))
    floor = draw(st.sampled_from([0.0, 1e-300, 1e-3, 0.5]))
    return TransitionModel(adj | adj.T, extent, floor=floor), a


def _assert_distribution(f: AspectFilter) -> None:
    p = f.posterior
    assert np.all(np.isfinite(p)) and np.all(p >= 0)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    lp = f.log_posterior
    assert not np.isnan(lp).any() and not np.isposinf(lp).any()


@SETTINGS
@given(setup=filter_setup(), data=st.data())
def test_posterior_is_a_distribution_under_any_likelihoods(setup, data):
    model, a = setup
    f = AspectFilter(model)
    for _ in range(data.draw(st.integers(1, 6))):
        f.predict(data.draw(st.one_of(st.none(), st.floats(0.0, 1e6))))
        _assert_distribution(f)
        kind = data.draw(st.sampled_from(["probabilities", "all-zero", "log-huge", "plus-inf"]))
        if kind == "probabilities":
            lik = np.array(data.draw(st.lists(LIKELIHOODS, min_size=a, max_size=a)))
            with np.errstate(divide="ignore"):
                ll = np.log(lik)
        elif kind == "all-zero":
            ll = np.full(a, -np.inf)
        elif kind == "log-huge":      # log-likelihoods themselves up to +-1e300
            ll = np.array(data.draw(st.lists(st.floats(-1e300, 1e300), min_size=a, max_size=a)))
        else:
            ll = np.array(data.draw(st.lists(st.sampled_from([-np.inf, 0.0, np.inf, -1e300]),
                                             min_size=a, max_size=a)))
        before = f.posterior
        ev = f.update(ll)
        assert not np.isnan(ev)
        _assert_distribution(f)
        if kind == "all-zero":        # no aspect explains the frame: the belief is kept
            np.testing.assert_allclose(f.posterior, before, rtol=1e-12, atol=1e-300)


@SETTINGS
@given(setup=filter_setup(), data=st.data())
def test_update_is_bayes_rule_where_floats_suffice(setup, data):
    model, a = setup
    prior = np.array(data.draw(st.lists(st.floats(1e-3, 1.0), min_size=a, max_size=a)))
    lik = np.array(data.draw(st.lists(st.floats(1e-100, 1e100), min_size=a, max_size=a)))
    f = AspectFilter(model, prior=prior)
    f.update(np.log(lik))
    # the oracle in plain arithmetic, scaled to avoid overflow
    want = (prior / prior.sum()) * (lik / lik.max())
    np.testing.assert_allclose(f.posterior, want / want.sum(), rtol=1e-9, atol=1e-300)


@SETTINGS
@given(a=st.integers(2, 6), data=st.data())
def test_error_likelihood_never_nan(a, data):
    lik = ErrorLikelihood(tau=data.draw(st.floats(1e-6, 1e6)),
                          scale=data.draw(st.floats(1e-6, 1e6)),
                          outlier=data.draw(st.sampled_from([0.0, 1e-6, 0.01, 0.5])),
                          n_aspects=a, own_errors=np.array([0.1, 0.2, 0.3]))
    errs = np.array(data.draw(st.lists(st.one_of(
        st.floats(0.0, 1e300), st.sampled_from([0.0, 5e-324, np.inf])), min_size=a,
        max_size=a)))
    ll = lik.log_likelihood(errs)
    assert ll.shape == (a,) and not np.isnan(ll).any() and not np.isposinf(ll).any()
    f = AspectFilter(TransitionModel(np.ones((a, a), bool), np.ones(a)))
    f.update(ll)
    _assert_distribution(f)


# --------------------------------------------------------------------------- compass


def _smooth_panoramas(rng, n, h, w):
    xx = np.arange(w)[None, :] * 2 * np.pi / w
    yy = np.linspace(0, 1, h)[:, None]
    out = np.zeros((n, h, w))
    for i in range(n):
        for _ in range(6):
            k = rng.integers(1, 6)
            out[i] += rng.normal() * np.cos(k * xx + rng.uniform(0, 2 * np.pi)) * (
                1 + rng.normal() * yy)
    out -= out.min(axis=(1, 2), keepdims=True)
    return out / out.max(axis=(1, 2), keepdims=True)


def _eigenspace(images, p):
    X = images.reshape(len(images), -1)
    mean = X.mean(axis=0)
    u, _, _ = np.linalg.svd((X - mean).T, full_matrices=False)
    return mean, u[:, :p]


@SETTINGS
@given(seed=st.integers(0, 2**31), w=st.sampled_from([16, 30, 64]), h=st.integers(2, 8),
       p=st.integers(0, 4), k=st.integers(-70, 70))
def test_circular_shift_commutes_with_the_compass(seed, w, h, p, k):
    rng = np.random.default_rng(seed)
    imgs = _smooth_panoramas(rng, 6, h, w)
    mean, basis = _eigenspace(imgs, p)
    query = imgs[int(rng.integers(6))]
    rolled = np.roll(query, k, axis=1)
    sc = RotationScorer(mean, basis, (h, w))
    r0, r1 = sc.residuals(query), sc.residuals(rolled)
    np.testing.assert_allclose(r1, np.roll(r0, -k), rtol=1e-7, atol=1e-9 * (1 + r0.max()))
    # column weights live in the robot's frame: rolled with the image, they commute too
    wt = column_weights(w, "travel", 0.1, 2)
    sw = RotationScorer(mean, basis, (h, w), weights=wt)
    np.testing.assert_allclose(sw.residuals_rolled_weights(rolled, k), np.roll(
        sw.residuals(query), -k), rtol=1e-7, atol=1e-9 * (1 + r0.max()))
    # the heading (eq. A.1, uniform weights) moves by exactly the shift when the best
    # rotation is unambiguous.  (The default "travel" weighting is anchored to the robot's
    # forward direction, so a rolled image is a different view for it: not equivariant.)
    order = np.sort(r0)
    assume(order[1] - order[0] > 1e-6 * (1.0 + order[1]))
    params = CompassParams(weighting="uniform")
    s0, h0, _ = align_to(query, (mean, basis), params=params)
    s1, h1, _ = align_to(rolled, (mean, basis), params=params)
    assert abs(wrap_angle(h1 - h0 - heading_from_shift(-k, w))) < 1e-6
    assert abs(((s1 - (s0 - k)) + w / 2) % w - w / 2) < 1e-6 * w


# --------------------------------------------------------------------------- robust coefficients


@SETTINGS
@given(seed=st.integers(0, 2**31), dims=st.lists(st.integers(1, 5), min_size=1, max_size=3),
       noise=st.sampled_from([0.0, 1e-4]), scale=st.floats(0.01, 3.0))
def test_robust_coefficients_equal_plain_ones_on_clean_images(seed, dims, noise, scale):
    rng = np.random.default_rng(seed)
    d = 24 * 32
    pmax = max(dims)
    means = rng.uniform(0.2, 0.8, size=(len(dims), d))
    bases = np.zeros((len(dims), d, pmax))
    for a, p in enumerate(dims):
        bases[a, :, :p] = np.linalg.qr(rng.normal(size=(d, p)))[0]
    stack = EigenspaceStack(means, bases, np.array(dims), dtype=np.float64)
    own = int(rng.integers(len(dims)))
    c = rng.normal(size=dims[own]) * scale
    x = means[own] + bases[own, :, :dims[own]] @ c + noise * rng.normal(size=d)
    res = robust_project(x, stack, rng)
    plain = bases[own, :, :dims[own]].T @ (x - means[own])
    tol = 1e-6 * (1 + np.abs(plain).max()) if noise == 0 else 5e-3 * (1 + np.abs(plain).max())
    np.testing.assert_allclose(res.coeffs[own, :dims[own]], plain, atol=tol)
    assert np.all(res.coeffs[own, dims[own]:] == 0)


# --------------------------------------------------------------------------- dataset reader

NAMES = st.sampled_from(["note", "lux", "région", "camera id", "q\"uote", "a,b"])
TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zs",
                                                                          "Zl", "Zp")),
               min_size=1, max_size=8)
FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def datasets(draw):
    n = draw(st.integers(1, 5))
    h, w = draw(st.integers(4, 10)), draw(st.integers(4, 14))
    dtype = draw(st.sampled_from([np.uint8, np.uint16]))
    colour = draw(st.booleans()) and dtype == np.uint8
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    shape = (n, h, w, 3) if colour else (n, h, w)
    imgs = rng.integers(0, np.iinfo(dtype).max + 1, size=shape).astype(dtype)
    if colour:       # grey content in three equal channels: conversion is exact
        imgs[..., 1] = imgs[..., 0]
        imgs[..., 2] = imgs[..., 0]

    def maybe_rows(k):
        return draw(st.one_of(st.none(), st.lists(st.lists(FINITE, min_size=k, max_size=k),
                                                  min_size=n, max_size=n)))

    extra_names = draw(st.lists(NAMES, max_size=2, unique=True))
    return dict(
        images=imgs, poses=maybe_rows(3), odometry=maybe_rows(3),
        t=draw(st.one_of(st.none(), st.lists(FINITE, min_size=n, max_size=n))),
        split=draw(st.one_of(st.none(), st.lists(st.sampled_from(["train", "test"]),
                                                 min_size=n, max_size=n))),
        extra_columns={k: draw(st.lists(TEXT, min_size=n, max_size=n)) for k in extra_names},
    )


@SETTINGS
@given(spec=datasets())
def test_reader_round_trips_valid_datasets(spec):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ds"
        write_dataset(out, **spec)
        ds = read_dataset(out, size=None)
    imgs = spec["images"]
    top = np.iinfo(imgs.dtype).max
    grey = imgs[..., 0] if imgs.ndim == 4 else imgs
    np.testing.assert_allclose(ds.images, grey / top, atol=1e-6)
    assert ds.raw_shape == grey.shape[1:] and len(ds) == len(imgs)
    for key, got in (("poses", ds.poses), ("odometry", ds.odometry), ("t", ds.t)):
        if spec[key] is None:
            assert got is None
        else:
            np.testing.assert_array_equal(got, np.asarray(spec[key], float))
    want_split = spec["split"] or ["train"] * len(imgs)
    assert list(ds.split) == want_split
    for k, v in spec["extra_columns"].items():
        assert ds.columns[k] == v


def _valid_dataset(root: Path, seed: int, fmt: str) -> Path:
    rng = np.random.default_rng(seed)
    imgs = (rng.random((4, 8, 16)) * 255).astype(np.uint8)
    return write_dataset(root / "ds", imgs, poses=rng.normal(size=(4, 3)),
                         odometry=rng.normal(size=(4, 3)), split=["train", "train", "test",
                                                                  "test"],
                         extra_columns={"note": ["a", "b", "c", "d"]}, image_format=fmt)


def _read_or_refuse(root: Path) -> bool:
    """True if read, False if refused with HierlocError; any other exception fails."""
    try:
        ds = read_dataset(root, size=(8, 16))
    except HierlocError as exc:
        assert "\n" not in str(exc)
        return False
    assert ds.images.dtype == np.float32 and np.all(np.isfinite(ds.images))
    assert ds.images.min() >= 0 and ds.images.max() <= 1 and len(ds) == ds.images.shape[0]
    return True


@SETTINGS
@given(seed=st.integers(0, 1000), fmt=st.sampled_from(["png", "jpg"]), which=st.integers(0, 3),
       data=st.data())
def test_reader_refuses_truncated_images(seed, fmt, which, data):
    with tempfile.TemporaryDirectory() as tmp:
        root = _valid_dataset(Path(tmp), seed, fmt)
        p = root / "images" / f"{which:06d}.{fmt}"
        raw = p.read_bytes()
        p.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
        assert not _read_or_refuse(root)


@SETTINGS
@given(seed=st.integers(0, 1000), fmt=st.sampled_from(["png", "jpg"]), which=st.integers(0, 3),
       data=st.data())
def test_reader_meets_flipped_bits_with_hierloc_error_only(seed, fmt, which, data):
    with tempfile.TemporaryDirectory() as tmp:
        root = _valid_dataset(Path(tmp), seed, fmt)
        p = root / "images" / f"{which:06d}.{fmt}"
        raw = bytearray(p.read_bytes())
        where = data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=3,
                                   unique=True))          # distinct bytes: flips never cancel
        for i in where:
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        p.write_bytes(bytes(raw))
        read = _read_or_refuse(root)
        if fmt == "png":       # chunk CRCs and zlib's check cover every byte of a PNG
            assert not read
        # a JPEG's entropy-coded data carries no checksum: a flip there may decode silently


CSV_EDITS = st.sampled_from(["delete", "insert", "truncate", "duplicate_line", "drop_line",
                             "swap_lines"])
NASTY = st.sampled_from([",", '"', "\n", "\r", "x", "\x00", "é", "n", "a", "i", "-", ".", " ",
                         "\ufeff", "e9", "nan", "inf"])


@SETTINGS
@given(seed=st.integers(0, 1000), edits=st.lists(st.tuples(CSV_EDITS, NASTY, st.integers(0,
                                                                                       10**6)),
                                                 min_size=1, max_size=4))
def test_reader_meets_csv_edits_with_hierloc_error_only(seed, edits):
    with tempfile.TemporaryDirectory() as tmp:
        root = _valid_dataset(Path(tmp), seed, "png")
        csv = root / "frames.csv"
        text = csv.read_text()
        for op, s, pos in edits:
            lines = text.split("\n")
            i, j = pos % max(len(text), 1), pos % len(lines)
            if op == "delete":
                text = text[:i] + text[i + 1:]
            elif op == "insert":
                text = text[:i] + s + text[i:]
            elif op == "truncate":
                text = text[:i]
            elif op == "duplicate_line":
                text = "\n".join(lines[:j + 1] + lines[j:])
            elif op == "drop_line":
                text = "\n".join(lines[:j] + lines[j + 1:])
            else:
                k = (j + 1) % len(lines)
                lines[j], lines[k] = lines[k], lines[j]
                text = "\n".join(lines)
        csv.write_text(text, encoding="utf-8")
        _read_or_refuse(root)


def test_corrupt_image_does_not_reach_stderr(tmp_path, capfd):
    """libpng's own complaint about a damaged file is captured, not printed."""
    root = _valid_dataset(tmp_path, 0, "png")
    p = root / "images" / "000001.png"
    raw = bytearray(p.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    p.write_bytes(bytes(raw))
    with pytest.raises(HierlocError, match=r"row 1 .*cannot read image"):
        read_dataset(root)
    assert capfd.readouterr().err == ""
    assert cv2.imread(str(root / "images" / "000000.png")) is not None


@SETTINGS
@given(data=st.data())
def test_model_loader_meets_damage_with_hierloc_error_only(data):
    """Random truncations and bit flips of a model file: HierlocError, or (a flip in bytes no
    reader uses, e.g. a zip time stamp) the very same verified model."""
    from hierloc.hmap import HierarchicalMap
    from tests.test_hmap import planted_map

    with tempfile.TemporaryDirectory() as tmp:
        good = planted_map().save(Path(tmp) / "m.hmap")
        raw = bytearray(good.read_bytes())
        if data.draw(st.booleans()):
            raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
        else:
            for i in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=4,
                                        unique=True)):
                raw[i] ^= 1 << data.draw(st.integers(0, 7))
        bad = Path(tmp) / "bad.hmap"
        bad.write_bytes(bytes(raw))
        try:
            m = HierarchicalMap.load(bad)
        except HierlocError as exc:
            assert "bad.hmap" in str(exc) and "\n" not in str(exc)
            return
        ref = HierarchicalMap.load(good)
        for (k, a), (k2, b) in zip(m._arrays().items(), ref._arrays().items(), strict=True):
            assert k == k2
            np.testing.assert_array_equal(a, b)
