"""End to end on the paper's second environment (double integrator, env2).

Two gaps in a wall, an information-rich region in each bottom corner, a block above the wall
(see the comments in experiments/double_integrator_env2.toml).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from bbt.api import plan
from bbt.apps.config import load_problem
from bbt.engine.propagation import CHANCE, OK
from bbt.engine.simulate import simulate_plan

ROOT = Path(__file__).resolve().parents[1]
ENV2 = ROOT / "experiments" / "double_integrator_env2.toml"
WALL_BOTTOM, WALL_TOP = 4.0, 4.5
GAPS_X = (2.0, 8.0)                   # centres of the two gaps


@pytest.fixture(scope="module")
def env2():
    return load_problem(ENV2)


@pytest.fixture(scope="module")
def solved(env2):
    problem, pc = env2
    return plan(problem, pc, seed=0)


def _edge_data(planner, xa, xb):
    steered = planner.graph.steer(np.asarray(xa, float), np.asarray(xb, float))
    assert steered is not None, f"nominal edge {xa[:2]} -> {xb[:2]} should be obstacle-free"
    return steered[1]


def _chain(planner, problem, waypoints):
    """Propagate the start belief along straight rest-to-rest edges; the reason codes."""
    P, Pt, x = problem.P0[None], problem.Pt0[None], problem.x0
    reasons = []
    for w in waypoints:
        w = np.array([w[0], w[1], 0.0, 0.0])
        res = planner.prop.batch(P, Pt, [_edge_data(planner, x, w)])
        reasons.append(int(res.reason[0]))
        if res.reason[0] != OK:
            break
        P, Pt, x = res.P, res.Pt, w
    return reasons


def test_environment_as_designed(env2):
    problem, pc = env2
    env = problem.environment
    assert len(env.obstacles) == 4 and len(env.regions) == 2
    assert [std for _, std in env.regions] == [0.01, 0.01]
    assert pc.max_samples == 1500 and pc.stop == "first" and problem.delta == 0.01
    # start below the wall, goal above it; no straight edge from start to goal
    assert problem.x0[1] < WALL_BOTTOM and problem.goal.state[1] > WALL_TOP


@pytest.fixture(scope="module")
def paper_sensing():
    """env2 under the paper's sensing model (noise at the nominal, sensing.margin_sigma = 0):
    the hand-made straight routes below localise at the region's edge, which the default
    conservative model does not trust."""
    from bbt.plugins.planners import BBT

    problem, pc = load_problem(ENV2, ["sensing.margin_sigma=0.0"])
    return problem, BBT(problem, pc, seed=0)


@pytest.mark.parametrize("gx", GAPS_X)
def test_straight_route_through_either_gap_violates_chance_constraint(paper_sensing, gx):
    problem, pl = paper_sensing
    # start -> straight below the gap is fine, straight up through the gap is too uncertain
    assert _chain(pl, problem, [(gx, 3.0), (gx, 5.1)]) == [OK, CHANCE]
    # the straight start -> above-the-gap edge is blocked by the wall itself
    assert pl.graph.steer(problem.x0, np.array([gx, 5.1, 0.0, 0.0])) is None
    # localising in the region below the gap first makes the same crossing feasible
    assert _chain(pl, problem, [(gx, 0.7), (gx, 3.0), (gx, 5.1)]) == [OK, OK, OK]


def test_no_localisation_no_gap_even_after_waiting(solved, env2):
    """Without an information region the spread only decays to its steady state (~0.23),
    still too large for a gap: wandering below the wall for ~60 s does not help."""
    problem, _ = env2
    pl = solved.planner_obj
    loops = [(4.0, 2.5), (6.0, 2.5)] * 20
    reasons = _chain(pl, problem, [*loops, (2.0, 3.0), (2.0, 5.1)])
    assert reasons == [OK] * (len(loops) + 1) + [CHANCE]


def test_env2_plan_localises_before_the_gap(solved, env2):
    problem, _ = env2
    assert solved, solved.note
    path = solved.path
    env = problem.environment
    std = path.noise_std
    assert std.min() == pytest.approx(0.01), "the plan must visit an information region"
    first_info = int(np.argmax(std < 0.5))
    y = path.states[:, 1]
    cross = int(np.argmax(y > WALL_TOP))
    assert 0 < first_info < cross, "localise first, then cross the wall"
    assert np.all(y[:first_info] < WALL_BOTTOM)
    x_cross = path.states[cross, 0]
    in_band = (y >= WALL_BOTTOM) & (y <= WALL_TOP)
    assert in_band.any()
    for x in path.states[in_band, 0]:
        assert min(abs(x - g) for g in GAPS_X) < 0.6, "crosses the wall through a gap"
    # the visited region is the one below the gap used
    p = path.states[std < 0.5, :2]
    used = [i for i, (g, _) in enumerate(env.regions)
            if shapely.contains_xy(g, p[:, 0], p[:, 1]).any()]
    assert used and all((env.regions[i][0].centroid.x < 5) == (x_cross < 5) for i in used)
    np.testing.assert_allclose(path.states[-1], problem.goal.state, atol=1e-9)
    assert env.path_free(path.states[:, :2])
    assert path.max_collision_probability < problem.delta
    assert path.cost == pytest.approx(solved.best_cost, rel=1e-9)


def test_env2_closed_loop_collision_rate_within_delta(solved, env2):
    problem, _ = env2
    runs = 1000
    sim = simulate_plan(solved.path, problem, runs=runs, seed=0)   # as `bbt plan --validate`
    tol = 4 * np.sqrt(problem.delta * (1 - problem.delta) / runs)
    assert sim.collision_rate_max_step <= problem.delta + tol
