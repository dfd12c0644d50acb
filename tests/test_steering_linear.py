"""Tests of the closed-form linear steering backend, the LQR gains and the backend registry.

Every expected value is computed independently of ``steering.linear``: forward simulation,
the stacked controllability equation solved by least squares, a convex program (cvxpy +
Clarabel), brute-force loops over the horizon, the discrete Riccati equation of scipy and
a batch least-squares solution of the finite-horizon LQR problem.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg

import steering
from bbt.plugins.models.linear import LinearModel, double_integrator, single_integrator
from steering import (
    ConnectFailure,
    Edge,
    SteeringError,
    available_backends,
    get_backend,
    register_backend,
)
from steering.gains import lqr_gain, tv_lqr
from steering.linear import ClosedFormLinear

# ----------------------------------------------------------------------------- helpers


def random_model(seed: int, n: int = 3, m: int = 1, dt: float = 0.1) -> LinearModel:
    """A random, controllable discrete LTI model with spectral radius at most 1.05.

    (Strongly unstable ``A`` over long horizons makes reaching ``x_b`` ill-conditioned for
    any method, e.g. lstsq too, which would turn the 1e-9 checks into tests of rounding.)
    """
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.15 * rng.standard_normal((n, n))
    A *= min(1.0, 1.05 / np.abs(np.linalg.eigvals(A)).max())
    B = 0.3 * rng.standard_normal((n, m))
    return LinearModel(A=A, B=B, G=0.01 * np.eye(n), C=np.eye(n), dt=dt)


def random_spd(rng: np.random.Generator, size: int) -> np.ndarray:
    M = rng.standard_normal((size, size))
    return M @ M.T + 0.5 * np.eye(size)


def simulate(A: np.ndarray, B: np.ndarray, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
    xs = [np.asarray(x0, dtype=float)]
    for u in controls:
        xs.append(A @ xs[-1] + B @ u)
    return np.array(xs)


def gramian(A: np.ndarray, B: np.ndarray, R: np.ndarray, T: int) -> np.ndarray:
    """W_T straight from its definition (a sum over k)."""
    Rinv = np.linalg.inv(R)
    W = np.zeros((A.shape[0], A.shape[0]))
    for k in range(T):
        P = np.linalg.matrix_power(A, T - 1 - k)
        W += P @ B @ Rinv @ B.T @ P.T
    return W


def brute_force_J(A, B, R, dt, time_weight, x_a, x_b, Ts) -> np.ndarray:
    J = []
    for T in Ts:
        d = x_b - np.linalg.matrix_power(A, T) @ x_a
        J.append(dt * (d @ np.linalg.solve(gramian(A, B, R, T), d)) + time_weight * T * dt)
    return np.array(J)


def least_norm_controls(A, B, R, x_a, x_b, T) -> np.ndarray:
    """argmin sum u_k' R u_k s.t. [A^{T-1}B ... AB B] u = x_b - A^T x_a, by lstsq."""
    n, m = B.shape
    Ctrb = np.hstack([np.linalg.matrix_power(A, T - 1 - k) @ B for k in range(T)])
    d = x_b - np.linalg.matrix_power(A, T) @ x_a
    L = np.linalg.cholesky(R)  # u'Ru = |L'u|^2; w = L'u
    Linv_T = np.linalg.inv(L.T)
    M = Ctrb @ np.kron(np.eye(T), Linv_T)
    w, *_ = np.linalg.lstsq(M, d, rcond=None)
    assert np.allclose(M @ w, d, atol=1e-10)
    return (np.kron(np.eye(T), Linv_T) @ w).reshape(T, m)


def cvxpy_energy(A, B, R, x_a, x_b, T) -> float:
    n, m = B.shape
    X = cp.Variable((T + 1, n))
    U = cp.Variable((T, m))
    Lr = np.linalg.cholesky(R)
    constraints = [X[0] == x_a, X[T] == x_b, X[1:] == X[:-1] @ A.T + U @ B.T]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(U @ Lr)), constraints)
    problem.solve(solver=cp.CLARABEL)
    assert problem.status == cp.OPTIMAL
    return float(problem.value)


def random_pairs(seed: int, n: int, count: int, scale: float = 1.0):
    rng = np.random.default_rng(seed)
    return [(scale * rng.uniform(-1, 1, n), scale * rng.uniform(-1, 1, n)) for _ in range(count)]


@pytest.fixture(scope="module")
def di():
    return double_integrator(0.1)


@pytest.fixture(scope="module")
def di_backend(di):
    return ClosedFormLinear(di, max_steps=100)


# ----------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_double_integrator_reaches_target_and_matches_simulation(di, di_backend, seed):
    for x_a, x_b in random_pairs(seed, 4, 5, scale=3.0):
        edge = di_backend.connect(x_a, x_b)
        assert isinstance(edge, Edge) and edge
        T = edge.steps
        assert edge.states.shape == (T + 1, 4)
        assert edge.controls.shape == (T, 2)
        assert np.array_equal(edge.states[0], x_a)
        assert np.array_equal(edge.states[-1], x_b)
        sim = simulate(di.A, di.B, x_a, edge.controls)
        np.testing.assert_allclose(sim, edge.states, rtol=0, atol=1e-9)
        assert edge.A is None and edge.B is None and edge.G is None
        assert edge.info["horizon"] == T


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_random_system_reaches_target_and_matches_simulation(seed):
    rng = np.random.default_rng(seed)
    model = random_model(seed, n=3, m=2)
    R = random_spd(rng, 2)
    backend = ClosedFormLinear(model, R=R, time_weight=0.5, max_steps=40)
    for x_a, x_b in random_pairs(seed + 100, 3, 4):
        edge = backend.connect(x_a, x_b)
        assert edge
        assert np.array_equal(edge.states[0], x_a)
        assert np.array_equal(edge.states[-1], x_b)
        sim = simulate(model.A, model.B, x_a, edge.controls)
        np.testing.assert_allclose(sim, edge.states, rtol=0, atol=1e-9)


@pytest.mark.parametrize("T", [2, 3, 7, 25, 60])
def test_fixed_horizon_double_integrator_simulation(di, T):
    backend = ClosedFormLinear(di, horizon=T)
    x_a, x_b = np.array([0.3, -1.0, 0.5, 0.2]), np.array([2.0, 1.5, -0.4, 0.0])
    edge = backend.connect(x_a, x_b)
    assert edge.steps == T
    sim = simulate(di.A, di.B, x_a, edge.controls)
    np.testing.assert_allclose(sim, edge.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim[-1], x_b, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- optimality


@pytest.mark.parametrize(
    ("seed", "n", "m", "T"), [(20, 3, 1, 6), (21, 3, 2, 12), (22, 4, 2, 20), (23, 2, 1, 30)]
)
def test_controls_are_least_norm_and_energy_matches_cvxpy(seed, n, m, T):
    rng = np.random.default_rng(seed)
    model = random_model(seed, n=n, m=m)
    R = random_spd(rng, m)
    backend = ClosedFormLinear(model, R=R, horizon=T)
    x_a, x_b = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    edge = backend.connect(x_a, x_b)
    assert edge.steps == T

    expected_u = least_norm_controls(model.A, model.B, R, x_a, x_b, T)
    np.testing.assert_allclose(edge.controls, expected_u, rtol=1e-8,
                               atol=1e-9 * np.abs(expected_u).max())

    energy = edge.info["energy"]
    assert energy == pytest.approx(cvxpy_energy(model.A, model.B, R, x_a, x_b, T), rel=1e-6)
    energy_from_u = float(np.einsum("ki,ij,kj->", edge.controls, R, edge.controls))
    assert energy == pytest.approx(energy_from_u, rel=1e-9)
    assert edge.cost == pytest.approx(model.dt * energy + backend.time_weight * T * model.dt,
                                     rel=1e-12)


def test_double_integrator_energy_matches_cvxpy(di):
    backend = ClosedFormLinear(di, R=np.diag([2.0, 0.5]), horizon=15)
    x_a, x_b = np.array([0.0, 0.0, 1.0, -0.5]), np.array([1.0, 2.0, 0.0, 0.0])
    edge = backend.connect(x_a, x_b)
    expected = cvxpy_energy(di.A, di.B, np.diag([2.0, 0.5]), x_a, x_b, 15)
    assert edge.info["energy"] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("time_weight", [0.0, 0.05, 1.0, 20.0])
def test_optimal_horizon_is_brute_force_argmin(di, time_weight):
    max_steps = 60
    R = np.diag([1.0, 3.0])
    backend = ClosedFormLinear(di, R=R, time_weight=time_weight, max_steps=max_steps)
    Ts = np.arange(2, max_steps + 1)
    for x_a, x_b in random_pairs(30, 4, 4, scale=2.0):
        edge = backend.connect(x_a, x_b)
        J = brute_force_J(di.A, di.B, R, di.dt, time_weight, x_a, x_b, Ts)
        T = edge.info["horizon"]
        best = int(Ts[np.argmin(J)])
        # the chosen T is the argmin, or ties with it to rounding
        assert T == best or J[T - 2] <= J.min() * (1 + 1e-9)
        assert edge.cost == pytest.approx(J[T - 2], rel=1e-9)


def test_optimal_horizon_random_system_with_min_steps():
    rng = np.random.default_rng(40)
    model = random_model(40, n=3, m=1)
    R = np.array([[0.7]])
    backend = ClosedFormLinear(model, R=R, time_weight=2.0, min_steps=4, max_steps=35)
    Ts = np.arange(4, 36)
    for _ in range(5):
        x_a, x_b = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        edge = backend.connect(x_a, x_b)
        J = brute_force_J(model.A, model.B, R, model.dt, 2.0, x_a, x_b, Ts)
        T = edge.info["horizon"]
        assert 4 <= T <= 35
        assert T == int(Ts[np.argmin(J)]) or J[T - 4] <= J.min() * (1 + 1e-9)


def test_horizon_ties_go_to_smallest_T(di):
    # x_a == x_b at rest: zero energy for every T, so J = time_weight * T * dt is increasing
    backend = ClosedFormLinear(di, time_weight=1.0)
    x = np.array([1.0, 2.0, 0.0, 0.0])
    edge = backend.connect(x, x)
    assert edge.steps == backend.min_steps == 2
    assert edge.info["energy"] == pytest.approx(0.0, abs=1e-20)
    np.testing.assert_allclose(edge.controls, 0.0, atol=1e-12)
    # with no time cost every horizon costs exactly zero: the smallest one wins the tie
    edge0 = ClosedFormLinear(di, time_weight=0.0).connect(x, x)
    assert edge0.steps == 2


@pytest.mark.parametrize("N", [5, 10, 40, 100])
def test_double_integrator_rest_to_rest_energy_closed_form(N):
    """Rest-to-rest in N zero-order-hold steps: sum u^2 = 12 |D|^2 / (dt^4 N (N^2 - 1)).

    (The controls u_k are affine in k, centred so that the velocity returns to zero; this
    tends to the continuous-time minimum energy 12 |D|^2 / t_f^3 as dt -> 0, with
    dt * energy = 12 |D|^2 / t_f^3 * N^2 / (N^2 - 1).)
    """
    tf = 2.0
    dt = tf / N
    model = double_integrator(dt)
    D = np.array([1.5, -0.7])
    edge = ClosedFormLinear(model, horizon=N).connect(np.zeros(4), np.r_[D, 0.0, 0.0])
    expected = 12 * (D @ D) / (dt**4 * N * (N**2 - 1))
    assert edge.info["energy"] == pytest.approx(expected, rel=1e-9)
    continuous = 12 * (D @ D) / tf**3
    assert dt * edge.info["energy"] >= continuous
    assert dt * edge.info["energy"] == pytest.approx(continuous, rel=1.5 / N**2)
    # the controls are affine in k and antisymmetric about the middle of the edge
    u = edge.controls
    np.testing.assert_allclose(u + u[::-1], 0.0, atol=1e-9 * np.abs(u).max())
    np.testing.assert_allclose(np.diff(u, n=2, axis=0), 0.0, atol=1e-9 * np.abs(u).max())


def test_single_integrator_min_steps_and_straight_line():
    model = single_integrator(0.1)
    backend = ClosedFormLinear(model, horizon=8)
    assert backend.min_steps == 1
    x_a, x_b = np.array([0.0, 0.0]), np.array([0.8, -0.4])
    edge = backend.connect(x_a, x_b)
    # min energy for x+ = x + u dt: constant control (x_b - x_a) / (T dt)
    np.testing.assert_allclose(edge.controls, np.tile((x_b - x_a) / 0.8, (8, 1)), atol=1e-12)
    np.testing.assert_allclose(edge.states, np.linspace(x_a, x_b, 9), atol=1e-12)


# ----------------------------------------------------------------------------- gains


def dare_gain(A, B, Q, R):
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)


@pytest.mark.parametrize("seed", [50, 51])
def test_lqr_gain_matches_scipy_dare(seed):
    rng = np.random.default_rng(seed)
    model = random_model(seed, n=4, m=2)
    Q, R = random_spd(rng, 4), random_spd(rng, 2)
    K = lqr_gain(model.A, model.B, Q, R)
    np.testing.assert_allclose(K, dare_gain(model.A, model.B, Q, R), rtol=1e-8, atol=1e-10)
    # u = +K x stabilises
    assert np.abs(np.linalg.eigvals(model.A + model.B @ K)).max() < 1


def test_edge_gains_are_steady_state_lqr(di):
    Q, R = np.diag([2.0, 2.0, 0.5, 0.5]), np.diag([0.3, 0.6])
    backend = ClosedFormLinear(di, R=R, Q=Q, horizon=12)
    edge = backend.connect(np.zeros(4), np.ones(4))
    assert edge.gains.shape == (12, 2, 4)
    expected = dare_gain(di.A, di.B, Q, R)
    for K in edge.gains:
        np.testing.assert_allclose(K, expected, rtol=1e-8, atol=1e-10)
    with pytest.raises(ValueError):
        edge.gains[0, 0, 0] = 1.0  # read-only


def test_tv_lqr_converges_to_steady_state(di):
    Q, R = np.eye(4), np.eye(2)
    T = 400
    A_seq = np.broadcast_to(di.A, (T, 4, 4))
    B_seq = np.broadcast_to(di.B, (T, 4, 2))
    K_seq = tv_lqr(A_seq, B_seq, Q, R)
    assert K_seq.shape == (T, 2, 4)
    np.testing.assert_allclose(K_seq[0], dare_gain(di.A, di.B, Q, R), rtol=1e-8, atol=1e-10)


def batch_lqr_gain(A_seq, B_seq, Q, R, Qf, k):
    """Optimal feedback at time k of the finite-horizon LQR, by stacking the whole problem.

    x_j = Phi_j x_k + sum_i Gamma_{j,i} u_i over j = k..T; the cost is quadratic in the
    stacked controls U, minimised in closed form: U* = -H^{-1} Su' Qbar Sx x_k, and the gain
    is the first block row of -H^{-1} Su' Qbar Sx.
    """
    T, n, _ = A_seq.shape
    m = B_seq.shape[2]
    steps = T - k
    Sx = np.zeros(((steps + 1) * n, n))
    Su = np.zeros(((steps + 1) * n, steps * m))
    Sx[:n] = np.eye(n)
    for j in range(steps):
        A, B = A_seq[k + j], B_seq[k + j]
        Sx[(j + 1) * n:(j + 2) * n] = A @ Sx[j * n:(j + 1) * n]
        Su[(j + 1) * n:(j + 2) * n] = A @ Su[j * n:(j + 1) * n]
        Su[(j + 1) * n:(j + 2) * n, j * m:(j + 1) * m] = B
    Qbar = scipy.linalg.block_diag(*([Q] * steps + [Qf]))
    Rbar = scipy.linalg.block_diag(*([R] * steps))
    H = Su.T @ Qbar @ Su + Rbar
    gain = -np.linalg.solve(H, Su.T @ Qbar @ Sx)
    return gain[:m]


def test_tv_lqr_equals_batch_solution_on_tiny_time_varying_system():
    rng = np.random.default_rng(60)
    T, n, m = 6, 2, 1
    A_seq = np.eye(n) + 0.4 * rng.standard_normal((T, n, n))
    B_seq = rng.standard_normal((T, n, m))
    Q, R, Qf = random_spd(rng, n), random_spd(rng, m), random_spd(rng, n)
    K_seq = tv_lqr(A_seq, B_seq, Q, R, Qf)
    for k in range(T):
        np.testing.assert_allclose(K_seq[k], batch_lqr_gain(A_seq, B_seq, Q, R, Qf, k),
                                   rtol=1e-9, atol=1e-11)


# ----------------------------------------------------------------------------- failures


def test_connect_failure_for_non_finite_input(di_backend):
    for x_a, x_b in [
        (np.array([np.nan, 0, 0, 0]), np.zeros(4)),
        (np.zeros(4), np.array([0, np.inf, 0, 0])),
        (np.array([-np.inf, np.inf, 0, 0]), np.zeros(4)),
    ]:
        result = di_backend.connect(x_a, x_b)
        assert isinstance(result, ConnectFailure)
        assert not result
        assert result.reason == "non_finite"


def test_connect_failure_for_numerically_singular_gramian():
    # controllable in exact arithmetic, but W_T has a condition number ~1e19
    A = np.diag([1.0, 0.5])
    B = np.array([[1.0], [1e-9]])
    model = LinearModel(A=A, B=B, G=np.eye(2), C=np.eye(2), dt=0.1)
    backend = ClosedFormLinear(model, max_steps=10)
    result = backend.connect(np.zeros(2), np.ones(2))
    assert isinstance(result, ConnectFailure)
    assert result.reason == "singular_gramian"


def test_connect_rejects_wrong_shapes(di_backend):
    with pytest.raises(SteeringError):
        di_backend.connect(np.zeros(3), np.zeros(4))


# ----------------------------------------------------------------------------- options


def test_backend_attributes(di_backend, di):
    assert di_backend.name == "closed_form"
    assert di_backend.capabilities == frozenset({"linear", "exact", "time_invariant_gains",
                                                 "batched", "cost_bound"})
    assert ClosedFormLinear(di, time_weight=0.0).capabilities == frozenset(
        {"linear", "exact", "time_invariant_gains", "batched"})    # no cost bound without it
    assert di_backend.model is di
    assert di_backend.min_steps == 2
    assert di_backend.max_steps == 100


@pytest.mark.parametrize(
    "options",
    [
        {"R": -np.eye(2)},
        {"R": np.diag([1.0, 0.0])},
        {"R": np.eye(3)},
        {"R": np.array([[1.0, 0.5], [0.0, 1.0]])},
        {"Q": np.eye(2)},
        {"Q": -np.eye(4)},
        {"time_weight": -1.0},
        {"time_weight": float("nan")},
        {"horizon": "fastest"},
        {"horizon": 0},
        {"horizon": 1},  # below the controllability index (2) of the double integrator
        {"horizon": 2.5},
        {"min_steps": 1},
        {"min_steps": 10, "max_steps": 5},
        {"max_steps": 1},
    ],
)
def test_bad_options_raise_steering_error(di, options):
    with pytest.raises(SteeringError):
        ClosedFormLinear(di, **options)
    with pytest.raises(SteeringError):
        get_backend("closed_form", model=di, **options)


def test_uncontrollable_pair_raises():
    A = np.eye(3)
    B = np.array([[1.0], [1.0], [0.0]])
    model = LinearModel(A=A, B=B, G=np.eye(3), C=np.eye(3), dt=0.1)
    with pytest.raises(SteeringError, match="controllable"):
        ClosedFormLinear(model)


def test_model_without_matrices_raises():
    class Unicycle:
        dt = 0.1

    with pytest.raises(SteeringError):
        ClosedFormLinear(Unicycle())


# ----------------------------------------------------------------------------- registry


def test_available_backends_sorted_and_builtin():
    names = available_backends()
    assert names == sorted(names)
    assert {"closed_form", "dubins"} <= set(names)


def test_unknown_backend_lists_available():
    with pytest.raises(SteeringError) as info:
        get_backend("rrt_magic")
    message = str(info.value)
    assert "rrt_magic" in message
    for name in available_backends():
        assert name in message


def test_get_backend_closed_form(di):
    backend = get_backend("closed_form", model=di, time_weight=0.5, max_steps=30)
    assert isinstance(backend, ClosedFormLinear)
    assert backend.time_weight == 0.5 and backend.max_steps == 30
    assert backend.connect(np.zeros(4), np.ones(4))


def test_get_backend_unknown_option(di):
    with pytest.raises(SteeringError, match="steering.horizn: unknown key 'horizn'; did you mean "
                                            "'horizon'"):
        get_backend("closed_form", model=di, horizn=5)
    with pytest.raises(SteeringError, match="steering.max_steps: must be >= 1"):
        get_backend("closed_form", model=di, max_steps=0)


def test_register_backend(monkeypatch, di):
    from bbt.base.params import Param
    from bbt.base.registry import STEERING

    monkeypatch.setattr(STEERING, "_entries", dict(STEERING._entries))

    class Dummy:
        params = (Param("scale", "float", 1.0, "a scale", gt=0),)

        def __init__(self, scale=1.0):
            self.scale = scale

    register_backend("dummy", Dummy)
    assert "dummy" in available_backends()
    assert get_backend("dummy", scale=3.0).scale == 3.0
    with pytest.raises(SteeringError):
        register_backend("dummy", Dummy)  # already registered
    register_backend("dummy", "steering.linear:ClosedFormLinear", replace=True)
    assert isinstance(get_backend("dummy", model=di), ClosedFormLinear)
    register_backend("broken", "steering.no_such_module:Thing")
    with pytest.raises(SteeringError, match="broken"):
        get_backend("broken")
    with pytest.raises(SteeringError):
        register_backend("bad", 42)


def test_all_exports():
    assert set(steering.__all__) == {
        "Edge", "ConnectFailure", "SteeringError", "Capability",
        "get_backend", "available_backends", "register_backend",
    }


def test_connect_many_equals_connect():
    """The batched horizon search gives the same edges as pair-by-pair Connect."""
    model = double_integrator()
    st_ = ClosedFormLinear(model, R=np.eye(2), time_weight=10.0, max_steps=60)
    rng = np.random.default_rng(8)
    pairs = [(np.concatenate([rng.uniform(0, 10, 2), rng.uniform(-1, 1, 2) * (k % 2)]),
              np.concatenate([rng.uniform(0, 10, 2), np.zeros(2)])) for k in range(200)]
    pairs.append((pairs[0][0], pairs[0][0]))          # zero-length edge
    many = st_.connect_many(pairs)
    assert len(many) == len(pairs)
    for (a, b), e in zip(pairs, many, strict=True):
        one = st_.connect(a, b)
        assert bool(one) == bool(e)
        assert e.steps == one.steps
        np.testing.assert_allclose(e.states, one.states, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(e.controls, one.controls, rtol=1e-12, atol=1e-12)
        assert e.cost == pytest.approx(one.cost, rel=1e-12)
    # bad input falls back to connect(), which reports it
    bad = st_.connect_many([(pairs[0][0], np.full(4, np.nan)), pairs[1]])
    assert not bad[0] and bad[0].reason == "non_finite" and bool(bad[1])


def test_compiled_edges_equal_the_numpy_path():
    """The compiled closed form (kernels.closed_form_edges: sums in index order) chooses
    the NumPy path's horizon and gives its edge to round-off, for a stable and an unstable
    model, random and zero-length pairs, and reports the same failures: a cost that is not
    finite, and controls that miss the target (an ill-conditioned long horizon)."""
    from bbt.engine import kernels
    from bbt.plugins.models.linear import LinearModel

    if not kernels.ENABLED:
        pytest.skip("numba not available")
    rng = np.random.default_rng(21)
    unstable = LinearModel(A=np.array([[1.05, 0.1], [0.0, 1.02]]), B=np.array([[0.0], [0.1]]),
                           C=np.eye(2), G=0.01 * np.eye(2), dt=0.1, name="unstable")
    for model, tw, steps in ((double_integrator(), 10.0, 60), (unstable, 1.0, 80)):
        st_ = ClosedFormLinear(model, time_weight=tw, max_steps=steps)
        n = model.n
        pairs = [(rng.normal(0, 3, n), rng.normal(0, 3, n)) for _ in range(400)]
        pairs.append((pairs[0][0], pairs[0][0]))
        pairs.append((np.full(n, 1e200), np.full(n, -1e200)))       # cost overflows
        many = st_.connect_many(pairs)
        single = [st_.connect(a, b) for a, b in pairs[:50]]
        with kernels.use("numpy"):
            ref = st_.connect_many(pairs)
        for e, r in zip(many, ref, strict=True):
            assert bool(e) == bool(r)
            if not e:
                assert e.reason == r.reason
                continue
            assert e.steps == r.steps and e.info["horizon"] == r.info["horizon"]
            np.testing.assert_allclose(e.states, r.states, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(e.controls, r.controls, rtol=1e-10, atol=1e-10)
            assert e.cost == pytest.approx(r.cost, rel=1e-12)
            np.testing.assert_array_equal(e.states[0], r.states[0])
            np.testing.assert_array_equal(e.states[-1], r.states[-1])
        for e, one in zip(many[:50], single, strict=True):
            assert bool(e) == bool(one)
            if e:
                np.testing.assert_array_equal(e.states, one.states)   # one kernel for both
        assert not many[-1] and many[-1].reason == "non_finite"
        assert sum(bool(e) for e in many) > 300
    # controls that miss x_b (a corrupted state map, shared by both paths): the same failure
    st_ = ClosedFormLinear(double_integrator(), time_weight=10.0, max_steps=60)
    st_._Gamma *= 1.001
    pairs = [(rng.uniform(0, 10, 4), rng.uniform(0, 10, 4)) for _ in range(20)]
    got = st_.connect_many(pairs)
    with kernels.use("numpy"):
        exp = st_.connect_many(pairs)
    for g, x in zip(got, exp, strict=True):
        assert not g and g.reason == x.reason == "singular_gramian"
        assert g.detail.split(" by ")[0] == x.detail.split(" by ")[0]
        assert float(g.detail.split(" by ")[1]) == pytest.approx(
            float(x.detail.split(" by ")[1]), rel=1e-2)


def test_edge_builder_caches_read_only_gains_and_prices_the_edge(di):
    """ClosedFormLinear._edge, also used by ConvexLinear: K on every step, cost formula."""
    from steering.convex import ConvexLinear

    cf = ClosedFormLinear(di, time_weight=2.0)
    states, controls = np.zeros((6, 4)), np.zeros((5, 2))
    e = cf._edge(5, states, controls, 3.0, {"horizon": 5})
    assert e.gains.shape == (5, 2, 4) and not e.gains.flags.writeable
    assert all(np.array_equal(g, cf.K) for g in e.gains)
    assert e.cost == di.dt * 3.0 + 2.0 * 5 * di.dt and e.info == {"horizon": 5}
    assert cf._edge(5, states, controls, 0.0, {}).gains is e.gains      # cached per horizon
    cv = ConvexLinear(di, time_weight=2.0)
    edge = cv.connect(np.zeros(4), np.array([1.0, 0.5, 0.0, 0.0]))
    assert edge.gains is cv.closed_form._gains_cache[edge.steps]


@pytest.mark.parametrize("D,w", [(1.0, 1.0), (4.0, 1.0), (4.0, 10.0)])
def test_time_weight_duration_matches_the_documented_relation(D, w):
    """README: rest to rest over D, R = I: single integrator tau = D / sqrt(w);
    double integrator tau = sqrt(6 D) w^(-1/4) (continuous-time limit, within 2 steps)."""
    from bbt.plugins.models.linear import double_integrator, single_integrator

    for model, tau in ((single_integrator(), D / np.sqrt(w)),
                       (double_integrator(), np.sqrt(6 * D) * w ** -0.25)):
        n = model.n
        xb = np.zeros(n)
        xb[0] = D
        edge = get_backend("closed_form", model=model, time_weight=w,
                           max_steps=400).connect(np.zeros(n), xb)
        assert abs(edge.steps * model.dt - tau) <= 2 * model.dt


def test_tv_lqr_compiled_equals_numpy_loop():
    """The compiled Riccati recursion gives the NumPy loop's gains (random time-varying
    systems, m = 1 and m = 2, with and without a terminal weight)."""
    from bbt.engine import kernels

    if not kernels.ENABLED:
        pytest.skip("numba not available")
    rng = np.random.default_rng(4)
    for n, m in ((3, 1), (4, 2), (5, 2)):
        T = 40
        A = np.eye(n) + 0.1 * rng.standard_normal((T, n, n))
        B = rng.standard_normal((T, n, m))
        Q = np.diag(rng.uniform(0.5, 2.0, n))
        R = np.diag(rng.uniform(0.5, 2.0, m))
        for Qf in (None, 10 * np.eye(n)):
            K_fast = tv_lqr(A, B, Q, R, Qf)
            with kernels.use("numpy"):
                K_ref = tv_lqr(A, B, Q, R, Qf)
            np.testing.assert_allclose(K_fast, K_ref, rtol=1e-9, atol=1e-11)
