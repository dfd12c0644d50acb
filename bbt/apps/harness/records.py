"""One record per planning run: the format every harness front-end reads and writes.

A record is a plain JSON-able dict (typed by :class:`Record`), written to
``runs/{label}-seed{seed}.json`` the moment its run finishes (atomically).  The keys are
those ``bbt compare`` has always written (so existing sweep folders stay readable and
resumable), plus, when the run was profiled, ``profile`` (time per engine component at the
first solution and at the end of the run, engine counters; see
:mod:`bbt.engine.instrument`), and for a run that failed ``status = "failed"`` with
``error`` (the reason) and ``attempts``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict

from bbt.apps.files import atomic_write

__all__ = ["Record", "CSV_COLUMNS", "FAILED", "from_result", "failed_record", "dumps",
           "loads", "save", "load", "run_filename"]

FAILED = "failed"

#: Columns of ``runs.csv`` (in this order).
CSV_COLUMNS = ("planner", "seed", "status", "first_solution_time_s",
               "first_solution_propagations", "best_cost", "propagations", "samples",
               "vertices", "belief_nodes", "elapsed_s")


class Record(TypedDict, total=False):
    """One planning run.  ``None`` means "no value" (no solution, or not measured)."""

    planner: str                    # the planner's label in the sweep (default: its name)
    seed: int
    status: str                     # "solved" | "no_solution" | "failed"
    first_solution_time_s: float | None
    first_solution_propagations: int | None
    best_cost: float | None
    propagations: int
    samples: int
    vertices: int
    belief_nodes: int
    elapsed_s: float
    trace: list                     # [[t, cost], ...]: every improvement, in time order
    problem: str
    edges: int
    note: str
    max_collision_probability: float | None
    key: dict                       # the sweep's settings (see compare.sweep_key)
    config: str                     # the problem file the run used (absolute)
    planner_name: str               # registry name, when the label differs
    params: dict                    # planner parameters, when given
    profile: dict                   # seconds_first, seconds_run, counters, calls
    error: str                      # failed runs: the reason
    attempts: int                   # failed runs: how many times it was tried


def _opt(x, kind):
    return None if x is None else kind(x)


def from_result(result, problem, label: str, seed: int) -> Record:
    """The record of a :class:`bbt.engine.result.PlanResult`."""
    s = result.stats
    return Record(
        planner=str(label),
        seed=int(seed),
        status=result.status.value,
        first_solution_time_s=_opt(result.first_solution_time_s, float),
        first_solution_propagations=_opt(result.first_solution_propagations, int),
        best_cost=_opt(result.best_cost, float),
        propagations=int(s["propagations"]),
        samples=int(s["samples"]),
        vertices=int(s["vertices"]),
        belief_nodes=int(s["belief_nodes"]),
        elapsed_s=float(result.elapsed_s),
        trace=[[float(t), float(c)] for t, c in result.trace],
        problem=problem.name,
        edges=int(s["edges"]),
        note=result.note,
        max_collision_probability=None if result.path is None
        else float(result.path.max_collision_probability),
    )


def failed_record(label: str, seed: int, error: str, attempts: int = 1) -> Record:
    """The record of a run that raised or whose worker died (``status = "failed"``)."""
    return Record(planner=str(label), seed=int(seed), status=FAILED,
                  first_solution_time_s=None, first_solution_propagations=None,
                  best_cost=None, trace=[], error=str(error), attempts=int(attempts))


def dumps(rec: Record) -> str:
    return json.dumps(rec, indent=1)


def loads(text: str) -> Record | None:
    try:
        rec = json.loads(text)
    except ValueError:
        return None
    return rec if isinstance(rec, dict) else None


def run_filename(label: str, seed: int, failed: bool = False) -> str:
    """``{label}-seed{seed}.json`` (``.failed.json`` for a failed run, never resumed)."""
    return f"{label}-seed{int(seed)}" + (".failed.json" if failed else ".json")


def save(path: Path, rec: Record) -> None:
    """Write ``rec`` to ``path`` atomically (temporary file in the same folder + replace)."""
    atomic_write(path, dumps(rec))


def load(path: Path) -> Record | None:
    try:
        return loads(Path(path).read_text(encoding="utf-8"))
    except OSError:
        return None


def json_safe(x: Any):
    """``x`` with every non-finite float replaced by ``None`` (strict JSON)."""
    if isinstance(x, float):
        return x if x == x and x not in (float("inf"), float("-inf")) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


def machine() -> str:
    """One line naming the machine a benchmark ran on (for the results pages)."""
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{platform.node()}: {cpu}, {os.cpu_count()} CPUs, Python "
            f"{platform.python_version()}, {platform.system()} {platform.release()}")
