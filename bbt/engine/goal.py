r"""Goal constraints on the final belief: arrive inside a region with a required probability,
and/or under a terminal covariance bound.

The mean still ends at the goal state.  A goal belief node counts as a solution only when

* ``region`` and ``probability`` are given: :math:`P(p_N \in \text{region}) \ge` ``probability``
  for the position marginal ``p_N ~ N(x_goal[pos], P_N[pos, pos])``, evaluated with the same
  method as the chance constraints: ``monte_carlo`` (fraction of the fixed common random
  draws that land inside the region) or ``gaussian_bound`` (for a convex region
  ``{a_j p <= b_j}``, the lower bound ``1 - sum_j Phi((a_j mu - b_j) / sigma_j)``, by Boole's
  inequality, so a goal accepted by it is accepted with at least the required probability);
* ``max_cov`` is given: ``P_N <= max_cov`` in the Loewner order.

Both conditions only restrict which goal nodes are solutions; they never change how beliefs
are propagated or compared, so cost-to-go heuristics stay admissible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.special import ndtr

from bbt.engine.geometry import convex_halfplanes

__all__ = ["GoalConstraint", "goal_constraint"]


def goal_constraint(problem, method) -> GoalConstraint:
    """The :class:`GoalConstraint` of ``problem`` evaluated as ``method``'s chance
    evaluator does (inactive if the goal has no conditions).

    The analytic bound needs a convex region (a rule of the evaluator, so it is checked
    here, where the evaluator is known; the goal's own rules are checked by the Problem).
    Other evaluators than ``gaussian_bound`` are matched by a Monte Carlo estimate with
    the method's ``samples`` and ``seed`` where it sets them.
    """
    from bbt.base.errors import ProblemError
    from bbt.base.registry import CHANCE

    goal = problem.goal
    analytic = method.chance == "gaussian_bound"
    if analytic and goal.region is not None and not _is_polyhedron(goal.region) and not \
            goal.region.equals(goal.region.convex_hull):
        raise ProblemError("goal.region", "must be convex with chance.method = "
                           "'gaussian_bound'")
    mc = CHANCE.validate("monte_carlo", {k: v for k, v in method.chance_params.items()
                                         if k in CHANCE.params("monte_carlo")})
    samples = mc["samples"]
    if samples is None:     # resolve the allowed shortfall 1 - probability ten times over
        miss = 1.0 - goal.probability if goal.probability is not None else 0.1
        samples = min(max(1000, math.ceil(10.0 / miss)), 200_000)
    return GoalConstraint(region=goal.region, probability=goal.probability,
                          max_cov=goal.max_cov,
                          method="gaussian_bound" if analytic else "monte_carlo",
                          samples=samples, seed=mc["seed"],
                          position=tuple(problem.model.position))


def _is_polyhedron(region) -> bool:
    """A 3-D region (:class:`bbt.engine.environment3d.Polyhedron`, convex by construction)."""
    from bbt.engine.environment3d import Polyhedron

    return isinstance(region, Polyhedron)


@dataclass(frozen=True, eq=False)
class GoalConstraint:
    """Conditions a goal belief must meet (see module docstring).

    Built from a validated goal (:func:`goal_constraint`):
    the rules on ``region``, ``probability`` and ``max_cov`` are checked once, by
    :class:`bbt.base.problem.Problem`, not again here.
    """

    region: object | None = None          # shapely Polygon
    probability: float | None = None
    max_cov: np.ndarray | None = None
    method: str = "monte_carlo"
    samples: int = 1000
    seed: int = 0
    position: tuple[int, ...] = (0, 1)

    def __post_init__(self) -> None:
        z = np.random.default_rng(self.seed + 7919).standard_normal(
            (self.samples, len(self.position)))
        object.__setattr__(self, "_z", z)
        if self.region is not None and _is_polyhedron(self.region):
            object.__setattr__(self, "_hp", (self.region.a, self.region.b))
        elif self.region is not None:
            object.__setattr__(self, "_hp", convex_halfplanes(self.region))
            shapely.prepare(self.region)

    @property
    def active(self) -> bool:
        return self.region is not None or self.max_cov is not None

    def probability_inside(self, mean: np.ndarray, P: np.ndarray) -> float:
        """P(position in region) for the final belief (estimate or lower bound)."""
        pos = list(self.position)
        mu = np.asarray(mean, float)[pos]
        S = np.asarray(P, float)[np.ix_(pos, pos)]
        if self.method == "gaussian_bound":
            a, b = self._hp
            sig = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", a, S, a), 0.0))
            t = a @ mu - b
            with np.errstate(divide="ignore", invalid="ignore"):
                out = np.where(sig > 0, ndtr(t / np.where(sig > 0, sig, 1.0)),
                               (t > 0).astype(float))
            return float(max(0.0, 1.0 - out.sum()))
        w, V = np.linalg.eigh(0.5 * (S + S.T))
        L = V * np.sqrt(np.clip(w, 0, None))
        pts = mu + self._z @ L.T
        if _is_polyhedron(self.region):
            tol = 1e-12 * max(1.0, float(np.abs(mu).max()))
            return float(np.mean(self.region.contains(pts, tol)))
        return float(np.mean(shapely.contains_xy(self.region, pts[:, 0], pts[:, 1])
                             | shapely.intersects_xy(self.region.boundary, pts[:, 0],
                                                     pts[:, 1])))

    def check(self, mean: np.ndarray, P: np.ndarray) -> tuple[bool, float | None]:
        """(meets all goal conditions, probability inside the region or None)."""
        prob = None
        ok = True
        if self.region is not None:
            prob = self.probability_inside(mean, P)
            ok = prob >= self.probability
        if ok and self.max_cov is not None:
            D = self.max_cov - np.asarray(P, float)
            scale = max(float(np.abs(np.diag(self.max_cov)).max()), 1e-300)
            ok = bool(np.linalg.eigvalsh(0.5 * (D + D.T))[0] >= -1e-10 * scale)
        return ok, prob
