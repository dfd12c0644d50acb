"""End to end on the paper's first environment (double integrator, env1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.cli import main
from bbt.apps.config import load_problem
from bbt.engine.propagation import CHANCE
from bbt.engine.simulate import simulate_plan

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


@pytest.fixture(scope="module")
def env1():
    return load_problem(ENV1)


@pytest.fixture(scope="module")
def solved(env1):
    problem, pc = env1
    return plan(problem, pc, seed=0)


def _edge_data(planner, xa, xb):
    steered = planner.graph.steer(np.asarray(xa, float), np.asarray(xb, float))
    assert steered is not None, "nominal edge should be obstacle-free"
    return steered[1]


def test_straight_route_violates_chance_constraint(solved, env1):
    problem, _ = env1
    pl = solved.planner_obj
    # Start -> goal straight through the gap: obstacle-free nominally, but too uncertain.
    direct = _edge_data(pl, problem.x0, problem.goal.state)
    res = pl.prop.batch(problem.P0[None], problem.Pt0[None], [direct])
    assert res.reason[0] == CHANCE
    # Also via a waypoint just below the gap (a slower, two-edge straight route).
    below = [5.0, 4.0, 0.0, 0.0]
    e1 = _edge_data(pl, problem.x0, below)
    r1 = pl.prop.batch(problem.P0[None], problem.Pt0[None], [e1])
    assert r1.reason[0] == CHANCE          # already the first leg, towards the gap
    # and the second leg, from the belief the first one ends with, as well
    assert np.isfinite(r1.P).all()
    e2 = _edge_data(pl, below, problem.goal.state)
    r2 = pl.prop.batch(r1.P, r1.Pt, [e2])
    assert r2.reason[0] == CHANCE


def test_env1_plan_goes_to_information_region_first(solved, env1):
    problem, _ = env1
    assert solved, solved.note
    path = solved.path
    env = problem.environment
    std = path.noise_std
    assert std.min() == pytest.approx(0.01), "the plan must visit the information region"
    first_info = int(np.argmax(std < 0.5))
    y = path.states[:, 1]
    # down into the region first, back past the start, then up through the gap to the goal
    assert y[first_info] < problem.x0[1]
    gap_cross = int(np.argmax(y > 5.0))
    assert gap_cross > first_info
    assert np.all(y[:first_info] < 4.5)
    np.testing.assert_allclose(path.states[-1], problem.goal.state, atol=1e-9)
    np.testing.assert_allclose(path.states[0], problem.x0, atol=1e-12)
    assert env.path_free(path.states[:, :2])
    assert path.max_collision_probability < problem.delta
    # the tree's goal node matches the re-propagated path (batched == reference)
    node = solved.planner_obj.tree.nodes[solved.planner_obj.best.node_id]
    np.testing.assert_allclose(path.P[-1], node.P, rtol=1e-8, atol=1e-12)
    assert path.cost == pytest.approx(solved.best_cost, rel=1e-9)


def test_env1_closed_loop_collision_rate_within_delta(solved, env1):
    problem, _ = env1
    runs = 2000
    sim = simulate_plan(solved.path, problem, runs=runs, seed=1)
    tol = 4 * np.sqrt(problem.delta * (1 - problem.delta) / runs)
    assert sim.collision_rate_max_step <= problem.delta + tol
    # predicted vs empirical position covariance (sampling error).  The prediction assumes
    # the sensing noise of the nominal position, so compare with noise_at="nominal".
    sim = simulate_plan(solved.path, problem, runs=runs, seed=2, noise_at="nominal")
    for k in (len(solved.path.states) // 2, len(solved.path.states) - 1):
        pred = solved.path.P[k][:2, :2]
        emp = sim.empirical_cov[k][:2, :2]
        assert np.linalg.norm(emp - pred) <= 0.15 * np.linalg.norm(pred)


def test_cli_plan_json_and_plot(tmp_path):
    out, fig = tmp_path / "r.json", tmp_path / "r.png"
    code = main(["plan", str(ENV1), "--seed", "0", "--json", str(out), "--plot", str(fig),
                 "--validate", "200", "--quiet"])
    assert code == 0
    d = json.loads(out.read_text())
    for key in ("status", "planner", "seed", "first_solution_time_s", "best_cost", "trace",
                "stats", "path", "validation"):
        assert key in d
    assert d["status"] == "solved" and d["planner"] == "bbt" and d["seed"] == 0
    for key in ("vertices", "edges", "belief_nodes", "propagations", "pruned"):
        assert isinstance(d["stats"][key], int)
    assert set(d["validation"]) >= {"runs", "collision_rate_max_step", "collision_rate_any"}
    assert d["path"]["max_collision_probability"] < 0.01
    assert len(d["path"]["nominal"][0]) == 4
    # the trace: one entry per improvement, later and cheaper each time, ending at the best
    times = [t for t, _ in d["trace"]]
    costs = [c for _, c in d["trace"]]
    assert times and times[0] == d["first_solution_time_s"]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert all(b < a for a, b in zip(costs, costs[1:], strict=False))
    assert costs[-1] == d["best_cost"] and times[-1] <= d["elapsed_s"]
    # the plan's cost, re-propagated step by step along its edges, is the best cost
    assert d["path"]["cost"] == pytest.approx(d["best_cost"], rel=1e-9)
    assert fig.stat().st_size > 10_000


def test_no_solution_exit_code_1(tmp_path):
    code = main(["plan", str(ENV1), "--samples", "5", "--quiet", "--json",
                 str(tmp_path / "r.json")])
    assert code == 1
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["status"] == "no_solution" and d["best_cost"] is None and d["path"] is None


def test_same_seed_same_result(env1):
    problem, pc = env1
    a = plan(problem, pc, seed=3, max_samples=60, stop="exhaust")
    b = plan(problem, pc, seed=3, max_samples=60, stop="exhaust")
    assert a.stats == b.stats
    assert a.best_cost == b.best_cost


def test_progress_line_and_demo(tmp_path, capsys):
    code = main(["plan", str(ENV1), "--progress", "--quiet"])
    assert code == 0
    err = capsys.readouterr().err
    assert "samples" in err and "vertices" in err and "best" in err
    code = main(["demo", "--out", str(tmp_path / "demo"), "--validate", "100"])
    assert code == 0
    out = capsys.readouterr().out
    assert "solved" in out and str(tmp_path / "demo") in out
    for name in ("plan.png", "belief_tree.png", "result.json", "report.html"):
        assert (tmp_path / "demo" / name).stat().st_size > 1000
    assert "tree" in json.loads((tmp_path / "demo" / "result.json").read_text())


@pytest.mark.parametrize("planner", ["bbt", "informed"])
@pytest.mark.parametrize("seed", [1, 4])
def test_first_batch_without_start_edge_keeps_sampling(env1, planner, seed):
    """With ``batch_size = 1`` the first sample of these seeds gives the start vertex no
    out-edge; Algorithm 1 then draws further batches until one queues a node (it used to
    stop after one sample with 0 propagations, or, informed, spend the whole budget)."""
    problem, pc = env1
    r = plan(problem, pc.with_planner_params(batch_size=1), planner=planner, seed=seed,
             max_samples=200)
    pl = r.planner_obj
    assert pl.stats.batches > 1 and r.stats["propagations"] > 0
    assert r, r.note
    assert r.stats["samples"] < 200


@pytest.mark.parametrize(("planner", "seed", "propagations", "cost"), [
    ("bbt", 3, 1602, 125.45403846574129), ("bbt", 4, 1642, 123.44679094739993),
    ("informed", 3, 774, 125.45403846574129), ("informed", 4, 385, 123.44679094739993),
])
def test_first_solution_pinned(env1, planner, seed, propagations, cost):
    """Runs whose first batch queues the start: propagation counts and costs recorded before
    the fix for first batches that queue nothing (which must not change them).  The
    informed counts were re-recorded when the contours began to see the nodes waiting in
    ``Q_next`` (188 and 109 before: a batch came early instead of a raise of ``L``; same
    costs)."""
    problem, pc = env1
    r = plan(problem, pc, planner=planner, seed=seed, stop="first")
    assert r.stats["propagations"] == propagations
    assert r.best_cost == pytest.approx(cost, rel=1e-12)
