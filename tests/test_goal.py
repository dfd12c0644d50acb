"""Goal constraints: probability of ending inside a region, terminal covariance bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from bbt.engine.environment import box
from bbt.engine.goal import GoalConstraint


def exact_box_probability(mu, sx, sy, b):
    """P(N(mu, diag(sx^2, sy^2)) in box) = product of 1-D probabilities (independent axes)."""
    x0, y0, x1, y1 = b
    px = norm.cdf((x1 - mu[0]) / sx) - norm.cdf((x0 - mu[0]) / sx)
    py = norm.cdf((y1 - mu[1]) / sy) - norm.cdf((y0 - mu[1]) / sy)
    return px * py


@pytest.mark.parametrize("sx,sy", [(0.5, 0.5), (1.0, 0.3), (2.0, 2.0)])
def test_monte_carlo_and_bound_against_exact(sx, sy):
    b = (8.0, 8.0, 12.0, 11.0)
    mu = np.array([10.0, 9.5])
    P = np.diag([sx ** 2, sy ** 2])
    exact = exact_box_probability(mu, sx, sy, b)
    mc = GoalConstraint(region=box(*b), probability=0.5, samples=20000, seed=1)
    p = mc.probability_inside(mu, P)
    assert abs(p - exact) <= 4 * np.sqrt(exact * (1 - exact) / 20000) + 1e-12
    gb = GoalConstraint(region=box(*b), probability=0.5, method="gaussian_bound")
    lower = gb.probability_inside(mu, P)
    assert lower <= exact + 1e-12
    # Boole: 1 - sum of the four one-sided tails
    tails = (norm.cdf((8 - 10) / sx) + norm.sf((12 - 10) / sx) + norm.cdf((8 - 9.5) / sy)
             + norm.sf((11 - 9.5) / sy))
    assert lower == pytest.approx(max(0.0, 1 - tails), abs=1e-12)


def test_check_probability_and_max_cov():
    g = GoalConstraint(region=box(-1, -1, 1, 1), probability=0.9, samples=5000,
                       max_cov=np.diag([0.1, 0.1]))
    ok, p = g.check(np.zeros(2), np.diag([0.05, 0.05]))
    assert ok and p > 0.99
    ok, p = g.check(np.zeros(2), np.diag([0.5, 0.5]))       # too uncertain to be inside
    assert not ok and p < 0.9
    g2 = GoalConstraint(max_cov=np.diag([0.1, 0.1]))
    assert g2.check(np.zeros(2), np.diag([0.1, 0.1]))[0]
    assert not g2.check(np.zeros(2), np.array([[0.1, 0.05], [0.05, 0.1]]))[0]
    assert not GoalConstraint().active


# --- end to end on the wall map ------------------------------------------------------------
from pathlib import Path  # noqa: E402

from bbt.api import plan  # noqa: E402
from bbt.apps.config import ConfigError, load_problem  # noqa: E402
from bbt.engine.simulate import simulate_plan  # noqa: E402

WALL = Path(__file__).resolve().parents[1] / "experiments" / "single_integrator_wall.toml"


@pytest.mark.parametrize("planner", ["bbt", "rrbt", "informed"])
def test_goal_region_forces_detour_to_sensing_strip(planner):
    problem, pc = load_problem(WALL)
    r = plan(problem, pc, planner=planner, seed=0)
    assert r, r.note
    assert r.path.noise_std.min() == pytest.approx(0.5), "the plan must visit the strip"
    assert r.path.goal_probability >= 0.9
    d = r.to_dict()["path"]
    assert d["goal_probability"] == r.path.goal_probability
    assert np.array(d["final_cov"]).shape == (2, 2)
    # closed loop: the robot ends inside the goal box with the required probability
    runs = 1000
    sim = simulate_plan(r.path, problem, runs=runs, seed=3)
    end = sim.states[:, -1, :2]
    inside = np.mean((end[:, 0] >= 75) & (end[:, 0] <= 85) & (end[:, 1] >= 45)
                     & (end[:, 1] <= 55))
    assert inside >= 0.9 - 4 * np.sqrt(0.09 / runs)
    delta = problem.delta
    assert sim.collision_rate_max_step <= delta + 4 * np.sqrt(delta * (1 - delta) / runs)


def test_without_goal_region_the_plan_goes_straight():
    problem, pc = load_problem(WALL)
    import tomllib

    from bbt.apps.config import problem_from_dict

    doc = tomllib.loads(WALL.read_text())
    del doc["goal"]["region"], doc["goal"]["probability"]
    free, pc = problem_from_dict(doc)
    r = plan(free, pc, seed=0)
    assert r and r.path.noise_std.min() > 0.5           # no detour needed
    assert r.path.goal_probability is None
    with_goal = plan(problem, pc, seed=0)
    assert with_goal.best_cost > r.best_cost             # the detour costs more


def test_max_cov_goal(tmp_path):
    text = WALL.read_text().replace("probability = 0.9",
                                    "probability = 0.9\nmax_cov = [4.0, 4.0]")
    f = tmp_path / "w.toml"
    f.write_text(text)
    problem, pc = load_problem(f)
    r = plan(problem, pc, seed=0)
    assert r
    assert np.linalg.eigvalsh(np.diag([4.0, 4.0]) - r.path.P[-1]).min() >= -1e-9


def test_goal_rules_are_checked_by_the_problem():
    """The one check of the goal rules: Problem validation, a ProblemError naming the field."""
    import dataclasses

    from shapely.geometry import Polygon

    from bbt.base.problem import Goal, ProblemError

    problem, _ = load_problem(WALL)
    g = problem.goal.state
    L_SHAPE = Polygon([(75, 45), (85, 45), (85, 55), (79, 55), (79, 49), (75, 49)])
    cases = [
        (Goal(state=g, region=box(75, 45, 85, 55)), "goal",
         "region and probability go together"),
        (Goal(state=g, probability=0.9), "goal", "region and probability go together"),
        (Goal(state=g, region=box(75, 45, 85, 55), probability=1.0), "goal.probability",
         "strictly between"),
        (Goal(state=g, region=box(75, 45, 85, 55), probability=0.0), "goal.probability",
         "strictly between"),
        (Goal(state=g, region=box(0, 0, 5, 5), probability=0.5), "goal.region",
         "does not contain the goal position"),
        (Goal(state=g, max_cov=np.array([[1.0, 0.0], [0.0, -1.0]])), "goal.max_cov",
         "positive semidefinite"),
        (Goal(state=g, max_cov=np.eye(3)), "goal.max_cov", "expected a 2x2 matrix"),
    ]
    for goal, field, message in cases:
        with pytest.raises(ProblemError, match=message) as info:
            dataclasses.replace(problem, goal=goal)
        assert info.value.field == field, (field, message)
    # a non-convex region is refused by the analytic bound (a rule of the evaluator, so
    # the Method checks it), and is fine with Monte Carlo
    from bbt.base.method import Method
    from bbt.engine.goal import goal_constraint

    ok = dataclasses.replace(problem, goal=Goal(state=g, region=L_SHAPE, probability=0.5))
    with pytest.raises(ProblemError, match="must be convex") as info:
        goal_constraint(ok, Method(chance="gaussian_bound"))
    assert info.value.field == "goal.region"
    assert goal_constraint(ok, Method()).active


@pytest.mark.parametrize("patch,field", [
    (("region = { box = [75.0, 45.0, 85.0, 55.0] }", "region = { box = [0.0, 0.0, 5.0, 5.0] }"),
     "goal.region"),
    (("probability = 0.9", "probability = 1.5"), "goal.probability"),
    (("probability = 0.9", ""), "goal: region and probability go together"),
    (("probability = 0.9", "probability = 0.9\nmax_cov = [1.0, -1.0]"), "goal.max_cov"),
])
def test_bad_goal_config(tmp_path, patch, field):
    f = tmp_path / "w.toml"
    f.write_text(WALL.read_text().replace(*patch))
    with pytest.raises(ConfigError, match=field):
        load_problem(f)
