"""Goal constraints: probability of ending inside a region, terminal covariance bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from bbt.environment import box
from bbt.goal import GoalConstraint


def exact_box_probability(mu, sx, sy, b):
    """P(N(mu, diag(sx^2, sy^2)) in box) = product of 1-D probabilities (independent axes)."""
    x0, y0, x1, y1 = b
    px = norm.cdf((x1 - mu[0]) / sx) - norm.cdf((x0 - mu[0]) / sx)
    py = norm.cdf((y1 - mu[1]) / sy) - norm.cdf((y0 - mu[1]) / sy)
    return px * py


@pytest.mark.parametrize("sx,sy", [(0.5, 0.5), (1.0, 0.3), (2.0, 2.0)])
def test_monte_carlo_and_bound_against_exact(sx, sy):
    b = (8.0, 8.0, 12.0, 11.0)
    mu = np.array([10.0, 9.5])
    P = np.diag([sx ** 2, sy ** 2])
    exact = exact_box_probability(mu, sx, sy, b)
    mc = GoalConstraint(region=box(*b), probability=0.5, samples=20000, seed=1)
    p = mc.probability_inside(mu, P)
    assert abs(p - exact) <= 4 * np.sqrt(exact * (1 - exact) / 20000) + 1e-12
    gb = GoalConstraint(region=box(*b), probability=0.5, method="gaussian_bound")
    lower = gb.probability_inside(mu, P)
    assert lower <= exact + 1e-12
    # Boole: 1 - sum of the four one-sided tails
    tails = (norm.cdf((8 - 10) / sx) + norm.sf((12 - 10) / sx) + norm.cdf((8 - 9.5) / sy)
             + norm.sf((11 - 9.5) / sy))
    assert lower == pytest.approx(max(0.0, 1 - tails), abs=1e-12)


def test_check_probability_and_max_cov():
    g = GoalConstraint(region=box(-1, -1, 1, 1), probability=0.9, samples=5000,
                       max_cov=np.diag([0.1, 0.1]))
    ok, p = g.check(np.zeros(2), np.diag([0.05, 0.05]))
    assert ok and p > 0.99
    ok, p = g.check(np.zeros(2), np.diag([0.5, 0.5]))       # too uncertain to be inside
    assert not ok and p < 0.9
    g2 = GoalConstraint(max_cov=np.diag([0.1, 0.1]))
    assert g2.check(np.zeros(2), np.diag([0.1, 0.1]))[0]
    assert not g2.check(np.zeros(2), np.array([[0.1, 0.05], [0.05, 0.1]]))[0]
    assert not GoalConstraint().active


def test_bad_goal_constraints():
    with pytest.raises(ValueError, match="go together"):
        GoalConstraint(region=box(0, 0, 1, 1))
    with pytest.raises(ValueError, match="strictly between"):
        GoalConstraint(region=box(0, 0, 1, 1), probability=1.0)
    from shapely.geometry import Polygon

    L = Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])
    with pytest.raises(ValueError, match="convex"):
        GoalConstraint(region=L, probability=0.5, method="gaussian_bound")
