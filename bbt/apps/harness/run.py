"""The harness's one call into the planner: :func:`run_one` (and :func:`plan_one`).

Every front-end (``bbt compare``, ``bbt bench planners|scaling``,
``experiments/paper_figures.py``) plans through :func:`plan_one`, which loads the problem
with :func:`bbt.apps.config.load_problem` and plans with :func:`bbt.api.plan`; when the
request asks for a profile, the run executes under a :class:`bbt.engine.instrument.Profile`
(time per engine component and counters, from the engine's own instrumentation).
"""

from __future__ import annotations

from bbt.apps.harness import records as _records

__all__ = ["run_one", "plan_one", "termination_for"]


def termination_for(request, method):
    """The run's termination condition: the request's stop mode and budgets (each falling
    back to the problem file's), and with ``request.horizon`` the benchmark's rule "run
    until solved *and* ``horizon`` seconds have passed", capped by the time limit."""
    from bbt.base.termination import FirstSolution, SampleBudget, Timed

    if getattr(request, "horizon", None) is None:
        return None             # the planner's default with the request's parts
    cond = (Timed(request.horizon) & FirstSolution())
    time_limit = request.time_limit if request.time_limit is not None else method.time_limit
    if time_limit is not None:
        cond = cond | Timed(time_limit)
    samples = request.max_samples if request.max_samples is not None else method.max_samples
    if samples is not None:
        cond = cond | SampleBudget(samples)
    return cond


def plan_one(request, spec, seed: int, *, profile=None, termination=None):
    """Plan one ``(planner spec, seed)`` pair of ``request``; returns ``(result, problem)``.

    ``request`` is a :class:`bbt.apps.harness.benchmark.Request` (its ``config``,
    ``overrides``, ``time_limit``, ``max_samples`` and ``stop``), ``spec`` a
    :class:`bbt.apps.harness.benchmark.PlannerSpec` (``name``, ``params``).  ``profile``:
    a :class:`bbt.engine.instrument.Profile` to make active for the run; ``termination``
    replaces :func:`termination_for`'s condition.
    """
    import contextlib

    from bbt.api import plan
    from bbt.apps.config import load_problem
    from bbt.engine import instrument

    problem, pc = load_problem(request.config, list(request.overrides or []))
    ctx = instrument.profiling(profile) if profile is not None else contextlib.nullcontext()
    with ctx:
        termination = termination or termination_for(request, pc)
        parts = ({} if termination is not None else
                 {"stop": request.stop, "time_limit": request.time_limit,
                  "max_samples": request.max_samples})
        result = plan(problem, pc, planner=spec.name, seed=int(seed), termination=termination,
                      planner_params=dict(spec.params) if spec.params else None, **parts)
    return result, problem


def _profile_for(request):
    """A profile that snapshots the time shares at the first solution and at the end."""
    from bbt.engine.instrument import Profile

    marks: dict = {}
    holder: dict = {}

    def on_event(name, source, data):
        prof = holder["p"]
        if name == "solution" and "first" not in marks:
            marks["first"] = prof.snapshot(source.elapsed())
        elif name == "run_end":
            marks["run"] = prof.snapshot(source.elapsed())

    prof = Profile(on_event=on_event)
    holder["p"] = prof
    return prof, marks


def run_one(request, spec, seed: int, on_plan=None) -> dict:
    """Plan one ``(planner spec, seed)`` pair and return its record (a JSON-able dict, see
    :mod:`bbt.apps.harness.records`).

    A top-level function so that it can be shipped to Dask workers: the request and spec
    are small picklable dataclasses; the problem file is loaded where the run executes.
    ``on_plan(result)``, when given (in-process executors only), receives the
    :class:`bbt.engine.result.PlanResult` (e.g. to keep the path for a figure).

    Raises
    ------
    KeyboardInterrupt
        The run was interrupted: an incomplete run must not be recorded as finished.
    bbt.apps.config.ConfigError
        The problem file cannot be used.
    """
    profile = marks = None
    if getattr(request, "profile", False):
        profile, marks = _profile_for(request)
    result, problem = plan_one(request, spec, seed, profile=profile)
    if result.interrupted:
        raise KeyboardInterrupt
    rec = _records.from_result(result, problem, spec.label or spec.name, seed)
    if spec.label and spec.label != spec.name:
        rec["planner_name"] = spec.name
    if spec.params:
        rec["params"] = dict(spec.params)
    if profile is not None:
        rec["profile"] = {"seconds_first": marks.get("first"), "seconds_run": marks.get("run"),
                          "counters": dict(profile.counters), "calls": dict(profile.calls)}
    if on_plan is not None:
        on_plan(result)
    return rec
