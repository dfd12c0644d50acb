"""Tests of bbt.engine.simulate.simulate_plan on a one-edge plan built by hand.

The plan is a single closed-form edge whose beliefs come from ``propagate_reference``; the
Monte Carlo execution must reproduce the predicted covariances within sampling error, and
next to a wall its per-step collision rate must match both the chance evaluator's estimate
and the exact Gaussian probability of the half-plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import norm

from bbt.base.method import Method
from bbt.base.problem import Goal, Problem
from bbt.engine.environment import Environment, box
from bbt.engine.propagation import EdgeData, Propagator
from bbt.engine.result import PlanPath
from bbt.engine.simulate import clopper_pearson, simulate_plan
from bbt.plugins.models.linear import double_integrator

BOUNDS = [[-10.0, 20.0], [-10.0, 10.0]]
X0 = np.zeros(4)
XG = np.array([6.0, 0.0, 0.0, 0.0])
P0 = np.diag([0.01, 0.01, 0.002, 0.002])
PT0 = 0.5 * P0
WALL_GAP = 0.15          # the wall's top face is at y = -WALL_GAP, the nominal runs along y = 0
RUNS = 20000


def make_problem(env: Environment, chance_samples: int = 1000) -> Problem:
    problem = Problem(
        name="one_edge", model=double_integrator(), environment=env, x0=X0, P0=P0, Pt0=PT0,
        goal=Goal(XG), delta=0.2, sample_low=np.array([-1.0, -1.0, -1.0, -1.0]),
        sample_high=np.array([7.0, 1.0, 1.0, 1.0]),
    )
    METHODS[id(problem)] = Method(chance_params={"samples": chance_samples, "seed": 3})
    return problem


METHODS: dict = {}


def one_edge_plan(problem: Problem) -> PlanPath:
    """PlanPath of the single edge X0 -> XG, beliefs from the reference propagation."""
    model, env = problem.model, problem.environment
    method = METHODS[id(problem)]
    steer = method.make_steering(problem)
    edge = steer.connect(problem.x0, problem.goal.state)
    assert edge
    pos = np.ascontiguousarray(edge.states[:, list(model.position)])
    assert env.path_free(pos)
    std = env.sensing_std(pos)
    data = EdgeData(T=edge.steps, pos=pos, clearance=env.clearance(pos), noise_var=std * std,
                    cost=float(edge.cost), K=np.asarray(edge.gains)[0], time_invariant=True)
    prop = Propagator(model, method.weights(problem)[1], method.make_chance(problem))
    pb = prop.reference(problem.P0, problem.Pt0, data)
    T = data.T
    return PlanPath(
        vertex_ids=[0, 1], vertices=np.stack([problem.x0, problem.goal.state]),
        states=edge.states, controls=edge.controls,
        gains=np.broadcast_to(edge.gains, (T, model.m, model.n)), kalman_gains=pb.L,
        noise_std=std, dts=np.full(T, model.dt), P=pb.P, Pt=pb.Pt, probs=pb.probs,
        edge_starts=[0, T], cost=pb.cost,
    )


def assert_cov_close(emp: np.ndarray, Sigma: np.ndarray, runs: int, what: str):
    """Per entry within 5 standard deviations of the sample covariance (Wishart)."""
    sd = np.sqrt((Sigma ** 2 + np.outer(np.diag(Sigma), np.diag(Sigma))) / (runs - 1))
    z = np.abs(emp - Sigma) / sd
    assert z.max() < 5.0, f"{what}: max z-score {z.max():.2f}"
    assert np.linalg.norm(emp - Sigma) / np.linalg.norm(Sigma) < 0.05, what


@pytest.fixture(scope="module")
def free_case():
    env = Environment(BOUNDS, [], regions=[(box(2.0, -5.0, 4.0, 5.0), 0.05)],
                      default_noise_std=0.5)
    problem = make_problem(env)
    return problem, one_edge_plan(problem)


@pytest.fixture(scope="module")
def wall_case():
    wall = box(-5.0, -6.0, 15.0, -WALL_GAP)
    env = Environment(BOUNDS, [wall], regions=[(box(2.0, -5.0, 4.0, 5.0), 0.05)],
                      default_noise_std=0.5)
    problem = make_problem(env, chance_samples=20000)
    return problem, one_edge_plan(problem)


def test_obstacle_free_covariances_match_prediction(free_case):
    problem, path = free_case
    N = len(path.controls)
    assert np.ptp(path.noise_std) > 0.1           # the information region is crossed
    sim = simulate_plan(path, problem, runs=RUNS, seed=1, noise_at="nominal")
    assert sim.runs == RUNS
    assert sim.states.shape == (RUNS, N + 1, 4)
    assert sim.empirical_cov.shape == (N + 1, 4, 4)
    # the mean of the executions follows the nominal
    err = sim.states - path.states[None]
    se = np.sqrt(np.einsum("kii->ki", path.P) / RUNS)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * se)
    for k in range(0, N + 1, 6):
        assert_cov_close(sim.empirical_cov[k], path.P[k], RUNS, f"P_{k}")
        assert_cov_close(sim.empirical_est_err_cov[k], path.Pt[k], RUNS, f"Pt_{k}")
    assert_cov_close(sim.empirical_cov[N], path.P[N], RUNS, "P_N")
    assert sim.collision_rate_per_step.shape == (N + 1,)
    assert sim.collision_rate_max_step == 0.0
    assert sim.collision_rate_any == 0.0
    assert not sim.collided.any()
    summary = sim.summary()
    assert {k: summary[k] for k in ("runs", "collision_rate_max_step",
                                    "collision_rate_any")} == {
        "runs": RUNS, "collision_rate_max_step": 0.0, "collision_rate_any": 0.0}
    assert summary["chance_verdict"] == "consistent" and summary["ci"][0] == 0.0
    assert summary["goal_rate"] is None and summary["goal_verdict"] is None


def test_wall_collision_rate_matches_predicted_probability(wall_case):
    problem, path = wall_case
    N = len(path.controls)
    sim = simulate_plan(path, problem, runs=RUNS, seed=2, noise_at="nominal")
    rate = sim.collision_rate_per_step
    S = METHODS[id(problem)].chance_params["samples"]
    # exact probability of the half-plane y <= -WALL_GAP (the rest of the box and the
    # bounds are more than 40 standard deviations away)
    sd_y = np.sqrt(path.P[:, 1, 1])
    assert np.all(np.abs(path.states[:, 1]) < 1e-9)
    exact = norm.cdf(-WALL_GAP / sd_y)
    assert exact[1:].max() > 0.03 and exact[1:].min() < 0.02   # informative range
    k = np.arange(1, N + 1)
    pred = path.probs[k]

    def se(p, n):
        p = np.maximum(p, 1.0 / n)
        return np.sqrt(p * (1 - p) / n)

    # the chance evaluator's estimate against the exact probability (its own sampling error)
    assert np.all(np.abs(pred - exact[k]) < 5 * se(exact[k], S))
    # the simulated rate against the exact probability, and against the estimate
    assert np.all(np.abs(rate[k] - exact[k]) < 5 * se(exact[k], RUNS))
    both = np.sqrt(se(pred, RUNS) ** 2 + se(pred, S) ** 2)
    assert np.all(np.abs(rate[k] - pred) < 5 * both)
    # step 0 (not checked by the planner) is the start distribution itself
    assert abs(rate[0] - exact[0]) < 5 * se(exact[0], RUNS)
    assert sim.collision_rate_any >= sim.collision_rate_max_step >= rate[k].max()
    assert sim.collision_rate_any <= min(1.0, rate.sum())


def test_noise_at_true_equals_nominal_with_uniform_sensing():
    env = Environment(BOUNDS, [], default_noise_std=0.3)
    problem = make_problem(env)
    path = one_edge_plan(problem)
    a = simulate_plan(path, problem, runs=300, seed=5, noise_at="true")
    b = simulate_plan(path, problem, runs=300, seed=5, noise_at="nominal")
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.empirical_est_err_cov, b.empirical_est_err_cov)
    c = simulate_plan(path, problem, runs=300, seed=5)
    assert np.array_equal(a.states, c.states)          # deterministic for a seed
    d = simulate_plan(path, problem, runs=300, seed=6)
    assert not np.array_equal(a.states, d.states)


def test_bad_arguments(free_case):
    problem, path = free_case
    with pytest.raises(ValueError):
        simulate_plan(path, problem, runs=0)
    with pytest.raises(ValueError):
        simulate_plan(path, problem, runs=10, noise_at="sometimes")


# -- validation: intervals and verdicts against exact probabilities ------------------------
def test_clopper_pearson_exact_coverage():
    """The interval's coverage is at least its confidence for every p (exact, by summing the
    binomial probabilities of the counts whose interval covers p)."""
    from scipy.stats import binom

    n = 60
    cis = [clopper_pearson(k, n) for k in range(n + 1)]
    for p in np.linspace(0.001, 0.999, 97):
        cover = sum(binom.pmf(k, n, p) for k, (lo, hi) in enumerate(cis) if lo <= p <= hi)
        assert cover >= 0.95 - 1e-9
    assert cis[0][0] == 0.0 and cis[n][1] == 1.0


def test_chance_verdict_against_exact_probability(wall_case):
    problem, path = wall_case
    sim = simulate_plan(path, problem, runs=RUNS, seed=4, noise_at="nominal")
    exact = norm.cdf(-WALL_GAP / np.sqrt(path.P[:, 1, 1]))
    v = sim.validation()
    lo, hi = v["ci"]
    k = v["worst_step"]
    # the worst step's (Bonferroni) interval covers that step's exact probability
    assert lo <= exact[k] <= hi
    assert lo <= exact.max() <= hi
    assert v["delta"] == problem.delta == 0.2 and v["chance_verdict"] == "consistent"
    # delta below the true worst probability: violated; above it: consistent
    assert exact.max() > 0.03
    for delta, verdict in ((0.7 * exact.max(), "violated"), (1.3 * exact.max(), "consistent"),
                           (exact.max(), "consistent")):
        strict = dataclasses.replace(problem, delta=delta)
        w = simulate_plan(path, strict, runs=RUNS, seed=4, noise_at="nominal").validation()
        assert (w["chance_verdict"], w["verdict"]) == (verdict, verdict), delta
    assert sim.lines()[-1].startswith("per-step collision rate max")
    low = dataclasses.replace(sim, delta=0.5 * exact.max())
    assert low.violated and low.lines()[-1].startswith("VIOLATED: chance constraint")


def _goal_problem(problem, path, probability, max_cov=None, half_width=None):
    """``problem`` with the goal region ``|x - x_goal| <= a`` (a strip: the y extent is 100
    standard deviations), whose exact probability is ``2 Phi(a / sd_x) - 1``."""
    sd = float(np.sqrt(path.P[-1][0, 0]))
    a = sd if half_width is None else half_width
    region = box(XG[0] - a, -50.0, XG[0] + a, 50.0)
    goal = Goal(XG, region=region, probability=probability, max_cov=max_cov)
    return dataclasses.replace(problem, goal=goal), 2 * norm.cdf(a / sd) - 1


def test_goal_rate_against_exact_probability(free_case):
    problem, path = free_case
    strict, exact = _goal_problem(problem, path, 0.9)
    assert abs(exact - 0.6827) < 1e-3
    sim = simulate_plan(path, strict, runs=RUNS, seed=8, noise_at="nominal")
    v = sim.validation()
    lo, hi = v["goal_ci"]
    assert lo <= exact <= hi and hi - lo < 0.02
    assert abs(v["goal_rate"] - exact) < 5 * np.sqrt(exact * (1 - exact) / RUNS)
    assert v["goal_probability"] == 0.9 and v["goal_verdict"] == "violated"
    assert v["verdict"] == "violated" and v["chance_verdict"] == "consistent"
    assert "VIOLATED: goal probability" in sim.lines()[-1]
    easy, _ = _goal_problem(problem, path, exact - 0.02)
    w = simulate_plan(path, easy, runs=RUNS, seed=8, noise_at="nominal").validation()
    assert w["goal_verdict"] == "consistent" and w["verdict"] == "consistent"
    # the goal rate is measured on the final position only
    assert np.array_equal(sim.goal_inside,
                          np.abs(sim.states[:, -1, 0] - XG[0]) <= np.sqrt(path.P[-1][0, 0]))


def test_final_covariance_against_max_cov(free_case):
    problem, path = free_case
    PN = path.P[-1]
    for scale, verdict in ((1.25, "consistent"), (0.8, "violated")):
        strict, _ = _goal_problem(problem, path, 0.5, max_cov=scale * PN, half_width=10.0)
        v = simulate_plan(path, strict, runs=RUNS, seed=9, noise_at="nominal").validation()
        lo, hi = v["final_cov_ratio_ci"]
        assert lo <= v["final_cov_ratio"] <= hi
        # the true ratio is 1 / scale; the largest empirical one is biased slightly upward
        assert 1 / scale - 0.01 < v["final_cov_ratio"] < 1 / scale + 0.1
        assert v["max_cov_verdict"] == verdict and v["verdict"] == verdict
