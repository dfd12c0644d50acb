"""Same problem, any backend: closed form, cvxpy/Clarabel and CasADi/Ipopt give the same
edges and therefore the same plan on env1 (``--set steering.backend=...``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.cli import main
from bbt.apps.config import load_problem

ENV1 = Path(__file__).resolve().parents[1] / "experiments" / "double_integrator_env1.toml"


@pytest.fixture(scope="module")
def reference():
    problem, pc = load_problem(ENV1)
    return plan(problem, pc, seed=0)


@pytest.mark.parametrize("backend", ["cvxpy", "casadi"])
def test_env1_same_plan_with_every_backend(reference, backend):
    problem, pc = load_problem(ENV1, [f'steering.backend="{backend}"'])
    assert type(pc.make_steering(problem)).__name__ != "ClosedFormLinear"
    r = plan(problem, pc, seed=0)
    assert r
    assert r.best_cost == pytest.approx(reference.best_cost, rel=1e-8)
    assert r.path.vertex_ids == reference.path.vertex_ids
    np.testing.assert_allclose(r.path.states, reference.path.states, atol=1e-6)
    np.testing.assert_allclose(r.path.P, reference.path.P, rtol=1e-6, atol=1e-10)
    assert r.stats["edges"] == reference.stats["edges"]


def test_cli_set_backend(tmp_path):
    out = tmp_path / "r.json"
    assert main(["plan", str(ENV1), "--set", "steering.backend=cvxpy", "--quiet",
                 "--json", str(out)]) == 0


def test_planner_checks_backend_capabilities():
    """A linear-only backend is refused for a nonlinear model, by capability."""
    from bbt.plugins.planners import BBT

    problem, _ = load_problem(Path(__file__).resolve().parents[1] / "experiments"
                              / "dubins.toml")

    class LinearOnly:
        name = "linear-only"
        capabilities = frozenset({"linear"})

        def connect(self, xa, xb):  # pragma: no cover - never reached
            raise AssertionError

    with pytest.raises(ValueError, match="supports linear models only"):
        BBT(problem, steering=LinearOnly())
