"""Composable termination conditions (bbt.base.termination) and the Planner protocol
(setup / solve(termination) / clear), on a fake progress object and on env1."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from bbt.api import plan
from bbt.apps.config import load_problem
from bbt.base.errors import ArgumentError, BBTError, ParameterError
from bbt.base.protocols import Planner
from bbt.base.termination import (
    AllOf,
    AnyOf,
    CloseToOptimal,
    CostThreshold,
    FirstSolution,
    Never,
    SampleBudget,
    Timed,
    from_stop,
)
from bbt.plugins.planners import BBT

ENV1 = Path(__file__).resolve().parents[1] / "experiments" / "double_integrator_env1.toml"


class Progress(SimpleNamespace):
    def elapsed(self):
        return self.t

    def cost_lower_bound(self):
        return self.lb


def progress(t=0.0, samples=0, best_cost=None, lb=None, interrupted=False):
    return Progress(t=t, samples=samples, best_cost=best_cost, lb=lb, interrupted=interrupted)


def test_conditions_fire_on_their_own_quantity():
    assert Timed(2.0).fired(progress(t=1.9)) is None
    assert Timed(2.0).fired(progress(t=2.0)) == "time_limit"
    assert FirstSolution().fired(progress()) is None
    assert FirstSolution().fired(progress(best_cost=3.0)) == "first_solution"
    assert CostThreshold(5.0).fired(progress(best_cost=5.5)) is None
    assert CostThreshold(5.0).fired(progress(best_cost=5.0)) == "cost_threshold"
    c = CloseToOptimal(0.1)
    assert c.fired(progress(best_cost=10.0, lb=None)) is None      # no bound: cannot fire
    assert c.fired(progress(best_cost=11.5, lb=10.0)) is None
    assert c.fired(progress(best_cost=11.0, lb=10.0)) == "close_to_optimal"
    assert SampleBudget(10).fired(progress(samples=99)) is None     # stops sampling only
    assert Never().fired(progress(t=1e9)) is None


def test_composition_and_budgets():
    cond = Timed(10) | FirstSolution() | SampleBudget(500)
    assert isinstance(cond, AnyOf) and len(cond.conditions) == 3    # flattened
    assert cond.sample_budget == 500 and cond.time_limit == 10
    assert cond.fired(progress(t=3, best_cost=1.0)) == "first_solution"
    assert cond.fired(progress(t=11)) == "time_limit"
    both = Timed(5) & FirstSolution()
    assert isinstance(both, AllOf)
    assert both.fired(progress(t=6)) is None                        # not solved yet
    assert both.fired(progress(t=4, best_cost=1.0)) is None         # too early
    assert both.fired(progress(t=6, best_cost=1.0)) == "time_limit+first_solution"
    assert (SampleBudget(5) | SampleBudget(9)).sample_budget == 5
    assert (SampleBudget(5) & SampleBudget(9)).sample_budget == 9
    assert (SampleBudget(5) & Timed(1)).sample_budget is None


def test_bad_conditions_are_input_errors():
    for make in (lambda: Timed(0), lambda: Timed(-1), lambda: Timed(float("nan")),
                 lambda: SampleBudget(-1), lambda: SampleBudget(2.5),
                 lambda: CostThreshold(float("inf")), lambda: CloseToOptimal(-0.1),
                 lambda: AnyOf(Timed(1), 3), lambda: from_stop("forever"),
                 lambda: from_stop("time"), lambda: from_stop("exhaust")):
        with pytest.raises(ParameterError):
            make()
    assert issubclass(ParameterError, BBTError) and issubclass(ParameterError, ValueError)


def test_stop_shorthands():
    first = from_stop("first", 10, 100)
    assert first.fired(progress(best_cost=1.0)) == "first_solution"
    assert first.sample_budget == 100 and first.time_limit == 10
    assert from_stop("time", 3).fired(progress(t=1, best_cost=1.0)) is None
    assert from_stop("exhaust", None, 50).fired(progress(t=1e6, best_cost=1.0)) is None


@pytest.fixture(scope="module")
def env1():
    return load_problem(ENV1)


def test_stop_reasons_on_env1(env1):
    problem, method = env1
    first = plan(problem, method, seed=3, termination=FirstSolution() | SampleBudget(1500))
    assert first and first.stop_reason == "first_solution"
    # the run stops at the first solution, not at the end of the round that found it
    assert first.stats["propagations"] == first.first_solution_propagations
    loose = plan(problem, method, seed=3,
                 termination=CostThreshold(1e9) | SampleBudget(1500))
    assert loose.stop_reason == "cost_threshold" and loose.best_cost == first.best_cost
    tight = plan(problem, method, seed=3, termination=CostThreshold(0.0) | SampleBudget(80))
    assert tight.stop_reason == "exhausted" and tight.stats["samples"] == 80
    lb = first.planner_obj.cost_lower_bound()
    assert lb is not None and 0 < lb < first.best_cost     # closed form: a true lower bound
    near = plan(problem, method, seed=3,
                termination=CloseToOptimal(first.best_cost / lb) | SampleBudget(1500))
    assert near.stop_reason == "close_to_optimal" and near.best_cost == first.best_cost
    timed = plan(problem, method, seed=3, termination=Timed(0.2))
    assert timed.stop_reason in ("time_limit", "exhausted") and timed.elapsed_s < 5


def test_planner_protocol_setup_solve_clear(env1):
    problem, method = env1
    pl = BBT(problem, method, seed=4)
    assert isinstance(pl, Planner)
    a = pl.solve(FirstSolution() | SampleBudget(1500))
    b = pl.solve(FirstSolution() | SampleBudget(1500))   # a fresh search, same seed
    assert a and b and a.best_cost == b.best_cost
    assert a.stats["propagations"] == b.stats["propagations"]
    pl.clear()
    assert len(pl.graph.states) == 2 and pl.best is None and pl.tree.alive_count() == 1
    with pytest.raises(ArgumentError):
        pl.solve("first")
