r"""Defaults derived from the problem, never from constants that suit one map.

A parameter declared with ``default=None`` and a ``derived=`` rule (see ``bbt plugins``) is
computed here from the problem's own scale when the problem file does not set it; a value
the file (or ``--set``, or Python) sets always wins.  Every value a run uses is recorded
with where it came from (:attr:`BeliefPlanner.provenance`, printed by ``bbt plan -v`` and
written to the ``--json`` document as ``settings``).

The scale (:class:`ProblemScale`) is measured once per problem:

* the sampled dimensions ``d`` (coordinates with ``high > low``) and the sampling box's
  side lengths in the nearest-neighbour metric (angles wrap, so their side is at most
  ``2 pi``);
* the free fraction of the box, estimated by 2000 deterministic samples (seed 0) of
  :meth:`Environment.in_collision` -- the measure of the free space ``mu(X_free)`` is the
  box's measure times that fraction;
* a covariance scale ``s``: the largest position variance of the start covariance, or of
  the process noise accumulated over a typical edge (:data:`STEPS_PER_EDGE` steps),
  whichever is larger.

The rules (Karaman & Frazzoli 2011 for the RRG; OMPL for the range):

* ``gamma`` = 1.5 ``gamma*``, with ``gamma* = 2 (1 + 1/d)^(1/d) (mu(X_free) / zeta_d)^(1/d)``
  (``zeta_d`` the volume of the unit ball in ``d`` dimensions): above the RRG's
  asymptotic-optimality threshold;
* ``max_radius`` = 0.2 x the diagonal of the sampling box (OMPL derives a planner's range
  as a fraction of the space's maximum extent);
* ``max_neighbors`` = ``k_RRG(n) = ceil(e (1 + 1/d) log n)``, growing with the graph;
* ``epsilon`` = :data:`RELATIVE_EPSILON` x ``s``: the partial order's tolerance relative to
  the covariances of the problem (the same on a 1 m and a 100 m map), and ``epsilon_rel``
  = :data:`ORDER_TOLERANCE` of each compared pair's largest variance;
* the sample budget: unlimited when a time limit is given, else ``1000 d``;
* steering backends and chance evaluators derive their own (``derive_defaults``), e.g. the
  closed-form steering picks ``time_weight`` so that a rest-to-rest edge across the near
  radius takes :data:`STEPS_PER_EDGE` steps, and the Monte Carlo evaluator uses
  ``max(1000, 10 / delta)`` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ProblemScale", "problem_scale", "STEPS_PER_EDGE", "RELATIVE_EPSILON",
           "ORDER_TOLERANCE",
           "rrg_gamma", "k_rrg", "derive_planner", "derive_plugin", "default_max_samples"]

#: The nominal number of time steps of an edge across the near radius (a resolution, not a
#: scale: the chance constraint is checked at every step).
STEPS_PER_EDGE = 20

#: The partial order's absolute tolerance as a fraction of the problem's covariance scale.
RELATIVE_EPSILON = 4e-3

#: The partial order's relative tolerance: covariances that differ by less than this fraction
#: of the pair's largest variance (about 5 % in standard deviation) count as equal.  Such a
#: difference changes a Gaussian tail probability at delta = 0.05 by about 17 %, about the
#: relative standard error of the Monte Carlo chance evaluator at its default sample count
#: (14 %): finer distinctions are below what the chance check itself resolves, and keeping
#: them lets the per-vertex sets grow without bound where every route gives a slightly
#: different covariance (``experiments/results/ORDER_TOLERANCE.md``).
ORDER_TOLERANCE = 0.1

_FREE_SAMPLES = 2000
_PASSAGE_CELLS = 10_000


@dataclass(frozen=True)
class ProblemScale:
    """The numbers the derived defaults are computed from (see the module docstring)."""

    dims: int                     # sampled dimensions d
    sides: tuple                  # side lengths of the sampled box in the metric
    diagonal: float               # its diagonal
    free_fraction: float          # estimated fraction of the box that is free
    free_measure: float           # mu(X_free)
    cov_scale: float              # s, a variance
    dt: float
    delta: float
    near_radius: float | None = None      # max_radius once known (for the steering)
    obstacles: int = 0                    # number of obstacles on the map
    passage: float | None = None          # width of the narrowest gap on the widest route
    passage_rule: str = "the widest route's narrowest gap"   # what ``passage`` measures
    steps_per_edge: int = STEPS_PER_EDGE



def problem_scale(problem, metric_weights=None, passages: bool = False) -> ProblemScale:
    """Measure ``problem``'s scale (deterministic); with ``passages``, also the width of the
    narrowest gap on the widest route from start to goal (a coarse grid or voxel grid,
    :func:`bbt.engine.passages.bottleneck_clearance`; maps with obstacles only)."""
    model = problem.model
    lo, hi = problem.sample_low, problem.sample_high
    w = np.ones(model.n) if metric_weights is None else np.asarray(metric_weights, float)
    span = np.abs(hi - lo) * w
    for i in model.angle_indices:
        span[i] = min(span[i], 2.0 * math.pi * w[i])
    sampled = hi > lo
    sides = tuple(float(s) for s in span[sampled])
    d = max(len(sides), 1)
    pos = list(model.position)
    rng = np.random.default_rng(0)
    pts = lo[pos] + (hi[pos] - lo[pos]) * rng.random((_FREE_SAMPLES, len(pos)))
    free = 1.0 - float(np.mean(problem.environment.in_collision(pts)))
    measure = float(np.prod(sides)) * max(free, 1.0 / _FREE_SAMPLES) if sides else 1.0
    P0 = np.asarray(problem.P0, float)[np.ix_(pos, pos)]
    GG = (model.G @ model.G.T)[np.ix_(pos, pos)]
    s = max(float(np.linalg.eigvalsh(P0)[-1]),
            float(np.linalg.eigvalsh(GG)[-1]) * STEPS_PER_EDGE)
    if not s > 0:
        s = 1e-12
    return ProblemScale(dims=d, sides=sides, diagonal=float(np.linalg.norm(sides)),
                        free_fraction=free, free_measure=measure, cov_scale=s,
                        dt=float(model.dt), delta=float(problem.delta),
                        obstacles=len(problem.environment.obstacles),
                        **(_passage(problem) if passages else {}))


def _passage(problem) -> dict:
    """``passage`` and ``passage_rule`` of :class:`ProblemScale`.  For a robot with a
    footprint the gap is measured on the workspace map and the footprint's least width
    taken from it: what is left to the robot facing through the gap (its circumscribed
    disc, which the map's bare positions stand for, may not pass a door the robot passes
    turned along it)."""
    env = problem.environment
    pos = list(problem.model.position)
    if not env.obstacles or len(pos) != np.asarray(env.bounds).shape[0]:
        return {}
    from bbt.engine.passages import bottleneck_clearance

    fp = getattr(env, "footprint", None)
    ws = env if fp is None else env.workspace
    b = bottleneck_clearance(ws, problem.x0[pos], problem.goal.state[pos],
                             max_cells=_PASSAGE_CELLS)
    if b is None:
        return {"passage": None}
    if fp is None:
        return {"passage": 2.0 * b}
    return {"passage": max(2.0 * b - fp.min_width, 0.0),
            "passage_rule": f"the room the widest route's narrowest gap leaves the "
                            f"footprint (least width {fp.min_width:.3g}) facing through it"}


#: The bridge test's share of the samples and its offset relative to the near radius.
BRIDGE_FRACTION = 1.0 / 3.0
BRIDGE_STD = 0.5
#: The bridge is used when the widest route's narrowest gap is below this x max_radius.
BRIDGE_PASSAGE = 0.5


def rrg_gamma(d: int, free_measure: float) -> float:
    """Karaman & Frazzoli's ``gamma*_RRG = 2 (1 + 1/d)^(1/d) (mu(X_free) / zeta_d)^(1/d)``."""
    zeta = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
    return 2.0 * (1.0 + 1.0 / d) ** (1.0 / d) * (free_measure / zeta) ** (1.0 / d)


def k_rrg(n: int, d: int) -> int:
    """``k_RRG(n) = ceil(e (1 + 1/d) log n)``, at least 2."""
    return max(2, math.ceil(math.e * (1.0 + 1.0 / d) * math.log(max(n, 2))))


def derive_planner(settings: dict, scale: ProblemScale, given=()) -> dict[str, tuple]:
    """Values (with their rule) for the engine parameters left unset in ``settings``
    (``given``: the keys the user set)."""
    out = {}
    if "epsilon_rel" in settings and settings["epsilon_rel"] is None:
        if "epsilon" in given:
            out["epsilon_rel"] = (0.0, "0: planner.epsilon is set (an absolute tolerance)")
        else:
            out["epsilon_rel"] = (ORDER_TOLERANCE, f"{ORDER_TOLERANCE:g} of the pair's "
                                                   "largest variance")
    if settings.get("gamma") is None:
        g = 1.5 * rrg_gamma(scale.dims, scale.free_measure)
        out["gamma"] = (g, f"1.5 gamma*_RRG (d = {scale.dims}, mu(X_free) = "
                           f"{scale.free_measure:.4g}, free fraction {scale.free_fraction:.2f})")
    if settings.get("max_radius") is None:
        out["max_radius"] = (0.2 * scale.diagonal,
                             f"0.2 x the sampling box's diagonal {scale.diagonal:.4g}")
    if "bridge" in settings and settings["bridge"] is None:
        r = settings.get("max_radius") or out["max_radius"][0]
        w = scale.passage
        if not scale.obstacles:
            out["bridge"] = (0.0, "0: the map has no obstacles")
        elif w is None:
            out["bridge"] = (0.0, "0: no narrow passage measured (no grid route from the "
                                  "start to the goal)")
        elif w < BRIDGE_PASSAGE * r:
            out["bridge"] = (BRIDGE_FRACTION, f"{BRIDGE_FRACTION:.3g}: {scale.passage_rule} "
                             f"is {w:.3g}, under {BRIDGE_PASSAGE:g} x the near radius {r:.3g}")
        else:
            out["bridge"] = (0.0, f"0: {scale.passage_rule} is {w:.3g}, at least "
                             f"{BRIDGE_PASSAGE:g} x the near radius {r:.3g}")
    if "bridge_std" in settings and settings["bridge_std"] is None:
        r = settings.get("max_radius") or out["max_radius"][0]
        out["bridge_std"] = (BRIDGE_STD * r, f"{BRIDGE_STD:g} x max_radius {r:.4g}")
    if settings.get("epsilon") is None:
        out["epsilon"] = (RELATIVE_EPSILON * scale.cov_scale,
                          f"{RELATIVE_EPSILON:g} x the covariance scale {scale.cov_scale:.4g}")
    if "max_neighbors" in settings and settings["max_neighbors"] is None:
        out["max_neighbors"] = (None, f"k_RRG(n) = ceil(e (1 + 1/{scale.dims}) log n)")
    return out


def derive_plugin(cls, given: dict, scale: ProblemScale, context: dict) -> dict[str, tuple]:
    """The plugin's own derived defaults for the parameters ``given`` leaves unset."""
    derive = getattr(cls, "derive_defaults", None)
    if derive is None:
        return {}
    return {k: v for k, v in derive(scale, context).items() if given.get(k) is None}


def default_max_samples(time_limit: float | None, scale: ProblemScale) -> tuple:
    """The sample budget when none is set: none with a time limit, else ``1000 d``."""
    if time_limit is not None:
        return None, "none: the time limit bounds the run"
    return 1000 * scale.dims, f"1000 x {scale.dims} sampled dimensions (no time limit set)"
