"""The one angle convention (hierloc.angles): wrap_angle to [-pi, pi), wrap_shift to (-W/2, W/2]."""

import math
from fractions import Fraction

import numpy as np
import pytest

from hierloc.angles import wrap_angle, wrap_shift

TAU = 2 * np.pi


def test_wrap_angle_range_at_the_boundaries():
    edges = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi, np.nextafter(np.pi, 0),
                      np.nextafter(-np.pi, 0), np.nextafter(np.pi, 4), np.nextafter(-np.pi, -4),
                      0.0, -0.0, TAU, -TAU, 1e6 * np.pi, -1e6 * np.pi - 1e-3])
    out = wrap_angle(edges)
    assert np.all(out >= -np.pi) and np.all(out < np.pi)
    assert wrap_angle(np.pi) == -np.pi                  # the half turn is -pi, never +pi
    assert wrap_angle(-np.pi) == -np.pi
    assert wrap_angle(TAU) == 0.0
    assert wrap_angle(np.nextafter(-np.pi, 0)) == np.nextafter(-np.pi, 0)


def test_wrap_angle_against_the_nearest_turn():
    """wrap_angle(a) is a minus the whole turns that bring it nearest to 0: a reference from
    math.remainder (IEEE remainder, exact), shifted where it lands on +pi."""
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.uniform(-60, 60, 500), rng.uniform(-1e4, 1e4, 100)])
    ref = np.array([math.remainder(x, TAU) for x in a])
    ref[ref >= np.pi] -= TAU
    np.testing.assert_allclose(wrap_angle(a), ref, atol=1e-11)
    k = (a - wrap_angle(a)) / TAU                      # whole turns removed
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_wrap_angle_is_the_simulators_formula_bit_for_bit():
    """Datasets written by the simulator depend on this exact expression."""
    import hierloc.sim
    from hierloc.sim import paths

    rng = np.random.default_rng(1)
    a = rng.normal(0, 10, 1000)
    assert np.array_equal(wrap_angle(a), (a + np.pi) % (2 * np.pi) - np.pi)
    assert paths.wrap_angle is wrap_angle and hierloc.sim.wrap_angle is wrap_angle


def _shift_ref(s: float, w: int) -> float:
    """(-W/2, W/2] by exact rational arithmetic: s - W * ceil((s - W/2) / W)."""
    q = Fraction(s)
    half = Fraction(w, 2)
    return float(q - w * math.ceil((q - half) / w))


@pytest.mark.parametrize("w", [96, 192, 45])
def test_wrap_shift_against_exact_arithmetic(w):
    rng = np.random.default_rng(w)
    s = np.concatenate([np.arange(-2 * w, 2 * w + 1, 0.5), rng.uniform(-5 * w, 5 * w, 300)])
    got = wrap_shift(s, w)
    ref = np.array([_shift_ref(float(x), w) for x in s])
    np.testing.assert_allclose(got, ref, atol=1e-9)
    assert np.all(got > -w / 2) and np.all(got <= w / 2)
    # whole and half columns are exact, the half turn keeps its + sign
    grid = np.arange(-2 * w, 2 * w + 1, 0.5)
    np.testing.assert_array_equal(wrap_shift(grid, w), [_shift_ref(float(x), w) for x in grid])
    assert wrap_shift(w / 2, w) == w / 2 and wrap_shift(-w / 2, w) == w / 2
    near = np.array([np.nextafter(h, d) for h in (w / 2, -w / 2, 1.5 * w, -1.5 * w)
                     for d in (-np.inf, np.inf)])
    got = wrap_shift(near, w)
    assert np.all(got > -w / 2) and np.all(got <= w / 2)
    on_circle = np.abs(np.angle(np.exp(2j * np.pi * (got - near) / w)))
    assert np.all(on_circle < 1e-12)


def test_scalar_and_vector_inputs():
    assert type(wrap_angle(4.0)) is float and type(wrap_angle(np.float32(4.0))) is float
    assert type(wrap_angle(3)) is float
    assert type(wrap_shift(100, 96)) is float
    a = np.array([[0.5, 7.0], [-7.0, 100.0]])
    out = wrap_angle(a)
    assert out.shape == (2, 2) and out.dtype == np.float64
    assert np.array_equal(out, [[wrap_angle(x) for x in row] for row in a])
    assert np.array_equal(wrap_angle([0.5, 7.0]), wrap_angle(np.array([0.5, 7.0])))
    s = np.array([[-100.25, 48.0], [49.0, 0.0]])
    assert np.array_equal(wrap_shift(s, 96), [[wrap_shift(x, 96) for x in row] for row in s])
    assert wrap_shift(np.array(49.0), 96) == -47.0       # a 0-d array is a scalar
