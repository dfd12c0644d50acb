"""3-D workspaces (Environment3D, 3-D chance evaluators, models, nearest neighbours, the
quadrotor experiment), each against an independent truth: brute force, the 1-D Gaussian
tail, closed-loop Monte Carlo."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from bbt.apps.config import ConfigError, problem_from_dict
from bbt.engine import kernels
from bbt.engine.environment3d import Environment3D, box3, polyhedron
from bbt.engine.nearest import NearestNeighbors
from bbt.plugins.chance import GaussianBoundChance, MonteCarloChance
from bbt.plugins.models.linear import double_integrator, single_integrator

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "experiments" / "quadrotor_3d.toml"
BOUNDS = [[0.0, 10.0], [0.0, 8.0], [0.0, 4.0]]


def _tetra():
    return polyhedron([[6, 2, 1], [8, 2, 1], [7, 4, 1], [7, 3, 3]])


def _env():
    return Environment3D(BOUNDS, [box3(4.5, 0, 0, 5, 8, 1.4), _tetra()],
                         [(box3(0.5, 6, 2, 3.5, 8, 4), 0.01)])


def _brute_inside(pts, env, tol=1e-12):
    """Point in the collision set by a per-point loop over each obstacle's own faces."""
    out = []
    for p in pts:
        if not all(env.bounds[i, 0] < p[i] < env.bounds[i, 1] for i in range(3)):
            out.append(True)
            continue
        out.append(any(all(float(a @ p) - b <= tol for a, b in zip(o.a, o.b, strict=True))
                       for o in env.obstacles))
    return np.array(out)


def test_collision_against_brute_force():
    env = _env()
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.5, -0.5], [10.5, 8.5, 4.5], (4000, 3))
    np.testing.assert_array_equal(env.in_collision(pts), _brute_inside(pts, env))
    # closed sets: points on a face and on the bounds collide
    on = np.array([[4.5, 3.0, 0.7], [5.0, 3.0, 1.4], [2.0, 0.0, 2.0], [2.0, 4.0, 4.0]])
    assert env.in_collision(on).all()
    assert not env.in_collision(np.array([[2.0, 4.0, 2.0]]))[0]


def test_polyhedron_from_vertices_merges_coplanar_faces_and_detects_boxes():
    cube = polyhedron([[x, y, z] for x in (1, 2) for y in (3, 5) for z in (0, 1)])
    assert cube.is_box and cube.bbox.tolist() == [1, 3, 0, 2, 5, 1]
    assert len(_tetra().b) == 4
    with pytest.raises(ValueError, match="coplanar"):
        polyhedron([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])


def test_segments_against_dense_sampling():
    """A segment is blocked exactly when some point along it collides (checked on 2000
    points per segment; segments whose verdict could hinge on a sub-sample sliver are
    those where the dense check and the exact one disagree, and there are none)."""
    env = _env()
    rng = np.random.default_rng(1)
    a = rng.uniform([0.2, 0.2, 0.2], [9.8, 7.8, 3.8], (400, 3))
    b = a + rng.normal(0, 1.5, (400, 3))
    b = np.clip(b, 0.1, [9.9, 7.9, 3.9])
    exact = env.paths_free([np.array([p, q]) for p, q in zip(a, b, strict=True)])
    t = np.linspace(0, 1, 2000)[:, None]
    dense = np.array([not env.in_collision(p + t * (q - p)).any()
                      for p, q in zip(a, b, strict=True)])
    assert (exact == dense).mean() > 0.99 and exact[~dense].sum() == 0
    assert env.path_free(np.array([[2.0, 4.0, 2.0]]))
    assert not env.path_free(np.array([[2.0, 4.0, 0.5], [7.0, 4.0, 0.5]]))     # the wall


def test_clearance_against_brute_force():
    """Exact for boxes (distance to a dense sampling of the box surface), a lower bound for
    the general polyhedron, 0 in collision."""
    env = Environment3D(BOUNDS, [box3(4.5, 0, 0, 5, 8, 1.4), box3(7, 2, 1, 8, 3, 2)])
    rng = np.random.default_rng(2)
    pts = rng.uniform([0, 0, 0], [10, 8, 4], (300, 3))
    clr = env.clearance(pts)
    g = np.linspace(0, 1, 41)
    surf = []
    for o in env.obstacles:
        lo, hi = o.bbox[:3], o.bbox[3:]
        for ax in range(3):
            for side in (lo[ax], hi[ax]):
                u, v = np.meshgrid(g, g)
                q = np.empty((u.size, 3))
                others = [i for i in range(3) if i != ax]
                q[:, ax] = side
                q[:, others[0]] = lo[others[0]] + u.ravel() * (hi[others[0]] - lo[others[0]])
                q[:, others[1]] = lo[others[1]] + v.ravel() * (hi[others[1]] - lo[others[1]])
                surf.append(q)
    surf = np.concatenate(surf)
    d_obs = np.sqrt(((pts[:, None, :] - surf[None]) ** 2).sum(-1)).min(axis=1)
    d_wall = np.minimum(pts - env.bounds[:, 0], env.bounds[:, 1] - pts).min(axis=1)
    truth = np.where(env.in_collision(pts), 0.0, np.minimum(d_obs, d_wall))
    step = 0.5 * 1 / 40 * math.sqrt(2) * 4.5            # half a grid cell diagonal, widest box
    assert np.all(clr <= truth + 1e-12) and np.all(truth - clr <= step)
    tet = _env()
    p = rng.uniform([5, 1, 0.5], [9, 5, 3.5], (2000, 3))
    free = ~tet.in_collision(p)
    # lower bound: a ball of the clearance's radius never meets the obstacle
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    c = tet.clearance(p)
    assert not tet.in_collision((p + 0.999 * c[:, None] * dirs)[free]).any()


@pytest.mark.parametrize("method", ["monte_carlo", "gaussian_bound"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_halfspace_probability_is_the_gaussian_tail(method, axis):
    """A mean at distance d from one wall of a big box along ``axis`` (other walls many
    sigmas away): P(collision) = 1 - Phi(d / s) with s the std along the axis."""
    bounds = [[-50.0, 50.0]] * 3
    env = Environment3D(bounds)
    s, d = 0.4, 0.5
    mean = np.zeros((1, 3))
    mean[0, axis] = 50.0 - d
    A = np.array([[1.0, 0.3, -0.2], [0.3, 0.8, 0.1], [-0.2, 0.1, 0.6]])
    cov = A @ A.T
    cov *= s * s / cov[axis, axis]
    truth = 1.0 - norm.cdf(d / s)
    if method == "monte_carlo":
        N = 200_000
        cc = MonteCarloChance(env, 0.5, samples=N, seed=3)
        p = cc.probabilities(mean, cov[None], env.clearance(mean))[0]
        assert abs(p - truth) < 4 * math.sqrt(truth * (1 - truth) / N)
    else:
        p = GaussianBoundChance(env, 0.5).probabilities(mean, cov[None])[0]
        assert p == pytest.approx(truth, rel=1e-12, abs=1e-15)


def test_box_probability_monte_carlo_vs_product_of_tails():
    """P(inside a box obstacle) for an axis-aligned (diagonal) Gaussian is the product of
    three 1-D interval probabilities; the analytic evaluator bounds it by the smallest face
    tail."""
    env = Environment3D([[-20, 20]] * 3, [box3(0.5, -1.0, -0.7, 3.0, 1.2, 0.9)])
    mean = np.zeros((1, 3))
    sd = np.array([0.6, 0.5, 0.4])
    cov = np.diag(sd ** 2)[None]
    lo, hi = env.obstacles[0].bbox[:3], env.obstacles[0].bbox[3:]
    truth = float(np.prod(norm.cdf(hi / sd) - norm.cdf(lo / sd)))
    N = 200_000
    p = MonteCarloChance(env, 0.5, samples=N, seed=4).probabilities(mean, cov)[0]
    assert abs(p - truth) < 4 * math.sqrt(truth * (1 - truth) / N)
    bound = GaussianBoundChance(env, 0.5).probabilities(mean, cov)[0]
    assert bound >= truth and bound == pytest.approx(1 - norm.cdf(0.5 / 0.6), rel=1e-9)


def test_monte_carlo_compiled_and_numpy_agree_and_skip_is_exact():
    env = _env()
    rng = np.random.default_rng(5)
    S = 400
    mu = env.sample_free(S, rng)
    A = rng.normal(size=(S, 3, 3)) * 0.25
    cov = A @ np.swapaxes(A, 1, 2)
    cc = MonteCarloChance(env, 0.05, samples=500, seed=0)
    clr = env.clearance(mu)
    full = cc.probabilities(mu, cov)                      # no clearance: every sample tested
    skip = cc.probabilities(mu, cov, clr)
    np.testing.assert_array_equal(full, skip)
    with kernels.use("numpy"):
        np.testing.assert_array_equal(cc.probabilities(mu, cov, clr), full)
        dec_np = cc.probabilities(mu, cov, clr, decide=True)
    dec = cc.probabilities(mu, cov, clr, decide=True)
    np.testing.assert_array_equal(dec, dec_np)
    np.testing.assert_array_equal(dec < cc.delta, full < cc.delta)
    # the count equals an independent evaluation of the same draws (numpy's Cholesky)
    for k in np.argsort(-full)[:5]:
        pts = mu[k] + cc.z @ np.linalg.cholesky(cov[k]).T
        assert full[k] == pytest.approx(_brute_inside(pts, env).mean(), abs=1.0 / 500)
    # a triangular factor is continuous in the covariance: an isotropic covariance and a
    # round-off perturbation of it give the same estimate (an eigen-factor would not)
    iso = np.repeat(0.05 * np.eye(3)[None], S, axis=0)
    jitter = iso + 1e-17 * rng.normal(size=iso.shape)
    np.testing.assert_array_equal(cc.probabilities(mu, iso, clr),
                                  cc.probabilities(mu, 0.5 * (jitter + np.swapaxes(jitter, 1, 2)),
                                                   clr))


@pytest.mark.skipif(not kernels.ENABLED, reason="numba not available")
def test_compiled_tail_counts_are_a_loop_that_stops_at_the_limit(stopping_loop_counts):
    """kernels.mc_tail_counts3 (blocks of points, branch-free tests) against a per-point
    loop over env.in_collision that stops at the limit-th hit: the same hit counts and the
    same points tested, with points on the bounds, on box faces, edges and corners and at
    polyhedron vertices (closed sets), tails of every length and limits reached anywhere."""
    env = _env()
    rng = np.random.default_rng(11)
    on = np.array([[0.0, 3.0, 2.0], [10.0, 3.0, 2.0], [2.0, 8.0, 2.0], [2.0, 3.0, 0.0],
                   [4.5, 3.0, 0.7], [5.0, 3.0, 1.4], [4.5, 0.0, 0.0], [5.0, 8.0, 1.4],
                   [4.5, 8.0, 1.4], [6.0, 2.0, 1.0], [7.0, 3.0, 3.0], [7.0, 4.0, 1.0]])
    near = on + rng.choice([-1e-9, 1e-9], on.shape)        # just off them, either side
    pts = np.concatenate([np.repeat(on, 8, 0), near,
                          rng.uniform([-0.5, -0.5, -0.5], [10.5, 8.5, 4.5], (250, 3))])
    zs = np.ascontiguousarray(pts[rng.permutation(len(pts))])
    N = zs.shape[0]
    assert N % 64 and N > 4 * 64
    S = 60
    L = rng.normal(size=(S, 3, 3)) * rng.choice([0.0, 0.05, 0.3, 1.0], (S, 1, 1))
    L[:10] = np.eye(3)                     # mu = 0, L = I: the points are the draws exactly
    mu = rng.uniform([1.0, 1.0, 0.5], [9.0, 7.0, 3.5], (S, 3))
    mu[:10] = 0.0
    start = rng.integers(0, N + 1, S)
    start[:3] = 0, N, N - 1
    limit = rng.choice([1, 2, 5, 20, 60, N + 1], S)
    limit[:6] = 1, 3, 7, 40, 100, N + 1
    acc = L[:, None, :, 0] * zs[None, :, 0, None]          # L z in the kernel's order
    for j in (1, 2):
        acc = acc + L[:, None, :, j] * zs[None, :, j, None]
    P = mu[:, None, :] + acc
    reach = np.abs(acc).max(axis=(1, 2)) * (1.0 + 1e-9) + 1e-9
    hit = env.in_collision(P)
    want_hits, want_tested = stopping_loop_counts(hit, start, limit)
    hits, tested = kernels.mc_tail_counts3(env, mu, L, reach, start, limit, zs)
    np.testing.assert_array_equal(hits, want_hits)
    np.testing.assert_array_equal(tested, want_tested)
    assert env.in_collision(on).all() and hit[:10].sum(1).min() >= 8 * len(on)
    stopped = want_hits >= limit
    assert stopped.sum() > 10 and (~stopped & (start < N)).sum() > 10
    assert len(set((want_tested[stopped] % 64).tolist())) > 5


def test_nearest_neighbours_3d_against_brute_force():
    rng = np.random.default_rng(6)
    X = rng.uniform(0, 10, (500, 6))
    X[:, 3:] = 0.0
    nn = NearestNeighbors(6, None)
    for x in X:
        nn.add(x)
    for q in rng.uniform(0, 10, (50, 6)):
        q[3:] = 0
        dist = np.linalg.norm(X - q, axis=1)
        i, _ = nn.nearest(q)
        assert dist[i] == pytest.approx(dist.min())
        r = 1.7
        assert sorted(int(v) for v in nn.within(q, r)) == sorted(np.flatnonzero(dist <= r))


def test_models_dims_3():
    m = double_integrator(0.1, dims=3)
    assert m.n == 6 and m.m == 3 and m.position == (0, 1, 2)
    assert m.state_names == ("x", "y", "z", "vx", "vy", "vz")
    x = np.array([[0, 0, 0, 1.0, -1.0, 2.0]])
    u = np.array([[0, 0, 10.0]])
    np.testing.assert_allclose(m.step(x, u), [[0.1, -0.1, 0.2 + 0.05, 1, -1, 3]])
    d2 = double_integrator(0.1)
    assert d2.n == 4 and d2.position == (0, 1)
    np.testing.assert_array_equal(np.diag(d2.G) / math.sqrt(0.1), [0.03, 0.03, 0.02, 0.02])
    assert single_integrator(dims=3).position == (0, 1, 2)
    assert single_integrator(dims=4).position == (0, 1)


def test_closed_form_steering_dims_3_reaches_the_target():
    from steering.linear import ClosedFormLinear

    m = double_integrator(0.1, dims=3)
    st = ClosedFormLinear(m, R=np.eye(3), Q=np.eye(6), time_weight=10.0, max_steps=60)
    a = np.zeros(6)
    b = np.array([1.0, -0.5, 0.8, 0, 0, 0])
    e = st.connect(a, b)
    assert e
    np.testing.assert_allclose(e.states[-1], b, atol=1e-8)
    xs = e.states[:1]
    for u in e.controls:                         # the controls reproduce the nominal
        xs = np.vstack([xs, m.step(xs[-1:], u[None])])
    np.testing.assert_allclose(xs, e.states, atol=1e-9)


def _doc():
    import tomllib

    return tomllib.loads(QUAD.read_text())


def test_config_3d_errors():
    doc = _doc()
    doc["environment"]["obstacles"][0]["box"] = [4.5, 0.0, 5.0, 8.0]
    with pytest.raises(ConfigError, match="6 numbers"):
        problem_from_dict(doc)
    doc = _doc()
    doc["model"]["dims"] = 2
    doc["noise"]["process_std"] = [0.03, 0.03, 0.02, 0.02]
    with pytest.raises(ConfigError, match="3 rows, but the model's position has 2"):
        problem_from_dict(doc)
    doc = _doc()
    doc["goal"]["region"] = {"box": [7.0, 5.0, 1.0, 9.0, 7.0, 3.0]}
    doc["goal"]["probability"] = 0.9
    with pytest.raises(ConfigError, match="goal.region: does not contain"):
        problem_from_dict(doc)
    doc = _doc()
    doc["environment"]["obstacles"].append(
        {"polyhedron": [[6, 2, 1], [8, 2, 1], [7, 4, 1], [7, 3, 3]]})
    problem, _ = problem_from_dict(doc)
    assert len(problem.environment.obstacles) == 5
    assert problem.environment.robot_radius == 0.1


def test_goal_region_probability_3d():
    """A goal box around the goal: the Monte Carlo probability agrees with the product of
    1-D interval probabilities, the analytic one is a lower bound of it."""
    from bbt.engine.goal import goal_constraint

    doc = _doc()
    doc["goal"]["region"] = {"box": [6.0, 2.6, 1.1, 7.0, 3.4, 1.9]}
    doc["goal"]["probability"] = 0.5
    doc["chance"]["samples"] = 100_000
    problem, method = problem_from_dict(doc)
    gc = goal_constraint(problem, method)
    sd = np.array([0.3, 0.2, 0.25])
    P = np.diag(np.concatenate([sd ** 2, [0.01] * 3]))
    g = problem.goal.state
    lo = np.array([6.0, 2.6, 1.1]) - g[:3]
    hi = np.array([7.0, 3.4, 1.9]) - g[:3]
    truth = float(np.prod(norm.cdf(hi / sd) - norm.cdf(lo / sd)))
    p = gc.probability_inside(g, P)
    assert abs(p - truth) < 4 * math.sqrt(truth * (1 - truth) / 100_000)
    doc["chance"] = {"delta": 0.01, "method": "gaussian_bound"}
    problem, method = problem_from_dict(doc)
    assert goal_constraint(problem, method).probability_inside(g, P) <= truth


def test_small_3d_plan_validates_in_closed_loop(tmp_path):
    """A fast 3-D plan (a box room, one pillar): solved by BBT, and 2000 closed-loop runs
    collide at no step more often than delta; the plot draws a 3-D view; the plan file
    round-trips (the reloaded plan simulates to the same runs)."""
    from bbt.api import plan
    from bbt.apps.plotting import plot_result
    from bbt.engine.simulate import simulate_plan

    doc = _doc()
    doc["environment"]["obstacles"] = [{"box": [2.0, 1.0, 0.0, 3.0, 3.0, 4.0]}]
    doc["environment"]["bounds"] = [[0.0, 5.0], [0.0, 4.0], [0.0, 4.0]]
    doc["sensing"]["regions"] = [{"box": [0.0, 0.0, 0.0, 5.0, 4.0, 4.0], "noise_std": 0.05}]
    doc["sampling"]["high"] = [5.0, 4.0, 4.0, 0.0, 0.0, 0.0]
    doc["start"]["state"] = [1.0, 2.0, 2.0, 0, 0, 0]
    doc["start"]["cov"] = [0.01, 0.01, 0.01, 0.001, 0.001, 0.001]
    doc["goal"]["state"] = [4.0, 2.0, 2.0, 0, 0, 0]
    doc["planner"]["max_samples"] = 150
    problem, method = problem_from_dict(doc)
    res = plan(problem, method, seed=0)
    assert res.path is not None
    sim = simulate_plan(res.path, problem, runs=2000, seed=0)
    assert sim.collision_rate_max_step <= problem.delta
    assert (res.path.probs < problem.delta).all()
    fig = plot_result(res, problem, sim=sim)
    assert any(getattr(a, "name", "") == "3d" for a in fig.axes) and len(fig.axes) == 4
    from bbt.apps.planfile import load_plan, save_plan

    save_plan(tmp_path / "p.json", res, doc, source="test")
    problem2, path2, _ = load_plan(tmp_path / "p.json")
    np.testing.assert_allclose(path2.states, res.path.states)
    sim2 = simulate_plan(path2, problem2, runs=200, seed=3)
    np.testing.assert_allclose(sim2.states, simulate_plan(res.path, problem, runs=200,
                                                          seed=3).states)


def test_robot_sphere_grows_obstacles():
    env = Environment3D(BOUNDS, [box3(4, 3, 1, 5, 4, 2), _tetra()]).for_robot_radius(0.2)
    assert env.robot_radius == 0.2 and env.workspace is not None
    rng = np.random.default_rng(7)
    pts = rng.uniform([3, 2, 0], [9, 5, 3.5], (5000, 3))
    d = np.minimum(env.workspace.obstacles[0].distance(pts), 1e9)
    hit = env.in_collision(pts)
    assert hit[d <= 0.2].all()
    assert env.in_collision(np.array([[0.15, 4, 2]]))[0]
    assert not env.in_collision(np.array([[0.25, 4, 2]]))[0]
    # the grown tetrahedron contains every point within 0.2 of it (directions sampled)
    tet = env.workspace.obstacles[1]
    inner = tet.vertices.mean(axis=0) + 0.3 * (tet.vertices - tet.vertices.mean(axis=0))
    dirs = rng.normal(size=(4, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert env.in_collision(tet.vertices + 0.199 * dirs).all()
    assert env.in_collision(inner).all()


def test_symbolic_model_with_3d_position_plans():
    """A symbolic 3-D single integrator (position = ["x", "y", "z"]) in a small room with a
    pillar: the loader builds it, BBT solves it, and the plan's predicted collision
    probabilities stay below delta."""
    from bbt.api import plan

    doc = {
        "name": "sym3d",
        "model": {"type": "symbolic", "states": ["x", "y", "z"], "controls": ["ux", "uy", "uz"],
                  "dynamics": ["x + ux * dt", "y + uy * dt", "z + uz * dt"],
                  "position": ["x", "y", "z"], "dt": 0.1},
        "noise": {"process_std": [0.03, 0.03, 0.03]},
        "sensing": {"noise_std": 0.05},
        "environment": {"bounds": [[0, 5], [0, 4], [0, 3]],
                        "obstacles": [{"box": [2.0, 1.0, 0.0, 3.0, 3.0, 3.0]}]},
        "sampling": {"low": [0, 0, 0], "high": [5, 4, 3]},
        "start": {"state": [1.0, 2.0, 1.5], "cov": [0.01, 0.01, 0.01]},
        "goal": {"state": [4.0, 2.0, 1.5]},
        "chance": {"delta": 0.01, "method": "gaussian_bound"},
        "planner": {"max_samples": 150},
    }
    problem, method = problem_from_dict(doc)
    assert problem.model.position == (0, 1, 2)
    res = plan(problem, method, seed=0)
    assert res.path is not None and (res.path.probs < problem.delta).all()
    assert not problem.environment.in_collision(res.path.states[:, :3]).any()


@pytest.mark.parametrize("margin", [0.0, 2.0])
def test_3d_propagation_compiled_numpy_and_reference_agree(margin):
    """The batched 3-D recursion (compiled kernel, and its NumPy twin) against the per-pair
    reference: final covariances, feedback costs and the chance decisions, with and without
    the sensing margin (the 3x3 lambda_max rule)."""
    from bbt.engine.graph import Graph, Sampler
    from bbt.engine.propagation import Propagator
    from steering.linear import ClosedFormLinear

    env = _env()
    m = double_integrator(0.1, dims=3)
    st = ClosedFormLinear(m, R=np.eye(3), Q=np.eye(6), time_weight=10.0, max_steps=60)
    lo, hi = np.zeros(6), np.array([10, 8, 4, 0, 0, 0.0])
    g = Graph(st, env, m, Sampler(lo, hi, env, m.position, seed=0))
    rng = np.random.default_rng(8)
    edges = []
    while len(edges) < 10:
        a = g.sampler()
        b = a.copy()
        b[:3] += rng.normal(0, 1.0, 3)
        steered = g.steer(a, b)
        if steered is not None:
            edges.append(steered[1])
    F = rng.normal(size=(len(edges), 6, 6)) * 0.1
    Pt0 = F @ np.swapaxes(F, 1, 2) + 0.01 * np.eye(6)
    P0 = Pt0 + 0.02 * np.eye(6)
    p = Propagator(m, np.eye(3), MonteCarloChance(env, 0.05, samples=400, seed=0),
                   margin_sigma=margin)
    fast = p.batch(P0, Pt0, edges)
    with kernels.use("numpy"):
        slow = p.batch(P0, Pt0, edges)
    for res in (fast, slow):
        for i, e in enumerate(edges):
            ref = p.reference(P0[i], Pt0[i], e)
            np.testing.assert_allclose(res.P[i], ref.P[-1], rtol=1e-9, atol=1e-13)
            assert res.cost[i] == pytest.approx(ref.cost, rel=1e-9)
            assert (res.max_prob[i] < p.chance.delta) == (ref.probs.max() < p.chance.delta)
    np.testing.assert_array_equal(fast.ok, slow.ok)


def test_gaussian_bound_upper_bounds_monte_carlo_on_a_polyhedron():
    """The analytic evaluator (per obstacle the least likely face, Boole over obstacles and
    walls) bounds the Monte Carlo estimate of many random 3-D beliefs near a tetrahedron
    and a box from above (up to the estimate's sampling error)."""
    env = _env()
    rng = np.random.default_rng(9)
    S = 200
    mu = rng.uniform([4.0, 1.0, 0.5], [9.0, 5.0, 3.5], (S, 3))
    mu = mu[~env.in_collision(mu)]
    A = rng.normal(size=(len(mu), 3, 3)) * 0.2
    cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(3)
    N = 20_000
    mc = MonteCarloChance(env, 0.5, samples=N, seed=1).probabilities(mu, cov,
                                                                     env.clearance(mu))
    bound = GaussianBoundChance(env, 0.5).probabilities(mu, cov)
    se = np.sqrt(np.maximum(mc * (1 - mc), 1.0 / N) / N)
    assert np.all(bound >= mc - 4 * se)
    assert (mc > 0.01).sum() > 10          # the comparison is not vacuous
