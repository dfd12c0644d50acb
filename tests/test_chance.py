"""Tests of bbt.plugins.chance against exact Gaussian probabilities."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from bbt.base.errors import ParameterError, UnknownPluginError
from bbt.base.protocols import ChanceConstraint
from bbt.base.registry import CHANCE
from bbt.engine.environment import Environment, box, polygon
from bbt.plugins.chance import GaussianBoundChance, MonteCarloChance, chol2

METHODS = ("monte_carlo", "gaussian_bound")


def make_chance(method, env, delta, samples=None, seed=None):
    """Build an evaluator through the registry, as the planner does."""
    opts = {k: v for k, v in (("samples", samples), ("seed", seed)) if v is not None}
    if method != "monte_carlo":
        opts = {}
    return CHANCE.create(method, env, delta, **opts)

BIG = 1e4  # workspace half-width for "no walls nearby" environments


def random_covs(rng: np.random.Generator, n: int, lo: float = 0.05, hi: float = 1.5) -> np.ndarray:
    ang = rng.uniform(0, np.pi, n)
    sd = rng.uniform(lo, hi, (n, 2))
    R = np.stack(
        [np.stack([np.cos(ang), -np.sin(ang)], -1), np.stack([np.sin(ang), np.cos(ang)], -1)], 1
    )
    return R @ (sd[:, :, None] ** 2 * np.eye(2)) @ np.swapaxes(R, 1, 2)


def box_prob_diag(mean, sd, bx) -> float:
    """Exact P(p in [x0, x1] x [y0, y1]) for independent axes."""
    x0, y0, x1, y1 = bx
    px = norm.cdf((x1 - mean[0]) / sd[0]) - norm.cdf((x0 - mean[0]) / sd[0])
    py = norm.cdf((y1 - mean[1]) / sd[1]) - norm.cdf((y0 - mean[1]) / sd[1])
    return float(px * py)


@pytest.fixture(scope="module")
def env() -> Environment:
    obstacles = [
        box(2.0, 2.0, 4.0, 3.0),
        box(6.0, 0.5, 6.5, 7.0),
        polygon([(8.0, 7.0), (9.0, 6.2), (10.0, 7.0), (10.0, 8.0), (9.0, 8.7), (8.0, 8.0)]),
        polygon([(1.0, 6.0), (4.0, 6.0), (4.0, 6.8), (1.8, 6.8), (1.8, 9.0), (1.0, 9.0)]),
    ]
    return Environment([[0.0, 11.0], [0.0, 10.0]], obstacles)


# ---------------------------------------------------------------------------- chol2
def test_chol2_reconstructs():
    rng = np.random.default_rng(0)
    covs = random_covs(rng, 200)
    l11, l21, l22 = chol2(covs)
    L = np.zeros_like(covs)
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = l11, l21, l22
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2), covs, atol=1e-12)
    np.testing.assert_allclose(L, np.linalg.cholesky(covs), atol=1e-12)


def test_chol2_singular():
    covs = np.array(
        [np.zeros((2, 2)), [[0, 0], [0, 4.0]], [[1.0, 1.0], [1.0, 1.0]], [[9.0, 0], [0, 0]]]
    )
    l11, l21, l22 = chol2(covs)
    L = np.zeros_like(covs)
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = l11, l21, l22
    assert np.isfinite(L).all()
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2), covs, atol=1e-12)
    # Slightly indefinite from round-off: still finite.
    l11, l21, l22 = chol2(np.array([[[1.0, 1.0 + 1e-13], [1.0 + 1e-13, 1.0]]]))
    assert np.isfinite([l11, l21, l22]).all()


# ---------------------------------------------------------------------------- Monte Carlo
def trajectory(rng: np.random.Generator, S: int):
    means = rng.uniform([0.5, 0.5], [10.5, 9.5], size=(S, 2))
    covs = random_covs(rng, S, 0.01, 0.8)
    covs[::7] = 0.0  # deterministic steps
    covs[3::7] = [[0.25, 0.0], [0.0, 0.0]]  # singular
    return means, covs


def test_monte_carlo_skip_is_exact(env):
    rng = np.random.default_rng(1)
    means, covs = trajectory(rng, 600)
    mc = MonteCarloChance(env, 0.1, samples=500, seed=3)
    clr = env.clearance(means)
    skip = mc.skip_mask(covs, clr)
    assert 0.1 < skip.mean() < 0.95  # the skip does something, and not everything
    full = mc.probabilities(means, covs)
    fast = mc.probabilities(means, covs, clr)
    np.testing.assert_array_equal(fast, full)
    assert (full[skip] == 0).all()
    assert (full > 0).sum() > 50 and ((full > 0) & (full < 1)).sum() > 20


def test_monte_carlo_skip_is_exact_near_the_reach():
    # Means placed so that the clearance is just above or below the reach of the samples.
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [box(0.0, -50.0, 100.0, 50.0)])
    mc = MonteCarloChance(env, 0.1, samples=300, seed=4)
    sd = 0.5
    reach = mc.radius * sd
    offsets = reach * np.array([0.99, 0.999999, 1.0, 1.000001, 1.01, 2.0])
    means = np.column_stack([-offsets, np.zeros_like(offsets)])
    covs = np.repeat((sd**2 * np.eye(2))[None], len(offsets), axis=0)
    clr = env.clearance(means)
    np.testing.assert_array_equal(mc.probabilities(means, covs, clr), mc.probabilities(means, covs))


def test_monte_carlo_deterministic_and_seeded(env):
    rng = np.random.default_rng(2)
    means, covs = trajectory(rng, 200)
    a = MonteCarloChance(env, 0.1, samples=400, seed=7)
    b = MonteCarloChance(env, 0.1, samples=400, seed=7)
    c = MonteCarloChance(env, 0.1, samples=400, seed=8)
    pa = a.probabilities(means, covs)
    np.testing.assert_array_equal(pa, a.probabilities(means, covs))
    np.testing.assert_array_equal(pa, b.probabilities(means, covs))
    np.testing.assert_array_equal(a.z, np.random.default_rng(7).standard_normal((400, 2)))
    assert not np.array_equal(pa, c.probabilities(means, covs))
    # Each step's estimate does not depend on which other steps are evaluated with it.
    idx = np.array([5, 17, 3])
    np.testing.assert_array_equal(a.probabilities(means[idx], covs[idx]), pa[idx])
    np.testing.assert_allclose(pa * 400, np.round(pa * 400), atol=1e-9)  # counts / N


def test_monte_carlo_deterministic_steps(env):
    mc = MonteCarloChance(env, 0.1, samples=100)
    means = np.array([[3.0, 2.5], [1.0, 1.0], [-1.0, 5.0], [2.0, 2.0]])
    covs = np.zeros((4, 2, 2))
    np.testing.assert_array_equal(mc.probabilities(means, covs), [1.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(
        mc.probabilities(means, covs, env.clearance(means)), [1.0, 0.0, 1.0, 1.0]
    )


def test_monte_carlo_half_plane_exact():
    # A huge box whose face x = 0 is near the mean behaves as the half-plane x >= 0.
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [box(0.0, -1e3, 1e3, 1e3)])
    N = 20_000
    mc = MonteCarloChance(env, 0.1, samples=N, seed=11)
    rng = np.random.default_rng(3)
    means = np.column_stack([rng.uniform(-2.0, 1.0, 30), rng.uniform(-5, 5, 30)])
    covs = random_covs(rng, 30, 0.3, 2.0)
    exact = norm.sf(-means[:, 0] / np.sqrt(covs[:, 0, 0]))  # P(x >= 0)
    est = mc.probabilities(means, covs, env.clearance(means))
    tol = 4 * np.sqrt(exact * (1 - exact) / N) + 1e-12
    assert (np.abs(est - exact) <= tol).all()


def test_monte_carlo_box_product_formula():
    bx = (1.0, -0.5, 2.0, 1.5)
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [box(*bx)])
    N = 20_000
    mc = MonteCarloChance(env, 0.1, samples=N, seed=12)
    rng = np.random.default_rng(4)
    means = rng.uniform([0.0, -1.5], [3.0, 2.5], size=(40, 2))
    sds = rng.uniform(0.1, 1.2, size=(40, 2))
    covs = sds[:, :, None] ** 2 * np.eye(2)
    exact = np.array([box_prob_diag(m, s, bx) for m, s in zip(means, sds, strict=True)])
    est = mc.probabilities(means, covs, env.clearance(means))
    tol = 4 * np.sqrt(exact * (1 - exact) / N) + 1e-12
    assert (np.abs(est - exact) <= tol).all()


def test_monte_carlo_walls_count():
    env = Environment([[0.0, 10.0], [0.0, 10.0]])
    N = 20_000
    mc = MonteCarloChance(env, 0.1, samples=N, seed=13)
    means = np.array([[0.5, 5.0], [5.0, 9.2], [5.0, 5.0]])
    sd = np.array([0.5, 0.4, 0.3])
    covs = sd[:, None, None] ** 2 * np.eye(2)
    inside = np.array(
        [box_prob_diag(m, (s, s), (0, 0, 10, 10)) for m, s in zip(means, sd, strict=True)]
    )
    exact = 1 - inside
    est = mc.probabilities(means, covs)
    assert (np.abs(est - exact) <= 4 * np.sqrt(exact * (1 - exact) / N) + 1e-12).all()
    assert est[2] == 0.0


# ---------------------------------------------------------------------------- Gaussian bound
def test_gaussian_bound_half_plane_exact():
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [box(0.0, -1e3, 1e3, 1e3)])
    gb = GaussianBoundChance(env, 0.1)
    rng = np.random.default_rng(5)
    means = np.column_stack([rng.uniform(-3.0, 2.0, 50), rng.uniform(-5, 5, 50)])
    covs = random_covs(rng, 50, 0.1, 2.0)
    exact = norm.sf(-means[:, 0] / np.sqrt(covs[:, 0, 0]))
    np.testing.assert_allclose(gb.probabilities(means, covs), exact, rtol=1e-12, atol=1e-15)


def test_gaussian_bound_single_wall_exact():
    env = Environment([[0.0, BIG], [-BIG, BIG]])
    gb = GaussianBoundChance(env, 0.1)
    means = np.array([[0.5, 0.0], [1.0, 3.0], [-0.2, 0.0]])
    covs = np.array([[[0.25, 0.1], [0.1, 1.0]], [[1.0, 0.0], [0.0, 0.1]], [[0.04, 0], [0, 0.04]]])
    exact = norm.cdf(-means[:, 0] / np.sqrt(covs[:, 0, 0]))  # P(x <= 0)
    np.testing.assert_allclose(gb.probabilities(means, covs), exact, rtol=1e-12)


def test_gaussian_bound_upper_bounds_box_product():
    bx = (1.0, -0.5, 2.0, 1.5)
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [box(*bx)])
    gb = GaussianBoundChance(env, 0.1)
    rng = np.random.default_rng(6)
    means = rng.uniform([-1.0, -2.5], [4.0, 3.5], size=(500, 2))
    sds = rng.uniform(0.05, 2.0, size=(500, 2))
    covs = sds[:, :, None] ** 2 * np.eye(2)
    exact = np.array([box_prob_diag(m, s, bx) for m, s in zip(means, sds, strict=True)])
    bound = gb.probabilities(means, covs)
    assert (bound >= exact - 1e-12).all()
    # ... and a meaningful one: min over two axis faces is at least as tight as one axis.
    assert (bound <= 1.0).all() and np.median(bound - exact) < 0.2


def test_gaussian_bound_upper_bounds_monte_carlo(env):
    N = 1_000_000
    mc = MonteCarloChance(env, 0.1, samples=N, seed=14)
    gb = GaussianBoundChance(env, 0.1)
    rng = np.random.default_rng(7)
    S = 12
    means = rng.uniform([1.0, 1.0], [10.0, 9.0], size=(S, 2))
    covs = random_covs(rng, S, 0.1, 1.0)
    est = mc.probabilities(means, covs, env.clearance(means))
    bound = gb.probabilities(means, covs)
    assert (bound >= est - 4 * np.sqrt(np.maximum(est * (1 - est), 1e-12) / N)).all()
    assert (est > 1e-3).sum() >= 3  # some steps are near obstacles


def test_gaussian_bound_zero_variance(env):
    gb = GaussianBoundChance(env, 0.1)
    means = np.array([[3.0, 2.5], [1.0, 1.0], [-1.0, 5.0], [2.0, 2.0], [11.0, 5.0], [9.0, 6.0]])
    covs = np.zeros((len(means), 2, 2))
    np.testing.assert_array_equal(gb.probabilities(means, covs), [1, 0, 1, 1, 1, 0])
    # Rank one along x, mean at y = 2.5 (the box's top face): indicator on y, Phi on x.
    covs1 = np.array([[[0.25, 0.0], [0.0, 0.0]]])
    # Mean on box A's top face y = 3: closed half-plane, indicator 1, so box A gives its x
    # faces' min Phi(2); box B and the x walls add Phi(-6), Phi(-6), Phi(-16).
    p = gb.probabilities(np.array([[3.0, 3.0]]), covs1)
    expect = norm.cdf(2.0) + 2 * norm.cdf(-6.0) + norm.cdf(-16.0)
    np.testing.assert_allclose(p, expect, rtol=1e-12)
    p = gb.probabilities(np.array([[5.0, 2.5]]), covs1)
    expect = norm.cdf((4.0 - 5.0) / 0.5) + norm.sf((6.0 - 5.0) / 0.5)  # box A + box B
    np.testing.assert_allclose(p, expect, rtol=1e-12, atol=1e-300)
    p = gb.probabilities(np.array([[5.0, 3.5]]), covs1)  # above box A: indicator 0
    np.testing.assert_allclose(p, norm.sf((6.0 - 5.0) / 0.5), rtol=1e-12)


def test_gaussian_bound_nonconvex_uses_hull():
    L = polygon([(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)])
    env = Environment([[-BIG, BIG], [-BIG, BIG]], [L])
    gb = GaussianBoundChance(env, 0.1)
    # In the notch of the L (outside the L, inside its hull): the bound is conservative.
    p = gb.probabilities(np.array([[1.5, 1.5]]), np.zeros((1, 2, 2)))
    assert p[0] == 1.0
    mc = MonteCarloChance(env, 0.1, samples=100)
    assert mc.probabilities(np.array([[1.5, 1.5]]), np.zeros((1, 2, 2)))[0] == 0.0


# ---------------------------------------------------------------------------- interface
def test_factory_and_validation(env):
    assert isinstance(make_chance("monte_carlo", env, 0.05, samples=10, seed=1), MonteCarloChance)
    assert isinstance(make_chance("gaussian_bound", env, 0.05), GaussianBoundChance)
    for m in METHODS:
        c = make_chance(m, env, 0.05, samples=10)
        assert isinstance(c, ChanceConstraint) and c.name == m and c.delta == 0.05
    assert sorted(METHODS) == CHANCE.names()
    with pytest.raises(UnknownPluginError, match="gaussian_bound.*monte_carlo"):
        make_chance("exact", env, 0.05)
    with pytest.raises(ParameterError, match="chance.samples: must be >= 1"):
        make_chance("monte_carlo", env, 0.05, samples=0)
    for bad in (0.0, 1.0, -0.1, 1.5, np.nan):
        with pytest.raises(ValueError):
            make_chance("monte_carlo", env, bad)
        with pytest.raises(ValueError):
            GaussianBoundChance(env, bad)
    with pytest.raises(ValueError):
        make_chance("monte_carlo", env, 0.1, samples=0)
    with pytest.raises(ValueError):
        MonteCarloChance(env, 0.1, samples=2.5)
    mc = MonteCarloChance(env, 0.1, samples=10)
    with pytest.raises(ValueError):
        mc.probabilities(np.zeros((3, 2)), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError):
        mc.probabilities(np.zeros((3, 2)), np.zeros((3, 2, 2)), clearance=np.zeros(2))
    with pytest.raises(ValueError):
        mc.probabilities(np.full((1, 2), np.nan), np.zeros((1, 2, 2)))
    for c in (mc, GaussianBoundChance(env, 0.1)):
        assert c.probabilities(np.zeros((0, 2)), np.zeros((0, 2, 2))).shape == (0,)
        assert c.satisfied(np.zeros((0, 2)), np.zeros((0, 2, 2))).shape == (0,)


_ENV = Environment(
    [[0.0, 11.0], [0.0, 10.0]],
    [
        box(2.0, 2.0, 4.0, 3.0),
        polygon([(6, 6), (8, 6), (7, 8)]),
        polygon([(1, 6), (4, 6), (4, 7), (2, 7), (2, 9), (1, 9)]),
    ],
)
_MC = MonteCarloChance(_ENV, 0.5, samples=200, seed=0)
_GB = GaussianBoundChance(_ENV, 0.5)

steps = st.tuples(
    st.floats(-1.0, 12.0),
    st.floats(-1.0, 11.0),
    st.floats(0.0, 2.0),
    st.floats(0.0, 2.0),
    st.floats(-0.99, 0.99),
)


def _arrays(items):
    means = np.array([[m[0], m[1]] for m in items])
    covs = np.array(
        [[[sx * sx, r * sx * sy], [r * sx * sy, sy * sy]] for _, _, sx, sy, r in items]
    ).reshape(-1, 2, 2)
    return means.reshape(-1, 2), covs


@settings(max_examples=60, derandomize=True, deadline=None)
@given(items=st.lists(steps, min_size=1, max_size=8))
def test_property_probabilities_in_unit_interval_and_skip_exact(items):
    means, covs = _arrays(items)
    clr = _ENV.clearance(means)
    for c in (_MC, _GB):
        p = c.probabilities(means, covs, clr)
        assert p.shape == (len(items),) and ((p >= 0) & (p <= 1)).all()
    np.testing.assert_array_equal(
        _MC.probabilities(means, covs, clr), _MC.probabilities(means, covs)
    )


@settings(max_examples=40, derandomize=True, deadline=None)
@given(
    items=st.lists(steps, min_size=1, max_size=6),
    d1=st.floats(0.001, 0.999),
    d2=st.floats(0.001, 0.999),
)
def test_property_satisfied_monotone_in_delta(items, d1, d2):
    lo, hi = sorted((d1, d2))
    means, covs = _arrays(items)
    for method in METHODS:
        s_lo = make_chance(method, _ENV, lo, samples=200).satisfied(means, covs)
        s_hi = make_chance(method, _ENV, hi, samples=200).satisfied(means, covs)
        assert (~s_lo | s_hi).all()  # satisfied at the tighter delta => at the looser one


def test_decide_mode_gives_the_same_decisions_and_upper_bounds():
    """decide=True may skip steps, but only where the estimate is provably below delta."""
    from bbt.engine.environment import Environment, box
    from bbt.plugins.chance import MonteCarloChance

    env = Environment([[0, 10], [0, 10]], [box(4, 4, 6, 6), box(0, 8, 3, 9)])
    rng = np.random.default_rng(7)
    S = 3000
    means = rng.uniform(0.5, 9.5, (S, 2))
    F = rng.standard_normal((S, 2, 2)) * rng.uniform(0.02, 0.6, (S, 1, 1))
    covs = F @ np.swapaxes(F, 1, 2) + 1e-4 * np.eye(2)
    clr = env.clearance(means)
    for delta in (0.01, 0.05, 0.2):
        mc = MonteCarloChance(env, delta, samples=500, seed=3)
        exact = mc.probabilities(means, covs, clr)
        fast = mc.probabilities(means, covs, clr, decide=True)
        np.testing.assert_array_equal(exact < delta, fast < delta)
        below = exact < delta
        assert np.all(fast[below] >= exact[below])      # upper bounds below delta
        assert np.all(fast[~below] <= exact[~below])    # counting stopped at ceil(delta N)
        assert np.all(fast[~below] >= delta)
        changed = fast != exact
        assert (changed & below).any() and (changed & ~below).any()


def test_monte_carlo_tail_evaluation_matches_testing_every_sample(env):
    """Only the norm-sorted tail of the sample is tested; a plain per-step count over the
    whole sample (in its original order) must give the same estimates."""
    from bbt.plugins.chance import chol2

    rng = np.random.default_rng(11)
    means, covs = trajectory(rng, 400)
    mc = MonteCarloChance(env, 0.05, samples=300, seed=5)
    clr = env.clearance(means)
    l11, l21, l22 = chol2(covs)
    expected = np.empty(len(means))
    for s in range(len(means)):
        L = np.array([[l11[s], 0.0], [l21[s], l22[s]]])
        pts = means[s] + mc.z @ L.T
        expected[s] = env.in_collision(pts).sum() / mc.samples
    got = mc.probabilities(means, covs, clr)
    assert np.abs(got - expected).max() <= 1.0 / mc.samples  # round-off at a boundary only
    assert (got == expected).mean() > 0.99
    assert (expected > 0).sum() > 30


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
@pytest.mark.parametrize("decide", [False, True])
def test_compiled_kernel_equals_numpy_path(monkeypatch, decide):
    """The Numba kernel and the NumPy path give bit-identical estimates (boxes and a convex
    polygon; a non-convex obstacle makes the kernel decline)."""
    from bbt.engine import kernels as _kernels

    obstacles = [box(2.0, 2.0, 4.0, 3.0), box(6.0, 0.5, 6.5, 7.0),
                 polygon([(8.0, 7.0), (9.0, 6.2), (10.0, 7.0), (10.0, 8.0), (9.0, 8.7),
                          (8.0, 8.0)])]
    conv = Environment([[0.0, 11.0], [0.0, 10.0]], obstacles)
    rng = np.random.default_rng(12)
    S = 1500
    means = rng.uniform(0.2, 10.8, (S, 2))
    covs = random_covs(rng, S, 0.02, 0.9)
    for e in (conv,):
        mc = MonteCarloChance(e, 0.02, samples=700, seed=9)
        clr = e.clearance(means)
        compiled = mc.probabilities(means, covs, clr, decide=decide)
        with monkeypatch.context() as m:
            m.setattr(_kernels, "mc_tail_counts", lambda *a, **k: None)
            reference = mc.probabilities(means, covs, clr, decide=decide)
        np.testing.assert_array_equal(compiled, reference)
        assert ((compiled > 0) & (compiled < 1)).sum() > 50
    ncv = Environment([[0.0, 11.0], [0.0, 10.0]], [polygon(
        [(1.0, 6.0), (4.0, 6.0), (4.0, 6.8), (1.8, 6.8), (1.8, 9.0), (1.0, 9.0)])])
    assert _kernels.mc_tail_counts(ncv, means[:2], covs[:2, 0, 0], covs[:2, 1, 0],
                                   covs[:2, 1, 1], np.zeros(2), np.ones(2), mc._z0,
                                   mc._z1) is None


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
def test_pair_decisions_equal_the_gathered_step_probabilities():
    """MonteCarloChance.pair_decisions (the batch's padded steps read in place, one fused
    compiled pass per step: Cholesky factor, skip, tail start, radial bound, capped count)
    gives the per-pair max, first argmax and violation of the step probabilities that
    ``probabilities(decide=True)`` gives on the gathered steps 1..T -- compiled tail counts
    and NumPy path alike -- on steps that are skipped, decided by the radial bound, inside
    obstacles, singular or degenerate, with boxes, a convex polygon and the bounds; it
    skips the skipped pairs, tests fewer points (none after a pair's first violating
    step) and declines (None) when a mean or covariance is not finite, also after a
    violation."""
    from bbt.engine import kernels as _kernels

    env = Environment([[0.0, 10.0], [0.0, 10.0]],
                      [box(2, 2, 4, 6), polygon([(6, 1), (9, 2), (7, 4)])],
                      default_noise_std=1.0)
    rng = np.random.default_rng(5)
    N, Tmax = 60, 12
    T = rng.integers(0, Tmax + 1, N)
    T[0] = Tmax
    pos = rng.uniform(-0.5, 10.5, (N, Tmax + 1, 2))
    F = rng.normal(0, 1, (N, Tmax + 1, 2, 2)) * rng.choice([1e-3, 0.1, 0.5], (N, 1, 1, 1))
    cov = F @ np.swapaxes(F, -1, -2)
    cov[::5, ::3] = 0.0                                  # zero and singular covariances
    cov[1::7, :, 1, 1] = cov[1::7, :, 0, 1] = cov[1::7, :, 1, 0] = 0.0
    clr = env.clearance(pos.reshape(-1, 2)).reshape(N, Tmax + 1)
    skip = rng.random(N) < 0.2
    mc = MonteCarloChance(env, 0.05, samples=700, seed=2)
    best, worst, viol = mc.pair_decisions(T, skip, pos, cov, clr)
    ks = np.arange(Tmax + 1)[None, :]
    mask = (ks >= 1) & (ks <= T[:, None]) & ~skip[:, None]
    for backend in ("numba", "numpy"):
        ref = MonteCarloChance(env, 0.05, samples=700, seed=2)
        probs = np.zeros((N, Tmax + 1))
        with _kernels.use(backend):
            probs[mask] = ref.probabilities(pos[mask], cov[mask], clr[mask], decide=True)
        np.testing.assert_array_equal(best, probs.max(axis=1))
        np.testing.assert_array_equal(worst, probs.argmax(axis=1))
        np.testing.assert_array_equal(viol, (probs >= 0.05).any(axis=1))
        if backend == "numba":
            # the fused pass skips the steps of a pair after its first violating step
            assert 0 < mc.points_tested < ref.points_tested
    assert ((probs > 0) & (probs < 0.05)).any() and (probs >= 0.05).any()
    assert viol.any() and not viol.all() and (best[skip] == 0).all()
    bad = cov.copy()
    i = int(np.flatnonzero(~skip & (T > 0))[0])
    bad[i, T[i], 0, 0] = np.nan
    assert mc.pair_decisions(T, skip, pos, bad, clr) is None
    # a non-finite step after a pair's first violation is still seen
    early = [j for j in np.flatnonzero(viol).tolist()
             if np.flatnonzero(probs[j] >= 0.05)[0] < T[j]]
    assert early
    bad = cov.copy()
    bad[early[0], T[early[0]], 1, 1] = np.inf
    assert mc.pair_decisions(T, skip, pos, bad, clr) is None
