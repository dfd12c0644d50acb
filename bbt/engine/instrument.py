"""Engine instrumentation: time per component, counters and events, off by default.

The engine calls this module at its component boundaries:

* :func:`timed` decorates the component methods (a static decorator, applied where the
  method is defined): ``steering`` (``Graph.steer_many``: Connect, ObstacleFree, edge
  data), ``propagation`` (``Propagator.batch``: the covariance recursion), ``chance``
  (``Propagator.chance_probabilities``), ``nearest`` (``NearestNeighbors.add/nearest/
  within``), ``sampling`` (``Sampler.__call__``) and ``append_belief``
  (``BeliefTree.append_batch``, AppendBelief with dominance).
* :func:`event` is called at ``"start"`` (the planner's clock starts), ``"batch_start"`` /
  ``"batch_end"`` (an RRG-D batch of the graph), ``"report"`` (after each batch / sample,
  with the planner), ``"solution"`` (an improved goal node was accepted, with the planner)
  and ``"run_end"`` (the search loop ended, with the planner).
* :func:`count` adds to named counters (``propagations``, ``propagated_steps``,
  ``connect_calls``, ``chance_steps``).

A benchmark's own stop rule is a termination condition (:mod:`bbt.base.termination`),
not a hook here.

Nothing is recorded unless a :class:`Profile` is active (``with profiling(Profile()):``);
then every call costs a global lookup and a ``None`` test (measured in
``experiments/RESULTS_PERFORMANCE.md`` / the harness report).  Time is *exclusive*: a timed
call inside another (chance inside propagation) is charged to the inner category only.
Profiles are per process and not thread-safe (one planning run at a time per process, as
the harness runs them).
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections import Counter
from collections.abc import Callable

__all__ = ["CATEGORIES", "Profile", "profiling", "active", "timed", "timer", "event",
           "count"]

#: Timed categories, in the order the benchmark reports them.
CATEGORIES = ("steering", "propagation", "chance", "nearest", "sampling", "append_belief")

_active: Profile | None = None
_NULL = contextlib.nullcontext()
_clock = time.perf_counter


class _Timer:
    __slots__ = ("profile", "category", "t0", "child")

    def __init__(self, profile: Profile, category: str) -> None:
        self.profile = profile
        self.category = category

    def __enter__(self):
        self.child = 0.0
        self.profile._stack.append(self)
        self.t0 = _clock()
        return self

    def __exit__(self, *exc) -> None:
        dt = _clock() - self.t0
        p = self.profile
        p._stack.pop()
        p.seconds[self.category] = p.seconds.get(self.category, 0.0) + dt - self.child
        p.calls[self.category] = p.calls.get(self.category, 0) + 1
        if p._stack:
            p._stack[-1].child += dt


class Profile:
    """Exclusive seconds and call counts per category, counters, and event listeners.

    Parameters
    ----------
    on_event : callable, optional
        ``on_event(name, source, data)`` for every engine event (see the module docstring).
    """

    def __init__(self, on_event: Callable | None = None) -> None:
        self.on_event = on_event
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.counters: Counter = Counter()
        self._stack: list[_Timer] = []

    def reset(self) -> None:
        """Forget what was recorded (the ``"start"`` event does this)."""
        self.seconds.clear()
        self.calls.clear()
        self.counters.clear()

    def timer(self, category: str) -> _Timer:
        return _Timer(self, category)

    def snapshot(self, total: float) -> dict:
        """Seconds per category of a run that has lasted ``total`` seconds so far;
        ``other`` is the rest (queues, the planners' loops, bookkeeping)."""
        s = {c: float(self.seconds.get(c, 0.0)) for c in CATEGORIES}
        for c, v in self.seconds.items():
            s.setdefault(c, float(v))
        s["other"] = max(float(total) - sum(s.values()), 0.0)
        s["total"] = float(total)
        s["timed_calls"] = int(sum(self.calls.values()))
        return s

    def _event(self, name: str, source, data: dict) -> None:
        if name == "start":
            self.reset()
        if self.on_event is not None:
            self.on_event(name, source, data)


@contextlib.contextmanager
def profiling(profile: Profile):
    """Make ``profile`` the active one for the duration of the ``with`` block."""
    global _active
    previous, _active = _active, profile
    try:
        yield profile
    finally:
        _active = previous


def active() -> Profile | None:
    """The active profile, or ``None`` (instrumentation off)."""
    return _active


def timer(category: str):
    """A context manager charging its block to ``category`` (a no-op when off)."""
    p = _active
    return _NULL if p is None else _Timer(p, category)


def timed(category: str):
    """Decorator: charge every call of the function to ``category`` when a profile is on."""
    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            p = _active
            if p is None:
                return fn(*args, **kwargs)
            with _Timer(p, category):
                return fn(*args, **kwargs)

        return wrapper

    return deco


def event(name: str, source=None, **data) -> None:
    """Tell the active profile about an engine event (a no-op when off)."""
    p = _active
    if p is not None:
        p._event(name, source, data)


def count(name: str, n: int = 1) -> None:
    """Add ``n`` to the active profile's counter ``name`` (a no-op when off)."""
    p = _active
    if p is not None:
        p.counters[name] += n
