"""The planning problem: *what* to plan, kept apart from *how* (:mod:`bbt.base.method`).

A :class:`Problem` bundles the model, the environment (obstacles, information regions and
their sensing), the start belief ``(x0, P0, P~0)``, the goal, the chance constraint's
bound ``delta`` and the sampling box.  How it is planned -- the planner, the steering
backend, the chance evaluator, their parameters and the controller weights -- is a
:class:`bbt.base.method.Method` beside it, as rockit keeps ``ocp`` apart from
``ocp.method(...)`` and ``ocp.solver(...)``.

It validates everything it is given (shapes, symmetric PSD covariances, ``0 < delta < 1``,
finite numbers, start and goal free) and raises :class:`ProblemError` naming the
offending field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bbt.base.errors import ProblemError

__all__ = ["ProblemError", "Goal", "Problem", "check_covariance", "a_matrix"]


def a_matrix(n: int, m: int | None = None) -> str:
    """``"a 2x2"`` / ``"an 8x8"``: the shape with the article it is read with."""
    m = n if m is None else m
    s = str(n)
    an = s.startswith("8") or s in ("11", "18")
    return f"{'an' if an else 'a'} {n}x{m}"


def check_covariance(name: str, M: np.ndarray, n: int, *, definite: bool = False) -> np.ndarray:
    """Validate an ``n x n`` symmetric positive semidefinite (or definite) matrix."""
    M = np.asarray(M, dtype=float)
    if M.shape != (n, n):
        raise ProblemError(name, f"expected {a_matrix(n)} matrix, got shape {M.shape}")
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
    sensing_margin: float = 1.0
    source: str = "<python>"
    # the measurement model (a SENSORS plugin, bbt.engine.sensing); None: the environment's
    # information regions (gps_regions) with the model's C, as before
    sensor: Any = None

    def __post_init__(self) -> None:
        n = self.model.n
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
            gp = g[list(self.model.position)]
            if hasattr(goal.region, "contains") and len(gp) == 3:    # a 3-D Polyhedron
                inside = bool(goal.region.contains(gp, 1e-12 * max(1.0, np.abs(gp).max())))
            else:
                import shapely

                inside = bool(shapely.intersects_xy(goal.region, gp[0], gp[1]))
            if not inside:
                raise ProblemError("goal.region", "does not contain the goal position "
                                   f"{[float(v) for v in gp]}")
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
        env = self.environment
        pos = list(self.model.position)
        footprint = getattr(env, "footprint", None)
        if footprint is not None and not (0 <= footprint.heading < n):
            raise ProblemError("robot.heading", f"state index {footprint.heading} is out of "
                               f"range for a model with {n} states")
        for nm, x in (("start.state", x0), ("goal.state", g)):
            p = x[pos]
            bnd = np.asarray(env.bounds if footprint is None else env.workspace.bounds,
                             dtype=float)
            if not bool(np.all((bnd[:, 0] <= p) & (p <= bnd[:, 1]))):
                if env.robot_radius > 0:
                    raise ProblemError(nm, f"position {p.tolist()}: the robot (radius "
                                       f"{env.robot_radius:g}) does not fit inside the bounds "
                                       "there")
                raise ProblemError(nm, f"position {p.tolist()} is outside the environment bounds")
            if footprint is not None:
                pose = x[[*pos, footprint.heading]]
                if env.in_collision(pose[None, :])[0]:
                    raise ProblemError(nm, f"pose {pose.tolist()}: the robot's footprint "
                                       "overlaps an obstacle or leaves the bounds there")
                continue
            if env.in_collision(p[None, :])[0]:
                r = env.robot_radius
                where = (f"the robot (radius {r:g}) overlaps an obstacle or the bounds there"
                         if r > 0 else "inside an obstacle")
                raise ProblemError(nm, f"position {p.tolist()} is {where}")
        if not (np.isfinite(self.sensing_margin) and self.sensing_margin >= 0):
            raise ProblemError("sensing.margin_sigma",
                               f"must be a finite number >= 0, got {self.sensing_margin}")
        if self.sensor is not None and not getattr(self.sensor, "uses_environment", False):
            for member in ("ny", "jacobian", "noise_std", "availability", "constant"):
                if not hasattr(self.sensor, member):
                    raise ProblemError("sensing", f"the sensor {self.sensor!r} has no "
                                                  f"{member!r} (see bbt.engine.sensing)")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "P0", P0)
        object.__setattr__(self, "Pt0", Pt0)
        object.__setattr__(self, "sample_low", lo)
        object.__setattr__(self, "sample_high", hi)
        object.__setattr__(self, "goal", Goal(state=g, region=goal.region,
                                              probability=goal.probability, max_cov=max_cov))
