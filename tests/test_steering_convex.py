"""Tests of the convex (cvxpy + Clarabel) steering backend ``steering.convex.ConvexLinear``.

Reference values come from outside ``steering.convex``: the closed form (without bounds the
two must agree), forward simulation, the KKT conditions of the box-constrained
minimum-norm problem written out by hand, and an independent condensed cvxpy program for
feasibility.  The last tests plan the paper's first environment with both backends.
"""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.config import ConfigError, load_problem
from bbt.plugins.models.linear import double_integrator
from steering import ConnectFailure, Edge, SteeringError, available_backends, get_backend
from steering.convex import ConvexLinear
from steering.linear import ClosedFormLinear

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"
# env1's sampling box (rest states) and steering options
LOW, HIGH = np.array([0.0, 0.0, 0.0, 0.0]), np.array([10.0, 10.0, 0.0, 0.0])
ENV1_OPTS = {"time_weight": 10.0, "max_steps": 60}


# ----------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def di():
    return double_integrator(0.1)


@pytest.fixture(scope="module")
def pair_backends(di):
    return ClosedFormLinear(di, **ENV1_OPTS), ConvexLinear(di, **ENV1_OPTS)


def simulate(A, B, x0, controls):
    xs = [np.asarray(x0, dtype=float)]
    for u in controls:
        xs.append(A @ xs[-1] + B @ u)
    return np.array(xs)


def ctrb(A, B, T):
    """[A^{T-1} B, ..., A B, B]: x_T = A^T x_a + ctrb @ vec(u)."""
    return np.hstack([np.linalg.matrix_power(A, T - 1 - k) @ B for k in range(T)])


def random_pairs(rng, count, velocity=0.0):
    pairs = []
    for _ in range(count):
        a, b = rng.uniform(LOW, HIGH), rng.uniform(LOW, HIGH)
        a[2:] += velocity * rng.standard_normal(2)
        b[2:] += velocity * rng.standard_normal(2)
        pairs.append((a, b))
    return pairs


def check_edge(edge, model, x_a, x_b, T=None):
    assert isinstance(edge, Edge), edge
    if T is not None:
        assert edge.steps == T
    T = edge.steps
    assert edge.states.shape == (T + 1, model.n)
    assert edge.controls.shape == (T, model.m)
    assert edge.gains.shape == (T, model.m, model.n)
    assert edge.A is None and edge.B is None and edge.G is None
    assert edge.info["horizon"] == T
    assert edge.info["solver_status"] in ("optimal", "optimal_inaccurate")
    # exact endpoints, and the states are the simulation of the controls
    assert np.array_equal(edge.states[0], x_a)
    assert np.array_equal(edge.states[-1], x_b)
    sim = simulate(model.A, model.B, x_a, edge.controls)
    np.testing.assert_allclose(sim, edge.states, rtol=0, atol=1e-6)


def feasible(A, B, x_a, x_b, T, u_lo=-np.inf, u_hi=np.inf, v_max=None) -> bool:
    """Independent (condensed) feasibility check of the bounded steering problem."""
    u = cp.Variable(T * B.shape[1])
    cons = [ctrb(A, B, T) @ u == x_b - np.linalg.matrix_power(A, T) @ x_a]
    if np.isfinite(u_hi):
        cons.append(u <= u_hi)
    if np.isfinite(u_lo):
        cons.append(u >= u_lo)
    if v_max is not None:
        for k in range(1, T):
            xk = np.linalg.matrix_power(A, k) @ x_a + ctrb(A, B, k) @ u[: k * B.shape[1]]
            cons += [xk[2:] <= v_max, xk[2:] >= -v_max]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u)), cons)  # Clarabel dislikes Minimize(0)
    prob.solve(solver="CLARABEL")
    return prob.status == "optimal"


# ----------------------------------------------------------------------------- no bounds


def test_unbounded_equals_closed_form_on_random_pairs(di, pair_backends):
    cf, cv = pair_backends
    rng = np.random.default_rng(0)
    pairs = random_pairs(rng, 60) + random_pairs(rng, 30, velocity=1.0)
    for x_a, x_b in pairs:
        e_cf, e_cv = cf.connect(x_a, x_b), cv.connect(x_a, x_b)
        check_edge(e_cv, di, x_a, x_b, T=e_cf.steps)
        scale = max(1.0, np.abs(e_cf.controls).max())
        np.testing.assert_allclose(e_cv.controls, e_cf.controls, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(e_cv.states, e_cf.states, rtol=0, atol=1e-6)
        assert e_cv.cost == pytest.approx(e_cf.cost, rel=1e-6)
        assert e_cv.info["energy"] == pytest.approx(e_cf.info["energy"], rel=1e-6, abs=1e-9)
        np.testing.assert_array_equal(e_cv.gains, e_cf.gains)
        assert e_cv.info["solves"] == 1


def test_unbounded_fixed_horizon_and_weights_equal_closed_form(di):
    R, Q = np.diag([2.0, 0.5]), np.diag([3.0, 3.0, 1.0, 1.0])
    opts = {"R": R, "Q": Q, "horizon": 17}
    cf, cv = ClosedFormLinear(di, **opts), ConvexLinear(di, **opts)
    np.testing.assert_allclose(cv.K, cf.K)
    rng = np.random.default_rng(1)
    for x_a, x_b in random_pairs(rng, 10, velocity=0.5):
        e_cf, e_cv = cf.connect(x_a, x_b), cv.connect(x_a, x_b)
        check_edge(e_cv, di, x_a, x_b, T=17)
        np.testing.assert_allclose(e_cv.controls, e_cf.controls, rtol=0,
                                   atol=1e-6 * np.abs(e_cf.controls).max())
        assert e_cv.cost == pytest.approx(e_cf.cost, rel=1e-6)
        u = e_cv.controls
        energy = float(np.einsum("ti,ij,tj->", u, R, u))
        assert e_cv.cost == pytest.approx(di.dt * energy + 1.0 * 17 * di.dt, rel=1e-12)


# ----------------------------------------------------------------------------- bounds


def kkt_check(A, B, x_a, x_b, u, lo, hi, tol=1e-5):
    """KKT of min |u|^2 s.t. C u = d, lo <= u <= hi: u = clip(C' nu, lo, hi) for some nu."""
    T = u.shape[0]
    C = ctrb(A, B, T)
    np.testing.assert_allclose(C @ u.ravel(), x_b - np.linalg.matrix_power(A, T) @ x_a,
                               atol=1e-7)
    flat = u.ravel()
    free = (flat > lo + tol) & (flat < hi - tol)
    assert free.sum() >= A.shape[0], "too few free controls to identify the multiplier"
    nu, *_ = np.linalg.lstsq(C[:, free].T, flat[free], rcond=None)
    p = C.T @ nu
    np.testing.assert_allclose(np.clip(p, lo, hi), flat, atol=10 * tol * max(1, abs(hi)))
    at_hi, at_lo = flat >= hi - tol, flat <= lo + tol
    assert np.all(p[at_hi] >= hi - 10 * tol) and np.all(p[at_lo] <= lo + 10 * tol)
    return at_hi | at_lo


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_input_bounds_respected_active_and_kkt(di, seed):
    rng = np.random.default_rng(10 + seed)
    x_a, x_b = random_pairs(rng, 1)[0]
    T = 25
    free_edge = ClosedFormLinear(di, horizon=T).connect(x_a, x_b)
    peak = np.abs(free_edge.controls).max()
    b = 0.7 * peak  # the unbounded solution violates the bound
    backend = ConvexLinear(di, horizon=T, u_min=-b, u_max=b)
    edge = backend.connect(x_a, x_b)
    check_edge(edge, di, x_a, x_b, T=T)
    assert np.all(np.abs(edge.controls) <= b)  # exact (clipped onto the box)
    assert edge.cost > free_edge.cost * (1 + 1e-6)
    active = kkt_check(di.A, di.B, x_a, x_b, edge.controls, -b, b)
    assert active.any(), "the bound must be active when the free solution violates it"
    # a loose bound is inactive: same edge as without bounds
    loose = ConvexLinear(di, horizon=T, u_min=-2 * peak, u_max=2 * peak).connect(x_a, x_b)
    np.testing.assert_allclose(loose.controls, free_edge.controls, atol=1e-6 * peak)
    assert loose.cost == pytest.approx(free_edge.cost, rel=1e-6)


def test_input_bounds_with_optimal_horizon(di):
    """The cost never drops below the unbounded one; the horizon grows only if needed."""
    cf = ClosedFormLinear(di, **ENV1_OPTS)
    backend = ConvexLinear(di, **ENV1_OPTS, u_min=-2.0, u_max=2.0)
    rng = np.random.default_rng(3)
    grew = 0
    for x_a, x_b in random_pairs(rng, 15):
        free, edge = cf.connect(x_a, x_b), backend.connect(x_a, x_b)
        check_edge(edge, di, x_a, x_b)
        assert np.all(np.abs(edge.controls) <= 2.0)
        assert edge.cost >= free.cost * (1 - 1e-9)
        assert edge.steps >= free.steps
        if np.abs(free.controls).max() <= 2.0:  # bound inactive: the closed-form edge
            assert edge.steps == free.steps
            assert edge.cost == pytest.approx(free.cost, rel=1e-6)
        else:
            # smallest feasible horizon from the closed form's upwards
            T = edge.steps
            grew += T > free.steps
            assert T == free.steps or not feasible(di.A, di.B, x_a, x_b, T - 1, -2.0, 2.0)
    assert grew > 0


def test_horizon_search_from_moving_start_is_linear_scan(di):
    # x_a moving: not an equilibrium, every T upwards is tried until one is feasible
    backend = ConvexLinear(di, time_weight=10.0, max_steps=40, u_min=-1.5, u_max=1.5)
    cf = ClosedFormLinear(di, time_weight=10.0, max_steps=40)
    x_a, x_b = np.array([0.0, 0.0, 1.5, -0.5]), np.array([4.0, 3.0, 0.0, 0.0])
    free, edge = cf.connect(x_a, x_b), backend.connect(x_a, x_b)
    check_edge(edge, di, x_a, x_b)
    T = edge.steps
    assert T > free.steps
    assert edge.info["solves"] == T - free.steps + 1
    assert not feasible(di.A, di.B, x_a, x_b, T - 1, -1.5, 1.5)
    assert np.all(np.abs(edge.controls) <= 1.5)


def test_state_bounds(di):
    v = 0.8
    backend = ConvexLinear(di, **ENV1_OPTS, x_min=[-np.inf, -np.inf, -v, -v],
                           x_max=[np.inf, np.inf, v, v])
    cf = ClosedFormLinear(di, **ENV1_OPTS)
    x_a, x_b = np.array([1.0, 1.0, 0.0, 0.0]), np.array([4.0, 3.0, 0.0, 0.0])
    free, edge = cf.connect(x_a, x_b), backend.connect(x_a, x_b)
    assert np.abs(free.states[:, 2:]).max() > v
    check_edge(edge, di, x_a, x_b)
    assert np.abs(edge.states[:, 2:]).max() <= v + 1e-6
    assert edge.steps > free.steps and edge.cost > free.cost
    assert not feasible(di.A, di.B, x_a, x_b, edge.steps - 1, v_max=v)
    # an endpoint outside the state box fails without a solve
    solves = backend.solves
    out = backend.connect(x_a, np.array([4.0, 3.0, 2.0, 0.0]))
    assert isinstance(out, ConnectFailure) and out.reason == "infeasible"
    assert backend.solves == solves


@pytest.mark.parametrize("x_a", [np.zeros(4), np.array([0.0, 0.0, 0.3, 0.0])])
def test_infeasible_bounds_return_connect_failure(di, x_a):
    backend = ConvexLinear(di, time_weight=10.0, max_steps=30, u_min=-1e-6, u_max=1e-6)
    result = backend.connect(x_a, np.array([9.0, 9.0, 0.0, 0.0]))
    assert isinstance(result, ConnectFailure)
    assert not result
    assert result.reason == "infeasible"
    assert "30" in result.detail
    fixed = ConvexLinear(di, horizon=30, u_min=-1e-6, u_max=1e-6)
    result = fixed.connect(x_a, np.array([9.0, 9.0, 0.0, 0.0]))
    assert isinstance(result, ConnectFailure) and result.reason == "infeasible"


def test_rest_start_search_is_logarithmic(di):
    """Feasibility is monotone for a rest start: galloping + bisection, few solves."""
    backend = ConvexLinear(di, time_weight=10.0, max_steps=100, u_min=-0.5, u_max=0.5)
    x_a, x_b = np.zeros(4), np.array([6.0, 2.0, 0.0, 0.0])
    edge = backend.connect(x_a, x_b)
    check_edge(edge, di, x_a, x_b)
    T = edge.steps
    assert feasible(di.A, di.B, x_a, x_b, T, -0.5, 0.5)
    assert not feasible(di.A, di.B, x_a, x_b, T - 1, -0.5, 0.5)
    assert edge.info["solves"] <= 16


# ----------------------------------------------------------------------------- caching


def test_parameterized_problems_are_built_once(di):
    backend = ConvexLinear(di, horizon=20, u_min=-20.0, u_max=20.0)
    rng = np.random.default_rng(4)
    pairs = random_pairs(rng, 8)
    backend.connect(*pairs[0])
    assert backend.builds == 1 and list(backend.programs) == [20]
    prog = backend.programs[20]
    problem, xa_param = prog.problem, prog.x_a
    assert problem.is_dpp()
    assert prog.x_a.shape == (4,) and prog.x_b.shape == (4,)
    for x_a, x_b in pairs[1:]:
        edge = backend.connect(x_a, x_b)
        check_edge(edge, di, x_a, x_b, T=20)
        np.testing.assert_array_equal(prog.x_b.value, x_b)
    assert backend.builds == 1 and len(backend.programs) == 1
    assert backend.programs[20] is prog and prog.problem is problem and prog.x_a is xa_param
    assert backend.solves == len(pairs)
    with pytest.raises(TypeError):
        backend.programs[21] = prog  # read-only view


def test_cache_one_program_per_horizon(di, pair_backends):
    cf, cv = pair_backends
    backend = ConvexLinear(di, **ENV1_OPTS)
    rng = np.random.default_rng(5)
    pairs = random_pairs(rng, 40)
    for x_a, x_b in pairs:
        backend.connect(x_a, x_b)
    ids = {T: id(p.problem) for T, p in backend.programs.items()}
    horizons = {cf.connect(a, b).steps for a, b in pairs}
    assert set(backend.programs) == horizons and backend.builds == len(horizons)
    for x_a, x_b in pairs:
        backend.connect(x_a, x_b)
    assert backend.builds == len(horizons)
    assert {T: id(p.problem) for T, p in backend.programs.items()} == ids


# ----------------------------------------------------------------------------- robustness


def test_solver_exception_becomes_connect_failure(di, monkeypatch):
    backend = ConvexLinear(di, horizon=12)
    prog = backend.program(12)

    def boom(*args, **kwargs):
        raise cp.error.SolverError("simulated failure")

    monkeypatch.setattr(prog.problem, "solve", boom)
    result = backend.connect(np.zeros(4), np.ones(4))
    assert isinstance(result, ConnectFailure) and result.reason == "solver_failed"
    assert "simulated failure" in result.detail


def test_bad_status_and_inaccurate_solution_become_solver_failed(di, monkeypatch):
    backend = ConvexLinear(di, horizon=12)
    prog = backend.program(12)
    real_solve = prog.problem.solve

    def unbounded(*args, **kwargs):
        real_solve(*args, **kwargs)
        prog.problem._status = "unbounded"

    monkeypatch.setattr(prog.problem, "solve", unbounded)
    result = backend.connect(np.zeros(4), np.ones(4))
    assert isinstance(result, ConnectFailure) and result.reason == "solver_failed"
    assert "unbounded" in result.detail

    def perturbed(*args, **kwargs):
        real_solve(*args, **kwargs)
        prog.controls.value = prog.controls.value + 1e-3

    monkeypatch.setattr(prog.problem, "solve", perturbed)
    result = backend.connect(np.zeros(4), np.ones(4))
    assert isinstance(result, ConnectFailure) and result.reason == "solver_failed"
    assert "miss" in result.detail


def test_non_finite_and_wrong_shapes(di):
    backend = ConvexLinear(di, horizon=10)
    result = backend.connect(np.array([np.nan, 0, 0, 0]), np.zeros(4))
    assert isinstance(result, ConnectFailure) and result.reason == "non_finite"
    with pytest.raises(SteeringError):
        backend.connect(np.zeros(3), np.zeros(4))


def test_pickle_drops_cache(di):
    backend = ConvexLinear(di, horizon=10, u_max=4.0)
    backend.connect(np.zeros(4), np.ones(4))
    clone = pickle.loads(pickle.dumps(backend))
    assert len(clone.programs) == 0
    a, b = backend.connect(np.zeros(4), np.ones(4)), clone.connect(np.zeros(4), np.ones(4))
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-9)


# ----------------------------------------------------------------------------- options


def test_attributes_and_registry(di):
    assert "cvxpy" in available_backends()
    backend = get_backend("cvxpy", model=di, u_min=[-1.0, -2.0], u_max=2.0, max_steps=30)
    assert isinstance(backend, ConvexLinear)
    assert backend.name == "cvxpy"
    assert backend.capabilities == frozenset({"linear", "time_invariant_gains", "bounds"})
    assert backend.model is di and backend.max_steps == 30 and backend.min_steps == 2
    np.testing.assert_array_equal(backend.u_min, [-1.0, -2.0])
    np.testing.assert_array_equal(backend.u_max, [2.0, 2.0])
    assert np.all(np.isinf(backend.x_min)) and backend.has_bounds
    assert not ConvexLinear(di).has_bounds
    assert backend.solver == "CLARABEL"
    assert repr(backend).startswith("ConvexLinear(") and "u_min" in repr(backend)


@pytest.mark.parametrize(
    "options",
    [
        {"R": -np.eye(2)},
        {"Q": np.eye(2)},
        {"time_weight": -1.0},
        {"horizon": "fastest"},
        {"horizon": 1},
        {"min_steps": 10, "max_steps": 5},
        {"u_min": [1.0, 2.0, 3.0]},
        {"u_min": [0.0, float("nan")]},
        {"u_min": 1.0, "u_max": 0.5},
        {"u_min": np.inf},
        {"u_max": -np.inf},
        {"u_max": "big"},
        {"u_max": True},
        {"x_max": [1.0, 1.0]},
        {"x_min": [0.0, 0.0, 1.0, 0.0], "x_max": [1.0, 1.0, 0.5, 1.0]},
        {"solver": "NO_SUCH_SOLVER"},
        {"solver": 3},
    ],
)
def test_bad_options_raise_steering_error(di, options):
    with pytest.raises(SteeringError):
        ConvexLinear(di, **options)
    with pytest.raises(SteeringError):
        get_backend("cvxpy", model=di, **options)


def test_bounds_from_problem_file():
    problem, method = load_problem(ENV1, ['steering.backend="cvxpy"',
                                          "steering.u_max=[4.0, 4.0]", "steering.u_min=-4.0"])
    backend = method.make_steering(problem)
    assert isinstance(backend, ConvexLinear) and backend.time_weight == 10.0
    np.testing.assert_array_equal(backend.u_min, [-4.0, -4.0])
    with pytest.raises(ConfigError, match="steering"):
        load_problem(ENV1, ['steering.backend="cvxpy"', "steering.u_max=[4.0]"])


# ----------------------------------------------------------------------------- planning


def _plans(**plan_kwargs):
    out = {}
    for backend in ("closed_form", "cvxpy"):
        problem, pc = load_problem(ENV1, [f'steering.backend="{backend}"'])
        assert pc.steering == backend
        t = time.perf_counter()
        out[backend] = (plan(problem, pc, seed=0, **plan_kwargs), time.perf_counter() - t)
    return out


def _assert_same_plan(a, b):
    assert a.planner_obj.steering.name == "closed_form"
    assert b.planner_obj.steering.name == "cvxpy"
    assert a.status == b.status
    assert a.stats["edge_failures"] == b.stats["edge_failures"]
    assert a.stats["vertices"] == b.stats["vertices"]
    assert a.stats["edges"] == b.stats["edges"]
    if a.best_cost is None:
        assert b.best_cost is None
        return
    assert b.best_cost == pytest.approx(a.best_cost, rel=1e-6)
    assert a.path.vertex_ids == b.path.vertex_ids
    np.testing.assert_allclose(b.path.states, a.path.states, atol=1e-6)
    assert b.path.cost == pytest.approx(a.path.cost, rel=1e-6)


def test_same_problem_any_backend_env1():
    """The paper's env1 planned with each backend: same plan (about 3 s with cvxpy)."""
    runs = _plans()
    (a, _), (b, _) = runs["closed_form"], runs["cvxpy"]
    assert a, a.note
    _assert_same_plan(a, b)


def test_same_problem_any_backend_env1_reduced_budget():
    runs = _plans(max_samples=40, stop="exhaust")
    (a, _), (b, _) = runs["closed_form"], runs["cvxpy"]
    assert a.stats["samples"] == b.stats["samples"] == 40
    _assert_same_plan(a, b)
