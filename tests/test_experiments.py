"""Every experiment file is planned, executed in closed loop, and checked against its claims:
the per-step collision rate stays within delta (with the sampling tolerance) and the
predicted covariances match the empirical ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.config import load_problem
from bbt.engine.simulate import simulate_plan

EXPERIMENTS = sorted((Path(__file__).resolve().parents[1] / "experiments").glob("*.toml"))
RUNS = 800


def test_there_are_experiments():
    names = {p.stem for p in EXPERIMENTS}
    assert {"double_integrator_env1", "dubins", "single_integrator_wall"} <= names


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_experiment_plans_and_validates(path):
    problem, pc = load_problem(path)
    # no time limit: the file's (or the derived) sample budget ends the run, so the outcome
    # does not depend on the machine's load
    result = plan(problem, pc, seed=0)
    assert result, f"{path.name}: {result.status.value} {result.note}"
    p = result.path
    assert p.max_collision_probability < problem.delta
    delta = problem.delta
    tol = 4 * np.sqrt(delta * (1 - delta) / RUNS)
    # realistic execution: the sensor's noise follows the true position
    sim = simulate_plan(p, problem, runs=RUNS, seed=11)
    assert sim.collision_rate_max_step <= delta + tol, path.name
    # the prediction's own assumption (noise at the nominal position): covariances agree
    sim = simulate_plan(p, problem, runs=RUNS, seed=12, noise_at="nominal")
    pos = list(problem.model.position)
    ix = np.ix_(pos, pos)
    for k in np.linspace(1, len(p.states) - 1, 6).astype(int):
        pred, emp = p.P[k][ix], sim.empirical_cov[k][ix]
        # sampling error of a covariance estimate from RUNS runs, entrywise (Wishart)
        sd = np.sqrt((pred ** 2 + np.outer(np.diag(pred), np.diag(pred))) / RUNS)
        assert np.all(np.abs(emp - pred) <= 5 * sd + 1e-3 * np.abs(pred).max()), (path.name, k)


@pytest.mark.parametrize("reexpand", [False, True])
def test_work_accounting_outcomes_add_up(reexpand):
    """experiments/work_accounting.py: every propagation has exactly one outcome, and the
    repeated pairs exist only with the literal re-expansion."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "experiments" / "work_accounting.py"
    spec = importlib.util.spec_from_file_location("work_accounting", path)
    wa = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wa)
    problem, pc = load_problem(path.parent / "single_integrator_wall.toml")
    for planner in ("bbt", "rrbt"):
        # BBT with the published 4 rounds per batch, so that batches arrive while nodes
        # are queued (its default searches a batch to the end, and on this map finds the
        # first solution before a node is ever re-queued)
        kw = {"rounds_per_batch": 4} if planner == "bbt" else {}
        r = wa.account(problem, pc, planner, 0, reexpand=reexpand, **kw)
        assert r["solved"]
        parts = [r[k] for k in ("chance", "dominated", "skipped", "pruned", "kept")]
        assert all(p >= 0 for p in parts) and sum(parts) == r["propagations"]
        assert r["kept"] == r["alive_nodes"] - 1          # the root is not a propagation
        assert (r["repeat"] > 0) == reexpand
        assert r["repeat"] <= r["dominated"] + r["chance"]
