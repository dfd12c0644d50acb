"""bbt.engine.geometry: the angle wrap and the half-plane description of convex polygons."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bbt.engine.geometry import wrap_angle

TWO_PI = 2.0 * math.pi


def reference_wrap(x: float) -> float:
    """Independent formula: IEEE remainder (exact) into [-pi, pi], then +pi -> -pi."""
    r = math.remainder(x, TWO_PI)
    return r - TWO_PI if r >= math.pi else r


@pytest.mark.parametrize("x, expected", [
    (math.pi, -math.pi),                  # the convention at the edge: +pi -> -pi
    (-math.pi, -math.pi),                 # -pi stays
    (3 * math.pi, -math.pi),
    (-3 * math.pi, -math.pi),
    (0.0, 0.0), (TWO_PI, 0.0), (-TWO_PI, 0.0), (4 * TWO_PI, 0.0), (-7 * TWO_PI, 0.0),
    (np.nextafter(-math.pi, -np.inf), -math.pi),   # np.mod rounds up to 2 pi here
])
def test_wrap_edge_cases(x, expected):
    got = wrap_angle(x)
    assert isinstance(got, float)
    assert got == pytest.approx(expected, abs=1e-12)
    assert -math.pi <= got < math.pi


def test_wrap_agrees_with_remainder_on_many_values():
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.uniform(-10, 10, 2000),
        rng.uniform(-1e6, 1e6, 2000),
        np.arange(-50, 51) * math.pi,                          # every multiple of pi
        np.arange(-50, 51) * math.pi + 1e-15,
        np.arange(-50, 51) * math.pi - 1e-15,
        [1e12, -1e12, 1e-300, -1e-300],
    ])
    got = wrap_angle(x)
    assert isinstance(got, np.ndarray) and got.shape == x.shape
    assert np.all(got >= -math.pi) and np.all(got < math.pi)
    ref = np.array([reference_wrap(v) for v in x])
    # the same angle: the difference is a multiple of 2 pi, zero up to the rounding of x + pi
    d = np.abs(got - ref)
    d = np.minimum(d, np.abs(d - TWO_PI))
    assert np.all(d <= 8 * np.spacing(np.maximum(np.abs(x), math.pi)))


def test_wrap_keeps_shape_and_takes_lists():
    a = np.array([[math.pi, -math.pi], [7.0, -7.0]])
    out = wrap_angle(a)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, [[-math.pi, -math.pi], [7 - TWO_PI, TWO_PI - 7]],
                               atol=1e-15)
    assert wrap_angle([0.5]).shape == (1,)
    assert isinstance(wrap_angle(np.float64(1.0)), float)

