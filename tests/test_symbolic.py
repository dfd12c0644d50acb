"""SymbolicModel (safe expression parser, CasADi compilation) and the CasADi steering backend.

Oracles: ``DubinsModel`` (the hand-written unicycle of the paper), the linear double
integrator and the closed-form minimum-energy steering (``ClosedFormLinear``), first
principles (dynamics residuals, recomputed costs, the TV-LQR recursion), and an end-to-end
plan of a car declared only in a TOML file, validated by closed-loop Monte Carlo.
"""

from __future__ import annotations

import builtins
import copy
import math
import pickle
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import steering
from bbt.apps.config import ConfigError, load_problem, parse_toml, problem_from_dict
from bbt.engine.geometry import wrap_angle
from bbt.plugins.models import double_integrator
from bbt.plugins.models.dubins import DubinsModel
from bbt.plugins.models.symbolic import ModelError, SymbolicModel, parse_expression
from steering.base import ConnectFailure, Edge, SteeringError
from steering.casadi_backend import CasadiSteering
from steering.gains import tv_lqr
from steering.linear import ClosedFormLinear

ROOT = Path(__file__).resolve().parents[1]
CAR_TOML = ROOT / "experiments" / "car4_symbolic.toml"


def unicycle(dt=0.1, **kw) -> SymbolicModel:
    return SymbolicModel(
        states=["px", "py", "th"], controls=["om"],
        dynamics=["px + v*cos(th)*dt", "py + v*sin(th)*dt", "th + om*dt"], dt=dt,
        position=("px", "py"), process_std=[0.02, 0.02, 0.02], angles=("th",),
        params={"v": 1.0}, **kw)


def di_symbolic(dt=0.1) -> SymbolicModel:
    return SymbolicModel(
        states=["px", "py", "vx", "vy"], controls=["ax", "ay"],
        dynamics=["px + vx*dt + 0.5*ax*dt**2", "py + vy*dt + 0.5*ay*dt**2",
                  "vx + ax*dt", "vy + ay*dt"], dt=dt, position=("px", "py"),
        process_std=[0.03, 0.03, 0.02, 0.02])


def _symbols():
    names = ["px", "py", "th", "om"]
    syms = {nm: ca.SX.sym(nm) for nm in names}
    syms["v"] = 1.5
    syms["dt"] = ca.SX.sym("dt")
    return syms


def _evaluate(expr, syms, values):
    keys = [k for k, s in syms.items() if isinstance(s, ca.SX)]
    fn = ca.Function("e", [syms[k] for k in keys], [expr])
    return float(fn(*[values[k] for k in keys]))


# ------------------------------------------------------------------------------ parser
def test_parser_valid_expressions_compile_and_evaluate():
    syms = _symbols()
    vals = {"px": 0.7, "py": -1.3, "th": 2.1, "om": 0.4, "dt": 0.1}
    cases = {
        "px + v*cos(th)*dt": 0.7 + 1.5 * math.cos(2.1) * 0.1,
        "-py**2 / (1 + px) - +om": -(1.3 ** 2) / 1.7 - 0.4,
        "atan2(py, px) + fmax(px, 0.5) - abs(-th) + sqrt(4) + pi + 1e-3 + 2**3":
            math.atan2(-1.3, 0.7) + 0.7 - 2.1 + 2.0 + math.pi + 1e-3 + 8.0,
        "exp(-dt) * log(3) + tanh(om) + tan(0.3) + fmin(px, py) + sign(py) + sq(th)":
            math.exp(-0.1) * math.log(3) + math.tanh(0.4) + math.tan(0.3) - 1.3 - 1.0
            + 2.1 ** 2,
        "  hypot(px, py)  ": math.hypot(0.7, -1.3),
        "3": 3.0,
    }
    for text, expected in cases.items():
        expr = parse_expression(text, syms, field="t")
        assert isinstance(expr, ca.SX) and expr.shape == (1, 1)
        assert _evaluate(expr, syms, vals) == pytest.approx(expected, rel=1e-14, abs=1e-14)


MALICIOUS = [
    ("__import__('os').system('touch {marker}')", "attribute access"),
    ("__import__('os')", "unknown function '__import__'"),
    ("__import__", "unknown name '__import__'"),
    ("().__class__", "attribute access"),
    ("().__class__.__bases__[0].__subclasses__()", "attribute access"),
    ("[].__class__", "attribute access"),
    ("open('{marker}', 'w')", "unknown function 'open'"),
    ("eval('1')", "unknown function 'eval'"),
    ("exec('import os')", "unknown function 'exec'"),
    ("getattr(px, 'real')", "unknown function 'getattr'"),
    ("globals()", "unknown function 'globals'"),
    ("(lambda: 1)()", "calling anything but a named function"),
    ("lambda: 1", "lambda"),
    ("[x for x in (1, 2)]", "comprehension"),
    ("sum(x for x in (1, 2))", "unknown function 'sum'"),
    ("px.real", "attribute access"),
    ("px[0]", "subscript"),
    ("sin(x=px)", "keyword argument"),
    ("sin(*px)", "starred argument"),
    ("'abc'", "string literal"),
    ("sin('abc')", "string literal"),
    ("b'abc'", "string literal"),
    ("f'{px}'", "f-string"),
    ("px if py else th", "conditional expression"),
    ("px < py", "comparison"),
    ("px and py", "boolean operator"),
    ("not px", "operator 'not'"),
    ("~px", "operator '~'"),
    ("px % 2", "operator '%'"),
    ("px // 2", "operator '//'"),
    ("px @ py", "operator '@'"),
    ("(y := 3)", "assignment expression"),
    ("[px]", "list"),
    ("(px, py)", "tuple"),
    ("{'a': 1}", "dict"),
    ("True", "constant of type bool"),
    ("None", "constant of type NoneType"),
    ("1j", "constant of type complex"),
    ("...", "constant of type ellipsis"),
    ("sin", "without a call"),
    ("sin(px, py)", "takes 1 argument"),
    ("atan2(px)", "takes 2 arguments"),
    ("unknown_thing + 1", "unknown name 'unknown_thing'"),
    ("import os", "syntax error"),
    ("px +", "syntax error"),
    ("px; py", "syntax error"),
    ("", "empty expression"),
    ("1e999", "non-finite"),
    ("(" * 300 + "px" + ")" * 300, "nested"),
]


@pytest.mark.parametrize("template, fragment", MALICIOUS)
def test_parser_refuses_and_runs_nothing(tmp_path, monkeypatch, template, fragment):
    marker = tmp_path / "pwned"
    text = template.replace("{marker}", str(marker))

    def boom(*args, **kwargs):  # the parser must never evaluate anything
        raise AssertionError("eval/exec called")

    monkeypatch.setattr(builtins, "eval", boom)
    monkeypatch.setattr(builtins, "exec", boom)
    with pytest.raises(ModelError) as info:
        parse_expression(text, _symbols(), field="dynamics[1]")
    msg = str(info.value)
    assert msg.startswith("dynamics[1]: ")
    assert fragment in msg, msg
    assert info.value.field == "dynamics[1]"
    if text.strip() and len(text) < 80:
        assert repr(text.strip())[1:-1][:20] in msg or repr(text)[1:-1][:20] in msg
    # ... also through the model constructor, naming the entry
    dyn = ["px", text, "th + om*dt"]
    with pytest.raises(ModelError) as info:
        SymbolicModel(states=["px", "py", "th"], controls=["om"], dynamics=dyn,
                      position=("px", "py"))
    assert info.value.field == "dynamics[1]"
    assert not marker.exists()


def test_parser_refuses_non_strings():
    with pytest.raises(ModelError, match="expected an expression string"):
        parse_expression(3, _symbols())
    with pytest.raises(ModelError, match="longer than"):
        parse_expression("px+" * 5000 + "px", _symbols())


def test_caret_suggests_power():
    with pytest.raises(ModelError, match=r"'\^' is not a power .* write '\*\*'") as info:
        parse_expression("px + v^2", _symbols())
    assert str(info.value).endswith("write '**' for a power: 'px + v**2'")
    parse_expression("px + v**2", _symbols())          # the suggestion parses


_LEAVES = st.sampled_from(["px", "py", "th", "om", "v", "dt", "0.5", "2", "pi"])
_VALUES = {"px": 0.3, "py": -0.8, "th": 1.2, "om": -0.4, "v": 1.5, "dt": 0.1, "0.5": 0.5,
           "2": 2.0, "pi": math.pi}
_FUN = {"sin": math.sin, "cos": math.cos, "tanh": math.tanh, "atan": math.atan}


def _trees():
    return st.recursive(
        _LEAVES,
        lambda kids: st.one_of(
            st.tuples(st.sampled_from(["+", "-", "*"]), kids, kids),
            st.tuples(st.just("neg"), kids),
            st.tuples(st.just("sq"), kids),
            st.tuples(st.sampled_from(sorted(_FUN)), kids),
        ),
        max_leaves=12,
    )


def _render(t) -> str:
    if isinstance(t, str):
        return t
    if t[0] == "neg":
        return f"(-{_render(t[1])})"
    if t[0] == "sq":
        return f"({_render(t[1])})**2"
    if t[0] in _FUN:
        return f"{t[0]}({_render(t[1])})"
    return f"({_render(t[1])} {t[0]} {_render(t[2])})"


def _value(t) -> float:
    if isinstance(t, str):
        return _VALUES[t]
    if t[0] == "neg":
        return -_value(t[1])
    if t[0] == "sq":
        return _value(t[1]) ** 2
    if t[0] in _FUN:
        return _FUN[t[0]](_value(t[1]))
    a, b = _value(t[1]), _value(t[2])
    return a + b if t[0] == "+" else a - b if t[0] == "-" else a * b


@settings(max_examples=60, deadline=None)
@given(_trees())
def test_parser_matches_python_semantics(tree):
    syms = _symbols()
    expr = parse_expression(_render(tree), syms)
    got = _evaluate(expr, syms, _VALUES)
    assert got == pytest.approx(_value(tree), rel=1e-12, abs=1e-12)


# ------------------------------------------------------------------------------ model
def test_unicycle_reproduces_dubins_model():
    sym, ref = unicycle(), DubinsModel(dt=0.1, process_std=(0.02, 0.02, 0.02))
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-4, 4, 50)])
    U = rng.normal(size=(50, 1))
    W = rng.normal(size=(50, 3))
    dts = rng.uniform(0.0, 0.1, 50)
    tight = {"rtol": 1e-15, "atol": 1e-15}
    np.testing.assert_allclose(sym.G, ref.G, **tight)
    np.testing.assert_array_equal(sym.C, ref.C)
    np.testing.assert_allclose(sym.step(X, U), ref.step(X, U), **tight)
    np.testing.assert_allclose(sym.step(X, U, W), ref.step(X, U, W), **tight)
    np.testing.assert_allclose(sym.step(X, U, W, dt=dts), ref.step(X, U, W, dt=dts), **tight)
    np.testing.assert_allclose(sym.step(X[0], U[0]), ref.step(X[0], U[0]), **tight)
    np.testing.assert_allclose(sym.step(X, 0.3), ref.step(X, 0.3), **tight)  # broadcast
    for d in (None, dts):
        A, B = sym.linearize(X, U, d)
        A_ref, B_ref = ref.linearize(X, U, d)
        np.testing.assert_allclose(A, A_ref, **tight)
        np.testing.assert_allclose(B, B_ref, **tight)
    # the paper's Jacobians, Sec. V-C
    A, B = sym.linearize(np.vstack([X, X[:1]]), U[:, 0])  # (T+1) states, (T,) controls
    h = 0.1
    th = X[:, 2]
    A_paper = np.tile(np.eye(3), (50, 1, 1))
    A_paper[:, 0, 2] = -np.sin(th) * h
    A_paper[:, 1, 2] = np.cos(th) * h
    np.testing.assert_allclose(A, A_paper, **tight)
    np.testing.assert_allclose(B, np.tile([[0.0], [0.0], [h]], (50, 1, 1)), **tight)
    assert sym.linearize(X[:0], U[:0])[0].shape == (0, 3, 3)
    # metadata as DubinsModel
    assert (sym.n, sym.m, sym.ny, sym.dt, sym.position) == (3, 1, 3, 0.1, (0, 1))
    assert sym.is_linear is False and sym.is_affine is False and sym.name == "symbolic"
    assert sym.angle_indices == (2,)
    assert sym.state_names == ("px", "py", "th") and sym.control_names == ("om",)
    e = sym.state_error(np.array([[0.0, 0.0, 3.1]]), np.array([[0.0, 0.0, -3.1]]))
    np.testing.assert_allclose(e, ref.state_error([[0.0, 0.0, 3.1]], [[0.0, 0.0, -3.1]]))


def test_double_integrator_is_detected_linear():
    sym, ref = di_symbolic(), double_integrator(0.1)
    assert sym.is_linear and sym.is_affine
    np.testing.assert_allclose(sym.A, ref.A, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(sym.B, ref.B, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(sym.G, ref.G, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(sym.C, ref.C)
    rng = np.random.default_rng(0)
    X, U, W = rng.normal(size=(20, 4)), rng.normal(size=(20, 2)), rng.normal(size=(20, 4))
    np.testing.assert_allclose(sym.step(X, U, W), ref.step(X, U, W), rtol=1e-13, atol=1e-14)
    A, B = sym.linearize(X, U)
    np.testing.assert_allclose(A, np.broadcast_to(ref.A, A.shape), atol=1e-15)
    np.testing.assert_allclose(B, np.broadcast_to(ref.B, B.shape), atol=1e-15)
    # an offset makes it affine but not linear (consumers read is_linear as x+ = Ax + Bu)
    aff = SymbolicModel(states=["px", "py"], controls=["u"], dynamics=["px + u*dt", "py - g*dt"],
                        position=("px", "py"), params={"g": 9.81})
    assert aff.is_affine and not aff.is_linear and not hasattr(aff, "A")
    # a bilinear term is nonlinear
    bil = SymbolicModel(states=["px", "py"], controls=["u"], dynamics=["px + u*py*dt", "py"],
                        position=("px", "py"))
    assert not bil.is_affine and not bil.is_linear


def test_sx_expressions_and_measurement():
    px, py, th, om, dt = (ca.SX.sym(nm) for nm in ("px", "py", "th", "om", "dt"))
    m = SymbolicModel(states=["px", "py", "th"], controls=["om"],
                      dynamics=[px + ca.cos(th) * dt, py + ca.sin(th) * dt, th + om * dt],
                      position=("px", "py"), measurement=["px", "py + 2*th"],
                      process_std=[0.1, 0.1, 0.1])
    np.testing.assert_array_equal(m.C, [[1, 0, 0], [0, 1, 2]])
    assert m.ny == 2
    X = np.array([[1.0, 2.0, 0.5]])
    np.testing.assert_allclose(m.step(X, [[0.2]]), DubinsModel().step(X, [[0.2]]), atol=1e-15)
    with pytest.raises(ModelError, match="not a declared name"):
        SymbolicModel(states=["px", "py"], controls=["om"], dynamics=[px, ca.SX.sym("zz")],
                      position=("px", "py"))
    with pytest.raises(ModelError) as info:
        SymbolicModel(states=["px", "py"], controls=["om"], dynamics=["px", "py"],
                      position=("px", "py"), measurement=["px", "sin(py)"])
    assert info.value.field == "measurement[1]" and "linear" in str(info.value)
    with pytest.raises(ModelError, match="unknown name 'om'"):  # no controls in h
        SymbolicModel(states=["px", "py"], controls=["om"], dynamics=["px", "py"],
                      position=("px", "py"), measurement=["px + om"])


@pytest.mark.parametrize("kwargs, field, fragment", [
    ({"dynamics": ["px", "py"]}, "dynamics", "expected 3 expressions"),
    ({"dynamics": "px"}, "dynamics", "list of expressions"),
    ({"states": ["px", "px", "th"]}, "states[1]", "already used"),
    ({"controls": ["px"]}, "controls[0]", "already used"),
    ({"states": ["px", "py", "sin"]}, "states[2]", "reserved"),
    ({"states": ["px", "py", "dt"]}, "states[2]", "reserved"),
    ({"states": ["px", "py", "__th"]}, "states[2]", "may not start"),
    ({"states": ["px", "py", "t h"]}, "states[2]", "not a valid name"),
    ({"states": ["px", "py", "lambda"]}, "states[2]", "not a valid name"),
    ({"position": ("px", "zz")}, "position[1]", "not a state"),
    ({"position": ("px", "px")}, "position", "must differ"),
    ({"position": None}, "position", "two state names"),
    ({"angles": ("zz",)}, "angles[0]", "not a state"),
    ({"angles": ("px",)}, "angles", "position state"),
    ({"process_std": [0.1, 0.1]}, "process_std", "expected 3 values"),
    ({"process_std": [0.1, -0.1, 0.1]}, "process_std", ">= 0"),
    ({"dt": 0.0}, "dt", "positive"),
    ({"params": {"v": float("nan")}}, "params.v", "finite"),
    ({"params": {"th": 1.0}}, "params.th", "already used"),
])
def test_bad_declarations(kwargs, field, fragment):
    base = dict(states=["px", "py", "th"], controls=["om"],
                dynamics=["px + cos(th)*dt", "py + sin(th)*dt", "th + om*dt"],
                position=("px", "py"), dt=0.1)
    base.update(kwargs)
    with pytest.raises(ModelError) as info:
        SymbolicModel(**base)
    assert info.value.field == field, str(info.value)
    assert fragment in str(info.value)
    assert isinstance(info.value, ValueError)


def test_model_is_frozen_and_picklable():
    m = unicycle()
    with pytest.raises(AttributeError, match="frozen"):
        m.dt = 0.2
    with pytest.raises(AttributeError, match="frozen"):
        del m.n
    with pytest.raises(ValueError):
        m.G[0, 0] = 1.0
    with pytest.raises(TypeError):
        m.params["v"] = 2.0
    m2 = pickle.loads(pickle.dumps(m))
    X, U = np.array([[1.0, 2.0, 0.3]]), np.array([[0.5]])
    np.testing.assert_array_equal(m2.step(X, U), m.step(X, U))
    assert m2.angle_indices == m.angle_indices and m2.params == {"v": 1.0}
    px = ca.SX.sym("px")
    sx = SymbolicModel(states=["px", "py"], controls=["u"],
                       dynamics=[px + ca.SX.sym("u") * ca.SX.sym("dt"), "py"],
                       position=("px", "py"))
    sx2 = pickle.loads(pickle.dumps(sx))
    np.testing.assert_array_equal(sx2.B, sx.B)


# ------------------------------------------------------------------------------ steering
def _closed_loop_radius(edge) -> float:
    Phi = np.eye(edge.states.shape[1])
    for k in range(edge.steps):
        Phi = (edge.A[k] + edge.B[k] @ edge.gains[k]) @ Phi
    return float(np.abs(np.linalg.eigvals(Phi)).max())


_SOLVED = ("Newton_Converged", "Solve_Succeeded", "Solved_To_Acceptable_Level")


def _check_edge(model, backend, edge, x_a, x_b):
    assert isinstance(edge, Edge) and edge
    T = edge.steps
    n, m = model.n, model.m
    assert edge.states.shape == (T + 1, n) and edge.controls.shape == (T, m)
    assert edge.gains.shape == (T, m, n)
    assert edge.dts is None
    if backend.gains == "lqr":  # linear model: constant matrices, steady-state LQR
        assert edge.A is None and edge.B is None
        from steering.gains import lqr_gain

        np.testing.assert_allclose(edge.gains[0], lqr_gain(model.A, model.B, backend.Q,
                                                           backend.R), atol=1e-12)
    else:
        assert edge.A.shape == (T, n, n) and edge.B.shape == (T, n, m)
    np.testing.assert_array_equal(edge.states[0], x_a)
    # reaches x_b (angles modulo 2 pi)
    assert np.abs(model.state_error(edge.states[-1], x_b)).max() <= 1e-6
    # dynamics satisfied along the nominal
    nxt = model.step(edge.states[:-1], edge.controls)
    assert np.abs(edge.states[1:] - nxt).max() <= 1e-8
    # cost = dt sum u'Ru
    R = backend.R
    cost = model.dt * sum(float(u @ R @ u) for u in edge.controls)
    assert edge.cost == pytest.approx(cost, rel=1e-12, abs=1e-14)
    if backend.gains == "lqr":
        assert edge.info["status"] in _SOLVED
        return
    # linearisation along the nominal, gains from the TV-LQR recursion
    A, B = model.linearize(edge.states[:-1], edge.controls)
    np.testing.assert_allclose(edge.A, A, atol=1e-12)
    np.testing.assert_allclose(edge.B, B, atol=1e-12)
    np.testing.assert_allclose(edge.gains, tv_lqr(A, B, backend.Q, backend.R), atol=1e-10)
    assert edge.info["status"] in _SOLVED


def test_casadi_unicycle_edges():
    model = unicycle()
    backend = steering.get_backend("casadi", model=model)
    assert isinstance(backend, CasadiSteering) and backend.name == "casadi"
    assert backend.capabilities == frozenset({"nonlinear", "time_varying_gains", "bounds"})
    rng = np.random.default_rng(7)
    solved = 0
    for _ in range(12):
        x_a = np.r_[rng.uniform(0, 10, 2), rng.uniform(-np.pi, np.pi)]
        x_b = np.r_[x_a[:2] + rng.uniform(-2.5, 2.5, 2), rng.uniform(-np.pi, np.pi)]
        edge = backend.connect(x_a, x_b)
        if not edge:
            assert isinstance(edge, ConnectFailure) and edge.reason == "nlp_failed"
            continue
        solved += 1
        _check_edge(model, backend, edge, x_a, x_b)
        assert edge.steps == backend.steps_for(x_a, x_b)
        assert _closed_loop_radius(edge) <= 1.0 + 1e-9
    assert solved >= 10
    # headings across the cut turn the short way (0.28 rad, not 6 rad)
    edge = backend.connect([0.0, 0.0, 3.0], [2.0, 0.0, -3.0])
    assert edge
    assert abs(edge.states[-1, 2] - edge.states[0, 2]) < 0.3
    assert wrap_angle(edge.states[-1, 2] - (-3.0)) == pytest.approx(0.0, abs=1e-9)


def test_casadi_car_edges_are_stabilised():
    problem, method = load_problem(CAR_TOML)
    backend = method.make_steering(problem)
    model = problem.model
    rng = np.random.default_rng(1)
    for _ in range(5):
        x_a = np.r_[rng.uniform(0, 10, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.2)]
        x_b = np.r_[x_a[:2] + rng.uniform(-2.5, 2.5, 2), rng.uniform(-np.pi, np.pi),
                    rng.uniform(0.8, 1.2)]
        edge = backend.connect(x_a, x_b)
        _check_edge(model, backend, edge, x_a, x_b)
        assert _closed_loop_radius(edge) < 1.0


@pytest.mark.parametrize("T", [10, 25])
def test_casadi_matches_closed_form_on_double_integrator(T):
    sym = di_symbolic()
    casadi = steering.get_backend("casadi", model=sym, horizon=T)
    # a plain LinearModel is accepted too (wrapped into a CasADi function)
    casadi_lin = steering.get_backend("casadi", model=double_integrator(0.1), horizon=T)
    oracles = [ClosedFormLinear(double_integrator(0.1), horizon=T),
               ClosedFormLinear(sym, horizon=T)]  # the symbolic model is linear: A, B exist
    rng = np.random.default_rng(T)
    for _ in range(5):
        x_a = np.r_[rng.uniform(0, 10, 2), rng.uniform(-1, 1, 2)]
        x_b = np.r_[rng.uniform(0, 10, 2), rng.uniform(-1, 1, 2)]
        edge = casadi.connect(x_a, x_b)
        _check_edge(sym, casadi, edge, x_a, x_b)
        assert edge.steps == T
        for oracle in oracles:
            ref = oracle.connect(x_a, x_b)
            np.testing.assert_allclose(edge.controls, ref.controls, atol=1e-6)
            np.testing.assert_allclose(edge.states, ref.states, atol=1e-6)
            assert edge.info["energy"] == pytest.approx(ref.info["energy"], rel=1e-7)
        lin = casadi_lin.connect(x_a, x_b)
        np.testing.assert_allclose(lin.controls, edge.controls, atol=1e-6)
        assert lin.A is None and casadi_lin.gains == "lqr"     # LTI propagation
        tv = steering.get_backend("casadi", model=sym, horizon=T, gains="tvlqr")
        e_tv = tv.connect(x_a, x_b)
        np.testing.assert_allclose(e_tv.A, np.broadcast_to(sym.A, e_tv.A.shape), atol=1e-15)


def test_casadi_infeasible_and_bad_inputs_fail_softly():
    sym = di_symbolic()
    tight = steering.get_backend("casadi", model=sym, horizon=20, u_min=-0.01, u_max=0.01)
    res = tight.connect([0.0, 0.0, 0.0, 0.0], [5.0, 5.0, 0.0, 0.0])
    assert isinstance(res, ConnectFailure) and not res
    assert res.reason == "nlp_failed" and res.detail
    uni = steering.get_backend("casadi", model=unicycle(), u_max=0.05, u_min=-0.05)
    res = uni.connect([0.0, 0.0, 0.0], [-1.0, 0.0, np.pi])  # a U-turn with |om| <= 0.05
    assert not res and res.reason == "nlp_failed"
    one = steering.get_backend("casadi", model=sym, horizon=1)  # 2 controls, 4 end states
    res = one.connect([0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, 0.0])
    assert not res and res.reason == "nlp_failed" and "Degrees_Of_Freedom" in res.detail
    # bounds that do allow it are respected
    ok = steering.get_backend("casadi", model=sym, horizon=20, u_min=-2.0, u_max=2.0)
    edge = ok.connect([0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, 0.0])
    assert edge and np.abs(edge.controls).max() <= 2.0 + 1e-8
    res = ok.connect([np.nan, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, 0.0])
    assert not res and res.reason == "non_finite"
    with pytest.raises(SteeringError, match="shape"):
        ok.connect([0.0, 0.0], [1.0, 0.5, 0.0, 0.0])


def test_newton_and_ipopt_agree_and_bounds_go_to_ipopt():
    """Newton's method on the KKT conditions against Ipopt from the same initial guess, on
    random unicycle and car pairs: where Newton converges its edge passes the same checks
    and, but for another local minimum now and then, is Ipopt's to ~1e-9; with control
    bounds that Newton's controls would break, Ipopt solves and the bounds hold."""
    problem, method = load_problem(CAR_TOML)
    cases = [(unicycle(), {}), (problem.model, {})]
    for model, kw in cases:
        newton = steering.get_backend("casadi", model=model, **kw)
        ipopt = steering.get_backend("casadi", model=model, solver="ipopt", **kw)
        assert newton.solver == "newton" and ipopt.solver == "ipopt"
        rng = np.random.default_rng(3)
        same = converged = 0
        for _ in range(20):
            x_a = np.r_[rng.uniform(0, 10, 2), rng.uniform(-np.pi, np.pi),
                        rng.uniform(0.8, 1.2, model.n - 3)]
            x_b = np.r_[x_a[:2] + rng.uniform(-2.5, 2.5, 2), rng.uniform(-np.pi, np.pi),
                        rng.uniform(0.8, 1.2, model.n - 3)]
            a, b = newton.connect(x_a, x_b), ipopt.connect(x_a, x_b)
            assert b and b.info["status"] in _SOLVED[1:]
            if a.info["status"] == "Newton_Converged":
                converged += 1
                _check_edge(model, newton, a, x_a, x_b)
                same += np.abs(a.controls - b.controls).max() < 1e-7
        # (these pairs turn by up to pi: Newton converges on 9 and 18 of the 20; on the
        # planner's own Connect calls of the suite files, 81-98 %)
        assert converged >= 8 and same >= converged - 2
        assert newton.newton_fallbacks == 20 - converged
    sym = di_symbolic()
    free = steering.get_backend("casadi", model=sym, horizon=20)
    edge = free.connect([0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, 0.0])
    assert edge.info["status"] == "Newton_Converged" and np.abs(edge.controls).max() > 1.4
    tight = steering.get_backend("casadi", model=sym, horizon=20, u_min=-1.2, u_max=1.2)
    edge = tight.connect([0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 0.0, 0.0])
    assert edge and edge.info["status"] in _SOLVED[1:] and tight.newton_fallbacks == 1
    assert np.abs(edge.controls).max() <= 1.2 + 1e-8


def test_casadi_options_are_validated():
    sym = unicycle()
    for bad in ({"horizon": 0}, {"horizon": 3, "T": 4}, {"u_min": 1.0, "u_max": 0.0},
                {"R": -1.0}, {"Q": [1.0, 2.0]}, {"duration_per_unit": -1.0},
                {"min_steps": 10, "max_steps": 5}, {"ipopt_options": 3},
                {"solver": "sqp"}):
        with pytest.raises(SteeringError):
            steering.get_backend("casadi", model=sym, **bad)
    with pytest.raises(SteeringError, match="steering.speed: unknown key"):
        steering.get_backend("casadi", model=sym, speed=3)
    with pytest.raises(SteeringError, match="symbolic model"):
        steering.get_backend("casadi", model=DubinsModel())
    b = steering.get_backend("casadi", model=sym, T=12, ipopt_options={"tol": 1e-9})
    assert b.horizon == 12 and b.steps_for([0, 0, 0], [9, 9, 0]) == 12
    free = steering.get_backend("casadi", model=sym, duration_per_unit=2.0,
                                duration_per_radian=0.0, min_steps=3, max_steps=50)
    assert free.steps_for([0, 0, 0], [1.0, 0, 3.0]) == 20
    assert free.steps_for([0, 0, 0], [0.01, 0, 0]) == 3
    assert free.steps_for([0, 0, 0], [90.0, 0, 0]) == 50
    b2 = pickle.loads(pickle.dumps(b))
    assert b2.connect([0.0, 0.0, 0.0], [1.0, 0.3, 0.2])


# ------------------------------------------------------------------------------ config
def _car_doc() -> dict:
    return parse_toml(CAR_TOML)


def test_config_loads_symbolic_model():
    problem, pc = load_problem(CAR_TOML)
    m = problem.model
    assert isinstance(m, SymbolicModel)
    assert m.state_names == ("x", "y", "th", "v") and m.control_names == ("a", "om")
    assert m.position == (0, 1) and m.angle_indices == (2,) and not m.is_linear
    np.testing.assert_allclose(m.G, np.sqrt(0.1) * np.diag([0.02] * 4))
    assert isinstance(pc.make_steering(problem), CasadiSteering)


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d["model"]["dynamics"].__setitem__(2, "th + om.__class__"),
     "model.dynamics[2]: 'th + om.__class__': attribute access"),
    (lambda d: d["model"]["dynamics"].__setitem__(1, "__import__('os').system('true')"),
     "model.dynamics[1]:"),
    (lambda d: d["model"]["dynamics"].__setitem__(0, 3), "model.dynamics[0]:"),
    (lambda d: d["model"]["dynamics"].pop(), "model.dynamics: expected 4 expressions"),
    (lambda d: d["model"].pop("states"), "model.states: required"),
    (lambda d: d["model"].__setitem__("position", ["x", "q"]), "model.position[1]:"),
    (lambda d: d["model"].__setitem__("angles", ["w"]), "model.angles[0]:"),
    (lambda d: d["model"].__setitem__("params", {"x": 1.0}), "model.params.x:"),
    (lambda d: d["model"].__setitem__("measurement", ["x*y"]), "model.measurement[0]:"),
    (lambda d: d["model"].__setitem__("turning_radius", 1.0), "model.turning_radius:"),
    (lambda d: d["model"].__setitem__("colour", "red"), "model.colour: unknown key"),
    (lambda d: d["noise"].pop("process_std"), "noise.process_std: required"),
    (lambda d: d["noise"].__setitem__("process_std", [0.1]), "noise.process_std:"),
])
def test_config_errors_name_the_field(edit, fragment):
    doc = copy.deepcopy(_car_doc())
    edit(doc)
    with pytest.raises(ConfigError) as info:
        problem_from_dict(doc, source="car.toml")
    assert str(info.value).startswith("car.toml: ")
    assert fragment in str(info.value), str(info.value)


@pytest.mark.parametrize("key, value", [("states", ["a", "b"]), ("dynamics", ["a"]),
                                        ("position", ["a", "b"]), ("params", {"v": 1.0}),
                                        ("angles", ["a"]), ("measurement", ["a"]),
                                        ("controls", ["u"])])
def test_symbolic_keys_refused_for_other_models(key, value):
    doc = parse_toml(ROOT / "experiments" / "double_integrator_env1.toml")
    doc["model"][key] = value
    with pytest.raises(ConfigError, match=rf"model\.{key}: only for type = \"symbolic\""):
        problem_from_dict(doc, source="di.toml")


# ------------------------------------------------------------------------------ end to end
def test_car_from_toml_plans_and_validates():
    from bbt.api import plan
    from bbt.engine.simulate import simulate_plan

    problem, pc = load_problem(CAR_TOML)
    result = plan(problem, pc, seed=0)
    assert result, result.stats
    path = result.path
    assert path.A is not None and path.A.shape[0] == len(path.controls)
    np.testing.assert_allclose(path.states[-1], problem.goal.state, atol=1e-6)
    assert path.max_collision_probability < problem.delta
    sim = simulate_plan(path, problem, runs=300)
    d = problem.delta
    assert sim.collision_rate_max_step <= d + 4.0 * math.sqrt(d * (1 - d) / 300)
    # the linearised prediction matches the closed loop: final position variance
    emp = np.diag(sim.empirical_cov[-1])[:2]
    pred = np.diag(path.P[-1])[:2]
    assert np.all(emp < 2.0 * pred) and np.all(emp > 0.5 * pred)
