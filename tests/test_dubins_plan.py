"""End to end on the paper's Dubins vehicle (experiments/dubins.toml)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.config import load_problem
from bbt.engine.simulate import simulate_plan

ROOT = Path(__file__).resolve().parents[1]
DUBINS = ROOT / "experiments" / "dubins.toml"


@pytest.fixture(scope="module")
def dubins():
    return load_problem(DUBINS)


def test_dubins_problem_is_the_papers(dubins):
    problem, method = dubins
    m = problem.model
    np.testing.assert_allclose(m.G, np.sqrt(0.1) * np.diag([0.02, 0.02, 0.02]))
    env = problem.environment
    assert env.sensing_std(np.array([[5.0, 0.5]]))[0] == 0.1
    assert env.sensing_std(np.array([[5.0, 3.0]]))[0] == 2.0
    Q, R = method.weights(problem)
    np.testing.assert_array_equal(Q, 2 * np.eye(3))
    np.testing.assert_array_equal(R, np.eye(1))


@pytest.mark.parametrize("planner", ["bbt", "rrbt"])
def test_dubins_plans_through_information_region_and_validates(dubins, planner):
    problem, pc = dubins
    r = plan(problem, pc, planner=planner, seed=1)
    assert r, r.note
    path = r.path
    assert path.noise_std.min() == pytest.approx(0.1)
    np.testing.assert_allclose(path.states[-1], problem.goal.state, atol=1e-9)
    # unit speed: the plan's length is its nominal cost part
    steps = np.linalg.norm(np.diff(path.states[:, :2], axis=0), axis=1)
    assert np.all(steps <= path.dts + 1e-9)
    assert path.max_collision_probability < problem.delta
    runs = 600
    sim = simulate_plan(path, problem, runs=runs, seed=0)
    tol = 4 * np.sqrt(problem.delta * (1 - problem.delta) / runs)
    assert sim.collision_rate_max_step <= problem.delta + tol
    sim = simulate_plan(path, problem, runs=runs, seed=1, noise_at="nominal")
    k = len(path.states) - 1
    pred, emp = path.P[k][:2, :2], sim.empirical_cov[k][:2, :2]
    assert np.linalg.norm(emp - pred) <= 0.2 * np.linalg.norm(pred)
