"""Polygon footprints rotated by the heading (bbt.engine.footprint), checked against
brute-force shapely placements, Gaussian tails and an independent Monte Carlo."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from scipy.stats import norm

from bbt.api import plan
from bbt.apps.config import ConfigError, load_problem
from bbt.base.errors import ParameterError
from bbt.engine import kernels
from bbt.engine.environment import Environment, box
from bbt.engine.footprint import (
    Footprint,
    FootprintEnvironment,
    collision_coords,
    footprints_collide,
    mc_counts,
    pose_clearances,
)
from bbt.engine.propagation import propagate_batch
from bbt.plugins.chance import GaussianBoundChance, MonteCarloChance

HERE = Path(__file__).resolve().parents[1] / "experiments"
CAR4 = HERE / "car4_symbolic.toml"
ENV1 = HERE / "double_integrator_env1.toml"
RECT = [[-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5]]
KITE = [[0.0, 0.0], [1.5, -0.3], [1.2, 0.8], [-0.4, 0.6]]          # convex, off-centre
NOTCH = [[-1, -1], [1, -1], [1, 1], [0, 0.2], [-1, 1]]              # non-convex
TRI = shapely.Polygon([(5, 5), (9, 5), (6, 8)])
ELL = shapely.Polygon([(1, 1), (3, 1), (3, 2), (2, 2), (2, 4), (1, 4)])   # non-convex


def brute(ws: Environment, fp: Footprint, poses: np.ndarray) -> np.ndarray:
    """Shapely on the rotated polygons: meets an obstacle, or not strictly inside the bounds."""
    polys = fp.polygons(poses)
    (x0, x1), (y0, y1) = ws.bounds
    out = ~shapely.contains_properly(shapely.box(x0, y0, x1, y1), polys)
    if ws.obstacles:
        out |= shapely.intersects(shapely.union_all(ws.obstacles), polys)
    return out


@pytest.mark.parametrize("verts", [RECT, KITE, NOTCH])
@pytest.mark.parametrize("obstacles", [[box(4, 0.5, 4.5, 3), TRI], [box(4, 0.5, 4.5, 3), ELL]])
def test_footprint_collision_is_the_brute_force_shapely_check(verts, obstacles):
    ws = Environment([[0, 10], [0, 10]], obstacles)
    fp = Footprint(verts, 2)
    rng = np.random.default_rng(len(verts) + len(obstacles[1].exterior.coords))
    poses = np.column_stack([rng.uniform(-0.5, 10.5, (20000, 2)), rng.uniform(-7, 7, 20000)])
    truth = brute(ws, fp, poses)
    assert 0.2 < truth.mean() < 0.95
    np.testing.assert_array_equal(footprints_collide(ws, fp, poses), truth)
    with kernels.use("numpy"):
        np.testing.assert_array_equal(footprints_collide(ws, fp, poses), truth)
    env = FootprintEnvironment.from_workspace(ws, fp)
    np.testing.assert_array_equal(env.in_collision(poses.reshape(100, 200, 3)),
                                  truth.reshape(100, 200))


def test_touching_counts_and_non_finite_poses_collide():
    ws = Environment([[0, 10], [0, 10]], [box(4, 4, 6, 6)])
    fp = Footprint(RECT, 2)
    poses = np.array([[3.0, 5.0, 0.0],            # front edge on the box's left face
                      [3.0 - 1e-6, 5.0, 0.0],     # just clear
                      [1.0, 5.0, 0.0],            # rear edge on the bounds
                      [5.0, 3.0, math.pi / 2],    # rotated: its front on the box's bottom
                      [np.nan, 5.0, 0.0]])
    assert footprints_collide(ws, fp, poses).tolist() == [True, False, True, True, True]


@pytest.mark.skipif(not kernels.ENABLED, reason="numba not available")
@pytest.mark.parametrize("verts", [RECT, KITE])
def test_compiled_mc_counts_are_a_loop_that_stops_at_the_limit(verts, stopping_loop_counts):
    """mc_counts (blocks of draws, branch-free separating-axis tests) against a loop over
    footprints_collide, draw by draw, that stops at the limit-th hit: the same hit counts and
    the same draws tested, with touching placements, draws off the map, tails of every
    length and limits reached anywhere."""
    ws = Environment([[0, 10], [0, 10]], [box(4, 4, 6, 6), TRI])
    fp = Footprint(verts, 2)
    rng = np.random.default_rng(len(verts))
    N, S = 300, 50
    z = rng.normal(size=(N, 3))
    z = np.ascontiguousarray(z[np.argsort(np.linalg.norm(z, axis=1))])
    mu = np.column_stack([rng.uniform(0.5, 9.5, (S, 2)), rng.uniform(-3, 3, S)])
    L = np.linalg.cholesky(np.eye(3) * rng.choice([0.01, 0.1, 0.5], (S, 1, 1)))
    L[:4] = 0.0                                             # every draw is the mean:
    mu[:4] = [[3.0, 5.0, 0.0], [5.0, 3.0, math.pi / 2], [1.0, 5.0, 0.0], [3.0 - 1e-6, 5.0, 0.0]]
    start = rng.integers(0, N + 1, S)
    start[:6] = 0
    start[6:8] = N, N - 1
    limit = rng.choice([1, 2, 5, 20, N + 1], S)
    limit[:4] = 3, 100, N + 1, 1
    P = mu[:, None, :] + (L[:, None, :, 0] * z[None, :, 0, None]
                          + L[:, None, :, 1] * z[None, :, 1, None]
                          + L[:, None, :, 2] * z[None, :, 2, None])
    hit = footprints_collide(ws, fp, P.reshape(-1, 3)).reshape(S, N)
    with kernels.use("numpy"):
        np.testing.assert_array_equal(footprints_collide(ws, fp, P.reshape(-1, 3)),
                                      hit.ravel())
    want_hits, want_tested = stopping_loop_counts(hit, start, limit)
    hits, tested = mc_counts(ws, fp, mu, L, start, limit, z)
    np.testing.assert_array_equal(hits, want_hits)
    np.testing.assert_array_equal(tested, want_tested)
    if verts is RECT:
        assert hit[:4].all(axis=1).tolist() == [True, True, True, False]
    stopped = want_hits >= limit
    assert stopped.sum() > 8 and (~stopped & (want_hits > 0)).sum() > 3
    assert len(set((want_tested[stopped] % 64).tolist())) > 4


def _random_poses_and_distances(ws: Environment, fp: Footprint, seed: int):
    """3000 random poses on the 10 x 10 map, shapely's distance from each placed footprint
    to the obstacles and walls (0 where it collides, by :func:`brute`), and the collisions."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(0, 10, (3000, 2)), rng.uniform(-4, 4, 3000)])
    polys = fp.polygons(poses)
    walls = shapely.box(0, 0, 10, 10).exterior
    d = np.minimum(shapely.distance(shapely.union_all(ws.obstacles), polys),
                   shapely.distance(walls, polys))
    hit = brute(ws, fp, poses)
    d[hit] = 0.0
    return poses, d, hit


def test_clearance_is_a_lower_bound_of_the_placed_footprints_distance():
    ws = Environment([[0, 10], [0, 10]], [box(4, 0.5, 4.5, 3), TRI])
    fp = Footprint(KITE, 2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    poses, d, _ = _random_poses_and_distances(ws, fp, seed=5)
    c = env.clearance(poses)
    assert (c <= d + 1e-9).all() and (c > 0).mean() > 0.1
    # positions without a heading: the circumscribed disc, also a lower bound
    assert (env.clearance(poses[:, :2]) == c).all()


def test_swept_check_is_conservative_and_exact_for_a_translation():
    ws = Environment([[0, 20], [0, 10]], [box(8, 0, 9, 4), box(8, 5.2, 9, 10)])
    fp = Footprint(RECT, 2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    # straight through the 1.2-wide gap at heading 0 (0.1 to spare on each side): free
    line = np.column_stack([np.linspace(2, 15, 60), np.full(60, 4.6), np.zeros(60)])
    assert env.paths_free([line]).tolist() == [True]
    # a 0.2 lateral offset clips the gap's edge: blocked
    assert env.paths_free([line + [0, 0.2, 0]]).tolist() == [False]
    # two placements either side of the wall, both free: the sweep between them is not
    jump = np.array([[6.0, 2.0, 0.0], [11.0, 2.0, 0.0]])
    assert not brute(ws, fp, jump).any()
    assert env.paths_free([jump]).tolist() == [False]
    # a turn on the spot next to the wall: free at both ends, the corners sweep into it
    # (the corner (1, -0.5) reaches x + 1 at headings 0 and 2 atan(0.5), x + 1.118 between)
    turn = np.array([[6.95, 2.0, 0.0], [6.95, 2.0, 2 * math.atan(0.5)]])
    assert not brute(ws, fp, turn).any()
    mid = np.array([[6.95, 2.0, math.atan(0.5)]])
    assert brute(ws, fp, mid).all() and env.paths_free([turn]).tolist() == [False]
    # random polylines: whatever the swept check accepts has every densely interpolated
    # placement free (reference on the segment, heading turning the shorter way)
    rng = np.random.default_rng(2)
    lines = []
    for _ in range(300):
        a = np.array([rng.uniform(1, 19), rng.uniform(1, 9), rng.uniform(-3, 3)])
        steps = rng.normal(0, [0.4, 0.4, 0.3], (6, 3))
        lines.append(np.cumsum(np.vstack([a, steps]), axis=0))
    ok = env.paths_free(lines)
    assert 0.1 < ok.mean() < 0.9
    t = np.linspace(0, 1, 25)[:, None]
    for line in np.asarray(lines)[ok]:
        d = line[1:] - line[:-1]
        d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
        dense = (line[:-1, None, :] + t[None] * d[:, None, :]).reshape(-1, 3)
        assert not brute(ws, fp, dense).any()


def test_pose_clearance_is_a_lower_bound_tighter_than_the_disc():
    """The compiled per-pose bound (the footprint placed at its heading) against shapely's
    distance from the placed polygon to the obstacles and walls: never above it, 0 where
    they meet, and above the heading-free disc bound on most poses (the chance evaluator
    takes the larger of the two)."""
    ws = Environment([[0, 10], [0, 10]], [box(4, 0.5, 4.5, 3), TRI])
    fp = Footprint(KITE, 2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    poses, d, hit = _random_poses_and_distances(ws, fp, seed=7)
    c = pose_clearances(ws, fp, poses)
    assert (c <= d + 1e-9).all()
    assert (c[hit] == 0).all() and (c[~hit] > 0).mean() > 0.95
    disc = env.clearance(poses)
    free = ~hit & (disc > 0)
    assert (c[free] >= disc[free]).mean() > 0.95 and np.median(c[free] - disc[free]) > 0.2
    assert np.median(c[~hit] / np.maximum(d[~hit], 1e-12)) > 0.9     # close to exact


def test_the_heading_aware_tail_tests_fewer_draws_for_the_same_counts(monkeypatch):
    """A 1 x 0.5 footprint crossing a 1.5 m doorway aligned with it: the per-pose bound
    starts the tails much further out than the disc bound (reference point clearance
    less the circumscribed radius), and every estimate is the same."""
    ws = Environment([[0, 12], [0, 8]], [box(6, 0, 6.4, 3.25), box(6, 4.75, 6.4, 8)])
    fp = Footprint([[-0.5, -0.25], [0.5, -0.25], [0.5, 0.25], [-0.5, 0.25]], 2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    rng = np.random.default_rng(3)
    S = 200
    mu = np.column_stack([rng.uniform(5.0, 7.4, S), rng.normal(4.0, 0.1, S),
                          rng.normal(0.0, 0.05, S)])
    cov = np.zeros((S, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = rng.uniform(0.01, 0.04, S)
    cov[:, 2, 2] = rng.uniform(1e-4, 4e-3, S)

    def run(tight: bool):
        mc = MonteCarloChance(env, 0.02, samples=2000, seed=2)
        if not tight:
            monkeypatch.setattr(MonteCarloChance, "_footprint_reach",
                                lambda self, mu, sym, lam, clr: (lam, clr))
        p = mc.probabilities(mu, cov, env.clearance(mu))
        d = mc.probabilities(mu, cov, env.clearance(mu), decide=True)
        monkeypatch.undo()
        return p, d, mc.points_tested

    p_new, d_new, n_new = run(True)
    p_old, d_old, n_old = run(False)
    full = MonteCarloChance(env, 0.02, samples=2000, seed=2).probabilities(mu, cov)
    np.testing.assert_array_equal(p_new, full)
    np.testing.assert_array_equal(p_old, full)
    np.testing.assert_array_equal(d_new < 0.02, full < 0.02)
    np.testing.assert_array_equal(d_old < 0.02, full < 0.02)
    assert 0 < (full > 0).mean() < 1
    assert n_new * 3 < n_old, (n_new, n_old)


def _corridor(half_width: float):
    return Environment([[-50, 50], [-half_width, half_width]])


def test_a_long_robot_with_an_uncertain_heading_needs_more_room_than_its_disc():
    """A 2 x 0.5 robot centred in a corridor 1.3 wide (y in [-0.65, 0.65]), lateral std
    0.1: at heading 0 it touches a wall exactly when |y| >= 0.4 (a Gaussian tail, as the
    disc of radius 0.25 at its centre); with a heading std of 0.1 rad its corners swing out,
    and the probability (checked against an independent shapely Monte Carlo) is higher."""
    ws = _corridor(0.65)
    fp = Footprint([[-1, -0.25], [1, -0.25], [1, 0.25], [-1, 0.25]], 2)
    env = FootprintEnvironment.from_workspace(ws, fp)
    s = 0.1
    n = 40_000
    mc = MonteCarloChance(env, 0.5, samples=n, seed=4)
    mean = np.array([[0.0, 0.0, 0.0]])
    fixed = np.array([[[0.01, 0, 0], [0, s * s, 0], [0, 0, 0.0]]])
    tail = 2 * (1 - norm.cdf(0.4 / s))
    p0 = mc.probabilities(mean, fixed)[0]
    assert abs(p0 - tail) < 5 * math.sqrt(tail * (1 - tail) / n)
    disc = MonteCarloChance(ws.for_robot_radius(0.25), 0.5, samples=n, seed=4)
    pd = disc.probabilities(mean[:, :2], fixed[:, :2, :2])[0]
    assert abs(pd - tail) < 5 * math.sqrt(tail * (1 - tail) / n)
    turning = fixed.copy()
    turning[0, 2, 2] = 0.1 ** 2
    p = mc.probabilities(mean, turning)[0]
    rng = np.random.default_rng(11)
    draws = rng.multivariate_normal(mean[0], turning[0], size=n)
    ref = brute(ws, fp, draws).mean()
    assert abs(p - ref) < 5 * math.sqrt(ref * (1 - ref) * 2 / n)
    assert p > 3 * tail and ref > 3 * tail
    # the analytic bound uses the circumscribed disc, which does not fit in this corridor
    with pytest.raises(ParameterError, match="circumscribed disc .* does not fit"):
        GaussianBoundChance(env, 0.5)
    # in a wider one it covers every heading: conservative
    wide = FootprintEnvironment.from_workspace(_corridor(1.3), fp)
    mean = np.array([[0.0, 0.8, 0.0]])
    gb = GaussianBoundChance(wide, 0.5).probabilities(mean, turning)[0]
    p = MonteCarloChance(wide, 0.5, samples=n, seed=4).probabilities(mean, turning)[0]
    assert gb >= p > 0
    assert gb == pytest.approx(GaussianBoundChance(_corridor(1.3).for_robot_radius(fp.radius),
                                                   0.5).probabilities(mean[:, :2],
                                                                      turning[:, :2, :2])[0])


def test_the_skip_and_the_decision_mode_agree_with_the_full_estimate():
    ws = Environment([[0, 10], [0, 10]], [box(4, 0.5, 4.5, 3), TRI])
    env = FootprintEnvironment.from_workspace(ws, Footprint(KITE, 2))
    rng = np.random.default_rng(8)
    S = 300
    mu = np.column_stack([rng.uniform(1, 9, (S, 2)), rng.uniform(-3, 3, S)])
    A = rng.normal(0, 0.15, (S, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2)
    mc = MonteCarloChance(env, 0.05, samples=400, seed=1)
    full = mc.probabilities(mu, cov)
    skipped = mc.probabilities(mu, cov, env.clearance(mu))
    np.testing.assert_array_equal(full, skipped)
    decided = mc.probabilities(mu, cov, env.clearance(mu), decide=True)
    np.testing.assert_array_equal(decided < 0.05, full < 0.05)
    with kernels.use("numpy"):
        np.testing.assert_array_equal(mc.probabilities(mu, cov, env.clearance(mu)), full)


def test_config_errors_name_the_field():
    sq = "[[0, 0], [1, 0], [1, 1], [0, 1]]"
    cases = [
        ("robot.footprint=[[0, 0], [1, 1], [1, 0], [0, 1]]", "robot.footprint: footprint is "
         "not a simple polygon"),
        ("robot.footprint=[[0, 0], [1, 0]]", "robot.footprint: footprint needs at least 3"),
        ("robot.footprint=[[0, 0], [1, 0], [2, 0]]", "robot.footprint: footprint (has zero "
         "area|is not a simple polygon)"),
        ("robot.footprint=[[0, 0, 1], [1, 0, 1], [2, 1, 0]]", "robot.footprint: footprint "
         "must be a list of"),
        ("robot.heading=\"q\"", "robot.heading: unknown state 'q'"),
        ("robot.heading=\"x\"", "robot.heading: 'x' is a position coordinate"),
    ]
    for override, msg in cases:
        extra = [] if "footprint" in override else [f"robot.footprint={sq}"]
        with pytest.raises(ConfigError, match=msg):
            load_problem(CAR4, [override, *extra])
    with pytest.raises(ConfigError, match="robot: give one of radius .* and footprint"):
        load_problem(CAR4, [f"robot.footprint={sq}", "robot.radius=0.2"])
    with pytest.raises(ConfigError, match="robot.heading: only with robot.footprint"):
        load_problem(CAR4, ["robot.heading=\"th\""])
    with pytest.raises(ConfigError, match="robot.heading: the model has no angle"):
        load_problem(ENV1, [f"robot.footprint={sq}"])
    with pytest.raises(ConfigError, match="start.state: pose .* footprint overlaps"):
        load_problem(CAR4, ["robot.footprint=[[-2, -0.5], [2, -0.5], [2, 0.5], [-2, 0.5]]"])
    # a named heading: the same as the first angle
    p1, _ = load_problem(CAR4, [f"robot.footprint={sq}", "robot.heading=\"th\""])
    p2, _ = load_problem(CAR4, [f"robot.footprint={sq}"])
    assert p1.environment.footprint.heading == p2.environment.footprint.heading == 2
    assert collision_coords(p1.model, p1.environment) == [0, 1, 2]


def test_propagation_gives_the_chance_evaluator_the_heading():
    """The batched recursion's (x, y, heading) marginal and probabilities equal the
    per-pair reference loop's."""
    problem, method = load_problem(CAR4, [f"robot.footprint={RECT}",
                                          "chance.samples=300"])
    res = plan(problem, method, seed=0, max_samples=20)
    pl = res.planner_obj
    assert pl.prop.marg == [0, 1, 2]
    edges = [e.data for e in pl.graph.edges[:12]]
    P0 = np.repeat(problem.P0[None], len(edges), axis=0)
    Pt0 = np.repeat(problem.Pt0[None], len(edges), axis=0)
    out = propagate_batch(pl.prop, P0, Pt0, edges)
    for i, e in enumerate(edges):
        ref = pl.prop.reference(problem.P0, problem.Pt0, e)
        np.testing.assert_allclose(out.P[i], ref.P[-1], rtol=1e-9, atol=1e-12)
        assert out.ok[i] == (ref.probs.max() < problem.delta)


def test_car_plan_keeps_its_footprint_clear_along_the_nominal():
    small = [[-0.6, -0.3], [0.6, -0.3], [0.6, 0.3], [-0.6, 0.3]]
    problem, method = load_problem(CAR4, [f"robot.footprint={small}"])
    res = plan(problem, method, seed=0)
    assert res
    ws = problem.environment.workspace
    fp = problem.environment.footprint
    poses = res.path.states[:, [0, 1, 2]]
    assert not brute(ws, fp, poses).any()
    assert res.path.max_collision_probability < problem.delta
    # the exported map is the workspace, with the body-frame polygon
    env_doc = res.to_dict(tree=True)["tree"]["environment"]
    assert env_doc["bounds"] == ws.bounds.tolist()
    assert env_doc["footprint"]["vertices"] == fp.vertices.tolist()


def test_simulate_with_the_robot_of_another_file(tmp_path, capsys):
    from bbt.apps.cli import main

    plan_file = tmp_path / "point.json"
    assert main(["plan", str(CAR4), "--seed", "0", "--save", str(plan_file), "--quiet"]) == 0
    robot = tmp_path / "car.toml"
    robot.write_text("[robot]\nfootprint = [[-1.4, -0.7], [1.4, -0.7], [1.4, 0.7], "
                     "[-1.4, 0.7]]\n")
    capsys.readouterr()
    code = main(["simulate", str(plan_file), "--runs", "200", "--robot-from", str(robot)])
    out = capsys.readouterr().out
    assert "robot from" in out and "polygon footprint of 4 vertices" in out
    assert "the plan was made for a point robot" in out
    main(["simulate", str(plan_file), "--runs", "200"])
    point = capsys.readouterr().out
    rate = [float(line.split("runs that ever collide ")[1].split()[0])
            for line in (out, point) if "runs that ever collide" in line]
    assert rate[0] > rate[1] and code in (0, 3)


@pytest.mark.parametrize("verts", [RECT, KITE, NOTCH, [[0, 0], [4, 0], [0, 3]]])
def test_min_width_is_the_least_extent_over_all_directions(verts):
    """Against a dense sweep of directions (the width is attained across an edge of the
    convex hull, so the sweep can only find it or more), invariant under rotation of the
    body frame; the rectangle's is its short side, the 3-4-5 triangle's its altitude."""
    fp = Footprint(verts, heading=2)
    V = np.asarray(verts, dtype=float)
    a = np.linspace(0.0, np.pi, 20001)
    proj = V @ np.stack([np.cos(a), np.sin(a)])
    swept = (proj.max(axis=0) - proj.min(axis=0)).min()
    assert fp.min_width <= swept + 1e-12
    assert swept - fp.min_width < 1e-3          # (the sweep's resolution)
    c, s = math.cos(0.7), math.sin(0.7)
    assert Footprint(V @ np.array([[c, s], [-s, c]]), heading=2).min_width == \
        pytest.approx(fp.min_width, rel=1e-12)
    if verts is RECT:
        assert fp.min_width == pytest.approx(1.0)
    if len(verts) == 3:
        assert fp.min_width == pytest.approx(2.4)


def test_bridge_default_measures_a_footprints_doorway_on_the_workspace():
    """The car's 1.6 m door: its circumscribed disc (radius 1.12 m) finds no grid route,
    which used to switch the bridge test off; the workspace's gap less the car's least width
    (1 m) leaves about 0.6 m, under half the near radius, so the bridge is on, and the rule
    says what was measured."""
    problem, method = load_problem(HERE / "car_footprint.toml")
    r = plan(problem, method.with_planner_params(bridge=None), seed=0, max_samples=1)
    val = r.settings["planner.bridge"]
    assert val["value"] == pytest.approx(1.0 / 3.0)
    assert "least width 1)" in val["rule"] and "facing through it" in val["rule"]
