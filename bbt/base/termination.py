"""Composable termination conditions, as OMPL's ``PlannerTerminationCondition``.

A condition is asked, between batched steps of the search, whether the planner should
stop; conditions combine with ``|`` (stop when any holds) and ``&`` (when all hold)::

    from bbt.base.termination import FirstSolution, SampleBudget, Timed
    result = planner.solve(Timed(10) | FirstSolution() | SampleBudget(2000))

The conditions read the planner's progress through :class:`SearchProgress` (elapsed time,
samples drawn, best cost, a lower bound on the optimal cost, the interrupt flag).

:class:`SampleBudget` is special: it does not stop the search, it stops *sampling*; the
search then ends by itself when its queues are empty (the paper's exhaustive search over
the final graph), unless another condition stops it first.  The CLI's ``--stop first |
time | exhaust`` are shorthands built by :func:`from_stop`.

Every run records *why* it ended (:attr:`PlanResult.stop_reason`): the ``reason`` of the
condition that fired, ``"exhausted"`` when the queues emptied with no sample left, or
``"interrupted"``.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

from bbt.base.errors import ParameterError

__all__ = ["SearchProgress", "TerminationCondition", "Timed", "SampleBudget",
           "FirstSolution", "CostThreshold", "CloseToOptimal", "Interrupted", "Never",
           "AnyOf", "AllOf", "from_stop", "STOP_MODES"]

#: The CLI's shorthands (``--stop``), see :func:`from_stop`.
STOP_MODES = ("first", "time", "exhaust")


@runtime_checkable
class SearchProgress(Protocol):
    """What a termination condition may read of a running planner."""

    interrupted: bool

    def elapsed(self) -> float: ...

    @property
    def samples(self) -> int: ...

    @property
    def best_cost(self) -> float | None: ...

    def cost_lower_bound(self) -> float | None: ...


def _number(value, what: str, ok, rule: str) -> float:
    """``value`` as a float if it is a real number satisfying ``ok``, else ParameterError."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and ok(value)):
        raise ParameterError(f"{what}: must be {rule}, got {value!r}")
    return float(value)


class TerminationCondition:
    """Base class: ``fired(progress)`` is the reason to stop now, or ``None``."""

    reason = "condition"

    def fired(self, progress: SearchProgress) -> str | None:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, progress: SearchProgress) -> bool:
        return self.fired(progress) is not None

    @property
    def sample_budget(self) -> int | None:
        """The number of samples after which no more are drawn (``None``: no cap)."""
        return None

    @property
    def time_limit(self) -> float | None:
        """The wall-clock cap, if the condition has one (for progress and reports)."""
        return None

    def __or__(self, other: TerminationCondition) -> AnyOf:
        return AnyOf(self, other)

    def __and__(self, other: TerminationCondition) -> AllOf:
        return AllOf(self, other)

    def describe(self) -> str:
        return self.reason


class Never(TerminationCondition):
    """Never fires (the search ends when its queues are empty)."""

    reason = "never"

    def fired(self, progress):
        return None


class Timed(TerminationCondition):
    """Stop after ``seconds`` of wall-clock time."""

    reason = "time_limit"

    def __init__(self, seconds: float) -> None:
        self.seconds = _number(seconds, "time_limit", lambda v: v > 0,
                               "a positive number of seconds")

    def fired(self, progress):
        return self.reason if progress.elapsed() >= self.seconds else None

    @property
    def time_limit(self):
        return self.seconds

    def describe(self):
        return f"time_limit {self.seconds:g} s"


class SampleBudget(TerminationCondition):
    """Draw at most ``samples`` samples; never stops the search by itself."""

    reason = "sample_budget"

    def __init__(self, samples: int) -> None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise ParameterError(f"max_samples: must be an integer >= 0, got {samples!r}")
        self.samples = int(samples)

    def fired(self, progress):
        return None

    @property
    def sample_budget(self):
        return self.samples

    def describe(self):
        return f"sample_budget {self.samples}"


class FirstSolution(TerminationCondition):
    """Stop as soon as a solution is found (OMPL's exact-solution condition)."""

    reason = "first_solution"

    def fired(self, progress):
        return self.reason if progress.best_cost is not None else None


class CostThreshold(TerminationCondition):
    """Stop once the best solution costs at most ``cost``."""

    reason = "cost_threshold"

    def __init__(self, cost: float) -> None:
        self.cost = _number(cost, "cost threshold", lambda v: True, "a finite number")

    def fired(self, progress):
        c = progress.best_cost
        return self.reason if c is not None and c <= self.cost else None

    def describe(self):
        return f"cost_threshold {self.cost:g}"


class CloseToOptimal(TerminationCondition):
    """Stop when the best cost is within ``rel_tol`` of a lower bound on the optimum.

    The paper's ``Terminate``: "the current solution is close to the optimal one".  The
    lower bound is the planner's :meth:`~SearchProgress.cost_lower_bound` (the cost of
    the best nominal connection from the start to the goal where the steering backend
    can bound it, e.g. the closed-form linear steering); where no bound is available the
    condition cannot fire, and the planner reports that when the run starts
    (:attr:`BeliefPlanner.warnings`).
    """

    reason = "close_to_optimal"

    def __init__(self, rel_tol: float = 0.05) -> None:
        self.rel_tol = _number(rel_tol, "close_to_optimal: rel_tol", lambda v: v >= 0,
                               "a number >= 0")

    def fired(self, progress):
        c = progress.best_cost
        if c is None:
            return None
        lb = progress.cost_lower_bound()
        if lb is None:
            return None
        return self.reason if c <= (1.0 + self.rel_tol) * lb else None

    def describe(self):
        return f"close_to_optimal {self.rel_tol:g}"


class Interrupted(TerminationCondition):
    """Stop when the planner was interrupted (Ctrl-C); always part of a run's condition."""

    reason = "interrupted"

    def fired(self, progress):
        return self.reason if progress.interrupted else None


class AnyOf(TerminationCondition):
    """Stop when any of the conditions holds (``a | b``)."""

    def __init__(self, *conditions: TerminationCondition) -> None:
        flat: list[TerminationCondition] = []
        for c in conditions:
            if not isinstance(c, TerminationCondition):
                raise ParameterError(f"not a termination condition: {c!r}")
            flat.extend(c.conditions if isinstance(c, AnyOf) else (c,))
        self.conditions = tuple(flat)

    def fired(self, progress):
        for c in self.conditions:
            r = c.fired(progress)
            if r is not None:
                return r
        return None

    @property
    def sample_budget(self):
        budgets = [b for c in self.conditions if (b := c.sample_budget) is not None]
        return min(budgets) if budgets else None

    @property
    def time_limit(self):
        limits = [t for c in self.conditions if (t := c.time_limit) is not None]
        return min(limits) if limits else None

    def describe(self):
        return " | ".join(c.describe() for c in self.conditions)


class AllOf(TerminationCondition):
    """Stop when all of the conditions hold (``a & b``)."""

    def __init__(self, *conditions: TerminationCondition) -> None:
        for c in conditions:
            if not isinstance(c, TerminationCondition):
                raise ParameterError(f"not a termination condition: {c!r}")
        self.conditions = tuple(conditions)

    def fired(self, progress):
        reasons = []
        for c in self.conditions:
            r = c.fired(progress)
            if r is None:
                return None
            reasons.append(r)
        return "+".join(reasons)

    @property
    def sample_budget(self):
        budgets = [c.sample_budget for c in self.conditions]
        return max(budgets) if budgets and all(b is not None for b in budgets) else None

    def describe(self):
        return " & ".join(f"({c.describe()})" for c in self.conditions)


def from_stop(stop: str = "first", time_limit: float | None = None,
              max_samples: int | None = None, *,
              require_budget: bool = True) -> TerminationCondition:
    """The CLI's ``--stop`` shorthand as a condition.

    ``"first"``: the first solution, or the time limit, or the sample budget with empty
    queues; ``"time"``: run until ``time_limit`` (required); ``"exhaust"``: draw
    ``max_samples`` (required) and search until both queues are empty.  ``time_limit``
    and ``max_samples`` apply in every mode when set.  ``require_budget=False`` lets
    ``"exhaust"`` go without a sample budget (its caller supplies one, or a time limit ends
    the run).
    """
    if stop not in STOP_MODES:
        raise ParameterError(f"stop: must be one of {' | '.join(STOP_MODES)}, got {stop!r}")
    if stop == "time" and time_limit is None:
        raise ParameterError("stop = 'time' needs a time limit (planner.time_limit or "
                             "--time-limit)")
    if stop == "exhaust" and max_samples is None and require_budget:
        raise ParameterError("stop = 'exhaust' needs a sample budget (planner.max_samples "
                             "or --samples)")
    parts: list[TerminationCondition] = []
    if stop == "first":
        parts.append(FirstSolution())
    if time_limit is not None:
        parts.append(Timed(time_limit))
    if max_samples is not None:
        parts.append(SampleBudget(max_samples))
    return AnyOf(*parts) if parts else Never()
