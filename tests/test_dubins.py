"""Dubins model, Dubins path geometry and the Dubins steering backend, against truth.

Truth is OMPL's ``DubinsStateSpace`` (lengths and interpolated configurations), finite
differences (Jacobians) and first-principles bounds (unit speed, curvature, Euler error).
All randomness is seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bbt.engine.geometry import wrap_angle
from bbt.plugins.models.dubins import DubinsModel
from steering.base import ConnectFailure, Edge, SteeringError
from steering.dubins import WORDS, DubinsPath, DubinsSteering, dubins_path

ob = pytest.importorskip("ompl.base")

RADII = (0.5, 1.0, 2.5)


def _angle_diff(a, b):
    return wrap_angle(np.asarray(a, float) - np.asarray(b, float))


def _ompl_space(r):
    space = ob.DubinsStateSpace(turningRadius=r)
    return space, space.allocState(), space.allocState()


def _set(state, q):
    state.setX(float(q[0]))
    state.setY(float(q[1]))
    state.setYaw(float(q[2]))


def _random_pairs(rng, n, r, box=6.0):
    """Random configuration pairs, a third of them close (CCC words, short paths)."""
    q0 = np.column_stack([rng.uniform(-box, box, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    q1 = np.column_stack([rng.uniform(-box, box, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    near = np.arange(n) % 3 == 0
    q1[near, :2] = q0[near, :2] + rng.uniform(-2.0 * r, 2.0 * r, (near.sum(), 2))
    return q0, q1


def _degenerate_pairs(r):
    """Hand-picked corner cases (coincident, straight, on a turning circle, U-turns)."""
    th = 0.3
    out = [
        ((0, 0, 0), (0, 0, 0)),
        ((1, 2, th), (1, 2, th)),
        ((0, 0, 0), (5 * r, 0, 0)),
        ((0, 0, th), (5 * r * math.cos(th), 5 * r * math.sin(th), th)),
        ((0, 0, 0), (0, 0, math.pi)),
        ((0, 0, 0), (0, 0, -math.pi)),
        ((0, 0, 0), (r, r, math.pi / 2)),      # quarter circle left
        ((0, 0, 0), (r, -r, -math.pi / 2)),    # quarter circle right
        ((0, 0, 0), (0, 2 * r, math.pi)),      # half circle left
        ((0, 0, 0), (0, 4 * r, 0)),            # CCC limit: centres exactly 4 r apart
        ((0, 0, 0), (2 * r, 0, math.pi)),
        ((0, 0, 0), (0, 2 * r, 0)),            # inner tangent limit: centres 2 r apart
        ((0, 0, 0), (-1e-3 * r, 0, 0)),        # just behind: a full loop
        ((0, 0, 0), (1e-9, 0, 0)),
        ((0, 0, 0), (1e-12, -1e-12, 1e-12)),   # coincident up to rounding
        ((0, 0, 0), (0, 0, 1e-5)),             # rotated in place: a full loop
        ((0, 0, 0.2), (1e-4 * r, 0, 0.2 + 1e-4)),
        ((0, 0, 7.0), (0, 0, 7.0 + 2 * math.pi)),
        ((3, -1, -3.0), (3, -1, 3.0)),
    ]
    return [(np.array(a, float), np.array(b, float)) for a, b in out]


# ----------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("r", RADII)
def test_length_matches_ompl(r):
    rng = np.random.default_rng(int(1000 * r))
    space, a, b = _ompl_space(r)
    q0s, q1s = _random_pairs(rng, 400, r)
    pairs = list(zip(q0s, q1s, strict=True)) + _degenerate_pairs(r)
    worst = 0.0
    for q0, q1 in pairs:
        _set(a, q0)
        _set(b, q1)
        truth = space.distance(a, b)
        path = dubins_path(q0, q1, r)
        assert path.word in WORDS
        if truth == 0.0:
            assert path.length == 0.0
            continue
        rel = abs(path.length - truth) / truth
        worst = max(worst, rel)
        assert rel <= 1e-6, (q0, q1, path.word, path.length, truth)
    assert worst <= 1e-6


def test_sample_matches_ompl_interpolate():
    r = 1.3
    rng = np.random.default_rng(7)
    space, a, b = _ompl_space(r)
    c = space.allocState()
    q0s, q1s = _random_pairs(rng, 150, r)
    fractions = np.array([0.0, 0.1, 0.37, 0.5, 0.81, 1.0])
    for q0, q1 in zip(q0s, q1s, strict=True):
        _set(a, q0)
        _set(b, q1)
        path = dubins_path(q0, q1, r)
        ours = path.sample(fractions * path.length)
        for f, q in zip(fractions, ours, strict=True):
            space.interpolate(a, b, float(f), c)
            assert abs(q[0] - c.getX()) < 1e-6 and abs(q[1] - c.getY()) < 1e-6
            assert abs(_angle_diff(q[2], c.getYaw())) < 1e-6


@pytest.mark.parametrize("r", (0.01, *RADII, 40.0))
def test_end_state_segments_and_continuity(r):
    rng = np.random.default_rng(11)
    q0s, q1s = _random_pairs(rng, 60, r, box=3.0 * r + 2.0)
    pairs = list(zip(q0s, q1s, strict=True)) + _degenerate_pairs(r)
    ds = 0.05 * r  # sampling step, well below the turning radius
    for q0, q1 in pairs:
        path = dubins_path(q0, q1, r)
        L = path.length
        assert path.segments.shape == (3,) and np.all(path.segments >= 0)
        assert math.isclose(path.segments.sum(), L, rel_tol=1e-12, abs_tol=1e-15)
        ends = path.sample([0.0, L])
        assert np.allclose(ends[0, :2], q0[:2], atol=1e-12)
        assert abs(_angle_diff(ends[0, 2], q0[2])) < 1e-12
        assert np.allclose(ends[1, :2], q1[:2], atol=1e-6 * max(1.0, r))
        assert abs(_angle_diff(ends[1, 2], q1[2])) < 1e-6
        s = np.append(np.arange(0.0, L, ds), L)
        q = path.sample(s)
        assert q.shape == (s.size, 3)
        assert np.all(q[:, 2] >= -np.pi) and np.all(q[:, 2] < np.pi)
        h = np.diff(s)
        step = np.hypot(*np.diff(q[:, :2], axis=0).T)
        # unit speed: the chord between two samples is at most the arc length between them
        # and, since the curvature is at most 1/r, at least 2 r sin(h / 2r)
        assert np.all(step <= h + 1e-12)
        assert np.all(step >= 2 * r * np.sin(np.minimum(h / (2 * r), np.pi / 2)) - 1e-9)
        assert np.all(np.abs(_angle_diff(q[1:, 2], q[:-1, 2])) <= h / r + 1e-9)


def test_path_words_and_vectorised_sampling():
    path = dubins_path((0, 0, 0), (0, 2, math.pi), 1.0)  # half circle to the left
    assert path.word == "LSL" and math.isclose(path.length, math.pi)
    s = np.linspace(0, math.pi, 7)
    q = path.sample(s)
    assert np.allclose(q[:, 0], np.sin(s), atol=1e-12)
    assert np.allclose(q[:, 1], 1 - np.cos(s), atol=1e-12)
    assert np.allclose(q[1:-1, 2], s[1:-1], atol=1e-12)
    assert q[-1, 2] == -math.pi  # pi wraps to -pi
    assert path.sample(0.5).shape == (1, 3)
    straight = dubins_path((1, 1, 0.25), (1 + 4 * math.cos(0.25), 1 + 4 * math.sin(0.25), 0.25),
                           0.7)
    assert np.allclose(straight.segments, [0, 4, 0], atol=1e-12)
    assert isinstance(straight, DubinsPath)
    with pytest.raises(ValueError):
        path.sample(path.length + 1e-3)
    with pytest.raises(ValueError):
        path.sample(-1e-3)


def test_geometry_input_validation():
    with pytest.raises(ValueError, match="turning_radius"):
        dubins_path((0, 0, 0), (1, 0, 0), 0.0)
    with pytest.raises(ValueError, match="turning_radius"):
        dubins_path((0, 0, 0), (1, 0, 0), -1.0)
    with pytest.raises(ValueError, match="turning_radius"):
        dubins_path((0, 0, 0), (1, 0, 0), float("inf"))
    with pytest.raises(ValueError, match="q0"):
        dubins_path((0, 0), (1, 0, 0), 1.0)
    with pytest.raises(ValueError, match="q1"):
        dubins_path((0, 0, 0), (1, np.nan, 0), 1.0)


# ----------------------------------------------------------------------------- model


def test_model_attributes_and_validation():
    model = DubinsModel()
    assert (model.n, model.m, model.ny) == (3, 1, 3)
    assert model.dt == 0.1 and model.turning_radius == 1.0 and model.name == "dubins"
    assert model.is_linear is False and model.position == (0, 1)
    assert model.state_names == ("x", "y", "theta") and model.control_names == ("omega",)
    assert np.allclose(model.G, math.sqrt(0.1) * 0.02 * np.eye(3))
    assert np.array_equal(model.C, np.eye(3))
    with pytest.raises(ValueError):
        model.G[0, 0] = 1.0
    for kwargs in ({"dt": 0.0}, {"dt": -1.0}, {"dt": float("nan")}, {"turning_radius": 0.0},
                   {"process_std": (0.1, 0.1)}, {"process_std": (0.1, -0.1, 0.1)}):
        with pytest.raises(ValueError):
            DubinsModel(**kwargs)
    with pytest.raises(ValueError):
        model.step(np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError):
        model.step(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError):
        model.linearize(np.zeros((4, 3)), np.zeros((2, 1)))
    with pytest.raises(ValueError):
        model.linearize(np.zeros((3, 3)), np.zeros((2, 1)), dts=np.ones(3))


def test_model_step_batched_and_noise():
    model = DubinsModel(dt=0.2, process_std=(0.1, 0.2, 0.3))
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 3))
    u = rng.normal(size=(5, 1))
    w = rng.normal(size=(5, 3))
    out = model.step(x, u, w)
    expected = x + 0.2 * np.column_stack([np.cos(x[:, 2]), np.sin(x[:, 2]), u[:, 0]]) \
        + w @ model.G.T
    assert np.allclose(out, expected, atol=1e-14)
    for i in range(5):
        assert np.allclose(model.step(x[i], u[i], w[i]), out[i], atol=1e-14)
    h = rng.uniform(0.01, 0.2, 5)
    out = model.step(x, u, dt=h)
    assert np.allclose(out, x + h[:, None] * np.column_stack(
        [np.cos(x[:, 2]), np.sin(x[:, 2]), u[:, 0]]), atol=1e-14)
    e = model.state_error(np.array([0.0, 0.0, 3.1]), np.array([0.0, 0.0, -3.1]))
    assert math.isclose(e[2], 6.2 - 2 * math.pi, abs_tol=1e-12)


def _fd_jacobians(model, x, u, h, eps=1e-6):
    A = np.empty((3, 3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = eps
        A[:, j] = (model.step(x + dx, u, dt=h) - model.step(x - dx, u, dt=h)) / (2 * eps)
    B = ((model.step(x, u + eps, dt=h) - model.step(x, u - eps, dt=h)) / (2 * eps))[:, None]
    return A, B


def test_linearize_matches_finite_differences():
    model = DubinsModel(dt=0.1)
    rng = np.random.default_rng(5)
    states = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    controls = rng.normal(size=(19, 1))
    dts = np.full(19, 0.1)
    dts[-1] = 0.037
    A, B = model.linearize(states, controls, dts)
    assert A.shape == (19, 3, 3) and B.shape == (19, 3, 1)
    for k in range(19):
        A_fd, B_fd = _fd_jacobians(model, states[k], controls[k], dts[k])
        assert np.allclose(A[k], A_fd, atol=1e-8)
        assert np.allclose(B[k], B_fd, atol=1e-8)
    A0, _ = model.linearize(states[:-1], controls[:, 0])  # default dt, 1-D controls
    assert np.allclose(A0[:, 1, 2], np.cos(states[:-1, 2]) * 0.1)


# ----------------------------------------------------------------------------- steering


def _random_states(rng, n, box=10.0):
    return np.column_stack([rng.uniform(0, box, (n, 2)), rng.uniform(-np.pi, np.pi, n)])


@pytest.mark.parametrize("r,dt", [(1.0, 0.1), (0.5, 0.1), (2.5, 0.05), (0.2, 0.3)])
def test_connect_nominal_edge(r, dt):
    steer = DubinsSteering(turning_radius=r, dt=dt)
    model = steer.model
    rng = np.random.default_rng(int(100 * r + 1000 * dt))
    xa, xb = _random_states(rng, 40), _random_states(rng, 40)
    for x_a, x_b in zip(xa, xb, strict=True):
        edge = steer.connect(x_a, x_b)
        assert isinstance(edge, Edge) and edge
        T = edge.steps
        L = dubins_path(x_a, x_b, r).length
        assert edge.cost == L and T == math.ceil(L / dt)
        assert edge.states.shape == (T + 1, 3) and edge.controls.shape == (T, 1)
        assert edge.gains.shape == (T, 1, 3)
        assert edge.A.shape == (T, 3, 3) and edge.B.shape == (T, 3, 1)
        # process noise per step, scaled with the step's duration (the last is shorter)
        np.testing.assert_allclose(edge.G, np.sqrt(edge.dts)[:, None, None]
                                   * np.diag(model.process_std), rtol=1e-15)
        assert np.array_equal(edge.states[0], x_a) and np.array_equal(edge.states[-1], x_b)
        # step durations: dt, ..., dt, last in (0, dt]; they add up to the length
        assert np.all(edge.dts[:-1] == dt) and 0 < edge.dts[-1] <= dt
        assert math.isclose(edge.dts.sum(), L, rel_tol=1e-12)
        # controls: mean turning rate of each step, within the curvature bound
        dth = _angle_diff(edge.states[1:, 2], edge.states[:-1, 2])
        assert np.allclose(edge.controls[:, 0] * edge.dts, dth, atol=1e-9)
        assert np.all(np.abs(edge.controls) <= 1 / r + 1e-9)
        # the nominal states are exact samples of the Dubins path at s_k = min(k dt, L)
        path = dubins_path(x_a, x_b, r)
        exact = path.sample(np.minimum(np.arange(T + 1) * dt, L))
        assert np.allclose(edge.states[:, :2], exact[:, :2], atol=1e-9)
        assert np.all(np.abs(_angle_diff(edge.states[:, 2], exact[:, 2])) < 1e-9)
        # one Euler step from a nominal state deviates from the next nominal state by the
        # discretisation error of the chord, h^2 |u| / 2 <= h^2 / (2 r); heading is exact
        one = model.step(edge.states[:-1], edge.controls, dt=edge.dts)
        err = np.hypot(*(one[:, :2] - edge.states[1:, :2]).T)
        assert np.all(err <= edge.dts ** 2 / (2 * r) * (1 + 1e-6) + 1e-12)
        assert np.all(np.abs(_angle_diff(one[:, 2], edge.states[1:, 2])) < 1e-9)
        # open-loop Euler simulation of the controls: position errors add up (the heading
        # is reproduced exactly), so the drift is at most sum h_k^2 / (2 r) <= L dt / (2 r)
        x = edge.states[0].copy()
        drift = 0.0
        for k in range(T):
            x = model.step(x, edge.controls[k], dt=edge.dts[k])
            drift = max(drift, float(np.hypot(*(x[:2] - edge.states[k + 1, :2]))))
            assert abs(_angle_diff(x[2], edge.states[k + 1, 2])) < 1e-9
        assert drift <= np.sum(edge.dts ** 2) / (2 * r) * (1 + 1e-6) + 1e-12
        assert drift <= L * dt / (2 * r) + 1e-12
        # linearisation: finite-difference Jacobians of the model step along the edge
        for k in range(0, T, max(1, T // 5)):
            A_fd, B_fd = _fd_jacobians(model, edge.states[k], edge.controls[k], edge.dts[k])
            assert np.allclose(edge.A[k], A_fd, atol=1e-8)
            assert np.allclose(edge.B[k], B_fd, atol=1e-8)


def test_tvlqr_stabilises_long_straight_edge():
    from steering.gains import lqr_gain

    steer = DubinsSteering(DubinsModel(dt=0.1, turning_radius=1.0))
    edge = steer.connect((0.0, 0.0, 0.0), (30.0, 0.0, 0.0))
    assert isinstance(edge, Edge) and edge.steps == 300
    assert np.allclose(edge.controls, 0.0) and edge.info["word"] in ("LSL", "RSR")
    assert np.allclose(edge.gains[:, 0, 0], 0.0, atol=1e-12)  # along-track: no feedback
    # mid-edge the gain has converged to the steady-state LQR gain of the (controllable)
    # lateral subsystem (cross-track y, heading theta)
    mid = edge.steps // 2
    A_lat, B_lat = edge.A[mid][1:, 1:], edge.B[mid][1:]
    K_lat = lqr_gain(A_lat, B_lat, steer.Q[1:, 1:], steer.R)
    assert np.allclose(edge.gains[mid][:, 1:], K_lat, rtol=1e-6, atol=1e-9)
    closed = A_lat + B_lat @ edge.gains[mid][:, 1:]
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0
    # closed-loop linear error propagation: lateral errors die out, along-track is kept
    e = np.array([0.5, 0.5, 0.2])
    for k in range(edge.steps):
        e = (edge.A[k] + edge.B[k] @ edge.gains[k]) @ e
    assert abs(e[0] - 0.5) < 1e-12
    assert abs(e[1]) < 1e-4 and abs(e[2]) < 1e-4


def test_connect_failures_and_options():
    steer = DubinsSteering()
    assert steer.name == "dubins"
    assert steer.capabilities == frozenset({"nonlinear", "exact", "time_varying_gains"})
    assert steer.model.turning_radius == 1.0 and steer.model.dt == 0.1
    assert np.array_equal(steer.Q, 2 * np.eye(3)) and np.array_equal(steer.R, np.eye(1))
    fail = steer.connect((1.0, 2.0, 0.5), (1.0, 2.0, 0.5))
    assert isinstance(fail, ConnectFailure) and not fail and fail.reason == "zero_length"
    fail = steer.connect((np.nan, 0.0, 0.0), (1.0, 2.0, 0.5))
    assert isinstance(fail, ConnectFailure) and fail.reason == "non_finite"
    fail = steer.connect((0.0, 0.0, 0.0), (np.inf, 2.0, 0.5))
    assert fail.reason == "non_finite"
    with pytest.raises(SteeringError):
        steer.connect((0.0, 0.0), (1.0, 2.0, 0.5))
    # headings outside [-pi, pi) are wrapped at the edge's end points
    edge = steer.connect((0.0, 0.0, 2 * math.pi + 0.1), (3.0, 1.0, -7.0))
    assert edge.states[0, 2] == wrap_angle(2 * math.pi + 0.1)
    assert edge.states[-1, 2] == wrap_angle(-7.0)
    assert np.all(edge.states[:, 2] >= -np.pi) and np.all(edge.states[:, 2] < np.pi)
    # a short edge is a single, shorter step
    edge = steer.connect((0.0, 0.0, 0.0), (0.03, 0.0, 0.0))
    assert edge.steps == 1 and math.isclose(edge.dts[0], 0.03)
    # options
    model = DubinsModel(dt=0.05, turning_radius=2.0)
    s2 = DubinsSteering(model, Q=np.diag([1.0, 2.0, 3.0]), R=0.5, Qf=10.0)
    assert s2.dt == 0.05 and s2.turning_radius == 2.0 and s2.model is model
    assert np.array_equal(s2.Qf, 10 * np.eye(3))
    with pytest.raises(SteeringError):
        DubinsSteering(model, turning_radius=1.0)
    with pytest.raises(SteeringError):
        DubinsSteering(gains="lqr")
    with pytest.raises(SteeringError):
        DubinsSteering(turning_radius=-1.0)
    with pytest.raises(SteeringError):
        DubinsSteering(R=0.0)
    with pytest.raises(SteeringError):
        DubinsSteering(Q=np.ones((2, 2)))
    with pytest.raises(SteeringError):
        DubinsSteering(Q=np.array([[1.0, 2.0], [0.0, 1.0]]))
    with pytest.raises(SteeringError):
        DubinsSteering(model="dubins")


def test_connect_is_deterministic():
    steer = DubinsSteering()
    rng = np.random.default_rng(99)
    x_a, x_b = _random_states(rng, 2)
    e1, e2 = steer.connect(x_a, x_b), steer.connect(x_a, x_b)
    for name in ("states", "controls", "gains", "A", "B", "G", "dts"):
        assert np.array_equal(getattr(e1, name), getattr(e2, name))
