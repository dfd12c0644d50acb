"""bbt.engine.geometry: the angle wrap and the half-plane description of convex polygons."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from bbt.engine.geometry import convex_halfplanes, wrap_angle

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


POLYGONS = {
    "box": shapely.box(0.0, 0.0, 2.0, 1.0),
    "clockwise triangle": Polygon([(0, 0), (0, 3), (2, 0)]),
    "hexagon": Polygon([(math.cos(t), math.sin(t)) for t in np.arange(6) * math.pi / 3]),
    "slanted quad": Polygon([(1, 0), (4, 1), (3, 4), (-1, 2)]),
    "repeated and collinear vertices": Polygon([(0, 0), (1, 0), (1, 0), (2, 0), (2, 2), (0, 2)]),
    "non-convex (hull used)": Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]),
}


@pytest.mark.parametrize("name", list(POLYGONS))
def test_halfplanes_agree_with_shapely(name):
    poly = POLYGONS[name]
    hull = poly.convex_hull
    a, b = convex_halfplanes(poly)
    assert a.shape == (b.shape[0], 2) and b.shape[0] >= 3
    np.testing.assert_allclose(np.hypot(a[:, 0], a[:, 1]), 1.0, rtol=1e-15)
    # every vertex of the hull lies on or inside every face, on the boundary of at least two
    v = np.asarray(hull.exterior.coords)[:-1]
    s = v @ a.T - b
    assert np.all(s <= 1e-12)
    assert np.all((np.abs(s) <= 1e-12).sum(axis=1) >= 2)
    # points inside / outside: same answer as shapely (away from the boundary)
    lo, hi = np.array(hull.bounds[:2]) - 1, np.array(hull.bounds[2:]) + 1
    p = np.random.default_rng(1).uniform(lo, hi, size=(4000, 2))
    dist = shapely.distance(hull.boundary, shapely.points(p))
    p = p[dist > 1e-9]
    inside = np.all(p @ a.T <= b, axis=1)
    np.testing.assert_array_equal(inside, shapely.contains_xy(hull, p[:, 0], p[:, 1]))
    assert inside.any() and not inside.all()


def test_halfplanes_of_a_box_are_the_axis_faces():
    a, b = convex_halfplanes(shapely.box(1.0, 2.0, 3.0, 5.0))
    faces = sorted(zip(map(tuple, np.round(a, 12)), b, strict=True))
    assert faces == [((-1.0, 0.0), -1.0), ((0.0, -1.0), -2.0), ((0.0, 1.0), 5.0),
                     ((1.0, 0.0), 3.0)]
