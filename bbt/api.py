"""High-level entry points: load a problem file, plan a problem with a method."""

from __future__ import annotations

from bbt.base.errors import ArgumentError
from bbt.base.method import Method
from bbt.base.termination import TerminationCondition

__all__ = ["plan", "load"]


def load(path, overrides: list[str] | None = None):
    """Read and validate a problem file: ``(Problem, Method)`` (see :mod:`bbt.apps.config`)."""
    from bbt.apps.config import load_problem

    return load_problem(path, overrides)


def plan(problem, method: Method | None = None, *, planner: str | None = None, seed: int = 0,
         termination: TerminationCondition | None = None, stop: str | None = None,
         time_limit: float | None = None, max_samples: int | None = None,
         planner_params: dict | None = None, progress=None, **params):
    """Plan ``problem`` and return a :class:`bbt.engine.result.PlanResult`.

    Parameters
    ----------
    problem : bbt.base.problem.Problem
        What to plan.
    method : bbt.base.method.Method, optional
        How (the problem file's ``[planner]``, ``[steering]``, ``[chance]``,
        ``[controller]``); default ``Method()``.
    planner : str, optional
        A registered planner name overriding ``method.planner``.
    seed : int
        Sampling seed; the same seed gives every planner the same samples.
    termination : TerminationCondition, optional
        When to stop; default: the method's ``stop`` / ``time_limit`` / ``max_samples``,
        each overridden by the keyword of the same name.
    planner_params, **params
        Planner parameters overriding ``method.planner_params`` (checked against the
        planner's declaration).
    progress : callable, optional
        Called with a dict of counters (elapsed_s, samples, vertices, belief_nodes,
        propagations, best_cost) after every batch (BBT) or sample (RRBT).
    """
    if method is None:
        method = Method()
    elif not isinstance(method, Method):
        raise ArgumentError(f"method must be a bbt.Method, got {type(method).__name__}")
    if planner is not None:
        method = method.replace(planner=planner)
    if termination is not None and (stop is not None or time_limit is not None
                                    or max_samples is not None):
        raise ArgumentError("give either termination or stop/time_limit/max_samples")
    pl = method.make_planner(problem, seed=seed, progress=progress,
                             **{**(planner_params or {}), **params})
    if termination is None:
        termination = pl.default_termination(stop, time_limit, max_samples)
    return pl.solve(termination)
