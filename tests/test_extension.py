"""Extending bbt from outside the package: a planner, a steering backend, a model and a
chance evaluator, each written here, registered, and planned with through the command line
exactly as a user would (the README's "Architecture" table)."""

from __future__ import annotations

import heapq
import json
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.cli import main
from bbt.base.params import Param
from bbt.base.registry import CHANCE, MODELS, PLANNERS, STEERING
from bbt.engine.search import BeliefPlanner
from bbt.plugins.chance import MonteCarloChance
from bbt.plugins.models.linear import LinearModel
from steering.linear import ClosedFormLinear

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


# -- the README's example planner --------------------------------------------------------------
class UniformCost(BeliefPlanner):
    """Batches of samples, then a uniform-cost search until the belief queue is empty."""

    name = "uniform_cost"
    params = (Param("batch", "int", 50, "samples per batch", ge=1),)

    def _run(self) -> None:
        heap: list[tuple[float, int]] = []

        def push(vertex: int) -> None:          # RRG-D calls this for re-queued vertices
            for nid in self.tree.at_vertex.get(vertex, ()):
                heapq.heappush(heap, (self.tree.nodes[nid].cost, nid))

        while not self.should_stop() and self.samples_left():
            self.stats.batches += 1
            self.graph.batch(self.settings.batch, push, budget=self.sample_budget)
            self.report()
            while heap and not self.should_stop():
                _, nid = heapq.heappop(heap)
                if self.tree.nodes[nid].alive:
                    for new in self.expand([self.tree.nodes[nid]]):
                        heapq.heappush(heap, (new.cost, new.id))


@pytest.fixture
def registered():
    """Register the plugins of this file for one test, and remove them afterwards."""
    added = []

    def add(registry, name, target):
        registry.register(name, target)
        added.append((registry, name))

    yield add
    for registry, name in added:
        registry.unregister(name)


def _plan(tmp_path, *args, config=ENV1) -> dict:
    out = tmp_path / "r.json"
    code = main(["plan", str(config), "--quiet", "--json", str(out), *args])
    doc = json.loads(out.read_text())
    assert code == (0 if doc["status"] == "solved" else 1)
    return doc


def test_external_planner_plans_env1_through_the_cli(registered, tmp_path, capsys):
    registered(PLANNERS, "uniform_cost", UniformCost)
    assert "uniform_cost" in PLANNERS.names()
    doc = _plan(tmp_path, "--planner", "uniform_cost", "--set", "planner.batch=100",
                "--seed", "0")
    assert doc["status"] == "solved" and doc["planner"] == "uniform_cost"
    assert doc["stats"]["batches"] >= 1 and doc["stats"]["samples"] % 100 == 0
    assert doc["path"]["max_collision_probability"] < 0.01
    # its declared parameter is checked like a built-in one, and shows in the docs table
    assert main(["plan", str(ENV1), "--planner", "uniform_cost",
                 "--set", "planner.batch=0"]) == 2
    assert "planner.batch: must be >= 1" in capsys.readouterr().err
    assert main(["plugins", "planner", "--markdown"]) == 0
    assert "| `uniform_cost` | `batch` | int | 50 | >= 1 | samples per batch |" in \
        capsys.readouterr().out


class ScaledClosedForm:
    """Closed-form steering whose time weight is given relative to the control weight."""

    name = "scaled_closed_form"
    params = (Param("relative_time_weight", "float", 10.0, "time weight / mean of R", gt=0),
              Param("max_steps", "int", 100, "longest horizon", ge=1))

    def __init__(self, model, Q=None, R=None, relative_time_weight=10.0, max_steps=100):
        r = float(np.mean(np.diag(np.atleast_2d(R)))) if R is not None else 1.0
        self._inner = ClosedFormLinear(model, R=R, Q=Q, time_weight=relative_time_weight * r,
                                       max_steps=max_steps)
        self.capabilities = frozenset(self._inner.capabilities) - {"batched"}

    def connect(self, x_a, x_b):
        return self._inner.connect(x_a, x_b)


def test_external_steering_backend_gives_the_closed_form_plan(registered, tmp_path):
    registered(STEERING, "scaled_closed_form", ScaledClosedForm)
    ref = _plan(tmp_path, "--seed", "3")
    # env1's own steering is closed_form with time_weight 10, max_steps 60 and R = I
    text = ENV1.read_text()
    own = 'backend = "closed_form"\ntime_weight = 10.0\nmax_steps = 60\n'
    assert own in text
    config = tmp_path / "env1_scaled.toml"
    config.write_text(text.replace(own, 'backend = "scaled_closed_form"\n'
                                        'relative_time_weight = 10.0\nmax_steps = 60\n'))
    doc = _plan(tmp_path, "--seed", "3", config=config)
    assert doc["status"] == ref["status"] == "solved"
    assert doc["best_cost"] == pytest.approx(ref["best_cost"], rel=1e-12)
    assert doc["stats"]["propagations"] == ref["stats"]["propagations"]


def damped_integrator(dt: float = 0.1, damping: float = 0.0,
                      process_std=(0.03, 0.03, 0.02, 0.02)) -> LinearModel:
    """A 2-D double integrator whose velocity decays at the rate ``damping``."""
    A = np.eye(4)
    A[0, 2] = A[1, 3] = dt
    A[2, 2] = A[3, 3] = 1.0 - damping * dt
    B = np.array([[dt * dt / 2, 0.0], [0.0, dt * dt / 2], [dt, 0.0], [0.0, dt]])
    return LinearModel(A=A, B=B, G=np.sqrt(dt) * np.diag(process_std), C=np.eye(4), dt=dt,
                       name="damped_integrator")


damped_integrator.params = (
    Param("dt", "float", 0.1, "time step in seconds", gt=0),
    Param("damping", "float", 0.0, "velocity decay rate, 1/s", ge=0),
    Param("process_std", "vector", [0.03, 0.03, 0.02, 0.02], "process noise std", ge=0))


def test_external_model_plans_env1(registered, tmp_path):
    registered(MODELS, "damped_integrator", damped_integrator)
    ref = _plan(tmp_path, "--seed", "3")
    same = _plan(tmp_path, "--seed", "3", "--set", "model.type=damped_integrator")
    assert same["best_cost"] == pytest.approx(ref["best_cost"], rel=1e-9)   # damping 0
    damped = _plan(tmp_path, "--seed", "3", "--set", "model.type=damped_integrator",
                   "--set", "model.damping=0.5")
    assert damped["status"] == "solved" and damped["best_cost"] != ref["best_cost"]


class CountingMonteCarlo(MonteCarloChance):
    """The Monte Carlo evaluator, counting the steps it is asked about."""

    name = "counting_mc"
    steps = 0

    def probabilities(self, means, covs, clearance=None, decide=False):
        CountingMonteCarlo.steps += len(means)
        return super().probabilities(means, covs, clearance, decide)


def test_external_chance_evaluator_is_used(registered, tmp_path):
    registered(CHANCE, "counting_mc", CountingMonteCarlo)
    ref = _plan(tmp_path, "--seed", "3")
    CountingMonteCarlo.steps = 0
    doc = _plan(tmp_path, "--seed", "3", "--set", "chance.method=counting_mc")
    assert CountingMonteCarlo.steps > 0
    assert doc["stats"]["propagations"] == ref["stats"]["propagations"]
    assert doc["best_cost"] == ref["best_cost"]


def test_plugin_docs_table_is_generated_from_the_registries(capsys):
    """docs/PLUGINS.md is exactly what `bbt plugins --markdown` prints now."""
    assert main(["plugins", "--markdown"]) == 0
    assert capsys.readouterr().out == (ROOT / "docs" / "PLUGINS.md").read_text()


class Broken(BeliefPlanner):
    """A planner with a bug (ValueError) or an input check (InputError) in its search."""

    name = "broken"
    params = (Param("kind", "str", "bug", "what goes wrong", choices=("bug", "input")),)

    def _run(self) -> None:
        from bbt.base.errors import InputError

        if self.settings.kind == "bug":
            raise ValueError("a bug deep inside")
        raise InputError("planner.kind: this input cannot be planned")


def test_cli_maps_only_the_error_root_to_exit_2(registered, capsys):
    """A BBTError is bad input (exit 2, one line); a plain ValueError is a bug and is not
    disguised as bad input."""
    registered(PLANNERS, "broken", Broken)
    assert main(["plan", str(ENV1), "--planner", "broken", "--set", 'planner.kind="input"',
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "bbt: error: planner.kind: this input cannot be planned"
    with pytest.raises(ValueError, match="a bug deep inside"):
        main(["plan", str(ENV1), "--planner", "broken", "--quiet"])


def test_entry_point_plugins_are_loaded(monkeypatch, tmp_path):
    """A package outside bbt registers through the ``bbt.plugins`` entry-point group: the
    registry imports the named module on its first lookup."""
    import importlib.metadata
    import sys

    from bbt.base import registry

    mod = tmp_path / "bbt_ep_plugin_demo.py"
    mod.write_text("from bbt.base.registry import PLANNERS\n"
                   "from bbt.plugins.planners.rrbt import RRBT\n"
                   "class Demo(RRBT):\n"
                   "    '''RRBT under another name (entry-point test).'''\n"
                   "    name = 'ep_demo'\n"
                   "PLANNERS.register('ep_demo', Demo)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = importlib.metadata.EntryPoint(name="demo", value="bbt_ep_plugin_demo",
                                       group="bbt.plugins")

    def entry_points(group=None):
        return [ep] if group == "bbt.plugins" else []

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(registry, "_loaded", False)
    try:
        assert "ep_demo" in PLANNERS.names()
        assert PLANNERS.get("ep_demo").__name__ == "Demo"
    finally:
        PLANNERS.unregister("ep_demo")
        sys.modules.pop("bbt_ep_plugin_demo", None)
