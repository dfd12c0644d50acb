"""Tests of bbt.engine.environment against brute-force shapely checks."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point

from bbt.engine.environment import Environment, EnvironmentSpecError, box, polygon

BOUNDS = [[-1.0, 11.0], [-2.0, 10.0]]
BOX_A = box(1.0, 1.0, 3.0, 2.5)
BOX_B = box(6.0, 0.0, 7.0, 6.0)
HEXAGON = polygon([(8.0, 7.0), (9.0, 6.2), (10.0, 7.0), (10.0, 8.0), (9.0, 8.7), (8.0, 8.0)])
TRIANGLE = polygon([(2.0, 5.0), (4.5, 4.0), (3.0, 8.0)])
L_SHAPE = polygon([(4.0, 7.0), (7.0, 7.0), (7.0, 7.8), (4.8, 7.8), (4.8, 9.5), (4.0, 9.5)])
RING = shapely.Polygon(
    [(0.0, 3.0), (1.8, 3.0), (1.8, 4.8), (0.0, 4.8)],
    holes=[[(0.5, 3.5), (1.3, 3.5), (1.3, 4.3), (0.5, 4.3)]],
)

SHAPES = {
    "boxes": [BOX_A, BOX_B],
    "convex": [HEXAGON, TRIANGLE],
    "nonconvex": [L_SHAPE, RING],
    "mixed": [BOX_A, BOX_B, HEXAGON, TRIANGLE, L_SHAPE, RING],
    "none": [],
}
_MIXED = Environment(BOUNDS, SHAPES["mixed"])


def brute_collision(env: Environment, pts: np.ndarray) -> np.ndarray:
    (x0, x1), (y0, y1) = env.bounds
    out = []
    for x, y in pts:
        outside = not (x0 < x < x1 and y0 < y < y1)
        out.append(outside or any(Point(x, y).intersects(o) for o in env.obstacles))
    return np.array(out, dtype=bool)


def brute_clearance(env: Environment, pts: np.ndarray) -> np.ndarray:
    (x0, x1), (y0, y1) = env.bounds
    walls = shapely.box(x0, y0, x1, y1).exterior
    hit = brute_collision(env, pts)
    out = []
    for (x, y), h in zip(pts, hit, strict=True):
        if h:
            out.append(0.0)
            continue
        q = Point(x, y)
        out.append(min([walls.distance(q)] + [o.distance(q) for o in env.obstacles]))
    return np.array(out)


@pytest.fixture(params=sorted(SHAPES))
def env(request) -> Environment:
    return Environment(BOUNDS, SHAPES[request.param])


# ---------------------------------------------------------------------------- construction
def test_convexity_classification():
    env = Environment(BOUNDS, SHAPES["mixed"])
    assert env.convex == (True, True, True, True, False, False)
    assert list(env._box_idx) == [0, 1]


@pytest.mark.parametrize(
    "bounds",
    [[[0, 1]], [[0, 0], [0, 1]], [[1, 0], [0, 1]], [[0, np.inf], [0, 1]], [[0, np.nan], [0, 1]]],
)
def test_bad_bounds(bounds):
    with pytest.raises(EnvironmentSpecError):
        Environment(bounds)


def test_bad_polygons_and_stds():
    bowtie = shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)])
    with pytest.raises(EnvironmentSpecError, match="valid"):
        Environment(BOUNDS, [bowtie])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, [shapely.Polygon()])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, [shapely.Polygon([(0, 0), (1, 1), (2, 2)])])  # zero area
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, [shapely.Point(0, 0).buffer(1).boundary])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, regions=[(BOX_A, 0.0)])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, regions=[(BOX_A, -1.0)])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, regions=[BOX_A])
    with pytest.raises(EnvironmentSpecError):
        Environment(BOUNDS, default_noise_std=np.inf)
    with pytest.raises(EnvironmentSpecError):
        box(1, 0, 0, 1)
    with pytest.raises(EnvironmentSpecError):
        polygon([(0, 0), (1, 1)])
    assert issubclass(EnvironmentSpecError, ValueError)


# ---------------------------------------------------------------------------- in_collision
def test_in_collision_matches_brute_force(env):
    rng = np.random.default_rng(1)
    pts = rng.uniform([-2.0, -3.0], [12.0, 11.0], size=(4000, 2))
    # Also points concentrated near the obstacles, where the tests are decided.
    near = [rng.uniform(o.bounds[:2], o.bounds[2:], size=(500, 2)) for o in env.obstacles]
    pts = np.concatenate([pts, *near])
    np.testing.assert_array_equal(env.in_collision(pts), brute_collision(env, pts))


def test_in_collision_boundaries_count():
    env = Environment(BOUNDS, SHAPES["mixed"])
    on_boundary = np.array(
        [
            [1.0, 1.0],  # box corner
            [2.0, 2.5],  # box edge
            [6.0, 3.0],
            [9.0, 6.2],  # hexagon vertex
            [10.0, 7.5],  # hexagon edge
            [4.8, 8.5],  # inner edge of the L
            [4.8, 7.8],  # reflex vertex of the L
            [0.9, 3.5],  # hole boundary
            [-1.0, 0.0],  # bounds
            [11.0, 0.0],
            [0.0, -2.0],
            [0.0, 10.0],
        ]
    )
    assert env.in_collision(on_boundary).all()
    assert not env.in_collision(np.array([[0.9, 3.9], [5.5, 8.5]])).any()  # hole, notch of L


def test_in_collision_shapes_and_nonfinite():
    env = Environment(BOUNDS, SHAPES["mixed"])
    rng = np.random.default_rng(2)
    pts = rng.uniform(-2, 12, size=(3, 5, 7, 2))
    res = env.in_collision(pts)
    assert res.shape == (3, 5, 7) and res.dtype == bool
    np.testing.assert_array_equal(res.reshape(-1), env.in_collision(pts.reshape(-1, 2)))
    assert env.in_collision(np.array([0.0, 0.0])).shape == ()
    assert env.in_collision(np.zeros((0, 2))).shape == (0,)
    assert env.in_collision(np.array([[np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.0]])).all()
    with pytest.raises(ValueError):
        env.in_collision(np.zeros((4, 3)))


def test_in_collision_large_input_chunking():
    env = Environment(BOUNDS, SHAPES["mixed"])
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 12, size=(50_000, 2))
    full = env.in_collision(pts)
    parts = np.concatenate([env.in_collision(pts[i : i + 777]) for i in range(0, len(pts), 777)])
    np.testing.assert_array_equal(full, parts)
    sub = rng.choice(len(pts), 1500, replace=False)
    np.testing.assert_array_equal(full[sub], brute_collision(env, pts[sub]))


@settings(max_examples=200, derandomize=True, deadline=None)
@given(
    x=st.floats(-2.0, 12.0, allow_nan=False),
    y=st.floats(-3.0, 11.0, allow_nan=False),
)
def test_in_collision_property(x, y):
    env = _MIXED
    pt = np.array([[x, y]])
    assert bool(env.in_collision(pt)[0]) == bool(brute_collision(env, pt)[0])


# ---------------------------------------------------------------------------- halfplanes
def test_obstacle_halfplanes_describe_hulls():
    env = _MIXED
    rng = np.random.default_rng(4)
    pts = rng.uniform(-2, 12, size=(3000, 2))
    assert len(env.obstacle_halfplanes) == len(env.obstacles)
    for (a, b), obs in zip(env.obstacle_halfplanes, env.obstacles, strict=True):
        assert a.ndim == 2 and a.shape[1] == 2 and b.shape == (a.shape[0],)
        np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)
        hull = obs.convex_hull
        verts = np.asarray(hull.exterior.coords)
        assert (verts @ a.T <= b + 1e-12).all()  # hull inside every half-plane
        inside = (pts @ a.T <= b).all(axis=1)
        np.testing.assert_array_equal(inside, shapely.intersects_xy(hull, pts[:, 0], pts[:, 1]))
    a, b = env.obstacle_halfplanes[0]  # BOX_A: 4 axis faces
    assert a.shape == (4, 2)


def test_wall_halfplanes():
    env = _MIXED
    walls = env.wall_halfplanes
    assert len(walls) == 4
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3, 13, size=(2000, 2))
    outside = np.zeros(len(pts), dtype=bool)
    for a, b in walls:
        assert a.shape == (1, 2) and b.shape == (1,)
        outside |= (pts @ a.T <= b).all(axis=1)
    (x0, x1), (y0, y1) = env.bounds
    expect = ~((pts[:, 0] > x0) & (pts[:, 0] < x1) & (pts[:, 1] > y0) & (pts[:, 1] < y1))
    np.testing.assert_array_equal(outside, expect)


# ---------------------------------------------------------------------------- path_free
def test_path_free_corner_clip():
    env = Environment([[-5, 5], [-5, 5]], [box(0, 0, 1, 1)])
    # Both endpoints free, the segment x + y = 0.1 cuts the corner (0, 0) of the box.
    seg = np.array([[-0.5, 0.6], [0.6, -0.5]])
    assert not env.in_collision(seg).any()
    assert not env.path_free(seg)
    # Same clip inside a longer polyline whose vertices are all free.
    poly = np.array([[-3.0, 0.6], [-0.5, 0.6], [0.6, -0.5], [0.6, -3.0]])
    assert not env.in_collision(poly).any()
    assert not env.path_free(poly)
    # Just missing the corner: free.
    assert env.path_free(np.array([[-0.5, 0.4], [0.4, -0.5]]))
    # Touching the corner counts as a collision.
    assert not env.path_free(np.array([[-1.0, 1.0], [1.0, -1.0]]))


def test_path_free_polylines():
    env = _MIXED
    assert env.path_free(np.array([[0.0, 0.0], [5.0, 0.5], [5.5, 6.5]]))
    assert not env.path_free(np.array([[0.0, 0.0], [5.0, 0.5], [8.0, 0.5]]))  # through BOX_B
    # Through the notch of the L without touching it.
    assert env.path_free(np.array([[5.5, 9.8], [5.5, 8.2], [7.5, 8.2]]))
    assert not env.path_free(np.array([[5.5, 8.2], [4.5, 8.2]]))  # into the L
    # Inside the hole of RING is free, but getting out is not.
    assert env.path_free(np.array([[0.8, 3.8], [1.0, 4.0]]))
    assert not env.path_free(np.array([[0.8, 3.8], [0.8, 2.5]]))
    # Through the hexagon's slanted face.
    assert not env.path_free(np.array([[7.5, 6.0], [9.5, 7.5]]))


def test_path_free_bounds_and_single_points():
    env = _MIXED
    assert not env.path_free(np.array([[0.0, 0.0], [-1.5, 0.0]]))  # leaves the bounds
    assert not env.path_free(np.array([[0.0, 0.0], [-1.0, 0.0]]))  # reaches the wall
    assert not env.path_free(np.array([[0.0, 0.0], [12.0, 0.0], [0.0, 0.5]]))
    assert env.path_free(np.array([[0.0, 0.0]]))
    assert env.path_free(np.array([0.0, 0.0]))
    assert not env.path_free(np.array([[2.0, 2.0]]))
    assert not env.path_free(np.array([[-3.0, 0.0]]))
    assert env.path_free(np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.0]]))  # repeated vertex
    assert not env.path_free(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    assert Environment(BOUNDS).path_free(np.array([[0.0, 0.0], [10.0, 9.0]]))
    with pytest.raises(ValueError):
        env.path_free(np.zeros((0, 2)))


def test_path_free_agrees_with_shapely_on_random_segments():
    env = _MIXED
    rng = np.random.default_rng(6)
    (x0, x1), (y0, y1) = env.bounds
    union = shapely.union_all(env.obstacles)
    for _ in range(300):
        seg = rng.uniform([x0 - 0.5, y0 - 0.5], [x1 + 0.5, y1 + 0.5], size=(2, 2))
        line = shapely.LineString(seg)
        expect = shapely.box(x0, y0, x1, y1).contains_properly(line) and not line.intersects(union)
        assert env.path_free(seg) == expect


# ---------------------------------------------------------------------------- clearance
def test_clearance_matches_brute_force(env):
    rng = np.random.default_rng(7)
    pts = rng.uniform([-2.0, -3.0], [12.0, 11.0], size=(1500, 2))
    np.testing.assert_allclose(
        env.clearance(pts), brute_clearance(env, pts), rtol=1e-12, atol=1e-12
    )


def test_clearance_specifics():
    env = Environment([[0, 10], [0, 10]], [box(4, 4, 6, 6)])
    np.testing.assert_allclose(
        env.clearance(np.array([[1.0, 5.0], [3.0, 5.0], [5.0, 5.0], [-1.0, 5.0], [3.0, 3.0]])),
        [1.0, 1.0, 0.0, 0.0, np.sqrt(2.0)],
    )
    assert env.clearance(np.zeros((0, 2))).shape == (0,)
    assert env.clearance(np.array([[np.nan, 1.0]]))[0] == 0.0
    assert env.clearance(np.ones((2, 3, 2))).shape == (2, 3)
    # Clearance is a safe radius: a disk of that radius around a free point is free.
    rng = np.random.default_rng(8)
    env = _MIXED
    pts = rng.uniform(-1, 11, size=(300, 2))
    clr = env.clearance(pts)
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    circle = np.column_stack([np.cos(ang), np.sin(ang)])
    ring = pts[:, None, :] + 0.999 * clr[:, None, None] * circle
    assert not env.in_collision(ring[clr > 0]).any()


# ---------------------------------------------------------------------------- sensing_std
def test_sensing_std_overlapping_regions():
    env = Environment(
        [[0, 10], [0, 10]],
        regions=[(box(0, 0, 5, 5), 0.3), (box(3, 3, 8, 8), 0.1), (box(4, 0, 9, 2), 2.0)],
        default_noise_std=1.5,
    )
    pts = np.array([[1, 1], [4, 4], [7, 7], [9.5, 9.5], [6, 1], [4.5, 1], [5, 5], [3, 3]])
    np.testing.assert_allclose(env.sensing_std(pts), [0.3, 0.1, 0.1, 1.5, 2.0, 0.3, 0.1, 0.1])
    assert Environment([[0, 1], [0, 1]], default_noise_std=0.7).sensing_std(
        np.zeros((3, 4, 2))
    ).shape == (3, 4)


def test_sensing_std_brute_force():
    regions = [(HEXAGON, 0.2), (L_SHAPE, 0.05), (box(0, 0, 9, 7), 0.5)]
    env = Environment(BOUNDS, regions=regions, default_noise_std=3.0)
    rng = np.random.default_rng(9)
    pts = rng.uniform(-1, 11, size=(800, 2))
    expect = [min([s for g, s in regions if Point(p).intersects(g)], default=3.0) for p in pts]
    np.testing.assert_allclose(env.sensing_std(pts), expect)


def test_sensing_depth_is_measured_in_the_region_that_sets_the_noise():
    """sensing_depth and sensing_std share one rule: the first smallest-noise region."""
    regions = [(HEXAGON, 0.2), (L_SHAPE, 0.05), (box(0, 0, 9, 7), 0.5), (box(0, 0, 3, 3), 0.05)]
    env = Environment(BOUNDS, regions=regions, default_noise_std=3.0)
    pts = np.random.default_rng(11).uniform(-1, 11, size=(800, 2))
    expect = []
    for p in pts:
        inside = [(s, i) for i, (g, s) in enumerate(regions) if Point(p).intersects(g)]
        if not inside:
            expect.append(0.0)
            continue
        _, i = min(inside)                     # smallest noise, then the first such region
        expect.append(regions[i][0].exterior.distance(Point(p)))
    np.testing.assert_allclose(env.sensing_depth(pts), expect, rtol=0, atol=1e-12)
    assert env.sensing_depth(np.zeros((2, 3, 2))).shape == (2, 3)


# ---------------------------------------------------------------------------- sampling
def test_sample_free():
    env = _MIXED
    a = env.sample_free(500, np.random.default_rng(10))
    b = env.sample_free(500, np.random.default_rng(10))
    assert a.shape == (500, 2)
    np.testing.assert_array_equal(a, b)
    assert not env.in_collision(a).any()
    blocked = Environment([[0, 1], [0, 1]], [box(-1, -1, 2, 2)])
    with pytest.raises(RuntimeError):
        blocked.sample_free(3, np.random.default_rng(0), max_rounds=5)


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
def test_compiled_box_clearance_equals_shapely(monkeypatch):
    """The compiled clearance of box-only maps against the shapely distance path, including
    points in boxes, on and outside the bounds, and non-finite points."""
    from bbt.engine import kernels as _kernels

    env = Environment([[0.0, 10.0], [0.0, 8.0]],
                      [box(1.0, 1.0, 3.0, 2.0), box(5.0, 0.0, 6.0, 5.0), box(2.5, 4.0, 9.0, 4.5)])
    rng = np.random.default_rng(3)
    P = rng.uniform(-1.0, 11.0, (5000, 2))
    P[:4] = [[np.nan, 1.0], [1.0, np.inf], [0.0, 3.0], [3.0, 2.0]]
    fast = env.clearance(P)
    monkeypatch.setattr(_kernels, "box_clearance", lambda *a: None)
    slow = env.clearance(P)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fast == 0, slow == 0)
    assert (slow == 0).sum() > 500 and (slow > 0.5).sum() > 500


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
def test_compiled_paths_free_equals_shapely(monkeypatch):
    """Box maps: the compiled segment test against shapely's exact predicate, on random
    polylines and on polylines that touch a box exactly (edge, corner, lone point)."""
    from bbt.engine import kernels as _kernels

    env = Environment([[0.0, 10.0], [0.0, 8.0]],
                      [box(1.0, 1.0, 3.0, 2.0), box(5.0, 0.0, 6.0, 5.0), box(2.5, 4.0, 9.0, 4.5)])
    rng = np.random.default_rng(4)
    polys = []
    for _ in range(4000):
        k = int(rng.integers(1, 7))
        p = rng.uniform(0.5, 9.5, 2) + rng.normal(0.0, 0.8, (k, 2))
        if rng.random() < 0.15:
            p = np.repeat(p[:1], k, axis=0)
        polys.append(p)
    polys += [np.array([[0.5, 2.0], [4.0, 2.0]]),      # along a box's top edge
              np.array([[0.5, 0.5], [1.0, 1.0]]),      # ends at a corner
              np.array([[3.0, 2.0]]),                   # lone point on a corner
              np.array([[3.5, 3.0], [3.5, 3.9999]]),   # stops just short
              np.array([[0.5, 3.0], [3.0, 2.0], [3.0, 2.0], [4.0, 3.0]])]  # vertex at corner
    fast = env.paths_free(polys)
    monkeypatch.setattr(_kernels, "polylines_hit_boxes", lambda *a: None)
    slow = env.paths_free(polys)
    np.testing.assert_array_equal(fast, slow)
    np.testing.assert_array_equal(slow, [env.path_free(p) for p in polys])
    assert fast[-5:].tolist() == [False, False, False, True, False]
    assert 0.2 < fast.mean() < 0.9
