"""The planning problem: *what* to plan, kept apart from *how* (steering, planner).

A :class:`Problem` bundles the model, the environment (obstacles, information regions),
the start belief ``(x0, P0, P~0)``, the goal state, the chance constraint, the sampling box,
the controller weights and the steering backend's name and options.  It validates
everything it is given (shapes, symmetric PSD covariances, ``0 < delta < 1``, finite
numbers, start and goal free) and raises :class:`ProblemError` (a ``ValueError``) naming the
offending field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ProblemError", "Goal", "Problem", "check_covariance"]


class ProblemError(ValueError):
    """A planning problem that is not well formed; ``field`` names the offending entry."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def check_covariance(name: str, M: np.ndarray, n: int, *, definite: bool = False) -> np.ndarray:
    """Validate an ``n x n`` symmetric positive semidefinite (or definite) matrix."""
    M = np.asarray(M, dtype=float)
    if M.shape != (n, n):
        raise ProblemError(name, f"expected a {n}x{n} matrix, got shape {M.shape}")
    if not np.isfinite(M).all():
        raise ProblemError(name, "contains NaN or infinite entries")
    scale = max(float(np.abs(M).max()), 1e-300)
    if not np.allclose(M, M.T, rtol=0, atol=1e-10 * scale):
        raise ProblemError(name, "must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (M + M.T))
    if definite and eig[0] <= 0:
        raise ProblemError(name, f"must be positive definite (smallest eigenvalue {eig[0]:.3g})")
    if eig[0] < -1e-10 * scale:
        raise ProblemError(
            name, f"must be positive semidefinite (smallest eigenvalue {eig[0]:.3g})"
        )
    return 0.5 * (M + M.T)


@dataclass(frozen=True, eq=False)
class Goal:
    """The goal: the final mean must equal ``state``.

    Optional conditions on the final belief (see :mod:`bbt.engine.goal`): ``region`` (a shapely
    polygon) with ``probability`` (reach it with at least that probability), and
    ``max_cov`` (the final state covariance must be no larger in the Loewner order).
    """

    state: np.ndarray
    region: object | None = None
    probability: float | None = None
    max_cov: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Problem:
    """A chance-constrained belief-space planning problem (see module docstring)."""

    name: str
    model: Any
    environment: Any
    x0: np.ndarray
    P0: np.ndarray
    Pt0: np.ndarray
    goal: Goal
    delta: float
    sample_low: np.ndarray
    sample_high: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    sensing_margin: float = 1.0
    chance_method: str = "monte_carlo"
    chance_samples: int = 1000
    chance_seed: int = 0
    steering_backend: str = "closed_form"
    steering_options: dict = field(default_factory=dict)
    planner_options: dict = field(default_factory=dict)
    source: str = "<python>"

    def __post_init__(self) -> None:
        n, m = self.model.n, self.model.m
        x0 = np.asarray(self.x0, dtype=float)
        if x0.shape != (n,) or not np.isfinite(x0).all():
            raise ProblemError("start.state", f"expected {n} finite numbers, got {x0.tolist()}")
        P0 = check_covariance("start.cov", self.P0, n)
        Pt0 = check_covariance("start.est_cov", self.Pt0, n)
        try:
            check_covariance("start.cov", P0 - Pt0, n)
        except ProblemError as exc:
            raise ProblemError(
                "start.est_cov", "the estimation-error covariance cannot exceed the state "
                f"covariance (P0 - P~0 must be PSD: {exc.message})"
            ) from None
        g = np.asarray(self.goal.state, dtype=float)
        if g.shape != (n,) or not np.isfinite(g).all():
            raise ProblemError("goal.state", f"expected {n} finite numbers, got {g.tolist()}")
        goal = self.goal
        if (goal.region is None) != (goal.probability is None):
            raise ProblemError("goal", "region and probability go together")
        if goal.probability is not None and not 0.0 < float(goal.probability) < 1.0:
            raise ProblemError("goal.probability",
                               f"must lie strictly between 0 and 1, got {goal.probability}")
        if goal.region is not None:
            import shapely

            px, py = g[list(self.model.position)]
            if not shapely.intersects_xy(goal.region, px, py):
                raise ProblemError("goal.region", "does not contain the goal position "
                                   f"{[float(px), float(py)]}")
            if self.chance_method == "gaussian_bound" and not goal.region.equals(
                    goal.region.convex_hull):
                raise ProblemError("goal.region", "must be convex with chance.method = "
                                   "'gaussian_bound'")
        max_cov = None
        if goal.max_cov is not None:
            max_cov = check_covariance("goal.max_cov", goal.max_cov, n)
        if not (0.0 < float(self.delta) < 1.0):
            raise ProblemError("chance.delta",
                               f"must lie strictly between 0 and 1, got {self.delta}")
        lo = np.asarray(self.sample_low, dtype=float)
        hi = np.asarray(self.sample_high, dtype=float)
        for nm, arr in (("sampling.low", lo), ("sampling.high", hi)):
            if arr.shape != (n,) or not np.isfinite(arr).all():
                raise ProblemError(nm, f"expected {n} finite numbers")
        if np.any(hi < lo):
            bad = int(np.flatnonzero(hi < lo)[0])
            raise ProblemError("sampling", f"inverted box: high[{bad}] < low[{bad}]")
        if not np.any(hi > lo):
            raise ProblemError("sampling", "empty box: high equals low in every dimension")
        check_covariance("controller.Q", self.Q, n)
        check_covariance("controller.R", self.R, m, definite=True)
        env = self.environment
        pos = list(self.model.position)
        for nm, x in (("start.state", x0), ("goal.state", g)):
            p = x[pos]
            (xmin, xmax), (ymin, ymax) = env.bounds
            if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
                raise ProblemError(nm, f"position {p.tolist()} is outside the environment bounds")
            if env.in_collision(p[None, :])[0]:
                raise ProblemError(nm, f"position {p.tolist()} is inside an obstacle")
        if not (np.isfinite(self.sensing_margin) and self.sensing_margin >= 0):
            raise ProblemError("sensing.margin_sigma",
                               f"must be a finite number >= 0, got {self.sensing_margin}")
        if self.chance_samples < 1:
            raise ProblemError("chance.samples", "must be at least 1")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "P0", P0)
        object.__setattr__(self, "Pt0", Pt0)
        object.__setattr__(self, "sample_low", lo)
        object.__setattr__(self, "sample_high", hi)
        object.__setattr__(self, "goal", Goal(state=g, region=goal.region,
                                              probability=goal.probability, max_cov=max_cov))

    # -- factories for the problem's "how" parts -------------------------------------------
    def make_chance(self):
        from bbt.plugins.chance import make_chance

        return make_chance(self.chance_method, self.environment, self.delta,
                           samples=self.chance_samples, seed=self.chance_seed)

    def make_goal_constraint(self):
        """The :class:`bbt.engine.goal.GoalConstraint` of this problem (inactive if none is set)."""
        from bbt.engine.goal import GoalConstraint

        return GoalConstraint(region=self.goal.region, probability=self.goal.probability,
                              max_cov=self.goal.max_cov, method=self.chance_method,
                              samples=self.chance_samples, seed=self.chance_seed,
                              position=tuple(self.model.position))

    def make_steering(self):
        import steering

        opts = dict(self.steering_options)
        opts.setdefault("model", self.model)
        opts.setdefault("Q", self.Q)
        opts.setdefault("R", self.R)
        return steering.get_backend(self.steering_backend, **opts)
