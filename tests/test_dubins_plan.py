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


def test_short_last_step_uses_its_own_duration(dubins):
    """One Dubins edge whose last step is short: the engine's covariance and cost equal a
    hand recursion with ``G_k = sqrt(dt_k) diag(process_std)`` and feedback-cost weight
    ``dt_k R`` per step (the last step used to get the full-step ``G`` and ``dt R``)."""
    from bbt.plugins.planners.bbt import BBT

    problem, method = dubins
    m = problem.model
    pl = BBT(problem, method, seed=0)
    xa = problem.x0
    xb = np.array([6.35, 3.9, 0.3])     # above the information strip: D = 2 I throughout
    edge, data = pl.graph.steer(xa, xb)
    dts = edge.dts
    T, dt = edge.steps, m.dt
    assert np.all(dts[:-1] == dt) and dts[-1] < 0.5 * dt
    assert np.all(problem.environment.sensing_std(edge.states[:, :2]) == 2.0)
    # the hand recursion, step by step
    std = np.asarray(m.process_std)
    R = np.asarray(method.weights(problem)[1], float)
    Pt = problem.Pt0.copy()
    Ph = problem.P0 - problem.Pt0
    cost = edge.cost
    for k in range(T):
        A, B, K = edge.A[k], edge.B[k], edge.gains[k]
        G = np.sqrt(dts[k]) * np.diag(std)
        cost += dts[k] * np.trace(K.T @ R @ K @ Ph)
        Pm = A @ Pt @ A.T + G @ G.T
        L = Pm @ np.linalg.inv(Pm + 4.0 * np.eye(3))
        Pt = (np.eye(3) - L) @ Pm
        Ph = (A + B @ K) @ Ph @ (A + B @ K).T + L @ Pm
    P = Ph + Pt
    res = pl.prop.batch(problem.P0[None], problem.Pt0[None], [data])
    np.testing.assert_allclose(res.P[0], P, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(res.Pt[0], Pt, rtol=1e-9, atol=1e-15)
    assert res.cost[0] == pytest.approx(cost, rel=1e-12)
    ref = pl.prop.reference(problem.P0, problem.Pt0, data)
    np.testing.assert_allclose(ref.P[-1], P, rtol=1e-9, atol=1e-15)
    assert ref.cost == pytest.approx(cost, rel=1e-12)


def test_model_step_noise_scales_with_step_duration(dubins):
    """The true process noise of a step of duration h is sqrt(h) diag(std) w (used by the
    closed-loop simulation for the short last step of an edge)."""
    m = dubins[0].model
    rng = np.random.default_rng(0)
    x, u, w = rng.normal(size=(4, 3)), rng.normal(size=(4, 1)), rng.normal(size=(4, 3))
    h = np.array([0.1, 0.05, 0.01, 0.1])
    noise = m.step(x, u, w, dt=h) - m.step(x, u, dt=h)
    expected = np.sqrt(h)[:, None] * w * np.asarray(m.process_std)
    np.testing.assert_allclose(noise, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(m.step(x, u, w), m.step(x, u) + w @ m.G.T)
