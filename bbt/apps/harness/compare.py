"""Benchmark sweeps: every planner on every seed, with resumable per-run records.

:func:`compare` runs each ``(planner, seed)`` pair of a sweep with :func:`run_one`, in
process (sequentially) or on a Dask cluster (a local one started for the sweep, or an
existing one given by its scheduler address), and writes into the output folder::

    runs/{planner}-seed{seed}.json   one record per finished run (written atomically the
                                     moment the run finishes)
    runs.csv                         one row per run
    summary.json                     per-planner statistics and rrbt/bbt ratios
    cost_over_time.png               median best cost over time with an IQR band
    first_solution.png               time (and propagations) to the first solution

A sweep is resumable: a run whose record exists and carries the same :func:`sweep_key`
(hash of the problem file's content, the overrides, the time limit, the sample budget and
the stop mode) is loaded instead of being run again; ``force=True`` reruns everything.  An
interrupted sweep (Ctrl-C) keeps its finished runs and still writes the summary of what is
done.

With the same seed every planner sees the same sample sequence (see :func:`bbt.api.plan`),
so the comparison is paired.  ``bbt compare`` (:mod:`bbt.apps.cli`) is a thin wrapper.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bbt.apps.harness import stats as _stats
from bbt.apps.harness.benchmark import Benchmark, Request, sweep_key
from bbt.apps.harness.executors import DaskExecutor, ExecutorError, SequentialExecutor
from bbt.apps.harness.records import CSV_COLUMNS, atomic_write, json_safe, run_filename
from bbt.apps.harness.run import run_one
from bbt.base.errors import BBTError, HarnessError
from bbt.base.termination import STOP_MODES as _STOP_MODES

__all__ = ["CompareError", "CompareResult", "compare", "run_one", "sweep_key", "summarize",
           "format_table", "run_filename", "CSV_COLUMNS", "STOP_MODES"]

STOP_MODES = _STOP_MODES    # re-exported: the termination module's shorthands
_atomic_write = atomic_write


class CompareError(HarnessError):
    """Bad sweep parameters (unknown planner, no seeds, missing time limit, ...)."""


# ------------------------------------------------------------------------------------------
# statistics (all from bbt.apps.harness.stats: unsolved runs count as +inf)
def summarize(records: Sequence[dict], planners: Sequence[str],
              runs_expected: int | None = None) -> dict:
    """Per-planner statistics of a sweep's records (:mod:`bbt.apps.harness.stats`).

    Unsolved runs count as +inf (time, propagations and cost), so a median is finite only
    when more than half of the runs are solved; ``success_rate`` is beside it.  +inf is
    ``None`` in the returned (JSON-safe) dict.

    Returns
    -------
    dict
        ``per_planner``: for every planner ``runs``, ``solved``, ``success_rate`` (over the
        runs done), ``first_solution_time_s``, ``first_solution_propagations`` and
        ``best_cost`` (median/min/max/q1/q3/iqr over all runs done); ``ratios_rrbt_over_bbt``:
        ratios of those medians when both are finite (``None`` otherwise).
    """
    per = {}
    for name in planners:
        rs = [r for r in records if r["planner"] == name]
        fs = _stats.first_solution_stats(rs)
        per[name] = {
            "runs": fs["runs"],
            "runs_expected": runs_expected,
            "solved": fs["solved"],
            "success_rate": fs["success_rate"],
            **{k: {q: fs[k][q] for q in ("median", "min", "max", "q1", "q3", "iqr")}
               for k in ("first_solution_time_s", "first_solution_propagations",
                         "best_cost")},
        }
    ratios = None
    if "bbt" in per and "rrbt" in per:
        ratios = {}
        for k in ("first_solution_time_s", "first_solution_propagations", "best_cost"):
            a, b = per["rrbt"][k]["median"], per["bbt"][k]["median"]
            ok = a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
            ratios[k] = a / b if ok and b != 0 else None
    return json_safe({"per_planner": per, "ratios_rrbt_over_bbt": ratios})


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_table(summary: dict) -> str:
    """The plain-text table ``bbt compare`` prints (one row per planner + ratios)."""
    head = ("planner", "solved", "t_first median [s]", "prop_first median",
            "best cost median")
    rows = []
    for name, s in summary["per_planner"].items():
        rows.append((name, f"{s['solved']}/{s['runs']}",
                     _fmt(s["first_solution_time_s"]["median"], ".3f"),
                     _fmt(s["first_solution_propagations"]["median"], ".0f"),
                     _fmt(s["best_cost"]["median"], ".3f")))
    ratios = summary.get("ratios_rrbt_over_bbt")
    if ratios and any(v is not None for v in ratios.values()):
        def ratio(k, spec):
            return "-" if ratios[k] is None else format(ratios[k], spec) + "x"

        rows.append(("rrbt/bbt", "", ratio("first_solution_time_s", ".2f"),
                     ratio("first_solution_propagations", ".2f"), ratio("best_cost", ".3f")))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(head)]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    return "\n".join([line(head), *(line(r) for r in rows)])


def _write_csv(path: Path, records: Sequence[dict]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in records:
        w.writerow(["" if r.get(c) is None else repr(r[c]) if isinstance(r[c], float)
                    else r[c] for c in CSV_COLUMNS])
    _atomic_write(path, buf.getvalue())


# ------------------------------------------------------------------------------------------
# figures
def cost_curves(records: Sequence[dict], grid: np.ndarray) -> np.ndarray:
    """Best cost of every run on ``grid`` (rows: runs), +inf where it has no solution yet
    (:func:`bbt.apps.harness.stats.cost_on_grid`)."""
    return _stats.cost_on_grid(records, grid)


def cost_over_time(records: Sequence[dict], planner: str, grid) -> dict:
    """The statistics the cost figure draws for ``planner`` (median, q1, q3 and fraction
    solved on ``grid``; :func:`bbt.apps.harness.stats.cost_over_time`)."""
    return _stats.cost_over_time([r for r in records if r["planner"] == planner], grid)


def plot_cost_over_time(records: Sequence[dict], planners: Sequence[str], filename,
                        t_max: float | None = None, title: str = "") -> None:
    """Median best cost over time per planner, IQR band, and the fraction solved.

    Every run is put on a common time grid ``[0, t_max]``; a run without a solution yet
    counts as +inf cost (:mod:`bbt.apps.harness.stats`), so the median is drawn once more
    than half of the runs are solved, and the band is open to the top while the upper
    quartile is not solved yet; the lower panel shows the fraction solved.
    """
    from bbt.apps.plotting import plt  # pyplot with the Agg backend

    if t_max is None or not t_max > 0:
        t_max = max((r["elapsed_s"] for r in records), default=1.0) or 1.0
    grid = np.linspace(0.0, t_max, 400)
    fig, (ax, axf) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    curves = {}
    for name in planners:
        rs = [r for r in records if r["planner"] == name]
        if rs:
            curves[name] = (rs, cost_over_time(rs, name, grid))
    finite = np.concatenate([st[k][np.isfinite(st[k])] for _, st in curves.values()
                             for k in ("q1", "median", "q3")] or [np.zeros(0)])
    top = float(finite.max()) * 1.05 if finite.size else 1.0
    for i, name in enumerate(planners):
        if name not in curves:
            continue
        rs, st = curves[name]
        color = f"C{i}"
        med = np.where(np.isfinite(st["median"]), st["median"], np.nan)
        q1 = np.where(np.isfinite(st["q1"]), st["q1"], np.nan)
        q3 = np.where(np.isfinite(st["q3"]), st["q3"], np.where(np.isfinite(q1), top, np.nan))
        n_solved = sum(1 for r in rs if r["status"] == "solved")
        ax.plot(grid, med, color=color, lw=1.8,
                label=f"{name.upper()} median ({n_solved}/{len(rs)} solved)")
        ax.fill_between(grid, q1, q3, color=color, alpha=0.25, lw=0, label=f"{name.upper()} IQR")
        axf.step(grid, st["solved"], where="post", color=color, lw=1.5, label=name.upper())
    ax.set_ylabel("best cost (median, IQR band)\nunsolved runs as +inf", fontsize=8)
    ax.set_title(title or "best cost over time", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    axf.set_ylim(-0.05, 1.05)
    axf.set_ylabel("fraction solved")
    axf.set_xlabel("time [s]")
    axf.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(filename, dpi=150)
    plt.close(fig)


def plot_first_solution(records: Sequence[dict], planners: Sequence[str], filename,
                        title: str = "") -> None:
    """Box plot with the individual runs of time and propagations to the first solution."""
    from bbt.apps.plotting import plt  # pyplot with the Agg backend

    fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    rng = np.random.default_rng(0)
    for ax, k, label in ((axes[0], "first_solution_time_s", "time to first solution [s]"),
                         (axes[1], "first_solution_propagations",
                          "propagations to first solution")):
        data = [[r[k] for r in records if r["planner"] == name and r[k] is not None]
                for name in planners]
        pos = np.arange(1, len(planners) + 1)
        nonempty = [i for i, d in enumerate(data) if d]
        if nonempty:
            ax.boxplot([data[i] for i in nonempty], positions=pos[nonempty], widths=0.5,
                       showfliers=False)
        for i, d in enumerate(data):
            if d:
                ax.plot(pos[i] + rng.uniform(-0.12, 0.12, len(d)), d, "o", color=f"C{i}",
                        alpha=0.7, ms=4)
        ax.set_xticks(pos)
        ax.set_xticklabels([
            f"{n.upper()}\n{len(d)}/{sum(1 for r in records if r['planner'] == n)} solved"
            for n, d in zip(planners, data, strict=True)])
        ax.set_xlim(0.4, len(planners) + 0.6)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title or "first solution", fontsize=9)
    fig.tight_layout()
    fig.savefig(filename, dpi=150)
    plt.close(fig)


# ------------------------------------------------------------------------------------------
@dataclass
class CompareResult:
    """What :func:`compare` did and wrote.

    Attributes
    ----------
    records : list of dict
        The records of the finished runs (run now or loaded), planner-major, by seed.
    summary : dict
        The content of ``summary.json``.
    table : str
        The printed table (see :func:`format_table`).
    out : pathlib.Path
        The output folder.
    ran, loaded : list of (str, int)
        The ``(planner, seed)`` pairs run now and those loaded from ``runs/``.
    failed : dict
        ``(planner, seed) -> error message`` of runs that raised (not recorded).
    interrupted : bool
        The sweep was interrupted (Ctrl-C); the finished runs are kept.
    """

    records: list[dict]
    summary: dict
    table: str
    out: Path
    ran: list[tuple[str, int]] = field(default_factory=list)
    loaded: list[tuple[str, int]] = field(default_factory=list)
    failed: dict = field(default_factory=dict)
    interrupted: bool = False

    @property
    def any_solved(self) -> bool:
        """At least one run found a solution."""
        return any(r["status"] == "solved" for r in self.records)

    @property
    def complete(self) -> bool:
        """Every ``(planner, seed)`` pair of the sweep has a record."""
        return not self.interrupted and not self.failed


def _check(planners, seeds, time_limit, max_samples, stop, workers, scheduler):
    from bbt.base.registry import PLANNERS

    if isinstance(planners, str):
        planners = planners.split(",")
    names = [p.strip() for p in planners]
    if not names or any(not p for p in names):
        raise CompareError("--planners: give a comma-separated list, e.g. bbt,rrbt")
    for p in names:
        if p not in PLANNERS:
            raise CompareError(f"--planners: unknown planner {p!r} "
                               f"(available: {', '.join(PLANNERS.names())})")
    if len(set(names)) != len(names):
        raise CompareError(f"--planners: duplicate planner in {','.join(names)}")
    if isinstance(seeds, int | np.integer):
        if seeds < 1:
            raise CompareError(f"--seeds: must be >= 1, got {seeds}")
        seed_list = list(range(int(seeds)))
    else:
        seed_list = [int(s) for s in seeds]
        if not seed_list or any(s < 0 for s in seed_list) or len(set(seed_list)) != len(
                seed_list):
            raise CompareError("--seeds: give N >= 1 or distinct non-negative seeds")
    if stop not in STOP_MODES:
        raise CompareError(f"--stop: must be one of {', '.join(STOP_MODES)}, got {stop!r}")
    if time_limit is not None and not (time_limit > 0 and math.isfinite(time_limit)):
        raise CompareError(f"--time-limit: must be a positive finite number, got {time_limit}")
    if max_samples is not None and max_samples < 0:
        raise CompareError(f"--samples: must be >= 0, got {max_samples}")
    if workers is not None and scheduler is not None:
        raise CompareError("--workers and --scheduler are mutually exclusive")
    if workers is not None and workers < 1:
        raise CompareError(f"--workers: must be >= 1, got {workers}")
    return names, seed_list


def compare(config: str | Path, planners: Sequence[str] | str = ("bbt", "rrbt"),
            seeds: int | Sequence[int] = 5, time_limit: float | None = None, *,
            max_samples: int | None = None, stop: str = "time",
            overrides: Sequence[str] | None = None, workers: int | None = None,
            scheduler: str | None = None, out: str | Path, force: bool = False,
            progress: bool = False, plots: bool = True,
            on_run: Callable[[dict], None] | None = None) -> CompareResult:
    """Run every ``(planner, seed)`` pair of a sweep and write its records and summary.

    Parameters
    ----------
    config : str or pathlib.Path
        Problem file (TOML).  Workers load it themselves, so with ``scheduler`` it must be
        readable at the same (absolute) path on the workers' machines.
    planners : sequence of str or str
        Planner names (``"bbt"``, ``"rrbt"``), or a comma-separated string.
    seeds : int or sequence of int
        ``N`` runs seeds ``0 .. N-1``; a sequence gives the seeds explicitly.
    time_limit : float, optional
        Wall-clock budget per run in seconds (``None``: the file's ``planner.time_limit``).
        Required, here or in the file, when ``stop="time"``.
    max_samples : int, optional
        Sample budget per run (``None``: the file's ``planner.max_samples``).
    stop : {"time", "first", "exhaust"}
        Stop mode of every run; ``"time"`` (default) runs each planner for the whole budget
        so that the cost-over-time curves are meaningful.
    overrides : sequence of str, optional
        ``KEY=VALUE`` overrides of problem-file keys (as ``bbt plan --set``).
    workers : int, optional
        Run on a local Dask cluster of ``workers`` single-threaded worker processes.
    scheduler : str, optional
        Run on an existing Dask cluster (scheduler address, e.g. ``tcp://host:8786``).
        Without ``workers`` and ``scheduler`` the runs are done here, one after the other.
    out : str or pathlib.Path
        Output folder (created).
    force : bool
        Rerun every pair even if its record exists.
    progress : bool
        Show a progress bar over the runs on stderr.
    plots : bool
        Write ``cost_over_time.png`` and ``first_solution.png``.
    on_run : callable, optional
        Called with each record the moment its run finishes (after it is saved).

    Returns
    -------
    CompareResult
        Records, summary, table and bookkeeping; see :class:`CompareResult`.

    Raises
    ------
    bbt.apps.config.ConfigError
        The problem file (with the overrides) cannot be used.
    CompareError
        Bad sweep parameters (unknown planner, ``seeds < 1``, ``stop="time"`` without a
        time limit, both ``workers`` and ``scheduler``, unreachable scheduler).

    Notes
    -----
    Each finished run is written at once to ``out/runs/{planner}-seed{seed}.json``
    (atomically); runs whose record exists with the same :func:`sweep_key` are loaded
    instead of rerun.  On ``KeyboardInterrupt`` the pending runs are cancelled, and the
    summary, CSV and figures of the finished runs are written anyway
    (``CompareResult.interrupted`` is set).
    """
    from bbt.apps.config import load_problem

    names, seed_list = _check(planners, seeds, time_limit, max_samples, stop, workers,
                              scheduler)
    overrides = list(overrides or [])
    config = Path(config)
    problem, pc = load_problem(config, overrides)          # ConfigError: bad input
    eff_time = time_limit if time_limit is not None else pc.time_limit
    if stop == "time" and eff_time is None:
        raise CompareError("--time-limit: required with stop 'time' (the default of "
                           "compare), or give planner.time_limit in the file")
    try:
        pc.termination(stop=stop, time_limit=time_limit, max_samples=max_samples,
                       unlimited=True)
    except BBTError as exc:
        raise CompareError(str(exc)) from None

    out = Path(out)
    config_abs = str(config.resolve())
    key = sweep_key(config, overrides, time_limit, max_samples, stop)
    bench = Benchmark(Request(config_abs, overrides, time_limit, max_samples, stop,
                              seed_list), out, force=force)
    for name in names:
        bench.add_planner(name)
    pairs = [(p, s) for s in seed_list for p in names]      # interleave planners per seed

    from tqdm import tqdm

    bar = tqdm(total=len(pairs), desc="runs", unit="run", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)

    def on_result(rec):
        bar.set_postfix_str(f"{rec['planner']} seed {rec['seed']}: {rec['status']}",
                            refresh=False)
        bar.update(1)
        if on_run is not None:
            on_run(rec)

    def on_failed(spec, seed, msg):
        bar.write(f"bbt compare: {spec.key} seed {seed} failed: {msg}", file=sys.stderr)
        bar.update(1)

    bench.on_loaded.append(lambda rec: bar.update(1))
    bench.post_run.append(on_result)
    bench.on_failed.append(on_failed)
    if workers is None and scheduler is None:
        executor = SequentialExecutor()
    else:
        executor = DaskExecutor(workers=workers, scheduler=scheduler)
    try:
        res = bench.run(executor)
    except ExecutorError as exc:
        raise CompareError(str(exc)) from None
    finally:
        bar.close()
    loaded, ran, failed, interrupted = res.loaded, res.ran, res.failed, res.interrupted
    done = {(r["planner"], r["seed"]): r for r in res.records}
    records = [done[ps] for ps in sorted(done, key=lambda ps: (names.index(ps[0]), ps[1]))]
    summary = summarize(records, names, runs_expected=len(seed_list))
    summary = {
        "problem": problem.name,
        "config": config_abs,
        "key": key,
        "planners": names,
        "seeds": seed_list,
        "runs_total": len(pairs),
        "runs_done": len(records),
        "interrupted": interrupted,
        "failed": [{"planner": p, "seed": s, "error": m} for (p, s), m in failed.items()],
        "missing": [{"planner": p, "seed": s} for p, s in pairs if (p, s) not in done],
        **summary,
    }
    _atomic_write(out / "summary.json", json.dumps(json_safe(summary), indent=1))
    _write_csv(out / "runs.csv", records)
    if plots:
        what = f"{problem.name}: {len(seed_list)} seeds, stop {stop}"
        if time_limit is not None:
            what += f", {time_limit:g} s"
        t_max = eff_time if stop == "time" else None
        plot_cost_over_time(records, names, out / "cost_over_time.png", t_max=t_max,
                            title=f"{what}: best cost over time")
        plot_first_solution(records, names, out / "first_solution.png",
                            title=f"{what}: first solution")
    return CompareResult(records=records, summary=summary, table=format_table(summary),
                         out=out, ran=ran, loaded=loaded, failed=failed,
                         interrupted=interrupted)
