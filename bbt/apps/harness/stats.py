"""The harness's one statistics module (every front-end computes its numbers here).

Convention for unsolved runs
----------------------------
A run that has no solution (yet) counts as **+inf**: +inf cost at a time before its first
solution (and at the end, if it never solved), +inf time and propagations to the first
solution.  Quantiles use linear interpolation between order statistics (numpy's default)
and are +inf as soon as they depend on an infinite value, so a median is finite only when
more than half of the runs are solved.  The fraction solved (``solved`` / ``runs``,
``success_rate``) is always reported beside it.  Failed runs (``status == "failed"``: the
run raised or its worker died) are not runs of the planner and are left out.

In JSON output (``summary.json``, ``bbt bench planners --json``) +inf is written as
``null`` (see :func:`bbt.apps.harness.records.json_safe`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np

__all__ = ["INF", "quantile", "quartiles", "completed", "first_solution_stats",
           "cost_at", "cost_on_grid", "cost_over_time", "success_over_time", "paired"]

INF = float("inf")


def completed(records: Iterable[dict]) -> list[dict]:
    """The records of runs that ran (not ``failed``)."""
    return [r for r in records if r.get("status") != "failed"]


def _values(values: Iterable) -> np.ndarray:
    return np.array([INF if v is None else float(v) for v in values], dtype=float)


def quantile(a, p: float, axis: int = 0) -> np.ndarray:
    """Linear-interpolation quantile that is well defined with +inf (+inf as soon as it
    depends on an infinite value; numpy would give nan for ``0 * inf``)."""
    a = np.sort(np.asarray(a, float), axis=axis)
    n = a.shape[axis]
    h = (n - 1) * p
    lo, hi = int(np.floor(h)), int(np.ceil(h))
    a_lo, a_hi = np.take(a, lo, axis=axis), np.take(a, hi, axis=axis)
    if lo == hi:
        return a_lo
    with np.errstate(invalid="ignore"):
        out = a_lo + (h - lo) * (a_hi - a_lo)
    return np.where(np.isinf(a_hi), INF, out)


def quartiles(values: Iterable) -> dict:
    """``median, q1, q3, iqr, min, max`` and ``n`` (values), ``finite`` (of them finite);
    ``None`` values count as +inf.  With no values every statistic is ``None``."""
    v = _values(values)
    if v.size == 0:
        return dict.fromkeys(("median", "q1", "q3", "iqr", "min", "max"), None) | {
            "n": 0, "finite": 0}
    q1, med, q3 = (float(quantile(v, p)) for p in (0.25, 0.5, 0.75))
    return {"median": med, "q1": q1, "q3": q3, "iqr": q3 - q1 if np.isfinite(q3) else INF,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size),
            "finite": int(np.count_nonzero(np.isfinite(v)))}


def first_solution_stats(records: Sequence[dict]) -> dict:
    """``runs``, ``solved``, ``success_rate`` and :func:`quartiles` of the time
    (``first_solution_time_s``), propagations (``first_solution_propagations``) to the first
    solution and of the final best cost (``best_cost``), unsolved runs as +inf."""
    rs = completed(records)
    solved = sum(1 for r in rs if r.get("first_solution_time_s") is not None)
    return {
        "runs": len(rs), "solved": solved,
        "success_rate": solved / len(rs) if rs else None,
        "first_solution_time_s": quartiles(r.get("first_solution_time_s") for r in rs),
        "first_solution_propagations":
            quartiles(r.get("first_solution_propagations") for r in rs),
        "best_cost": quartiles(r.get("best_cost") for r in rs),
    }


def _trace_cost(trace, t: float) -> float:
    best = INF
    for ti, c in trace or ():
        if ti <= t:
            best = min(best, float(c))
    return best


def cost_on_grid(records: Sequence[dict], grid) -> np.ndarray:
    """Best cost of every run (rows) at every grid time (columns), +inf before its first
    solution.  The best cost at ``t`` is the cheapest solution of the trace found by
    ``t`` (what ``stop="time"`` with ``time_limit=t`` would report)."""
    grid = np.asarray(grid, dtype=float)
    out = np.full((len(records), len(grid)), INF)
    for i, r in enumerate(records):
        for t, c in r.get("trace") or ():
            sel = grid >= t
            out[i, sel] = np.minimum(out[i, sel], c)
    return out


def cost_over_time(records: Sequence[dict], grid) -> dict:
    """``median``, ``q1``, ``q3`` (arrays over the grid, +inf where not enough runs are
    solved) and ``solved`` (fraction solved by each time) of the completed runs."""
    rs = completed(records)
    grid = np.asarray(grid, dtype=float)
    if not rs:
        nan = np.full(len(grid), np.nan)
        return {"median": nan, "q1": nan, "q3": nan, "solved": np.zeros(len(grid)), "runs": 0}
    C = cost_on_grid(rs, grid)
    return {"q1": quantile(C, 0.25), "median": quantile(C, 0.5), "q3": quantile(C, 0.75),
            "solved": np.isfinite(C).mean(axis=0), "runs": len(rs)}


def success_over_time(records: Sequence[dict], grid) -> np.ndarray:
    """Fraction of the completed runs with a solution by each grid time."""
    return cost_over_time(records, grid)["solved"]


def cost_at(records: Sequence[dict], t: float) -> dict:
    """:func:`quartiles` of the best cost at time ``t`` over the completed runs, with
    ``solved`` (runs with a solution by ``t``)."""
    rs = completed(records)
    vals = [_trace_cost(r.get("trace"), t) for r in rs]
    q = quartiles(vals)
    q["solved"] = int(sum(np.isfinite(vals)))
    return q


def paired(a: Sequence[dict], b: Sequence[dict], value: Callable[[dict], float | None],
           rel: float = 1e-9) -> dict:
    """Paired comparison of two planners over the seeds they share.

    ``value(record)`` is the quantity (``None``: not reached, e.g. no solution by then).
    On the seeds where both have a value: ``common_seeds``, both medians (``median``,
    ``reference_median``, ``b`` being the reference), the median of the per-seed ratios
    ``a / b`` (``ratio_median``), on how many seeds ``a`` is ``worse`` (higher, relative
    ``rel``) and ``better``; ``only_planner`` / ``only_reference``: seeds where only one
    side has a value.
    """
    mine = {r["seed"]: value(r) for r in completed(a)}
    theirs = {r["seed"]: value(r) for r in completed(b)}
    common = sorted(k for k in mine if mine[k] is not None and theirs.get(k) is not None)
    x = [float(mine[k]) for k in common]
    y = [float(theirs[k]) for k in common]
    ratios = [p / q for p, q in zip(x, y, strict=True) if q != 0]
    return {
        "common_seeds": len(common),
        "median": float(np.median(x)) if x else None,
        "reference_median": float(np.median(y)) if y else None,
        "ratio_median": float(np.median(ratios)) if ratios else None,
        "worse": sum(p > q * (1 + rel) for p, q in zip(x, y, strict=True)),
        "better": sum(p < q * (1 - rel) for p, q in zip(x, y, strict=True)),
        "only_planner": sum(1 for k in mine if mine[k] is not None and theirs.get(k) is None),
        "only_reference": sum(1 for k in theirs
                              if theirs[k] is not None and mine.get(k) is None),
    }


def cost_value_at(t: float) -> Callable[[dict], float | None]:
    """``value`` for :func:`paired`: the best cost at time ``t`` (``None`` if unsolved)."""
    def value(r):
        c = _trace_cost(r.get("trace"), t)
        return c if np.isfinite(c) else None

    return value
