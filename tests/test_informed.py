"""The informed planner (bbt.plugins.planners.informed): cost-to-go heuristic, f-ordering and
pruning, informed sampling."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.cli import main
from bbt.apps.config import load_problem, problem_from_dict
from bbt.apps.harness.compare import compare
from bbt.base.errors import ParameterError
from bbt.base.registry import PLANNERS
from bbt.base.termination import FirstSolution, SampleBudget
from bbt.engine.graph import Sampler
from bbt.plugins.planners import InformedBBT
from bbt.plugins.planners.informed import (
    CostToGo,
    InformedSampler,
    dijkstra_cost_to_go,
    make_cost_bound,
)

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


@pytest.fixture(scope="module")
def env1():
    return load_problem(ENV1)


def _same_h(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(a)
    np.testing.assert_allclose(a[fin], b[fin], rtol=1e-12, atol=0)


# -- the heuristic ---------------------------------------------------------------------------
class _FakeGraph:
    """Just what CostToGo reads: ``states`` and an append-only list of ``edges``."""

    def __init__(self):
        self.states, self.edges = [], []

    def add_vertex(self):
        self.states.append(None)
        return len(self.states) - 1

    def add_edge(self, a, b, cost):
        self.edges.append(SimpleNamespace(id=len(self.edges), source=a, target=b,
                                          data=SimpleNamespace(cost=float(cost))))


@pytest.mark.parametrize("seed", range(5))
def test_incremental_cost_to_go_equals_dijkstra_random_graphs(seed):
    rng = np.random.default_rng(seed)
    g = _FakeGraph()
    g.add_vertex()
    goal = g.add_vertex()
    h = CostToGo(g, goal)
    for _ in range(40):                          # batches of new vertices and edges
        for _ in range(rng.integers(0, 3)):
            g.add_vertex()
        n = len(g.states)
        for _ in range(rng.integers(0, 6)):
            a, b = rng.integers(0, n, 2)
            if a != b:
                g.add_edge(a, b, rng.choice([0.0, rng.uniform(0, 10)]))
        before = h.values()
        changed = h.update()
        after = h.values()
        _same_h(after, dijkstra_cost_to_go(g, goal))
        assert after[goal] == 0.0
        # exactly the vertices whose value went down are reported
        grown = np.concatenate([before, np.full(len(after) - len(before), np.inf)])
        assert changed == sorted(np.flatnonzero(after < grown).tolist())


def test_cost_to_go_rejects_negative_costs():
    g = _FakeGraph()
    g.add_vertex()
    goal = g.add_vertex()
    g.add_edge(0, goal, -1.0)
    with pytest.raises(ValueError, match="non-negative"):
        CostToGo(g, goal)


def test_heuristic_equals_dijkstra_after_every_batch_env1(env1):
    problem, pc = env1
    pl = InformedBBT(problem, pc, seed=0)
    for _ in range(6):
        pl._new_batch({})
        _same_h(pl.h.values(), dijkstra_cost_to_go(pl.graph, pl.v_goal))
    assert np.isfinite(pl.h.values()).sum() > 10
    assert pl.h[pl.v_start] > 0 and pl.h[pl.v_goal] == 0


@pytest.fixture(scope="module")
def exhausted(env1):
    """Exhaustive BBT, RRBT and informed runs on the same 60 samples (seeds 3, 4)."""
    problem, pc = env1
    out = {}
    for seed in (3, 4):
        for name, kw in (("bbt", {}), ("rrbt", {}),
                         ("informed", dict(informed_sampling=False)),
                         ("informed-nocontour", dict(informed_sampling=False, contour=None))):
            cls = PLANNERS.get(name.split("-")[0])
            pl = cls(problem, pc, seed=seed, **kw)
            out[name, seed] = pl.solve(SampleBudget(60))
    return out


def test_heuristic_never_overestimates_belief_cost_to_go(exhausted):
    """Along every belief path to the goal of the exhaustive search (all goal nodes ever
    created, pruned or not), the remaining belief cost from each node is >= h."""
    for seed in (3, 4):
        for name in ("bbt", "rrbt"):
            pl = exhausted[name, seed].planner_obj
            h = dijkstra_cost_to_go(pl.graph, pl.v_goal)
            goal_nodes = [nd for nd in pl.tree.nodes if nd.vertex == pl.v_goal]
            assert goal_nodes
            checked = 0
            for g in goal_nodes:
                for a in pl.tree.path_to(g.id):
                    assert g.cost - a.cost >= h[a.vertex] * (1 - 1e-12) - 1e-9
                    checked += 1
            assert checked > len(goal_nodes)


def test_h_start_below_best_cost_for_every_planner(exhausted):
    for (_, _), res in exhausted.items():
        assert res, res.note
        pl = res.planner_obj
        h = dijkstra_cost_to_go(pl.graph, pl.v_goal)
        assert 0 < h[pl.v_start] <= res.best_cost


@pytest.mark.parametrize("seed", [3, 4])
def test_exhaustive_informed_finds_the_same_best_cost(exhausted, seed):
    """Same samples (informed sampling off), exhaustive search: the same best plan, with
    far fewer propagations (nodes with c + h >= c_best are never expanded)."""
    bbt, rrbt = exhausted["bbt", seed], exhausted["rrbt", seed]
    assert bbt.best_cost == pytest.approx(rrbt.best_cost, rel=1e-9)
    for name in ("informed", "informed-nocontour"):
        inf = exhausted[name, seed]
        np.testing.assert_array_equal(np.array(inf.planner_obj.graph.states),
                                      np.array(bbt.planner_obj.graph.states))
        assert inf.best_cost == pytest.approx(bbt.best_cost, rel=1e-9)
        if inf.path.vertex_ids != bbt.path.vertex_ids:
            # an exact tie: two plans of bitwise the same cost (seed 4: the loop
            # 0-22-31-0 run either way round), which search orders may resolve differently
            assert inf.best_cost == bbt.best_cost
            assert sorted(inf.path.vertex_ids) == sorted(bbt.path.vertex_ids)
        assert inf.stats["propagations"] < bbt.stats["propagations"]
        # every node left unexpanded is provably useless: parked with f >= c_best
        pl = inf.planner_obj
        for nd in pl.tree.nodes:
            if nd.alive and nd.expanded < len(pl.graph.out[nd.vertex]):
                assert pl.useless(nd)


def test_no_nominal_path_means_no_propagation(env1):
    """Seed 0 with 60 samples: the graph has no path from the start to the goal, so h(start)
    is inf and the start node is never expanded (BBT searches it all for nothing)."""
    problem, pc = env1
    res = plan(problem, pc, planner="informed", seed=0, stop="exhaust", max_samples=60)
    assert not res
    pl = res.planner_obj
    assert math.isinf(pl.h[pl.v_start])
    assert res.stats["propagations"] == 0
    assert res.stats["samples"] == 60


@pytest.mark.parametrize("seed", [0, 5, 6])
def test_new_batch_only_when_nothing_below_c_best_is_left(env1, seed, monkeypatch):
    """With ``rounds_per_batch`` unset, a batch is drawn only when the contours have nothing
    left to raise: every alive node with ``f < c_best`` (finite ``f`` before the first
    solution) has been propagated along all of its vertex's out-edges.  (Nodes created above
    the contour during a round wait in ``Q_next``; they once escaped the raise and a batch
    came early, at 120 instead of 80 samples on env1 seed 0.)"""
    problem, pc = env1
    pc = pc.with_planner_params(park=True, bridge=None, bridge_std=None)
    pl = InformedBBT(problem, pc, seed=seed, rounds_per_batch=None, informed_sampling=False)
    draws = []
    original = InformedBBT._new_batch

    def checked(self, q_next):
        if self.graph.samples:          # (the first batch finds nothing to expand)
            out = self.graph.out
            waiting = [nd for nd in self.tree.nodes if nd.alive and not self.useless(nd)
                       and nd.expanded < len(out[nd.vertex])]
            draws.append(len(waiting))
        original(self, q_next)

    monkeypatch.setattr(InformedBBT, "_new_batch", checked)
    res = pl.solve(FirstSolution())
    assert res.best_cost is not None and len(draws) >= 1
    assert draws == [0] * len(draws)


# -- informed sampling ----------------------------------------------------------------------
def test_cost_bound_is_below_every_edge_and_path_cost(env1):
    problem, method = env1
    st = method.make_steering(problem)
    bound = make_cost_bound(st, 150.0)
    rng = np.random.default_rng(0)
    for i in range(300):
        a = np.r_[rng.uniform(0, 10, 2), rng.normal(0, 1, 2) * (i % 2)]
        b = np.r_[rng.uniform(0, 10, 2), rng.normal(0, 1, 2) * (i % 3 == 0)]
        e = st.connect(a, b)
        assert bound(a, b)[0] <= e.cost
    # tight for one rest-to-rest edge (its horizon is below max_steps) ...
    e = st.connect(problem.x0, problem.goal.state)
    assert bound(problem.x0, problem.goal.state)[0] == pytest.approx(e.cost, rel=1e-5)
    # ... and a lower bound for chains of edges
    for _ in range(100):
        pts = [np.r_[rng.uniform(0, 10, 2), 0.0, 0.0] for _ in range(rng.integers(2, 7))]
        total = sum(st.connect(p, q).cost for p, q in zip(pts[:-1], pts[1:], strict=True))
        assert bound(pts[0], pts[-1])[0] <= total


def test_no_bound_for_other_backends(tmp_path):
    problem, pc = load_problem(ROOT / "experiments" / "dubins.toml")
    pl = InformedBBT(problem, pc, seed=0)
    assert not pl.informed_sampling
    assert pl.graph.sampler is pl.sampler
    assert make_cost_bound(pc.make_steering(problem), 10.0) is None


def test_informed_sampler_rejection_and_fallback(env1):
    problem, method = env1
    st = method.make_steering(problem)
    stats = Counter()
    c_star = [math.inf]
    base = Sampler(problem.sample_low, problem.sample_high, problem.environment,
                   problem.model.position, seed=1)
    s = InformedSampler(base, st, problem.x0, problem.goal.state, lambda: c_star[0], stats,
                        max_tries=50)
    ref = Sampler(problem.sample_low, problem.sample_high, problem.environment,
                  problem.model.position, seed=1)
    np.testing.assert_array_equal(s(), ref())       # no solution yet: the uniform stream
    c_star[0] = 60.0                                 # about 10% of the box is informed
    xs = np.array([s() for _ in range(30)])
    assert stats["informed_samples"] == 30 and stats["informed_rejected"] > 30
    assert s.informed(xs).all()
    c_star[0] = 1.0                                  # below lb(start, goal): empty set
    s()
    assert stats["informed_fallback"] == 1


def test_informed_sampling_determinism_and_effect(env1):
    """With informed sampling on, the same seed gives the same run; once the first solution
    exists, samples outside the informed set are rejected."""
    problem, pc = env1
    runs = [plan(problem, pc, planner="informed", seed=4, stop="exhaust", max_samples=100)
            for _ in range(2)]
    a, b = runs
    assert a and a.best_cost == b.best_cost
    assert a.path.vertex_ids == b.path.vertex_ids
    np.testing.assert_array_equal(np.array(a.planner_obj.graph.states),
                                  np.array(b.planner_obj.graph.states))
    for k in ("propagations", "samples", "belief_nodes", "edges"):
        assert a.stats[k] == b.stats[k]
    pa = a.planner_obj
    assert pa.informed_sampling
    assert pa.heuristic_stats == b.planner_obj.heuristic_stats
    assert pa.heuristic_stats["informed_samples"] > 0
    # The runs agree with a stop-at-first run up to the first solution; every vertex added
    # after it was sampled in the informed set of a c* <= the first solution's cost.
    first = plan(problem, pc, planner="informed", seed=4, stop="first", max_samples=100)
    assert first.best_cost == a.trace[0][1]
    n_first = len(first.planner_obj.graph.states)
    later = np.array(pa.graph.states[n_first:])
    assert len(later) > 0 and pa.heuristic_stats["informed_fallback"] == 0
    assert pa.graph.sampler.informed(later).all()
    lb = pa.graph.sampler.bound
    assert (lb(problem.x0, later) + lb(later, problem.goal.state) < first.best_cost).all()


def test_first_solution_deterministic(env1):
    problem, pc = env1
    a = plan(problem, pc, planner="informed", seed=3)
    b = plan(problem, pc, planner="informed", seed=3)
    assert a and a.best_cost == b.best_cost
    assert a.first_solution_propagations == b.first_solution_propagations
    assert a.path.vertex_ids == b.path.vertex_ids


# -- configuration and command line -----------------------------------------------------------
def test_config_and_registry(env1):
    assert PLANNERS.get("informed") is InformedBBT
    from bbt.apps.config import parse_toml

    data = parse_toml(ENV1)
    data["planner"].update(name="informed", informed_sampling=False)
    problem, pc = problem_from_dict(data)
    assert pc.planner == "informed" and pc.planner_params["informed_sampling"] is False
    res = plan(problem, pc, seed=3)
    assert res.planner == "informed" and not res.planner_obj.informed_sampling
    data["planner"]["informed_sampling"] = "maybe"
    with pytest.raises(ValueError, match="informed_sampling"):
        problem_from_dict(data)
    with pytest.raises(ParameterError, match="planner.contour: must be >= 0"):
        InformedBBT(problem, contour=-1.0)


def test_cli_plan_and_compare(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["plan", str(ENV1), "--planner", "informed", "--seed", "3", "--quiet",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["planner"] == "informed"
    res = compare(ENV1, ["bbt", "informed"], seeds=[3], stop="first", out=tmp_path / "cmp",
                  plots=False)
    assert set(res.summary["per_planner"]) == {"bbt", "informed"}
    assert res.summary["per_planner"]["informed"]["solved"] == 1
