"""High-level entry points: plan a problem (file or object) with a named planner."""

from __future__ import annotations

from bbt.plugins.planners import PlannerSettings, Termination, get_planner

__all__ = ["plan", "settings_from_config", "termination_from_config"]


def settings_from_config(pc) -> PlannerSettings:
    return PlannerSettings(
        batch_size=pc.batch_size, rounds_per_batch=pc.rounds_per_batch, gamma=pc.gamma,
        max_radius=pc.max_radius, max_neighbors=pc.max_neighbors, epsilon=pc.epsilon,
        chunk=pc.chunk, reexpand=pc.reexpand, order=pc.order,
        metric_weights=pc.metric_weights, informed_sampling=pc.informed_sampling,
    )


def termination_from_config(pc, *, stop=None, time_limit=None, max_samples=None) -> Termination:
    return Termination(
        stop=stop or pc.stop,
        time_limit=time_limit if time_limit is not None else pc.time_limit,
        max_samples=max_samples if max_samples is not None else pc.max_samples,
    )


def plan(problem, planner_config=None, *, planner: str | None = None, seed: int = 0,
         stop: str | None = None, time_limit: float | None = None,
         max_samples: int | None = None, settings: PlannerSettings | None = None,
         progress=None, planner_params: dict | None = None):
    """Plan ``problem`` and return a :class:`bbt.engine.result.PlanResult`.

    ``planner_config`` is the file's ``[planner]`` table (a :class:`PlannerConfig`); the
    keyword arguments override it.  ``progress``, if given, is called with a dict of
    counters (elapsed_s, samples, vertices, belief_nodes, propagations, best_cost) after
    every batch (BBT) or sample (RRBT).  ``planner_params`` are passed to the planner
    class's constructor as keyword arguments (e.g. the informed planner's ``contour``).
    """
    from bbt.apps.config import PlannerConfig

    pc = planner_config or PlannerConfig()
    cls = get_planner(planner or pc.name)
    term = termination_from_config(pc, stop=stop, time_limit=time_limit, max_samples=max_samples)
    pl = cls(problem, seed=seed, termination=term, settings=settings or settings_from_config(pc),
             progress=progress, **(planner_params or {}))
    return pl.solve()
