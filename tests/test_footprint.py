"""A robot with a size: ``[robot] radius`` plans in the configuration space of the disc's
centre (Environment.for_robot_radius), checked against brute force and Gaussian tails."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from scipy.stats import norm

from bbt.api import plan
from bbt.apps.config import ConfigError, load_problem
from bbt.engine.environment import Environment, box
from bbt.plugins.chance import GaussianBoundChance, MonteCarloChance

ENV1 = Path(__file__).resolve().parents[1] / "experiments" / "double_integrator_env1.toml"
WALL = box(10.0, 0.0, 12.0, 20.0)
R = 0.3


def test_grown_box_is_the_chebyshev_neighbourhood_brute_force():
    """A mitre-grown box holds exactly the points within L-infinity distance r of the box,
    so it contains every point within Euclidean distance r (the disc's true Minkowski sum)
    and nothing beyond r * sqrt(2)."""
    env = Environment([[0, 20], [0, 20]], [box(5, 5, 8, 9)]).for_robot_radius(R)
    assert env.robot_radius == R and env.workspace is not None
    rng = np.random.default_rng(0)
    pts = rng.uniform([3.5, 3.5], [9.5, 10.5], (20000, 2))
    hit = env.in_collision(pts)
    dx = np.maximum(np.maximum(5 - pts[:, 0], pts[:, 0] - 8), 0)
    dy = np.maximum(np.maximum(5 - pts[:, 1], pts[:, 1] - 9), 0)
    cheb, eucl = np.maximum(dx, dy), np.hypot(dx, dy)
    np.testing.assert_array_equal(hit, cheb <= R)
    assert hit[eucl <= R].all() and not hit[eucl > R * math.sqrt(2)].any()
    # the grown box is still a box: the compiled box paths serve it
    assert env._box_idx.size == 1
    # the bounds shrink by r: a centre closer than r to the map's edge collides
    assert env.in_collision(np.array([[0.2, 10.0], [0.31, 10.0]])).tolist() == [True, False]


def test_grown_polygon_contains_the_minkowski_sum():
    tri = shapely.Polygon([(5, 5), (9, 5), (6, 8)])
    env = Environment([[0, 20], [0, 20]], [tri]).for_robot_radius(R)
    rng = np.random.default_rng(1)
    pts = rng.uniform(3, 11, (20000, 2))
    dist = shapely.distance(tri, shapely.points(pts))
    assert env.in_collision(pts)[dist <= R].all()           # conservative everywhere
    along = (dist > 1e-9) & (dist <= R) | (dist > 3 * R)     # faces: exact away from corners
    assert env.in_collision(pts)[dist > 3 * R].sum() == 0 and along.any()


@pytest.mark.parametrize("d", [0.5, 0.8, 1.2])
def test_chance_of_a_disc_near_a_wall_is_the_gaussian_tail(d):
    """Centre at distance d from the wall, position std s across it: the disc touches the
    wall with probability 1 - Phi((d - r) / s)."""
    env = Environment([[0, 20], [0, 20]], [WALL]).for_robot_radius(R)
    s = 0.4
    mean = np.array([[10.0 - d, 10.0]])
    cov = np.array([[[s * s, 0.0], [0.0, 0.01]]])
    exact = 1.0 - norm.cdf((d - R) / s)
    gb = GaussianBoundChance(env, 0.5).probabilities(mean, cov)[0]
    assert gb == pytest.approx(exact, rel=1e-9, abs=1e-12)
    n = 200_000
    mc = MonteCarloChance(env, 0.5, samples=n, seed=3).probabilities(mean, cov)[0]
    assert abs(mc - exact) < 5 * math.sqrt(exact * (1 - exact) / n) + 1e-6


def test_env1_with_a_robot_too_wide_for_the_gap_has_no_nominal_path(tmp_path):
    # env1's gap is 1.0 wide; a smaller start spread keeps the start itself feasible
    problem, method = load_problem(ENV1, ["robot.radius=0.6", "start.cov=[0.04, 0.04, 0.01, 0.01]",
                                          "start.est_cov=[0.04, 0.04, 0.01, 0.01]"])
    assert problem.environment.robot_radius == 0.6
    res = plan(problem, method, seed=0, max_samples=300)
    assert not res
    codes = [f["code"] for f in res.diagnosis.findings]
    assert "no_nominal_path" in codes


def test_env1_with_a_small_robot_keeps_its_clearance():
    problem, method = load_problem(ENV1, ["robot.radius=0.1"])
    res = plan(problem, method, seed=3)
    assert res
    ws = problem.environment.workspace
    d = shapely.distance(shapely.union_all(ws.obstacles),
                         shapely.points(res.path.states[:, :2]))
    assert d.min() >= 0.1 - 1e-9           # the nominal disc never meets an obstacle


def test_robot_errors_name_the_field():
    with pytest.raises(ConfigError, match="robot.radius: a robot of radius 6 does not fit"):
        load_problem(ENV1, ["robot.radius=6.0"])
    with pytest.raises(ConfigError, match="start.state: position .* the robot .* overlaps"):
        load_problem(ENV1, ["robot.radius=2.0"])     # the start is 1.77 from the wall
    with pytest.raises(ConfigError, match="robot.heading: the model has no angle"):
        load_problem(ENV1, ["robot.footprint=[[0, 0], [1, 0], [0, 1]]"])
