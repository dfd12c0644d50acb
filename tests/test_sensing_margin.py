"""The conservative sensing model: trust an information region only where the nominal is
margin_sigma standard deviations inside it."""

from __future__ import annotations

import numpy as np
import pytest

from bbt.base.method import Method
from bbt.base.problem import Goal, Problem
from bbt.engine.environment import Environment, box
from bbt.engine.result import build_path
from bbt.engine.search import Solution
from bbt.engine.simulate import simulate_plan
from bbt.plugins.models import double_integrator
from bbt.plugins.planners import BBT


def grazing_problem(margin):
    env = Environment([[0, 10], [0, 10]], [], [(box(0, 0, 10, 2), 0.01)], default_noise_std=1.0)
    P0 = np.diag([0.09, 0.09, 0.001, 0.001])
    return Problem(name="graze", model=double_integrator(0.1), environment=env,
                   x0=np.array([1.0, 1.97, 0, 0]), P0=P0, Pt0=P0,
                   goal=Goal(state=np.array([6.0, 1.97, 0, 0])), delta=0.05,
                   sample_low=np.zeros(4), sample_high=np.array([10, 10, 0, 0]),
                   sensing_margin=margin)


METHOD = Method(steering_params={"time_weight": 10.0, "max_steps": 60})


def one_edge_plan(problem):
    pl = BBT(problem, METHOD, seed=0)
    steered = pl.graph.steer(problem.x0, problem.goal.state)
    eid = pl.graph.add_edge(0, 1, steered)
    sol = Solution(cost=0.0, node_id=-1, edge_ids=[eid], vertex_ids=[0, 1], time_s=0.0,
                   propagations=0)
    return pl, build_path(pl, sol)


def test_batched_equals_reference_with_margin():
    problem = grazing_problem(1.0)
    pl, path = one_edge_plan(problem)
    data = pl.graph.edges[0].data
    res = pl.prop.batch(problem.P0[None], problem.Pt0[None], [data])
    np.testing.assert_allclose(res.P[0], path.P[-1], rtol=1e-9, atol=1e-14)
    # the margin really switched the noise off near the region's edge
    assert path.noise_std.max() == 1.0 and np.all(data.noise_var[1:] == 0.01 ** 2)


def test_paper_model_is_optimistic_margin_is_not():
    runs = 3000
    emp_over_pred = {}
    for margin in (0.0, 1.0):
        problem = grazing_problem(margin)
        _, path = one_edge_plan(problem)
        sim = simulate_plan(path, problem, runs=runs, seed=5)         # true-position sensing
        pred = path.P[-1][1, 1]
        emp = sim.empirical_cov[-1][1, 1]
        emp_over_pred[margin] = emp / pred
    # the paper's model (noise at the nominal) badly underestimates the uncertainty here ...
    assert emp_over_pred[0.0] > 2.0
    # ... the margin model does not (up to the sampling error of a variance, ~ sqrt(2/runs))
    assert emp_over_pred[1.0] <= 1.0 + 4 * np.sqrt(2 / runs)


def test_margin_must_be_non_negative():
    from bbt.base.problem import ProblemError

    with pytest.raises(ProblemError, match="sensing.margin_sigma"):
        grazing_problem(-1.0)
