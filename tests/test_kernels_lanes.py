"""The generated lane-parallel covariance recursion (bbt.engine._lanes).

Against the scalar compiled kernel bit for bit (same operations in the same order, on random
problems with mixed edge lengths, the sensing-margin rule, and pairs whose Cholesky pivot
fails), against the per-pair reference ``propagate_reference`` (an independent NumPy loop
with ``inv(S)``) to 1e-10, and the generated module against its generator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bbt.engine import _lanes, kernels, lanes_gen
from bbt.engine.propagation import EdgeData, Propagator, propagate_batch, propagate_reference
from bbt.plugins.models.linear import LinearModel

ROOT = Path(__file__).resolve().parents[1]
needs_numba = pytest.mark.skipif(not kernels.ENABLED, reason="numba not available")


class _Accept:
    """Chance evaluator that accepts everything (the covariances are what is compared)."""

    delta = 1.0
    name = "none"

    def probabilities(self, means, covs, clearance=None, decide=False):
        return np.zeros(len(means))


def _psd(rng, n, scale):
    F = rng.normal(size=(n, n)) * scale
    S = F @ F.T
    return 0.5 * (S + S.T)          # exactly symmetric


def _model(rng, n: int) -> LinearModel:
    """A random controllable linear model with state dimension n, position (x0, x1), C = I."""
    dt = 0.1
    A = np.eye(n) + dt * rng.normal(size=(n, n)) * 0.5
    B = dt * rng.normal(size=(n, max(1, n // 2)))
    G = np.sqrt(dt) * np.diag(rng.uniform(0.01, 0.05, n))
    return LinearModel(A=A, B=B, G=G, C=np.eye(n), dt=dt, position=(0, 1),
                       state_names=tuple(f"x{i}" for i in range(n)),
                       control_names=tuple(f"u{i}" for i in range(B.shape[1])), name="random")


def _problem(seed: int, n: int, N: int, margin: bool, failing: int = 0):
    """Kernel inputs for N pairs: random PSD starts (P0 >= Pt0), edge lengths 0..12 in no
    particular order, sensing variances spanning 1e-6..1e2, and ``failing`` pairs whose
    sensing variance turns negative at one step (S not positive definite there)."""
    rng = np.random.default_rng(seed)
    m = _model(rng, n)
    K = 0.3 * rng.normal(size=(m.B.shape[1], n))
    Acl = m.A + m.B @ K
    KRK = K.T @ np.diag(rng.uniform(0.5, 2.0, K.shape[0])) @ K
    scale = 10.0 ** rng.uniform(-2, 0.5, N)
    Pt0 = np.stack([_psd(rng, n, s) for s in scale])
    P0 = Pt0 + np.stack([_psd(rng, n, s) for s in scale])
    T = rng.integers(0, 13, N)
    Tmax = int(T.max())
    noise = 10.0 ** rng.uniform(-6, 2, (N, Tmax + 1))
    for i in rng.choice(N, failing, replace=False):
        if T[i] > 0:
            noise[i, rng.integers(1, T[i] + 1)] = -1e3
    depth = rng.uniform(-0.1, 0.6, (N, Tmax + 1)) if margin else None
    out_var = 10.0 ** rng.uniform(-1, 1, N) if margin else None
    return dict(P0=P0, Pt0=Pt0, T=T, noise_var=noise, depth=depth, out_var=out_var,
                margin_sigma=1.5 if margin else 0.0, pos=[0, 1], A=m.A, Acl=Acl, GG=m.G @ m.G.T,
                KRK=KRK)


def test_generated_module_is_current():
    """bbt/engine/_lanes.py is exactly what `python -m bbt.engine.lanes_gen` prints."""
    assert (ROOT / "bbt" / "engine" / "_lanes.py").read_text() == lanes_gen.source()


def test_flop_count_of_the_4x4_step():
    """The counted operations of one 4x4 step against a count by hand: tr(K'RK P^) (16 mul,
    16 add from 0.0, 1 add to the running sum); A P~ (64 mul, 64 add) and the upper
    triangle of its product with A' (40 mul, 40 add, 10 add of G G'); the same for
    Acl P^ Acl' (10 add of 0.0); Cholesky (4 add of var, 6 add of 0.0, 10 mul and 10 sub,
    6 div, 4 sqrt); the solves (4 columns x 2 x (6 mul, 6 sub, 4 div)); P~+ and P^+ (10 x
    (4 mul, 4 add)); the 2x2 position block of P (4 add)."""
    f = lanes_gen.flops(4)
    mul = 16 + (64 + 40) * 2 + 10 + 4 * 12 + 10 * 4
    add = 17 + (64 + 40 + 10) * 2 + (4 + 6 + 10) + 4 * 12 + 10 * 4 + 4
    assert f == {"add": add, "mul": mul, "div": 6 + 32, "sqrt": 4,
                 "total": add + mul + 38 + 4}
    g = lanes_gen.flops(4, margin=True)
    assert g["sqrt"] == 6 and g["total"] > f["total"]


@needs_numba
@pytest.mark.parametrize("n", lanes_gen.DIMENSIONS)
@pytest.mark.parametrize("margin", [False, True])
def test_lanes_equal_scalar_kernel_bit_for_bit(n, margin):
    """The lane kernel gives exactly the scalar kernel's P, P~, feedback cost and position
    covariances (including NaN for failed pairs and zeros past an edge's end), over several
    blocks and a partial last block."""
    prob = _problem(10 * n + margin, n, 3 * _lanes.WIDTH + 5, margin, failing=7)
    lanes = kernels.propagate_time_invariant(**prob, kernel="lanes")
    scalar = kernels.propagate_time_invariant(**prob, kernel="scalar")
    for x, y in zip(lanes, scalar, strict=True):
        assert x.shape == y.shape
        assert np.array_equal(x, y, equal_nan=True)
    failed = ~np.isfinite(scalar[0]).all(axis=(1, 2))
    assert 0 < failed.sum() <= 7          # some pairs did fail, and only those
    if margin:   # the margin test chose the outside variance at some steps and not others
        on = [kernels.propagate_time_invariant(**{**prob, "depth": d}, kernel="lanes")[0]
              for d in (np.full_like(prob["depth"], -1.0), np.full_like(prob["depth"], 1e9))]
        assert not np.allclose(on[0][~failed], on[1][~failed])


@needs_numba
def test_generated_python_equals_compiled():
    """The generated code run as plain Python gives the compiled kernel's results bit for
    bit (Python's ``and``/``or`` on the flags mean what the compiled selections do)."""
    prob = _problem(3, 4, 5, True, failing=1)
    mats = {k: prob[k].reshape(1, 1, 4, 4) for k in ("A", "Acl", "GG", "KRK")}
    args = kernels._run_args(**{**prob, **mats})
    with np.errstate(invalid="ignore", divide="ignore"):    # the failing pair's pivot
        py = _lanes.lanes4(*args)
    for x, y in zip(py, kernels._lanes_jit[4](*args), strict=True):
        assert np.array_equal(x, y, equal_nan=True)


@needs_numba
@pytest.mark.parametrize("n", [3, 5])
def test_generator_for_other_dimensions(n):
    """The generator is correct for any n, not only the compiled DIMENSIONS: its n = 3 and
    n = 5 kernels, run as plain Python, give the generic scalar kernel's results bit for
    bit (margin rule on, one failing pair, a partial block)."""
    ns = {"np": np}
    exec(compile(lanes_gen._kernel(n), f"<lanes{n}>", "exec"), ns)
    prob = _problem(20 + n, n, 6, True, failing=1)
    mats = {k: prob[k].reshape(1, 1, n, n) for k in ("A", "Acl", "GG", "KRK")}
    args = kernels._run_args(**{**prob, **mats})
    with np.errstate(invalid="ignore", divide="ignore"):    # the failing pair's pivot
        py = ns[f"lanes{n}"](*args)
    for x, y in zip(py, kernels._propagate_ti_jit(*args), strict=True):
        assert np.array_equal(x, y, equal_nan=True)


@needs_numba
@pytest.mark.parametrize("n", lanes_gen.DIMENSIONS)
@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_engine_with_lanes_equals_reference(monkeypatch, n, margin):
    """propagate_batch (running the lane kernel: checked) against propagate_reference, the
    per-pair NumPy loop with an explicit inverse, on random n-state problems: final P, P~
    and cost to 1e-10 relative."""
    rng = np.random.default_rng(100 + n)
    m = _model(rng, n)
    K = 0.3 * rng.normal(size=(m.B.shape[1], n))
    prop = Propagator(m, np.diag(rng.uniform(0.5, 2.0, K.shape[0])), _Accept(),
                      margin_sigma=margin)
    N = 2 * _lanes.WIDTH + 3
    edges = []
    for _ in range(N):
        T = int(rng.integers(1, 15))
        edges.append(EdgeData(
            T=T, pos=rng.uniform(0, 1, (T + 1, 2)), clearance=np.full(T + 1, np.inf),
            noise_var=10.0 ** rng.uniform(-4, 1, T + 1), cost=1.0, K=K,
            depth=rng.uniform(0.0, 0.5, T + 1) if margin else None,
            out_var=float(10.0 ** rng.uniform(0, 1)) if margin else None))
    Pt0 = np.stack([_psd(rng, n, 0.3) for _ in range(N)])
    P0 = Pt0 + np.stack([_psd(rng, n, 0.3) for _ in range(N)])
    calls = []
    run = kernels._lanes_jit[n]
    monkeypatch.setitem(kernels._lanes_jit, n, lambda *a: calls.append(1) or run(*a))
    res = propagate_batch(prop, P0, Pt0, edges)
    assert calls, "the lane kernel did not run"
    assert res.ok.all()
    for i, e in enumerate(edges):
        ref = propagate_reference(prop, P0[i], Pt0[i], e)
        for got, want in ((res.P[i], ref.P[-1]), (res.Pt[i], ref.Pt[-1])):
            np.testing.assert_allclose(got, want, rtol=1e-10,
                                       atol=1e-10 * float(np.abs(want).max()))
        np.testing.assert_allclose(res.cost[i], ref.cost, rtol=1e-10)


@needs_numba
def test_asymmetric_start_or_other_position_runs_the_scalar_kernel(monkeypatch):
    """Starts that are not exactly symmetric, and positions other than (x0, x1), are left
    to the scalar kernel (the lanes keep lower triangles and read entries 0 and 1)."""
    prob = _problem(5, 4, 10, False)
    calls = []
    run = kernels._lanes_jit[4]
    monkeypatch.setitem(kernels._lanes_jit, 4, lambda *a: calls.append(1) or run(*a))
    kernels.propagate_time_invariant(**prob)
    assert len(calls) == 1
    skew = prob["Pt0"].copy()
    skew[:, 0, 1] += 1e-9
    kernels.propagate_time_invariant(**{**prob, "Pt0": skew})
    kernels.propagate_time_invariant(**{**prob, "pos": [1, 2]})
    assert len(calls) == 1


def test_unknown_kernel_name_is_an_error():
    from bbt.base.errors import ParameterError

    prob = _problem(1, 2, 2, False)
    with pytest.raises(ParameterError, match="unknown recursion kernel"):
        kernels.propagate_time_invariant(**prob, kernel="simd")


@needs_numba
def test_planner_decisions_identical_with_lane_and_scalar_kernels(monkeypatch):
    """A BBT run on env1 (seed 3, to its first solution) makes the same decisions with the
    lane kernel as with the scalar kernel: the same propagation counts, the same cost to
    the last bit and the same plan, and the lane kernel did run."""
    from bbt.api import plan
    from bbt.apps.config import load_problem

    problem, method = load_problem(ROOT / "experiments" / "double_integrator_env1.toml")
    calls = []
    run = kernels._lanes_jit[4]
    monkeypatch.setitem(kernels._lanes_jit, 4, lambda *a: calls.append(1) or run(*a))
    lanes = plan(problem, method, planner="bbt", seed=3, stop="first", time_limit=60)
    assert calls and lanes
    original = kernels.propagate_time_invariant
    monkeypatch.setattr(kernels, "propagate_time_invariant",
                        lambda *a, **k: original(*a, **{**k, "kernel": "scalar"}))
    n_calls = len(calls)
    scalar = plan(problem, method, planner="bbt", seed=3, stop="first", time_limit=60)
    assert len(calls) == n_calls            # the second run did not use the lane kernel
    assert lanes.first_solution_propagations == scalar.first_solution_propagations
    assert lanes.stats["propagations"] == scalar.stats["propagations"]
    assert lanes.best_cost == scalar.best_cost
    assert np.array_equal(lanes.path.states, scalar.path.states)
    assert np.array_equal(lanes.path.P, scalar.path.P)


def _tv_case(n, rng, N=40, T=12, E=7):
    M = rng.normal(size=(N, n, n))
    P0 = M @ np.swapaxes(M, 1, 2) * 0.01 + np.eye(n) * 0.01
    A = np.eye(n) + 0.05 * rng.normal(size=(E, T, n, n))
    GG = np.broadcast_to(np.eye(n) * 1e-4, (E, T, n, n)).copy()
    KRK = np.broadcast_to(np.eye(n) * 0.1, (E, T, n, n)).copy()
    depth = rng.uniform(0.0, 0.3, (N, T + 1))
    noise = np.where(rng.random((N, T + 1)) < 0.5, 1e-4, 0.25)
    return (P0, 0.5 * P0, rng.integers(1, T + 1, N).astype(np.int64), noise, depth,
            np.full(N, 0.25), A, 0.9 * A, GG, KRK, rng.integers(0, E, N).astype(np.int64))


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("margin", [False, True])
def test_time_varying_kernels_for_fixed_n_equal_the_generic_kernel(n, margin):
    """The constant-``n`` time-varying recursions (n = 3: Dubins, unicycles; n = 4: cars)
    and the 3-entry-marginal ones (n = 3: a Dubins robot with a footprint; n = 6: the 3-D
    double integrator) compute what the generic kernel does, bit for bit, with and without
    the sensing-margin rule."""
    if kernels._off() or kernels._propagate_tv_jit is None:
        pytest.skip("compiled kernels are off")
    rng = np.random.default_rng(n + 10 * margin)
    P0, Pt0, T, noise, depth, out_var, A, Acl, GG, KRK, eidx = _tv_case(n, rng)
    args = (P0, Pt0, T, noise, depth, out_var, 1.0, margin, np.arange(2, dtype=np.int64),
            A, Acl, GG, KRK, eidx)
    for a, b in zip(kernels._propagate_tv_jit(*args), kernels._propagate_tv_by_n[n](*args),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    m = {3: 3, 4: 6}[n]
    P0, Pt0, T, noise, depth, out_var, A, Acl, GG, KRK, eidx = _tv_case(m, rng)
    for tv, dpos in ((True, 2 if m == 3 else 3), (False, 3)):
        S = (A, Acl, GG, KRK) if tv else tuple(X[:1, :1] for X in (A, Acl, GG, KRK))
        args = (P0, Pt0, T, noise, depth, out_var, 1.0, margin,
                np.arange(3, dtype=np.int64), *S, eidx if tv else 0 * eidx, tv, dpos)
        for a, b in zip(kernels._propagate3_jit(*args), kernels._propagate3_by_n[m](*args),
                        strict=True):
            np.testing.assert_array_equal(a, b)
