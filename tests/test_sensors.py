"""Sensors (bbt.engine.sensing, bbt.plugins.sensors): Jacobians against finite
differences, the landmark sensor against the same measurement declared symbolically, the
batched EKF recursion against a from-scratch information-form filter, a linear h through the
EKF path against the constant-C path, the closed loop against the prediction, the default
gps_regions written explicitly against today's plan, and clear configuration errors."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.config import ConfigError, load_problem, parse_toml, problem_from_dict
from bbt.engine.propagation import EdgeData, Propagator, propagate_batch, propagate_reference
from bbt.engine.sensing import available_rows, track
from bbt.plugins.models import SymbolicModel
from bbt.plugins.models.linear import double_integrator
from bbt.plugins.sensors import Landmarks, SymbolicSensor

EXP = Path(__file__).resolve().parents[1] / "experiments"
LMS = [[2.0, 8.0], [7.5, 1.0], [9.0, 9.0]]


def unicycle():
    return SymbolicModel(states=["x", "y", "th"], controls=["v", "om"],
                         dynamics=["x + v*cos(th)*dt", "y + v*sin(th)*dt", "th + om*dt"],
                         dt=0.1, position=("x", "y"), angles=("th",),
                         process_std=[0.03, 0.03, 0.02])


def landmarks(model, **kw):
    args = dict(landmarks=LMS, measure=["range", "bearing"], max_range=6.0,
                noise_std={"range": "0.05 + 0.02*r", "bearing": "0.01 + 0.001*r"})
    args.update(kw)
    return Landmarks(model, **args)


def symbolic_twin(model, max_range=6.0):
    """The landmark sensor's range-bearing rows, declared as expressions."""
    meas, std, avail = [], [], []
    for lx, ly in LMS:
        r = f"sqrt(({lx}-x)**2 + ({ly}-y)**2)"
        meas += [r, f"atan2({ly}-y, {lx}-x) - th"]
        std += [f"0.05 + 0.02*{r}", f"0.01 + 0.001*{r}"]
        avail += [f"{r} <= {max_range}"] * 2
    return SymbolicSensor(model, measurement=meas, noise_std=std, available=avail,
                          angle_rows=[1, 3, 5])


def states(rng, M=50):
    X = np.column_stack([rng.uniform(0, 10, M), rng.uniform(0, 10, M),
                         rng.uniform(-np.pi, np.pi, M)])
    return X


def fd_jacobian(fun, X, eps=1e-6, angle_rows=()):
    M, n = X.shape
    out = []
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        diff = fun(X + d) - fun(X - d)
        if angle_rows:
            diff[:, list(angle_rows)] = (diff[:, list(angle_rows)] + np.pi) % (2 * np.pi) - np.pi
        out.append(diff / (2 * eps))
    return np.stack(out, axis=-1)


@pytest.mark.parametrize("kind", ["landmarks", "symbolic"])
def test_jacobians_match_finite_differences(kind):
    rng = np.random.default_rng(0)
    model = unicycle()
    s = landmarks(model) if kind == "landmarks" else symbolic_twin(model)
    X = states(rng)
    J = s.jacobian(X)
    assert J.shape == (50, 6, 3)
    np.testing.assert_allclose(J, fd_jacobian(s.measure, X, angle_rows=s.angle_rows),
                               rtol=1e-5, atol=1e-6)
    g, dg = s.availability(X)
    fd = fd_jacobian(lambda Z: s.availability(Z)[0][..., 0], X)
    np.testing.assert_allclose(dg[..., 0, :], fd, rtol=1e-5, atol=1e-6)


def test_field_of_view_gradient_and_rows():
    rng = np.random.default_rng(1)
    model = unicycle()
    s = landmarks(model, fov=np.pi / 2)
    X = states(rng)
    g, dg = s.availability(X)
    assert g.shape == (50, 6, 2) and dg.shape == (50, 6, 2, 3)
    fd = fd_jacobian(lambda Z: s.availability(Z)[0][..., 1], X)
    # |bearing| is not differentiable where the bearing is 0 or +-pi (none drawn here)
    np.testing.assert_allclose(dg[..., 1, :], fd, rtol=1e-5, atol=1e-5)
    # the field of view by brute force: the landmark within max_range and +-45 degrees
    d = np.array(LMS)[None] - X[:, None, :2]
    r = np.hypot(d[..., 0], d[..., 1])
    b = (np.arctan2(d[..., 1], d[..., 0]) - X[:, 2, None] + np.pi) % (2 * np.pi) - np.pi
    seen = (r <= 6.0) & (np.abs(b) <= np.pi / 4)
    got = available_rows(g, dg, np.zeros((50, 3, 3)), 0.0)
    np.testing.assert_array_equal(got[:, ::2], seen)
    np.testing.assert_array_equal(got[:, 1::2], seen)
    assert 0 < seen.sum() < seen.size


def test_landmarks_equal_their_symbolic_declaration():
    rng = np.random.default_rng(2)
    model = unicycle()
    a, b = landmarks(model), symbolic_twin(model)
    X = states(rng)
    ha, hb = a.measure(X), b.measure(X)
    diff = ha - hb
    diff[:, 1::2] = (diff[:, 1::2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(diff, 0, atol=1e-12)
    np.testing.assert_allclose(a.jacobian(X), b.jacobian(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.noise_std(X), b.noise_std(X), rtol=1e-12)
    np.testing.assert_allclose(a.availability(X)[0], b.availability(X)[0], atol=1e-12)
    assert a.angle_rows == b.angle_rows == (1, 3, 5)


class NoChance:
    """Accepts everything (the tests compare covariances, not decisions)."""

    delta = 1.0

    def probabilities(self, means, covs, clearance, decide=False):
        return np.zeros(len(means))


def random_edges(model, sensor, rng, lengths):
    """Edges along random nominal arcs of the unicycle with random gains."""
    edges = []
    for T in lengths:
        x = np.empty((T + 1, 3))
        x[0] = [rng.uniform(2, 8), rng.uniform(2, 8), rng.uniform(-np.pi, np.pi)]
        u = np.column_stack([np.full(T, 1.0), rng.uniform(-1, 1, T)])
        for k in range(T):
            x[k + 1] = model.step(x[k][None], u[k][None])[0]
        A, B = model.linearize(x, u)
        K = rng.normal(0, 0.3, (T, 2, 3))
        tr = track(sensor, x)
        edges.append(EdgeData(T=T, pos=x[:, :2], clearance=np.full(T + 1, np.inf),
                              noise_var=tr.var.min(axis=1), cost=1.0, K=K, A=A, B=B,
                              time_invariant=False, H=tr.H, Rvar=tr.var,
                              avail_g=tr.g, avail_dg=tr.dg))
    return edges


def scratch_filter(model, R, edge, P0, Pt0, margin):
    """The belief recursion from scratch: information-form update on the available rows
    only (no masking), P^+ = Acl P^ Acl' + (Pm - P~+)."""
    Pt, Ph = Pt0.copy(), P0 - Pt0
    GG = model.G @ model.G.T
    cost = edge.cost
    for k in range(edge.T):
        A, B, K = edge.A[k], edge.B[k], edge.K[k]
        cost += float(np.trace(K.T @ (model.dt * R) @ K @ Ph))
        Pm = A @ Pt @ A.T + GG
        Acl = A + B @ K
        prior = Acl @ Ph @ Acl.T + Pm
        rows = []
        for i in range(edge.H.shape[1]):
            ok = True
            for q in range(edge.avail_g.shape[-1]):
                d = edge.avail_dg[k + 1, i, q]
                ok &= edge.avail_g[k + 1, i, q] + margin * np.sqrt(d @ prior @ d) <= 0
            if ok:
                rows.append(i)
        C = edge.H[k + 1][rows]
        Rinv = np.diag(1.0 / edge.Rvar[k + 1][rows])
        Pt_new = np.linalg.inv(np.linalg.inv(Pm) + C.T @ Rinv @ C)
        Ph = Acl @ Ph @ Acl.T + (Pm - Pt_new)
        Pt = Pt_new
    return Ph + Pt, Pt, cost


@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_ekf_recursion_matches_a_from_scratch_filter(margin):
    rng = np.random.default_rng(3)
    model = unicycle()
    sensor = landmarks(model, max_range=4.0)
    R = np.eye(2)
    prop = Propagator(model, R, NoChance(), margin_sigma=margin, sensor=sensor)
    assert prop.ekf and prop.ny == 6
    edges = random_edges(model, sensor, rng, [12, 30, 7, 30, 19])
    P0 = np.diag([0.2, 0.2, 0.05])
    Pt0 = np.diag([0.1, 0.1, 0.02])
    res = propagate_batch(prop, np.stack([P0] * 5), np.stack([Pt0] * 5), edges)
    seen = 0
    for i, e in enumerate(edges):
        P, Pt, cost = scratch_filter(model, R, e, P0, Pt0, margin)
        np.testing.assert_allclose(res.P[i], P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(res.Pt[i], Pt, rtol=1e-9, atol=1e-12)
        assert res.cost[i] == pytest.approx(cost, rel=1e-10)
        ref = propagate_reference(prop, P0, Pt0, e)
        np.testing.assert_allclose(ref.P[-1], P, rtol=1e-9, atol=1e-12)
        assert ref.cost == pytest.approx(cost, rel=1e-10)
        seen += int(ref.avail[1:].any(axis=1).sum())
    # the edges meet landmarks in and out of range
    assert 0 < seen < sum(e.T for e in edges)


class Unfolded:
    """A sensor seen without its constant() shortcut: forces the EKF path."""

    def __init__(self, sensor):
        self._s = sensor
        self.ny, self.angle_rows, self.uses_environment = sensor.ny, (), False

    def __getattr__(self, name):
        return getattr(self._s, name)

    def constant(self):
        return None


def test_linear_measurement_through_the_ekf_equals_the_constant_c_path():
    rng = np.random.default_rng(4)
    model = double_integrator()
    sensor = SymbolicSensor(model, measurement=["px", "py"], noise_std=[0.3, 0.3])
    assert sensor.constant() is not None
    np.testing.assert_array_equal(sensor.constant()[0], np.eye(4)[:2])
    R = np.eye(2)
    kf = Propagator(model, R, NoChance(), margin_sigma=1.0, sensor=sensor)
    ekf = Propagator(model, R, NoChance(), margin_sigma=1.0, sensor=Unfolded(sensor))
    assert not kf.ekf and ekf.ekf
    K = np.array([[-1.0, 0, -1.7, 0], [0, -1.0, 0, -1.7]])
    kf_edges, ekf_edges = [], []
    for T in (9, 25, 14):
        pos = rng.uniform(0, 10, (T + 1, 2))
        X = np.column_stack([pos, np.zeros((T + 1, 2))])
        tr = track(sensor, X)
        common = dict(T=T, pos=pos, clearance=np.full(T + 1, np.inf), cost=2.0, K=K)
        kf_edges.append(EdgeData(noise_var=np.full(T + 1, 0.09), **common))
        ekf_edges.append(EdgeData(noise_var=np.full(T + 1, 0.09), H=tr.H, Rvar=tr.var,
                                  **common))
    P0 = np.stack([np.diag([0.3, 0.3, 0.1, 0.1])] * 3)
    Pt0 = 0.5 * P0
    a = propagate_batch(kf, P0, Pt0, kf_edges)
    b = propagate_batch(ekf, P0, Pt0, ekf_edges)
    np.testing.assert_allclose(b.P, a.P, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(b.Pt, a.Pt, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-14)
    ra = propagate_reference(kf, P0[0], Pt0[0], kf_edges[1])
    rb = propagate_reference(ekf, P0[0], Pt0[0], ekf_edges[1])
    np.testing.assert_allclose(rb.P, ra.P, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(rb.L, ra.L, rtol=1e-12, atol=1e-15)


def test_unavailable_rows_contribute_nothing():
    """Out of range every step: the recursion is pure prediction (P~ = A P~ A' + GG)."""
    rng = np.random.default_rng(5)
    model = unicycle()
    far = landmarks(model, landmarks=[[100.0, 100.0]], max_range=1.0)
    prop = Propagator(model, np.eye(2), NoChance(), margin_sigma=0.0, sensor=far)
    e = random_edges(model, far, rng, [15])[0]
    Pt = np.diag([0.1, 0.1, 0.02])
    ref = propagate_reference(prop, 2 * Pt, Pt, e)
    for k in range(15):
        Pt = e.A[k] @ Pt @ e.A[k].T + model.G @ model.G.T
    np.testing.assert_allclose(ref.Pt[-1], Pt, rtol=1e-12)
    assert not ref.avail[1:].any()


def small_landmark_problem(**sensing):
    data = parse_toml(EXP / "unicycle_landmarks.toml")
    data["environment"]["obstacles"] = []
    data["start"]["state"] = [2.0, 2.5, 0.0]
    data["goal"]["state"] = [4.5, 2.5, 0.0]
    data["sampling"] = {"low": [1.5, 1.5, -0.5], "high": [5.0, 3.5, 0.5]}
    data["planner"]["max_samples"] = 40
    data["noise"]["process_std"] = [0.01, 0.01, 0.005]
    # a precise start (0.01 m): the EKF's linearisation error stays small from step 1 (with
    # 0.1 m, its first update is measurably worse than the prediction: RESULTS_SENSORS.md)
    data["start"]["cov"] = data["start"]["est_cov"] = [1e-4, 1e-4, 1e-5]
    data["sensing"].update(sensing)
    return data


def test_closed_loop_ekf_matches_the_prediction_at_low_noise(tmp_path):
    """A real EKF (linearised at its own estimate, measurements from h(x_true)) against the
    planner's covariances: where the linearisation error is small they agree within the
    sampling error of 1000 runs; the plan file keeps the sensor's L_k."""
    from bbt.api import plan
    from bbt.apps.planfile import load_plan, save_plan
    from bbt.engine.simulate import simulate_plan

    data = small_landmark_problem(max_range=50.0)
    problem, method = problem_from_dict(copy.deepcopy(data))
    r = plan(problem, method, seed=0, stop="first", time_limit=30)
    assert r, r.note
    p = r.path
    assert p.kalman_gains.shape[2] == 8 and p.sensor_rows[1:].all()
    runs = 1000
    sim = simulate_plan(p, problem, runs=runs, seed=3)
    for k in np.linspace(1, len(p.states) - 1, 6).astype(int):
        pred, emp = p.P[k][:2, :2], sim.empirical_cov[k][:2, :2]
        sd = np.sqrt((pred ** 2 + np.outer(np.diag(pred), np.diag(pred))) / runs)
        assert np.all(np.abs(emp - pred) <= 5 * sd), k
        pt, et = p.Pt[k][:2, :2], sim.empirical_est_err_cov[k][:2, :2]
        sdt = np.sqrt((pt ** 2 + np.outer(np.diag(pt), np.diag(pt))) / runs)
        assert np.all(np.abs(et - pt) <= 5 * sdt), k
    f = tmp_path / "plan.json"
    save_plan(f, r, data)
    problem2, path2, _ = load_plan(f)
    np.testing.assert_array_equal(path2.kalman_gains, p.kalman_gains)
    sim2 = simulate_plan(path2, problem2, runs=200, seed=3, noise_at="nominal")
    assert sim2.empirical_cov.shape == sim.empirical_cov[:, :, :].shape


def test_explicit_gps_regions_is_todays_plan():
    """env1 with [sensing] type = "gps_regions" written out: the same plan, propagation
    for propagation (the regression check of the default)."""
    from bbt.api import plan

    base = load_problem(EXP / "double_integrator_env1.toml")
    explicit = load_problem(EXP / "double_integrator_env1.toml",
                            ['sensing.type="gps_regions"'])
    assert explicit[0].sensor is None
    a = plan(*base, planner="bbt", seed=0, stop="first", time_limit=20)
    b = plan(*explicit, planner="bbt", seed=0, stop="first", time_limit=20)
    assert a and b
    assert a.stats["propagations"] == b.stats["propagations"] == 4712
    assert a.best_cost == b.best_cost


def test_full_state_sensor_takes_the_constant_path():
    data = parse_toml(EXP / "double_integrator_env1.toml")
    data["sensing"] = {"type": "full_state", "noise_std": 0.5}
    problem, _ = problem_from_dict(data)
    prop = Propagator(problem.model, np.eye(2), NoChance(), sensor=problem.sensor)
    assert not prop.ekf and np.array_equal(prop.C, np.eye(4))


def _error(data) -> str:
    with pytest.raises(ConfigError) as exc:
        problem_from_dict(data, source="f.toml")
    return str(exc.value)


@pytest.mark.parametrize("change, message", [
    ({"maxrange": 2.0}, "sensing.maxrange: unknown key 'maxrange'; did you mean 'max_range'"),
    ({"noise_std": {"range": "0.05 + __import__('os')"}},
     "sensing.noise_std.range: \"0.05 + __import__('os')\": unknown function '__import__'"),
    ({"noise_std": {"range": "0.05 - 0.1*r", "bearing": "0.01"}},
     "sensing.noise_std.range: must be positive and finite"),
    ({"noise_std": {"range": "0.05"}}, "sensing.noise_std.bearing: required"),
    ({"measure": ["range", "heading"]}, "sensing.measure: expected"),
    ({"heading": "phi"}, "sensing.heading: 'phi' is not a state"),
    ({"type": "landmark"}, "sensing.type: unknown sensor 'landmark'; did you mean 'landmarks'"),
    ({"regions": [{"box": [0, 0, 1, 1], "noise_std": 0.1}]},
     'sensing.regions: only for type = "gps_regions"'),
    ({"noise_var": 0.1}, "sensing.noise_var: not for type = 'landmarks'"),
])
def test_landmark_config_errors_are_clear(change, message):
    data = parse_toml(EXP / "unicycle_landmarks.toml")
    data["sensing"].update(change)
    assert message in _error(data)


def test_missing_landmarks_and_symbolic_errors():
    data = parse_toml(EXP / "unicycle_landmarks.toml")
    del data["sensing"]["landmarks"]
    assert "sensing.landmarks: required key is missing" in _error(data)
    data["sensing"] = {"type": "symbolic", "measurement": ["x", "y"],
                       "noise_std": ["0.1", "0.1"], "available": ["x < 3", "x + y"]}
    assert "sensing.available[1]: 'x + y': expected one inequality" in _error(data)
    data["sensing"]["available"] = ["x < 3", "y > 1"]
    data["sensing"]["noise_std"] = ["0.1"]
    assert "sensing.noise_std: expected 2 entries" in _error(data)
    data["sensing"] = {"type": "gps_regions", "landmarks": [[1, 1]]}
    assert 'sensing.landmarks: only for type = "landmarks"' in _error(data)


def test_sensors_pickle_as_their_declaration():
    import pickle

    model = unicycle()
    rng = np.random.default_rng(6)
    X = states(rng, 10)
    for s in (landmarks(model, fov=2.0), symbolic_twin(model)):
        c = pickle.loads(pickle.dumps(s))
        np.testing.assert_array_equal(c.measure(X), s.measure(X))
        np.testing.assert_array_equal(c.noise_std(X), s.noise_std(X))
        np.testing.assert_array_equal(c.availability(X)[0], s.availability(X)[0])


def test_report_map_carries_the_landmarks():
    from bbt.apps.report import _env_from_problem

    problem, _ = load_problem(EXP / "unicycle_landmarks.toml")
    env = _env_from_problem(problem)
    assert env["sensor"] == {"type": "landmarks",
                             "landmarks": [[2.0, 2.0], [4.0, 1.5], [3.0, 3.0], [8.0, 1.5]],
                             "max_range": 2.5}
    assert _env_from_problem(load_problem(EXP / "double_integrator_env1.toml")[0])[
        "sensor"] is None
