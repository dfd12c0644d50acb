"""Tests of bbt.engine.propagation (batched LQG covariance propagation along edges).

The expected values come from outside the module under test: an independent covariance
recursion written here (Joseph form of the filter update and the covariance of the
estimate from its innovation), closed forms (information form of the update for ``C = I``,
the open-loop Lyapunov recursion when the sensor is useless), scipy's discrete algebraic
Riccati and Lyapunov solvers for the steady state of a long edge, and a Monte Carlo
simulation of the closed loop written in this file.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from bbt.engine.environment import Environment, box
from bbt.engine.graph import Graph, Sampler
from bbt.engine.propagation import CHANCE, NON_FINITE, OK, EdgeData, Propagator
from bbt.plugins.chance import MonteCarloChance
from bbt.plugins.models.linear import double_integrator
from steering.linear import ClosedFormLinear

R_CTRL = np.diag([2.0, 0.5])
BIG_BOUNDS = [[-50.0, 50.0], [-50.0, 50.0]]


# ----------------------------------------------------------------------------- helpers


def random_psd(rng: np.random.Generator, n: int, scale: float = 1.0, rank: int | None = None):
    F = rng.normal(size=(n, rank or n)) * scale
    return F @ F.T


def random_start(rng: np.random.Generator, n: int = 4, scale: float = 0.1):
    """(P0, Pt0) with P0 >= Pt0 >= 0 in the Loewner order."""
    Pt0 = random_psd(rng, n, scale)
    P0 = Pt0 + random_psd(rng, n, scale)
    return P0, Pt0


def is_psd(M: np.ndarray, rtol: float = 1e-9) -> bool:
    scale = max(float(np.abs(M).max()), 1e-300)
    return bool(np.linalg.eigvalsh(0.5 * (M + M.T))[0] >= -rtol * scale)


def assert_close(actual, desired, rtol=1e-10):
    actual = np.asarray(actual, float)
    desired = np.asarray(desired, float)
    atol = rtol * max(float(np.abs(desired).max()), 1e-300)
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol)


def independent_recursion(model, P0, Pt0, edge: EdgeData, R):
    """The LQG covariance recursion written from scratch (not the library's formulas).

    Filter update in Joseph form ``(I - L C) Pm (I - L C)' + L V L'`` with the optimal gain
    solved from ``L S = Pm C'``; the estimate ``x_hat+ = Acl x_hat + L nu`` with innovation
    covariance ``S`` has covariance ``Acl Ph Acl' + L S L'``.  Returns (P, Pt, Ph, cost).
    """
    n = model.n
    C = np.asarray(model.C, float)
    ny = C.shape[0]
    T = edge.T
    P = np.zeros((T + 1, n, n))
    Pt = np.zeros((T + 1, n, n))
    Ph = np.zeros((T + 1, n, n))
    Pt[0], Ph[0], P[0] = Pt0, P0 - Pt0, P0
    cost = float(edge.cost)
    for k in range(T):
        A = model.A if edge.A is None else edge.A[k]
        B = model.B if edge.B is None else edge.B[k]
        G = model.G if edge.G is None else edge.G[k]
        K = edge.K if edge.time_invariant else edge.K[k]
        cost += model.dt * float(np.sum((K.T @ R @ K) * Ph[k]))
        Pm = A @ Pt[k] @ A.T + G @ G.T
        V = edge.noise_var[k + 1] * np.eye(ny)
        S = C @ Pm @ C.T + V
        L = scipy.linalg.solve(S, C @ Pm, assume_a="pos").T
        IL = np.eye(n) - L @ C
        Pt[k + 1] = IL @ Pm @ IL.T + L @ V @ L.T
        Acl = A + B @ K
        Ph[k + 1] = Acl @ Ph[k] @ Acl.T + L @ S @ L.T
        P[k + 1] = Ph[k + 1] + Pt[k + 1]
    return P, Pt, Ph, cost


def manual_edge(T: int, K: np.ndarray, noise_var, *, pos=None, cost: float = 0.0, **kw):
    """An EdgeData far from any obstacle (positions at the origin unless given)."""
    noise_var = np.broadcast_to(np.asarray(noise_var, float), (T + 1,)).copy()
    pos = np.zeros((T + 1, 2)) if pos is None else np.asarray(pos, float)
    return EdgeData(T=T, pos=pos, clearance=np.full(T + 1, 40.0), noise_var=noise_var,
                    cost=cost, K=K, **kw)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def model():
    return double_integrator()


@pytest.fixture(scope="module")
def steer(model):
    return ClosedFormLinear(model, R=R_CTRL, Q=np.eye(4))


@pytest.fixture(scope="module")
def info_env():
    """No obstacles; a sensing region across the middle so noise_var varies along edges."""
    return Environment(BIG_BOUNDS, [], regions=[(box(2.0, -10.0, 4.0, 10.0), 0.03)],
                       default_noise_std=0.6)


@pytest.fixture(scope="module")
def graph(steer, info_env, model):
    sampler = Sampler(-np.ones(4), np.ones(4), info_env, model.position, seed=0)
    return Graph(steer, info_env, model, sampler)


@pytest.fixture(scope="module")
def prop(model, info_env):
    return Propagator(model, R_CTRL, MonteCarloChance(info_env, 0.05, samples=500, seed=0))


@pytest.fixture(scope="module")
def closed_form_edges(graph):
    """Edges of different lengths through / beside the information region."""
    rng = np.random.default_rng(11)
    out = []
    while len(out) < 8:
        xa = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, 2)])
        xb = np.concatenate([rng.uniform(4, 7, 2), rng.uniform(-0.5, 0.5, 2)])
        if len(out) % 3 == 2:
            xb[:2] = xa[:2] + rng.uniform(0.2, 1.0, 2)  # short edges, outside the region
        steered = graph.steer(xa, xb)
        assert steered is not None
        out.append(steered)
    return out


# ----------------------------------------------------------------------------- batched == reference


def test_edges_have_different_lengths_and_noise(closed_form_edges):
    Ts = {d.T for _, d in closed_form_edges}
    assert len(Ts) >= 4
    assert any(np.ptp(d.noise_var) > 0 for _, d in closed_form_edges)
    assert all(d.time_invariant for _, d in closed_form_edges)


def test_batch_equals_reference_closed_form(prop, model, closed_form_edges):
    rng = np.random.default_rng(1)
    edges = [d for _, d in closed_form_edges]
    # every edge twice with different start beliefs, interleaved
    edges = edges + edges[::-1]
    starts = [random_start(rng) for _ in edges]
    P0 = np.stack([s[0] for s in starts])
    Pt0 = np.stack([s[1] for s in starts])
    res = prop.batch(P0, Pt0, edges)
    assert res.steps == sum(e.T for e in edges)
    for i, e in enumerate(edges):
        ref = prop.reference(P0[i], Pt0[i], e)
        assert_close(res.P[i], ref.P[-1])
        assert_close(res.Pt[i], ref.Pt[-1])
        assert res.cost[i] == pytest.approx(ref.cost, rel=1e-10)
        assert res.max_prob[i] == pytest.approx(ref.probs.max(), abs=1e-12)
        assert res.reason[i] == OK and res.ok[i]
        # and the reference agrees with the independent recursion
        P, Pt, Ph, cost = independent_recursion(model, P0[i], Pt0[i], e, R_CTRL)
        assert_close(ref.P, P, rtol=1e-9)
        assert_close(ref.Pt, Pt, rtol=1e-9)
        assert_close(ref.Phat, Ph, rtol=1e-9)
        assert ref.cost == pytest.approx(cost, rel=1e-10)


def test_batch_single_and_empty(prop, closed_form_edges):
    _, e = closed_form_edges[0]
    P0, Pt0 = random_start(np.random.default_rng(2))
    res = prop.batch(P0[None], Pt0[None], [e])
    ref = prop.reference(P0, Pt0, e)
    assert_close(res.P[0], ref.P[-1])
    empty = prop.batch(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), [])
    assert empty.P.shape == (0, 4, 4) and empty.ok.shape == (0,) and empty.steps == 0


def _random_tv_edge(rng, model, T):
    n, m = model.n, model.m
    A = np.eye(n) + 0.15 * rng.normal(size=(T, n, n))
    B = 0.2 * rng.normal(size=(T, n, m))
    K = 0.5 * rng.normal(size=(T, m, n))
    G = 0.1 * rng.normal(size=(T, n, n))
    return manual_edge(T, K, rng.uniform(0.001, 0.5, T + 1), cost=float(rng.uniform(0, 3)),
                       A=A, B=B, G=G, time_invariant=False)


def test_batch_equals_reference_time_varying(prop, model, closed_form_edges):
    rng = np.random.default_rng(3)
    edges = [_random_tv_edge(rng, model, T) for T in (1, 7, 3, 25, 12, 25, 2)]
    # time-invariant closed-form edges in the same (time-varying) batch
    edges += [closed_form_edges[0][1], closed_form_edges[2][1]]
    starts = [random_start(rng) for _ in edges]
    P0 = np.stack([s[0] for s in starts])
    Pt0 = np.stack([s[1] for s in starts])
    res = prop.batch(P0, Pt0, edges)
    for i, e in enumerate(edges):
        ref = prop.reference(P0[i], Pt0[i], e)
        P, Pt, Ph, cost = independent_recursion(model, P0[i], Pt0[i], e, R_CTRL)
        assert_close(ref.P, P, rtol=1e-8)
        assert_close(ref.Pt, Pt, rtol=1e-8)
        assert ref.cost == pytest.approx(cost, rel=1e-9)
        assert_close(res.P[i], ref.P[-1])
        assert_close(res.Pt[i], ref.Pt[-1])
        assert res.cost[i] == pytest.approx(ref.cost, rel=1e-10)


def test_batch_time_invariant_edges_with_different_gains(prop, closed_form_edges):
    _, e = closed_form_edges[0]
    e2 = dataclasses.replace(e, K=0.5 * e.K)
    P0, Pt0 = random_start(np.random.default_rng(4))
    res = prop.batch(np.stack([P0, P0]), np.stack([Pt0, Pt0]), [e, e2])
    for i, ed in enumerate((e, e2)):
        ref = prop.reference(P0, Pt0, ed)
        assert_close(res.P[i], ref.P[-1])
        assert res.cost[i] == pytest.approx(ref.cost, rel=1e-10)


# ----------------------------------------------------------------------------- Monte Carlo truth


def test_monte_carlo_closed_loop_matches_prediction(prop, model, graph):
    """Simulate the LQG closed loop of one edge and compare covariances and cost."""
    steered = graph.steer(np.array([0.0, 0.0, 0.2, 0.0]), np.array([6.0, 1.0, 0.0, 0.0]))
    edge, data = steered
    T = data.T
    assert np.ptp(data.noise_var) > 0.1  # passes through the information region
    rng = np.random.default_rng(5)
    P0, Pt0 = random_start(rng, scale=0.08)
    ref = prop.reference(P0, Pt0, data)

    A, B, G, C = model.A, model.B, model.G, np.asarray(model.C, float)
    K = data.K
    dt = model.dt
    runs = 20000
    n = model.n
    xhat = rng.multivariate_normal(np.zeros(n), P0 - Pt0, size=runs, method="eigh")
    e = xhat + rng.multivariate_normal(np.zeros(n), Pt0, size=runs, method="eigh")
    sig = np.sqrt(data.noise_var)
    es, xs = [e], [xhat]
    fb_cost = np.zeros(runs)
    nominal_cost = 0.0
    for k in range(T):
        u_fb = xhat @ K.T
        fb_cost += dt * np.einsum("ri,ij,rj->r", u_fb, R_CTRL, u_fb)
        ubar = edge.controls[k]
        nominal_cost += dt * float(ubar @ R_CTRL @ ubar)
        e = e @ A.T + u_fb @ B.T + rng.standard_normal((runs, G.shape[1])) @ G.T
        xm = xhat @ A.T + u_fb @ B.T
        y = e @ C.T + sig[k + 1] * rng.standard_normal((runs, C.shape[0]))
        xhat = xm + (y - xm @ C.T) @ ref.L[k].T
        es.append(e)
        xs.append(xhat)
    # the nominal part of the edge cost: dt * sum u_bar' R u_bar + time_weight * T * dt
    assert data.cost == pytest.approx(nominal_cost + T * dt, rel=1e-8)

    def check_cov(samples, Sigma, what):
        emp = samples.T @ samples / runs                # zero-mean by construction
        sd = np.sqrt((Sigma ** 2 + np.outer(np.diag(Sigma), np.diag(Sigma))) / runs)
        z = np.abs(emp - Sigma) / sd
        assert z.max() < 5.0, f"{what}: max z-score {z.max():.2f}"
        rel = np.linalg.norm(emp - Sigma) / np.linalg.norm(Sigma)
        assert rel < 0.05, f"{what}: relative Frobenius error {rel:.3f}"

    for k in sorted({1, 5, T // 3, T // 2, 2 * T // 3, T}):
        check_cov(es[k], ref.P[k], f"P_{k}")
        check_cov(es[k] - xs[k], ref.Pt[k], f"Pt_{k}")
        check_cov(xs[k], ref.Phat[k], f"Phat_{k}")

    predicted_fb = ref.cost - data.cost
    se = fb_cost.std(ddof=1) / np.sqrt(runs)
    assert abs(fb_cost.mean() - predicted_fb) < 5 * se
    assert abs(fb_cost.mean() + data.cost - ref.cost) / ref.cost < 0.01
    res = prop.batch(P0[None], Pt0[None], [data])
    assert res.cost[0] == pytest.approx(ref.cost, rel=1e-10)


# ----------------------------------------------------------------------------- closed forms


def test_information_form_update_for_identity_sensor(prop, model):
    """With C = I the a-posteriori covariance is (Pm^-1 + I / v)^-1 at every step."""
    assert np.array_equal(model.C, np.eye(4))
    rng = np.random.default_rng(6)
    T = 30
    nv = 10.0 ** rng.uniform(-6, 2, T + 1)
    e = manual_edge(T, np.zeros((2, 4)), nv)
    P0, Pt0 = random_start(rng)
    ref = prop.reference(P0, Pt0, e)
    for k in range(T):
        Pm = model.A @ ref.Pt[k] @ model.A.T + model.G @ model.G.T
        expect = np.linalg.inv(np.linalg.inv(Pm) + np.eye(4) / nv[k + 1])
        assert_close(ref.Pt[k + 1], expect, rtol=1e-7)


def test_tiny_sensing_noise_makes_estimation_error_vanish(prop, model):
    rng = np.random.default_rng(7)
    P0, Pt0 = random_start(rng)
    v = 1e-10
    e = manual_edge(1, np.zeros((2, 4)), v)
    for res_Pt in (prop.reference(P0, Pt0, e).Pt[1], prop.batch(P0[None], Pt0[None], [e]).Pt[0]):
        # (Pm^-1 + I/v)^-1 <= v I, and -> v I as v -> 0
        assert np.abs(res_Pt).max() <= (1 + 1e-6) * v
        assert_close(res_Pt, v * np.eye(4), rtol=1e-6)
    # all of the state covariance is then in the estimate: P^ ~ A P0 A' + GG
    ref = prop.reference(P0, Pt0, e)
    assert_close(ref.Phat[1], model.A @ P0 @ model.A.T + model.G @ model.G.T, rtol=1e-6)


def test_huge_sensing_noise_is_open_loop(prop, model, steer):
    rng = np.random.default_rng(8)
    P0, Pt0 = random_start(rng)
    T = 40
    K = steer.K
    e = manual_edge(T, K, 1e12)
    ref = prop.reference(P0, Pt0, e)
    res = prop.batch(P0[None], Pt0[None], [e])
    Pt = Pt0.copy()
    Ph = P0 - Pt0
    Acl = model.A + model.B @ K
    for k in range(T):
        Pt = model.A @ Pt @ model.A.T + model.G @ model.G.T
        Ph = Acl @ Ph @ Acl.T
        assert_close(ref.Pt[k + 1], Pt, rtol=1e-8)
        assert_close(ref.Phat[k + 1], Ph, rtol=1e-7)
    assert_close(res.Pt[0], Pt, rtol=1e-8)
    assert_close(res.P[0], Pt + Ph, rtol=1e-7)


def test_steady_state_matches_dare_and_lyapunov(prop, model, steer):
    rng = np.random.default_rng(9)
    v = 0.04
    T = 700
    K = steer.K
    e = manual_edge(T, K, v)
    P0, Pt0 = random_start(rng)
    ref = prop.reference(P0, Pt0, e)
    res = prop.batch(P0[None], Pt0[None], [e])
    A, C = model.A, np.asarray(model.C, float)
    GG = model.G @ model.G.T
    V = v * np.eye(C.shape[0])
    # a-priori filter covariance: Pm = A Pm A' - A Pm C' (C Pm C' + V)^-1 C Pm A' + GG
    Pm_ss = scipy.linalg.solve_discrete_are(A.T, C.T, GG, V)
    Pm_T = A @ ref.Pt[-1] @ A.T + GG
    assert_close(Pm_T, Pm_ss, rtol=1e-8)
    Pm_b = A @ res.Pt[0] @ A.T + GG
    assert_close(Pm_b, Pm_ss, rtol=1e-8)
    # a-posteriori: Pt = Pm - Pm C' S^-1 C Pm
    S = C @ Pm_ss @ C.T + V
    L = Pm_ss @ C.T @ np.linalg.inv(S)
    assert_close(ref.L[-1], L, rtol=1e-7)
    assert_close(ref.Pt[-1], Pm_ss - L @ C @ Pm_ss, rtol=1e-7)
    # estimate: P^ = Acl P^ Acl' + L C Pm, a discrete Lyapunov equation
    Acl = A + model.B @ K
    assert np.abs(np.linalg.eigvals(Acl)).max() < 1
    Ph_ss = scipy.linalg.solve_discrete_lyapunov(Acl, L @ C @ Pm_ss)
    assert_close(ref.Phat[-1], Ph_ss, rtol=1e-7)
    assert_close(res.P[0], Ph_ss + Pm_ss - L @ C @ Pm_ss, rtol=1e-7)
    # the steady feedback cost per step: dt tr(K' R K P^)
    step = ref.cost - prop.reference(P0, Pt0, dataclasses.replace(
        e, T=T - 1, pos=e.pos[:-1], clearance=e.clearance[:-1], noise_var=e.noise_var[:-1])).cost
    assert step == pytest.approx(model.dt * np.trace(K.T @ R_CTRL @ K @ Ph_ss), rel=1e-6)


# ----------------------------------------------------------------------------- chance / non-finite


@pytest.fixture(scope="module")
def obstacle_setup(model, steer):
    env = Environment(BIG_BOUNDS, [box(0.5, 0.4, 4.0, 3.0)], default_noise_std=0.5)
    sampler = Sampler(-np.ones(4), np.ones(4), env, model.position, seed=0)
    g = Graph(steer, env, model, sampler)
    steered = g.steer(np.zeros(4), np.array([6.0, 0.0, 0.0, 0.0]))
    assert steered is not None  # the nominal passes 0.4 below the obstacle
    p = Propagator(model, R_CTRL, MonteCarloChance(env, 0.05, samples=2000, seed=1))
    return p, steered[1]


def test_chance_constraint_rejects_large_covariance_near_obstacle(obstacle_setup):
    p, e = obstacle_setup
    small = 1e-3 * np.eye(4)
    large = 0.3 * np.eye(4)
    P0 = np.stack([small, large, small])
    Pt0 = np.stack([0.5 * small, 0.5 * large, 0.5 * small])
    res = p.batch(P0, Pt0, [e, e, e])
    assert list(res.reason) == [OK, CHANCE, OK]
    assert list(res.ok) == [True, False, True]
    assert res.max_prob[1] >= p.chance.delta
    assert res.max_prob[0] < p.chance.delta
    ref = p.reference(large, 0.5 * large, e)
    # the planner's evaluation stops counting at ceil(delta N) hits: a lower bound >= delta
    assert p.chance.delta <= res.max_prob[1] <= ref.probs.max() + 1e-12
    # steps 1..T only, probs[0] not checked
    assert ref.probs[0] == 0
    # the ok pairs are unaffected by the rejected one
    ref0 = p.reference(small, 0.5 * small, e)
    assert_close(res.P[0], ref0.P[-1])


@pytest.mark.parametrize("what", ["P0_nan", "P0_inf", "Pt0_nan", "noise_nan", "noise_inf",
                                  "A_inf", "blowup"])
def test_non_finite_gives_reason_not_exception(obstacle_setup, model, what):
    p, e = obstacle_setup
    P0, Pt0 = 1e-3 * np.eye(4), 5e-4 * np.eye(4)
    bad_P0, bad_Pt0, bad_e = P0.copy(), Pt0.copy(), e
    if what == "P0_nan":
        bad_P0[0, 1] = bad_P0[1, 0] = np.nan
    elif what == "P0_inf":
        bad_P0[2, 2] = np.inf
    elif what == "Pt0_nan":
        bad_Pt0[:] = np.nan
    elif what == "noise_nan":
        nv = e.noise_var.copy()
        nv[3] = np.nan
        bad_e = dataclasses.replace(e, noise_var=nv)
    elif what == "noise_inf":
        nv = e.noise_var.copy()
        nv[5:] = np.inf
        bad_e = dataclasses.replace(e, noise_var=nv)
    elif what == "A_inf":
        A = np.broadcast_to(model.A, (e.T, 4, 4)).copy()
        A[2, 0, 0] = np.inf
        bad_e = dataclasses.replace(e, A=A, K=np.broadcast_to(e.K, (e.T, 2, 4)).copy(),
                                    time_invariant=False)
    elif what == "blowup":
        A = np.broadcast_to(10.0 * np.eye(4), (e.T, 4, 4)).copy()
        bad_e = dataclasses.replace(e, A=A, K=np.zeros((e.T, 2, 4)), time_invariant=False)
    with np.errstate(all="ignore"):
        res = p.batch(np.stack([P0, bad_P0, P0]), np.stack([Pt0, bad_Pt0, Pt0]),
                      [e, bad_e, e])
    assert list(res.reason) == [OK, NON_FINITE, OK]
    assert list(res.ok) == [True, False, True]
    ref = p.reference(P0, Pt0, e)
    assert_close(res.P[0], ref.P[-1])
    assert_close(res.P[2], ref.P[-1])


def test_non_finite_position_gives_reason_not_exception(obstacle_setup):
    p, e = obstacle_setup
    pos = e.pos.copy()
    pos[4, 0] = np.nan
    bad = dataclasses.replace(e, pos=pos)
    P0, Pt0 = 1e-3 * np.eye(4), 5e-4 * np.eye(4)
    res = p.batch(np.stack([P0, P0]), np.stack([Pt0, Pt0]), [e, bad])
    assert list(res.reason) == [OK, NON_FINITE]


# ----------------------------------------------------------------------------- properties


@st.composite
def propagation_case(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    T = draw(st.integers(1, 30))
    log_lo = draw(st.floats(-8, 1))
    log_hi = draw(st.floats(log_lo, 3))
    scale = draw(st.sampled_from([1e-4, 1e-2, 1.0, 10.0]))
    rank = draw(st.integers(1, 4))
    return seed, T, log_lo, log_hi, scale, rank


@settings(max_examples=40, deadline=None, derandomize=True)
@given(propagation_case())
def test_propagated_covariances_are_psd(prop, model, steer, case):
    seed, T, log_lo, log_hi, scale, rank = case
    rng = np.random.default_rng(seed)
    Pt0 = random_psd(rng, 4, np.sqrt(scale), rank=rank)
    P0 = Pt0 + random_psd(rng, 4, np.sqrt(scale), rank=rank)
    nv = 10.0 ** rng.uniform(log_lo, log_hi, T + 1)
    e = manual_edge(T, steer.K, nv)
    res = prop.batch(P0[None], Pt0[None], [e])
    ref = prop.reference(P0, Pt0, e)
    assert res.reason[0] == OK
    # The batch symmetrises every step.  The reference is symmetric up to the round-off of
    # its update, about eps * cond(S) * |Pm|, which is large when a big rank-deficient start
    # meets a precise sensor (the update cancels the start's scale down to the noise level).
    assert np.array_equal(res.P[0], res.P[0].T) and np.array_equal(res.Pt[0], res.Pt[0].T)
    s0 = float(np.abs(P0).max())
    for P, Pt in [(res.P[0], res.Pt[0])] + list(zip(ref.P[1:], ref.Pt[1:], strict=True)):
        assert np.allclose(P, P.T, rtol=0, atol=1e-9 * max(s0, np.abs(P).max()))
        assert np.allclose(Pt, Pt.T, rtol=0, atol=1e-9 * max(s0, np.abs(Pt).max()))
        P, Pt = 0.5 * (P + P.T), 0.5 * (Pt + Pt.T)
        assert is_psd(P) and is_psd(Pt)
        assert is_psd(P - Pt)   # P = P^ + P~ with P^ >= 0
    for k in range(T):          # filtering never increases the a-priori covariance
        Pm = model.A @ ref.Pt[k] @ model.A.T + model.G @ model.G.T
        assert is_psd(Pm - ref.Pt[k + 1])
    np.testing.assert_allclose(res.P[0], ref.P[-1], rtol=1e-6,
                               atol=1e-10 * max(float(np.abs(P0).max()), 1.0))
    assert res.cost[0] >= e.cost - 1e-12


def _compiled_and_numpy(monkeypatch, p, P0, Pt0, edges):
    """Propagate with the compiled recursion (checking that it ran) and with the NumPy
    batched path; assert that they agree and return both results."""
    from bbt.engine import kernels as _kernels

    calls = []
    kernel = _kernels.propagate_time_invariant
    monkeypatch.setattr(_kernels, "propagate_time_invariant",
                        lambda *a, **k: calls.append(1) or kernel(*a, **k))
    fast = p.batch(P0, Pt0, edges)
    assert calls, "the compiled kernel was not used"
    monkeypatch.setattr(_kernels, "propagate_time_invariant", lambda *a, **k: None)
    slow = p.batch(P0, Pt0, edges)
    assert_close(fast.P, slow.P)
    assert_close(fast.Pt, slow.Pt)
    np.testing.assert_allclose(fast.cost, slow.cost, rtol=1e-12)
    np.testing.assert_array_equal(fast.reason, slow.reason)
    return fast, slow


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_compiled_recursion_equals_numpy_and_reference(monkeypatch, model, info_env,
                                                       closed_form_edges, margin):
    """The Numba kernel of the constant-gain recursion against the NumPy batched path and
    the per-pair reference, with and without the conservative sensing model."""
    p = Propagator(model, R_CTRL, MonteCarloChance(info_env, 0.05, samples=500, seed=0),
                   margin_sigma=margin)
    rng = np.random.default_rng(5)
    edges = [d for _, d in closed_form_edges] * 3
    starts = [random_start(rng, scale=rng.choice([0.01, 0.1, 1.0])) for _ in edges]
    P0 = np.stack([s[0] for s in starts])
    Pt0 = np.stack([s[1] for s in starts])
    fast, slow = _compiled_and_numpy(monkeypatch, p, P0, Pt0, edges)
    np.testing.assert_allclose(fast.max_prob, slow.max_prob, atol=1e-12)
    for i, e in enumerate(edges):
        ref = p.reference(P0[i], Pt0[i], e)
        assert_close(fast.P[i], ref.P[-1])
        assert_close(fast.Pt[i], ref.Pt[-1])


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
def test_compiled_recursion_generic_dimension_equals_numpy(monkeypatch, info_env):
    """The generic-dimension kernel (here n = 2, the single integrator; the double
    integrator runs the n = 4 specialisation) against the NumPy batched path."""
    from bbt.plugins.models.linear import single_integrator

    m = single_integrator()
    st_ = ClosedFormLinear(m, R=np.eye(2), Q=np.eye(2))
    g = Graph(st_, info_env, m, Sampler(-np.ones(2), np.ones(2), info_env, m.position, seed=0))
    rng = np.random.default_rng(3)
    edges = []
    while len(edges) < 12:
        steered = g.steer(rng.uniform(-1, 1, 2), rng.uniform(1, 6, 2))
        if steered is not None:
            edges.append(steered[1])
    starts = [random_start(rng, n=2, scale=rng.choice([0.01, 0.1, 1.0])) for _ in edges]
    P0 = np.stack([s[0] for s in starts])
    Pt0 = np.stack([s[1] for s in starts])
    p = Propagator(m, np.eye(2), MonteCarloChance(info_env, 0.05, samples=300, seed=0),
                   margin_sigma=1.0)
    _compiled_and_numpy(monkeypatch, p, P0, Pt0, edges)


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not installed")
def test_kernel_backend_chosen_by_name_gives_the_same_plan():
    """kernels.use("numpy") runs the NumPy twins (no function is replaced), with exactly
    the decisions of the compiled kernels; an unknown backend is refused by name."""
    from pathlib import Path

    from bbt.api import plan
    from bbt.apps.config import load_problem
    from bbt.base.errors import ParameterError
    from bbt.engine import kernels

    problem, method = load_problem(Path(__file__).resolve().parents[1] / "experiments"
                                   / "double_integrator_env1.toml")
    assert kernels.selected() == "numba"
    compiled = plan(problem, method, seed=3)
    with kernels.use("numpy"):
        assert kernels.selected() == "numpy"
        assert kernels.pairwise_relations(np.zeros(1), np.eye(2)[None], np.eye(2)[None],
                                          np.zeros(1), np.eye(2)[None], np.eye(2)[None],
                                          0.0, 1e-10) is None
        twin = plan(problem, method, seed=3)
    assert kernels.selected() == "numba"
    assert compiled and twin.best_cost == compiled.best_cost
    assert twin.stats["propagations"] == compiled.stats["propagations"]
    assert twin.stats["belief_nodes"] == compiled.stats["belief_nodes"]
    with pytest.raises(ParameterError, match="unknown backend 'cuda'"):
        with kernels.use("cuda"):
            pass


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not installed")
def test_compiled_time_varying_recursion_equals_numpy():
    """Dubins edges (time-varying gains and linearisation, shorter last steps): the compiled
    per-step kernel gives the NumPy recursion's covariances, costs and decisions."""
    from pathlib import Path

    from bbt.apps.config import load_problem
    from bbt.engine import kernels
    from bbt.engine.propagation import propagate_batch
    from bbt.plugins.planners import BBT

    problem, method = load_problem(Path(__file__).resolve().parents[1] / "experiments"
                                   / "dubins.toml")
    pl = BBT(problem, method, seed=1)
    pl.graph.batch(30, lambda v: None)
    edges = [ge.data for ge in pl.graph.edges]
    assert len(edges) > 20 and any(e.dts is not None for e in edges)
    rng = np.random.default_rng(0)
    P0 = np.stack([problem.P0 * rng.uniform(0.2, 3.0) for _ in edges])
    Pt0 = 0.5 * P0
    compiled = propagate_batch(pl.prop, P0, Pt0, edges)
    with kernels.use("numpy"):
        twin = propagate_batch(pl.prop, P0, Pt0, edges)
    np.testing.assert_allclose(compiled.P, twin.P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(compiled.Pt, twin.Pt, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(compiled.cost, twin.cost, rtol=1e-10)
    np.testing.assert_allclose(compiled.max_prob, twin.max_prob, atol=1e-12)
    np.testing.assert_array_equal(compiled.reason, twin.reason)


def test_edge_store_gathers_each_edges_own_arrays(model, steer):
    """The propagator's edge store (per-step data concatenated, gathered per batch) holds
    each edge's own arrays, padded as the batch expects, and a batch gives bitwise the same
    result whether its edges were registered earlier (in other batches, other orders) or
    are new to a fresh propagator."""
    import dataclasses

    env = Environment(BIG_BOUNDS, [box(0.5, 0.4, 4.0, 3.0)], default_noise_std=0.5)
    g = Graph(steer, env, model, Sampler(-np.ones(4), np.ones(4), env, model.position, seed=0))
    rng = np.random.default_rng(3)
    edges = []
    while len(edges) < 6:
        st = g.steer(np.r_[rng.uniform(-1, 6, 2), 0, 0], np.r_[rng.uniform(-1, 6, 2), 0, 0])
        if st is not None:
            edges.append(st[1])
    edges.append(dataclasses.replace(edges[0], depth=None))        # no margin data
    chance = MonteCarloChance(env, 0.05, samples=500, seed=1)
    used = Propagator(model, R_CTRL, chance, margin_sigma=1.0)
    used.batch(np.stack([np.eye(4)] * 3), np.stack([0.5 * np.eye(4)] * 3), edges[4::-2])
    batch = [edges[i] for i in (3, 1, 3, 0, 5, 2, 1, 4, 6)]
    P0 = np.stack([(0.01 + 0.02 * i) * np.eye(4) for i in range(len(batch))])
    a = used.batch(P0, 0.5 * P0, batch)
    b = Propagator(model, R_CTRL, chance, margin_sigma=1.0).batch(P0, 0.5 * P0, batch)
    for f in ("ok", "P", "Pt", "cost", "max_prob", "reason", "worst_step"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.steps == b.steps
    st = used.store
    for e in edges:
        r = st.row_of[id(e)]
        s0, T = int(st.start[r]), int(st.T[r])
        assert T == e.T and st.cost[r] == e.cost and st.has_depth[r] == (e.depth is not None)
        np.testing.assert_array_equal(st.noise_var[s0:s0 + T + 1], e.noise_var)
        np.testing.assert_array_equal(st.pos[s0:s0 + T + 1], e.pos)
        np.testing.assert_array_equal(st.clear[s0:s0 + T + 1], e.clearance)
        if e.depth is not None:
            np.testing.assert_array_equal(st.depth[s0:s0 + T + 1], e.depth)
    assert st.noise_var[0] == 0 and st.clear[0] == np.inf and st.depth[0] == np.inf


def test_make_edge_data_is_the_dataclass():
    """The graph's fast EdgeData constructor gives the object the dataclass would: every
    field (defaults included), frozen, usable by dataclasses.replace; bad fields raise."""
    import dataclasses

    from bbt.engine.propagation import EdgeData, make_edge_data

    kw = dict(T=2, pos=np.zeros((3, 2)), clearance=np.ones(3), noise_var=np.ones(3),
              cost=1.5, K=np.zeros((2, 4)), depth=np.ones(3), out_var=1.0)
    a, b = make_edge_data(**kw), EdgeData(**kw)
    assert type(a) is EdgeData
    for f in dataclasses.fields(EdgeData):
        assert getattr(a, f.name) is getattr(b, f.name), f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.T = 3
    assert dataclasses.replace(a, T=1).T == 1 and dataclasses.replace(a, T=1).cost == 1.5
    with pytest.raises(TypeError):
        make_edge_data(**kw, bogus=1)
    with pytest.raises(TypeError):
        make_edge_data(T=2)


def test_pair_reduce_equals_the_dense_reduction():
    """kernels.pair_reduce (per-pair max, first argmax and violation of step probabilities
    given at flat indices) equals probs.max/argmax/any on the dense (N, width) array of
    zeros they are scattered into: ties, all-zero rows, rows without steps, values at the
    limit."""
    from bbt.engine import kernels

    if not kernels.ENABLED:
        pytest.skip("numba not available")
    rng = np.random.default_rng(3)
    for N, width in ((1, 1), (7, 5), (200, 41)):
        mask = rng.random((N, width)) < 0.6
        mask[:, 0] = False
        mask[::4] = False
        at = np.flatnonzero(mask)
        vals = rng.choice([0.0, 0.01, 0.02, 0.05, 0.3], size=at.size)
        probs = np.zeros(N * width)
        probs[at] = vals
        probs = probs.reshape(N, width)
        best, worst, viol = kernels.pair_reduce(at, vals, width, N, 0.02)
        np.testing.assert_array_equal(best, probs.max(axis=1))
        np.testing.assert_array_equal(worst, probs.argmax(axis=1))
        np.testing.assert_array_equal(viol, (probs >= 0.02).any(axis=1))
    assert kernels.pair_reduce(at, np.where(vals > 0.1, np.nan, vals), width, N, 0.02) is None
    with kernels.use("numpy"):
        assert kernels.pair_reduce(at, vals, width, N, 0.02) is None
