"""The sampler's bridge test for narrow passages and BBT's postponement of the nodes that
cannot reach the goal (``park``): checked against brute force and against RRBT."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bbt.api import plan
from bbt.apps.config import load_problem
from bbt.engine.environment import Environment, box
from bbt.engine.graph import GoalReach, Sampler

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"
SUITE_WALL = ROOT / "experiments" / "suite" / "peer_rrbt_wall.toml"


# -- GoalReach against a from-scratch search ---------------------------------------------------
@dataclass
class _Edge:
    source: int
    target: int


class _Graph:
    def __init__(self, n: int) -> None:
        self.states = [None] * n
        self.edges: list[_Edge] = []


def _reaches_goal(n: int, edges, goal: int) -> set[int]:
    """The vertices with a path to ``goal``: a forward search from every vertex."""
    out: dict[int, list[int]] = {}
    for e in edges:
        out.setdefault(e.source, []).append(e.target)
    found = set()
    for v in range(n):
        seen, stack = {v}, [v]
        while stack:
            u = stack.pop()
            for w in out.get(u, ()):
                if w not in seen:
                    seen.add(w)
                    stack.append(w)
        if goal in seen:
            found.add(v)
    return found


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(2, 25).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)),
                         max_size=60), st.integers(1, 6))))
def test_goal_reach_is_the_set_of_vertices_with_a_path_to_the_goal(case):
    """Edges arrive in batches (as RRG-D adds them); after every update the set equals a
    from-scratch search, and ``update`` returns exactly the vertices that joined."""
    n, pairs, batches = case
    g = _Graph(n)
    reach = GoalReach(g, goal=1)
    before = {1}
    cut = np.linspace(0, len(pairs), batches + 1).astype(int)
    for a, b in zip(cut[:-1], cut[1:], strict=True):
        g.edges += [_Edge(s, t) for s, t in pairs[a:b]]
        joined = reach.update()
        truth = _reaches_goal(n, g.edges, 1)
        assert {v for v in range(n) if v in reach} == truth
        assert set(joined) == truth - before and len(joined) == len(set(joined))
        before = truth


# -- the bridge test -------------------------------------------------------------------------
GAP = (4.5, 5.5, 4.5, 5.0)        # x0, x1, y0, y1 of the gap in env1's wall


def _wall_env() -> Environment:
    return Environment([[0, 10], [0, 10]], [box(0, 4.5, 4.5, 5.0), box(5.5, 4.5, 10, 5.0)])


def _in_gap(X: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = GAP
    return (X[:, 0] >= x0) & (X[:, 0] <= x1) & (X[:, 1] >= y0) & (X[:, 1] <= y1)


def _draw(sampler: Sampler, k: int) -> np.ndarray:
    return np.array([sampler() for _ in range(k)])


def test_bridge_samples_are_free_in_the_box_and_lie_in_the_gap():
    """The wall's two halves are the only obstacles, so a free midpoint of two points
    inside them lies in the convex hull of the wall minus the wall: the gap (0.5 % of the
    free area).  Every bridged sample is there; the rest are uniform; every sample is free
    and in the sampling box, and a seed fixes the sequence."""
    env = _wall_env()
    lo, hi = [0, 0, -1, -1], [10, 10, 1, 1]
    uni = _draw(Sampler(lo, hi, env, [0, 1], seed=3), 2000)
    s = Sampler(lo, hi, env, [0, 1], seed=3, bridge=0.5, bridge_std=1.0)
    mix = _draw(s, 2000)
    for X in (uni, mix):
        assert not env.in_collision(X[:, :2]).any()
        assert (X >= lo).all() and (X <= hi).all()
    frac_uniform = 0.5 / (100 - 5.0)
    assert abs(_in_gap(uni).mean() - frac_uniform) < 0.004
    assert s.bridged >= 20
    # bridged samples are all in the gap; the others hit it like uniform ones
    unif_part = 2000 - s.bridged
    assert _in_gap(mix).sum() >= s.bridged
    assert _in_gap(mix).sum() - s.bridged < unif_part * frac_uniform + 4 * np.sqrt(
        unif_part * frac_uniform)
    # the velocities stay uniform (only the position is moved)
    assert np.ptp(mix[:, 2]) > 1.9
    np.testing.assert_array_equal(
        mix, _draw(Sampler(lo, hi, env, [0, 1], seed=3, bridge=0.5, bridge_std=1.0), 2000))


def test_bridge_ends_must_be_in_obstacles_not_outside_the_bounds():
    """With no obstacle every bridge fails (the border is no passage) and the sampler falls
    back to uniform samples."""
    env = Environment([[0, 10], [0, 10]])
    s = Sampler([0, 0], [10, 10], env, [0, 1], seed=0, bridge=0.5, bridge_std=5.0)
    X = _draw(s, 200)
    assert s.bridged == 0 and s.bridge_fallbacks > 50
    assert (X >= 0).all() and (X <= 10).all()


def test_bridge_turns_a_footprint_along_the_doorway():
    """A 1.0 x 0.5 m robot and a 1.5 m door in a wall along y (the suite's doorway room):
    the bridge's samples are poses, free for the placed footprint, in the doorway and facing
    through it (the bridge's ends lie on the two door posts, so the passage runs along x);
    at uniform headings a quarter of the same midpoints would be poses in collision."""
    from bbt.engine.footprint import Footprint, FootprintEnvironment

    ws = Environment([[0, 12], [0, 8]], [box(6.0, 0.0, 6.4, 3.25), box(6.0, 4.75, 6.4, 8.0)])
    fp = Footprint([[-0.5, -0.25], [0.5, -0.25], [0.5, 0.25], [-0.5, 0.25]], heading=2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    lo, hi = [0.5, 0.5, -np.pi], [11.5, 7.5, np.pi]

    def bridged(seed):
        s = Sampler(lo, hi, env, [0, 1, 2], seed=seed, bridge=0.5, bridge_std=1.5)
        return np.array([x for x in (s._bridge() for _ in range(300)) if x is not None])

    B = bridged(1)
    assert len(B) >= 100
    assert not env.in_collision(B).any()
    door = (B[:, 0] > 5.0) & (B[:, 0] < 7.4) & (B[:, 1] > 3.25) & (B[:, 1] < 4.75)
    assert door.mean() > 0.8       # (the others bridge a post and the border's margin)
    facing = np.abs(np.cos(B[door, 2]))                    # 1: facing through the door
    assert np.median(facing) > 0.95 and facing.min() > 0.5
    assert (B[:, 2] >= -np.pi).all() and (B[:, 2] < np.pi).all()
    rng = np.random.default_rng(0)
    turned = np.column_stack([B[:, :2], rng.uniform(-np.pi, np.pi, len(B))])
    assert env.in_collision(turned).mean() > 0.2
    np.testing.assert_array_equal(B, bridged(1))             # a seed fixes the sequence


def test_bottleneck_is_half_the_gap_width():
    """The widest route through a wall with a gap of width w keeps clearance w / 2 (up to
    the grid's cell, by which the conservative grid errs low); a closed wall has none."""
    from bbt.engine.passages import bottleneck_clearance

    for w in (0.4, 1.0, 2.5):
        env = Environment([[0, 10], [0, 10]], [box(0, 4.5, 5 - w / 2, 5.0),
                                               box(5 + w / 2, 4.5, 10, 5.0)])
        b = bottleneck_clearance(env, [5, 2], [5, 8], max_cells=10_000)
        assert w / 2 - 0.15 <= b <= w / 2 + 1e-9
    closed = Environment([[0, 10], [0, 10]], [box(0, 4.5, 10, 5.0)])
    assert bottleneck_clearance(closed, [5, 2], [5, 8]) is None


def test_bottleneck_in_3d_is_half_the_window_width():
    """A wall with a square window of side w in a 3-D room: the widest route keeps
    clearance w / 2 (up to a voxel); the derived bridge is on for a window narrower than
    half the near radius."""
    from bbt.engine.environment3d import Environment3D, box3
    from bbt.engine.passages import bottleneck_clearance

    for w in (0.6, 1.2):
        c0, c1 = 1.5 - w / 2, 1.5 + w / 2
        walls = [box3(4, 0, 0, 4.5, 3, c0), box3(4, 0, c1, 4.5, 3, 3),
                 box3(4, 0, c0, 4.5, c0, c1), box3(4, c1, c0, 4.5, 3, c1)]
        env = Environment3D([[0, 8], [0, 3], [0, 3]], walls)
        b = bottleneck_clearance(env, [1, 1.5, 1.5], [7, 1.5, 1.5], max_cells=20_000)
        assert w / 2 - 0.2 <= b <= w / 2 + 1e-9


def test_bridge_defaults_follow_the_map():
    """Derived: a third of the samples where the widest route passes a gap narrower than
    half the near radius (env1's 1 m gap, radius 2.5), none where the route is wide (the
    bug trap's 4 m mouth) or the map has no obstacles; the offset is 0.5 x max_radius."""
    problem, method = load_problem(ENV1)
    r = plan(problem, method.with_planner_params(bridge=None), seed=0,
             stop="exhaust", max_samples=30)
    prov = r.settings
    assert prov["planner.bridge"]["source"] == "derived"
    assert np.isclose(prov["planner.bridge"]["value"], 1 / 3)
    assert np.isclose(prov["planner.bridge_std"]["value"], 0.5 * 2.5)
    assert r.planner_obj.sampler.bridged > 0
    empty = problem.__class__(**{**problem.__dict__, "environment": Environment(
        problem.environment.bounds, (), problem.environment.regions,
        problem.environment.default_noise_std)})
    r = plan(empty, method.with_planner_params(bridge=None), seed=0, stop="exhaust",
             max_samples=10)
    assert r.settings["planner.bridge"]["value"] == 0.0
    assert "no obstacles" in r.settings["planner.bridge"]["rule"]
    trap, tm = load_problem(ROOT / "experiments" / "suite" / "bug_trap.toml")
    r = plan(trap, tm, seed=0, stop="exhaust", max_samples=10)
    assert r.settings["planner.bridge"]["value"] == 0.0
    assert "at least 0.5 x the near radius" in r.settings["planner.bridge"]["rule"]


# -- parking ---------------------------------------------------------------------------------
def _tree(result):
    t = result.planner_obj.tree
    return {v: sorted((round(nd.cost, 7), tuple(np.round(nd.P, 9).ravel()),
                       tuple(np.round(nd.Pt, 9).ravel())) for nd in t.alive_at(v))
            for v in t.at_vertex if t.at_vertex[v]}


def test_parking_keeps_proposition_1():
    """Exhaustive runs on the same samples: BBT with parking (and bridge sampling) builds
    RRBT's tree, node for node (exact order)."""
    problem, method = load_problem(ENV1)
    m = method.with_planner_params(epsilon=0.0, park=True, bridge=0.5)
    for seed in (0, 1):
        a = plan(problem, m, planner="bbt", seed=seed, stop="exhaust", max_samples=15)
        b = plan(problem, m, planner="rrbt", seed=seed, stop="exhaust", max_samples=15)
        assert _tree(a) == _tree(b)
        assert a.best_cost == b.best_cost


def test_parking_searches_nothing_before_a_nominal_path_exists():
    """Until the nominal graph links the start to the goal BBT only samples: no belief node
    beyond the root is created, and it is created as soon as the path appears."""
    problem, method = load_problem(ENV1)
    r = plan(problem, method.with_planner_params(park=True), planner="bbt", seed=0,
             stop="first", time_limit=30)
    assert r
    g = r.planner_obj.graph

    def linked(k: int) -> bool:        # a path from vertex 0 to 1 among the first k vertices
        sub = [e for e in g.edges if e.source < k and e.target < k]
        return 0 in _reaches_goal(k, sub, 1)

    marks = r.planner_obj.stats.marks
    seen_path = False
    for nodes, vertices, _edges, _t in marks:
        if not linked(vertices):
            assert not seen_path
            assert nodes == 1                    # the root only: nothing was propagated
        else:
            seen_path = True
    assert seen_path and r.planner_obj.stats.parked > 0
