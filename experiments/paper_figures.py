"""Reproduce the figures of Zheng & Tsiotras' Sec. V (double integrator) and write RESULTS.md.

For every environment (``experiments/double_integrator_{env}.toml``, or any
``experiments/{name}.toml``):

* ``{env}_trees_first_solution.png`` -- RRBT's and BBT's belief trees when each finds its
  first solution, same seed (seed 0), side by side (the paper's Fig. 3);
* ``{env}_first_solution.png`` -- BBT's first solution: nominal path (green) and closed-loop
  Monte-Carlo runs (gray) (Fig. 4 / Fig. 6b);
* ``{env}_improved_solution.png`` -- BBT's solution after running for the time limit
  (``stop="time"``) (Fig. 6c);
* ``{env}_cost_over_time.png`` -- best cost over time of both planners on seeds
  0..N-1, median and interquartile band over the seeds on a common time grid (Fig. 5 / 7);

and ``RESULTS.md`` with the command, a table per environment and the validation (closed-loop
collision rates) of the plotted solutions.

    python experiments/paper_figures.py [--out DIR] [--seeds N] [--time-limit S] [--envs env1,env2]
                                        [--planners rrbt,bbt,informed]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bbt.api import plan  # noqa: E402
from bbt.apps.config import load_problem  # noqa: E402
from bbt.apps.harness import stats as hstats  # noqa: E402
from bbt.apps.harness.benchmark import Benchmark, Request  # noqa: E402
from bbt.apps.harness.executors import SequentialExecutor  # noqa: E402
from bbt.apps.plotting import (  # noqa: E402
    draw_belief_tree,
    draw_environment,
    draw_graph,
    draw_plan,
    draw_simulation,
)
from bbt.engine.simulate import simulate_plan  # noqa: E402

HERE = Path(__file__).resolve().parent
PLANNERS = ("rrbt", "bbt", "informed")      # --planners
COLORS = {"rrbt": "C0", "bbt": "C3", "informed": "C2"}
FIG_SEED = 0                 # seed of the belief-tree and solution figures
SIM_RUNS = 1000              # closed-loop runs to validate a plotted solution
DRAW_RUNS = 200              # of which drawn
NO_SAMPLE_CAP = 10**9        # stop="time" runs: the time limit is the only budget


def env_file(env: str) -> Path:
    """``env1`` -> double_integrator_env1.toml; any other experiment by its file stem; the
    installed package's examples (``bbt/examples``) first, then this folder."""
    from importlib import resources

    for folder in (Path(str(resources.files("bbt") / "examples")), HERE):
        for name in (f"{env}.toml", f"double_integrator_{env}.toml"):
            if (folder / name).is_file():
                return folder / name
    return HERE / f"double_integrator_{env}.toml"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# -- planning ---------------------------------------------------------------------------------
@dataclass
class RunSummary:
    """What the table and the cost curves need from one planning run."""

    planner: str
    seed: int
    solved: bool
    first_time: float | None
    first_props: int | None
    first_cost: float | None
    best_cost: float | None
    trace: list = field(default_factory=list)
    samples: int = 0
    propagations: int = 0
    belief_nodes: int = 0
    elapsed_s: float = 0.0


    @classmethod
    def from_record(cls, rec: dict) -> RunSummary:
        """From a harness record (:mod:`bbt.apps.harness.records`)."""
        trace = [(float(t), float(c)) for t, c in rec.get("trace") or ()]
        return cls(planner=rec["planner"], seed=rec["seed"], solved=rec["status"] == "solved",
                   first_time=rec["first_solution_time_s"],
                   first_props=rec["first_solution_propagations"],
                   first_cost=trace[0][1] if trace else None, best_cost=rec["best_cost"],
                   trace=trace, samples=rec.get("samples", 0),
                   propagations=rec.get("propagations", 0),
                   belief_nodes=rec.get("belief_nodes", 0), elapsed_s=rec.get("elapsed_s", 0.0))

    def as_record(self) -> dict:
        """The fields of a harness record that the statistics read."""
        return {"planner": self.planner, "seed": self.seed,
                "status": "solved" if self.solved else "no_solution",
                "first_solution_time_s": self.first_time,
                "first_solution_propagations": self.first_props, "best_cost": self.best_cost,
                "trace": [list(x) for x in self.trace]}


def _record(r) -> dict:
    return r.as_record() if isinstance(r, RunSummary) else r


def summarize(result) -> RunSummary:
    s = result.stats
    return RunSummary(
        planner=result.planner, seed=result.seed, solved=bool(result),
        first_time=result.first_solution_time_s, first_props=result.first_solution_propagations,
        first_cost=float(result.trace[0][1]) if result.trace else None,
        best_cost=result.best_cost, trace=[(float(t), float(c)) for t, c in result.trace],
        samples=s["samples"], propagations=s["propagations"], belief_nodes=s["belief_nodes"],
        elapsed_s=float(result.elapsed_s))


def run_first(problem, pc, planner: str, seed: int, time_cap: float):
    """Plan until the first solution (the file's sample budget, a generous time cap)."""
    return plan(problem, pc, planner=planner, seed=seed, stop="first", time_limit=time_cap)


def validate(result, problem, runs: int = SIM_RUNS, seed: int = 0):
    return simulate_plan(result.path, problem, runs=runs, seed=seed)


# -- figures ----------------------------------------------------------------------------------
def draw_endpoints(ax, problem) -> None:
    pos = list(problem.model.position)
    ax.plot(*problem.x0[pos], "s", color="#1f77b4", ms=7, zorder=7, label="start")
    ax.plot(*problem.goal.state[pos], "*", color="#ff7f0e", ms=12, zorder=7, label="goal")


def tree_panel(ax, problem, result, title: str) -> None:
    pl = result.planner_obj
    draw_environment(ax, problem.environment)
    draw_graph(ax, pl.graph, problem.model.position)
    draw_belief_tree(ax, pl)
    if result.path is not None:
        draw_plan(ax, result.path, problem.model.position)
    draw_endpoints(ax, problem)
    ax.set_title(title, fontsize=9)


def tree_figure(problem, results: dict, filename: Path) -> None:
    """Belief trees (2-sigma ellipses of the alive nodes) at the first solution, side by side."""
    fig, axes = plt.subplots(1, len(results), figsize=(6.2 * len(results), 6.4))
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items(), strict=True):
        s = res.stats
        if res:
            head = (f"{name.upper()}: first solution at {res.first_solution_time_s:.2f} s, "
                    f"cost {res.best_cost:.1f}")
        else:
            head = f"{name.upper()}: no solution"
        tree_panel(ax, problem, res, f"{head}\n{s['belief_nodes']} belief nodes, "
                   f"{s['propagations']} propagations, {s['samples']} samples")
    handles, labels = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
               frameon=False)
    fig.suptitle(f"{problem.name}: belief trees (alive nodes, 2-sigma) at the first solution, "
                 f"seed {FIG_SEED} (same samples)", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.96))
    fig.savefig(filename, dpi=130)
    plt.close(fig)


def solution_figure(problem, result, sim, filename: Path, title: str, earlier=None) -> None:
    """Nominal plan (green, 2-sigma ellipses) with closed-loop Monte-Carlo runs (gray).

    ``earlier``: another plan (the first solution) drawn dashed for comparison.
    """
    fig, ax = plt.subplots(figsize=(6.4, 6.9))
    draw_environment(ax, problem.environment)
    pos = problem.model.position
    if sim is not None:
        draw_simulation(ax, sim, pos, max_runs=DRAW_RUNS)
        ax.plot([], [], color="0.25", lw=0.8, alpha=0.6,
                label=f"{min(DRAW_RUNS, sim.runs)} closed-loop runs")
    draw_plan(ax, result.path, pos)
    if earlier is not None:
        e = earlier.states[:, list(pos)]
        ax.plot(e[:, 0], e[:, 1], "--", color="#1f77b4", lw=1.2, zorder=6,
                label="first solution")
    draw_endpoints(ax, problem)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=5, fontsize=7,
              frameon=False)
    fig.tight_layout()
    fig.savefig(filename, dpi=150)
    plt.close(fig)


def cost_statistics(runs: list, grid: np.ndarray) -> dict:
    """Median and quartiles over seeds of the best cost at every grid time
    (:func:`bbt.apps.harness.stats.cost_over_time`: unsolved runs count as an infinite
    cost, so a quantile is finite only once enough of the seeds have a solution; the curves
    start there).  ``runs``: RunSummary objects or harness records."""
    st = hstats.cost_over_time([_record(r) for r in runs], grid)
    q = {"q25": st["q1"], "median": st["median"], "q75": st["q3"]}
    for k in q:
        q[k] = np.where(np.isfinite(q[k]), q[k], np.nan)
    q["solved"] = st["solved"]
    return q


def cost_figure(stats: dict, grid: np.ndarray, filename: Path, title: str, nseeds: int) -> None:
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    finite = np.concatenate([st[k][np.isfinite(st[k])] for st in stats.values()
                             for k in ("q25", "median", "q75")])
    if finite.size:
        lo, hi = finite.min(), finite.max()
        pad = 0.05 * max(hi - lo, 1.0)
        ax.set_ylim(lo - pad, hi + 3 * pad)
    top = ax.get_ylim()[1]
    for i, (name, st) in enumerate(stats.items()):
        c = COLORS.get(name, None)
        lw = 2.8 if i == 0 else 1.6          # overlapping medians stay visible
        # upper quartile not solved yet (but the median is): band open to the top
        q75 = np.where(np.isnan(st["q75"]) & np.isfinite(st["median"]), top, st["q75"])
        ax.fill_between(grid, st["q25"], q75, step="post", color=c, alpha=0.15, lw=0)
        ax.step(grid, st["q25"], where="post", color=c, lw=0.8, ls="--", alpha=0.8)
        ax.step(grid, q75, where="post", color=c, lw=0.8, ls="--", alpha=0.8)
        ax.step(grid, st["median"], where="post", color=c, lw=lw,
                label=f"{name.upper()}: median, quartiles dashed")
        ax2.step(grid, st["solved"], where="post", color=c, lw=1.5, label=name.upper())
    ax.set_ylabel("best cost")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax2.set_ylabel(f"solved\n(of {nseeds})")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_yticks([0, 0.5, 1])
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(filename, dpi=150)
    plt.close(fig)


# -- tables -----------------------------------------------------------------------------------
def quantiles(values) -> tuple[float, float, float]:
    """(q25, median, q75) with unsolved runs (None) as +inf (:mod:`bbt.apps.harness.stats`)."""
    q = hstats.quartiles(values)
    if not q["n"]:
        return (np.inf, np.inf, np.inf)
    return (q["q1"], q["median"], q["q3"])


def fmt(v: float, spec: str = ".2f", limit: float | None = None) -> str:
    if v is None or not np.isfinite(v):
        return f"> {limit:g} s" if limit is not None else "—"
    return format(v, spec)


def table_rows(runs: dict[str, list]) -> dict[str, dict]:
    """Per planner: (q25, median, q75) of the time, propagations and best cost (first
    solution stats of :mod:`bbt.apps.harness.stats`, unsolved as +inf) and of the first goal
    node's cost, and the median propagation rate.  ``runs``: RunSummary lists or records."""
    rows = {}
    for name, rs in runs.items():
        rs = [r if isinstance(r, RunSummary) else RunSummary.from_record(r) for r in rs]
        fs = hstats.first_solution_stats([r.as_record() for r in rs])

        def q3(key, fs=fs):
            q = fs[key]
            return (q["q1"], q["median"], q["q3"]) if q["n"] else (np.inf,) * 3

        f = quantiles([r.first_cost for r in rs])
        rate = float(np.median([r.propagations / max(r.elapsed_s, 1e-9) for r in rs]))
        rows[name] = {"solved": fs["solved"], "total": fs["runs"],
                      "time": q3("first_solution_time_s"),
                      "props": q3("first_solution_propagations"), "cost": q3("best_cost"),
                      "first_cost": f, "rate": rate}
    return rows


def ratio(a: float, b: float) -> str:
    if not (np.isfinite(a) and np.isfinite(b)) or b <= 0:
        return "—"
    return f"{a / b:.2f}"


def markdown_table(rows: dict, limit: float) -> str:
    lines = ["| planner | solved | time to first solution [s], median (IQR) | "
             "propagations to first solution, median | cost of the first goal node, median "
             "| best cost at the end, median (IQR) | propagations per second, median |",
             "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        q25, med, q75 = r["time"]
        c25, cm, c75 = r["cost"]
        lines.append(
            f"| {name.upper()} | {r['solved']}/{r['total']} | {fmt(med, '.2f', limit)} "
            f"({fmt(q25, '.2f', limit)} – {fmt(q75, '.2f', limit)}) | "
            f"{fmt(r['props'][1], '.0f')} | {fmt(r['first_cost'][1], '.1f')} | "
            f"{fmt(cm, '.1f')} ({fmt(c25, '.1f')} – {fmt(c75, '.1f')}) | {r['rate']:.0f} |")
    for num, den in (("rrbt", "bbt"), ("bbt", "informed")):
        if num in rows and den in rows:
            a, b = rows[num], rows[den]
            lines.append(f"| ratio {num.upper()}/{den.upper()} of the medians | | "
                         f"**{ratio(a['time'][1], b['time'][1])}** | "
                         f"**{ratio(a['props'][1], b['props'][1])}** | | | "
                         f"{ratio(a['rate'], b['rate'])} |")
    return "\n".join(lines)


def per_seed_table(runs: dict[str, list[RunSummary]]) -> str:
    lines = ["| planner | seed | first solution [s] | propagations to first | "
             "cost of the first goal node | best cost at the end | samples | propagations | "
             "belief nodes |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, rs in runs.items():
        for r in rs:
            lines.append(f"| {name.upper()} | {r.seed} | {fmt(r.first_time, '.2f')} | "
                         f"{fmt(r.first_props, '.0f')} | {fmt(r.first_cost, '.1f')} | "
                         f"{fmt(r.best_cost, '.1f')} | "
                         f"{r.samples} | {r.propagations} | {r.belief_nodes} |")
    return "\n".join(lines)


@dataclass
class _PathResult:
    """The two fields of a PlanResult that validation and the solution figure use."""

    best_cost: float
    path: object


def improved_seed(bbt_runs: list[RunSummary], first0: RunSummary) -> int | None:
    """The seed of the improved-solution figure.

    FIG_SEED if its timed run ended cheaper than its first solution, else the seed whose
    timed run improved the most (relative to its first solution in the trace), else FIG_SEED.
    """
    def gain(r):
        if not r.solved or r.first_cost is None:
            return 0.0
        return (r.first_cost - r.best_cost) / r.first_cost

    chosen = FIG_SEED if FIG_SEED < len(bbt_runs) else None
    if chosen is None or not bbt_runs[chosen].solved or (
            first0.best_cost is not None
            and bbt_runs[chosen].best_cost >= first0.best_cost - 1e-9):
        best = max(range(len(bbt_runs)), key=lambda i: gain(bbt_runs[i]))
        if gain(bbt_runs[best]) > 0:
            chosen = best
    if chosen is None or not bbt_runs[chosen].solved:
        return None
    return chosen


# -- one environment -------------------------------------------------------------------------
@dataclass
class EnvReport:
    env: str
    problem_name: str
    figures: dict
    rows: dict
    runs: dict
    first: dict            # planner -> RunSummary of the stop="first" run (seed FIG_SEED)
    validation: list       # (label, cost, predicted max prob, SimulationResult)
    elapsed_s: float
    delta: float

    @property
    def tolerance(self) -> float:
        """delta + 4 binomial standard deviations of a rate over SIM_RUNS runs."""
        return self.delta + 4 * np.sqrt(self.delta * (1 - self.delta) / SIM_RUNS)


def run_environment(env: str, out: Path, seeds: int, time_limit: float,
                    first_cap: float) -> EnvReport:
    t_env = time.perf_counter()
    problem, pc = load_problem(env_file(env))
    log(f"{env}: {problem.name} ({env_file(env).name})")
    figs, validation = {}, []
    tol = 4 * np.sqrt(problem.delta * (1 - problem.delta) / SIM_RUNS)

    def validated(label, res):
        sim = validate(res, problem)
        ok = "ok" if sim.collision_rate_max_step <= problem.delta + tol else "ABOVE tolerance"
        log(f"  {label}: closed loop ({SIM_RUNS} runs) per-step collision rate max "
            f"{sim.collision_rate_max_step:.3f} ({ok}), any {sim.collision_rate_any:.3f}")
        validation.append((label, res.best_cost, res.path.max_collision_probability, sim))
        return sim

    # Fig. 3: both planners to their first solution, same seed.
    first = {}
    for name in PLANNERS:
        log(f"  {name.upper()} seed {FIG_SEED}, stop at the first solution ...")
        res = run_first(problem, pc, name, FIG_SEED, first_cap)
        s = res.stats
        log(f"    {res.status.value}: first solution "
            f"{fmt(res.first_solution_time_s, '.2f')} s, cost {fmt(res.best_cost, '.2f')}, "
            f"{s['belief_nodes']} belief nodes, {s['propagations']} propagations, "
            f"{s['samples']} samples")
        first[name] = res
    figs["trees"] = f"{env}_trees_first_solution.png"
    tree_figure(problem, first, out / figs["trees"])
    log(f"  wrote {figs['trees']}")

    # First solutions with closed-loop runs (the BBT one is drawn).
    for name in PLANNERS:
        r = first[name]
        if not r:
            continue
        sim = validated(f"{name.upper()} first solution (seed {FIG_SEED})", r)
        if name == "bbt":
            figs["first"] = f"{env}_first_solution.png"
            solution_figure(problem, r, sim, out / figs["first"],
                            f"{problem.name}: BBT first solution (seed {FIG_SEED}, "
                            f"{r.first_solution_time_s:.2f} s), cost {r.best_cost:.1f}\n"
                            f"closed loop: per-step collision rate max "
                            f"{sim.collision_rate_max_step:.3f} (delta {problem.delta:g})")
            log(f"  wrote {figs['first']}")
    first_summary = {k: summarize(v) for k, v in first.items()}
    first_bbt = _PathResult(first["bbt"].best_cost, first["bbt"].path)
    del first

    # Cost over time: both planners on seeds 0..N-1 for the time limit (the BBT runs' final
    # plans are kept for the improved-solution figure).
    # The harness runs them (bbt.apps.harness): same loop, records and statistics as
    # `bbt compare`.
    runs: dict[str, list[RunSummary]] = {name: [] for name in PLANNERS}
    final_paths: dict[int, object] = {}
    bench = Benchmark(Request(env_file(env), stop="time", time_limit=time_limit,
                              max_samples=NO_SAMPLE_CAP, seeds=seeds))
    for name in PLANNERS:
        bench.add_planner(name)

    def keep_path(spec, seed, res):
        if spec.key == "bbt" and res:
            final_paths[seed] = res.path

    def logged(rec):
        r = RunSummary.from_record(rec)
        runs[r.planner].append(r)
        log(f"  {r.planner.upper()} seed {r.seed} ({time_limit:g} s): "
            f"first {fmt(r.first_time, '.2f')} s / {fmt(r.first_props, '.0f')} props, "
            f"best {fmt(r.best_cost, '.1f')} (first {fmt(r.first_cost, '.1f')}), "
            f"{r.samples} samples")

    def failed(spec, seed, reason):
        raise RuntimeError(f"{spec.key} seed {seed}: {reason}")

    bench.on_plan = keep_path
    bench.post_run.append(logged)
    bench.on_failed.append(failed)
    if bench.run(SequentialExecutor()).interrupted:
        raise KeyboardInterrupt
    for name in PLANNERS:
        runs[name].sort(key=lambda r: r.seed)

    # Improved solution (Fig. 6c): BBT's plan after the time limit, seed FIG_SEED -- or, if
    # that run never improved on its first solution, the seed that improved the most.
    seed = improved_seed(runs["bbt"], first_summary["bbt"])
    if seed is not None and seed in final_paths:
        if seed == FIG_SEED:
            first_res = first_bbt
        else:
            log(f"  improved-solution figure: seed {seed} (seed {FIG_SEED} did not improve); "
                "re-planning its first solution ...")
            res = run_first(problem, pc, "bbt", seed, first_cap)
            first_res = _PathResult(res.best_cost, res.path)
            del res
        r = runs["bbt"][seed]
        path = final_paths[seed]
        first_cost = first_res.best_cost
        label = f"BBT improved solution (seed {seed}, {time_limit:g} s)"
        sim = validated(label, _PathResult(r.best_cost, path))
        figs["improved"] = f"{env}_improved_solution.png"
        figs["improved_seed"] = seed
        improved = first_cost is not None and r.best_cost < first_cost - 1e-9
        vs = (f"first solution {first_cost:.1f}, dashed" if improved
              else "not improved on the first solution")
        solution_figure(problem, _PathResult(r.best_cost, path), sim, out / figs["improved"],
                        f"{problem.name}: BBT after {time_limit:g} s (seed {seed}), "
                        f"cost {r.best_cost:.1f} ({vs})\n"
                        f"closed loop: per-step collision rate max "
                        f"{sim.collision_rate_max_step:.3f} (delta {problem.delta:g})",
                        earlier=first_res.path if improved else None)
        log(f"  wrote {figs['improved']} (seed {seed})")
    else:
        log("  no BBT solution within the time limit: no improved-solution figure")
    grid = np.linspace(0.0, time_limit, 501)
    stats = {name: cost_statistics(rs, grid) for name, rs in runs.items()}
    figs["cost"] = f"{env}_cost_over_time.png"
    cost_figure(stats, grid, out / figs["cost"],
                f"{problem.name}: best cost over time, {seeds} seeds (same samples per seed)",
                seeds)
    log(f"  wrote {figs['cost']}")
    rows = table_rows(runs)
    return EnvReport(env=env, problem_name=problem.name, figures=figs, rows=rows, runs=runs,
                     first=first_summary, validation=validation,
                     elapsed_s=time.perf_counter() - t_env, delta=problem.delta)


# -- RESULTS.md -------------------------------------------------------------------------------
def machine() -> str:
    from bbt.apps.harness.records import machine as _machine_line

    return _machine_line()


def library_digest() -> str:
    """A short digest of the installed ``bbt`` and ``steering`` sources (which code ran)."""
    import hashlib

    import bbt
    import steering

    h = hashlib.sha256()
    for pkg in (bbt, steering):
        root = Path(pkg.__file__).resolve().parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root.parent)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def write_results(out: Path, command: str, reports: list[EnvReport], args, elapsed: float,
                  load: tuple, cpu: float) -> Path:
    md = ["# Batch Belief Trees: BBT vs RRBT on the same samples (the paper's Sec. V figures)", "",
          "Generated by `experiments/paper_figures.py`:", "", "```bash", command, "```", "",
          f"Machine: {machine()}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"
          f"; load average {load[0]:.2f} at the start, {load[1]:.2f} at the end "
          "(timings are wall clock and include any other load on the machine).  "
          f"Total runtime {elapsed / 60:.1f} min wall clock, {cpu / 60:.1f} min CPU time of "
          f"this process.  Library sources (bbt + steering) sha256 {library_digest()}.", "",
          "Protocol.  The belief-tree and solution figures use seed "
          f"{FIG_SEED}.  The table and the cost curves run each planner on seeds "
          f"0..{args.seeds - 1} with `stop=\"time\"` for {args.time_limit:g} s of wall clock "
          "each (no sample cap); with the same seed both planners see the same sample "
          "sequence.  Time and propagations to the first solution are read from these runs; "
          "unsolved runs count as infinitely slow (and infinitely costly) in the medians and "
          "quartiles (linear interpolation between order statistics).  Propagations are "
          "(belief node, edge) covariance propagations; the rate is over the whole timed run.  "
          "The cost of the first goal node is the first entry of the run's cost trace; a run "
          "stopped at the first solution (`stop=\"first\"`, the figures) returns the best goal "
          "node of that search round, which can be cheaper.  The closed-loop validation simulates "
          f"{SIM_RUNS} executions of a plan (true-position sensing, see `bbt/simulate.py`) "
          "and reports the largest per-step collision rate, to compare with delta plus "
          f"4 binomial standard deviations.", ""]
    for rep in reports:
        md += [f"## {rep.env}: `{rep.problem_name}`", ""]
        md += [markdown_table(rep.rows, args.time_limit), ""]
        fr = rep.first
        if fr:
            md += [f"Seed {FIG_SEED}, stopping at the first solution (the tree figure): "
                   + "; ".join(f"{n.upper()} {fmt(a.first_time, '.2f')} s, {a.propagations} "
                               f"propagations, {a.belief_nodes} belief nodes, {a.samples} "
                               f"samples, cost {fmt(a.best_cost, '.2f')}"
                               for n, a in fr.items()) + ".", ""]
        names = {"trees": "Belief trees at the first solution (left to right: "
                          + ", ".join(n.upper() for n in PLANNERS) + ")",
                 "first": "BBT's first solution with closed-loop runs",
                 "improved": f"BBT's solution after {args.time_limit:g} s (seed "
                             f"{rep.figures.get('improved_seed')}; its first solution dashed"
                             " when different)",
                 "cost": "Best cost over time: median (solid) and quartiles (dashed, band; "
                         "open to the top while the upper quartile has no solution yet); "
                         "bottom: share of the seeds solved"}
        for key, cap in names.items():
            if key in rep.figures:
                md += [f"**{cap}**", "", f"![{cap}]({rep.figures[key]})", ""]
        md += ["Closed-loop validation of the plotted solutions:", "",
               "| solution | cost | predicted max collision probability | "
               "closed-loop per-step collision rate, max | any collision | within tolerance |",
               "|---|---|---|---|---|---|"]
        for label, cost, pred, sim in rep.validation:
            ok = "yes" if sim.collision_rate_max_step <= rep.tolerance else "no"
            md.append(f"| {label} | {cost:.2f} | {pred:.4f} | {sim.collision_rate_max_step:.3f}"
                      f" | {sim.collision_rate_any:.3f} | {ok} |")
        md += ["", f"Tolerance: delta + 4 sqrt(delta (1 - delta) / {SIM_RUNS}) = "
               f"{rep.tolerance:.4f} (delta = {rep.delta:g})."]
        if any(sim.collision_rate_max_step > rep.tolerance for *_, sim in rep.validation):
            md += ["", "A solution above the tolerance is not a sampling fluke: the planner "
                   "predicts the sensing noise at the *nominal* position, so a plan whose "
                   "nominal only grazes an information region is predicted to localise fully, "
                   "while in closed loop (sensing at the true position) the runs that are "
                   "actually outside the region stay uncertain and some of them hit the wall "
                   "at the gap.  Cheaper (improved) plans tend to graze the regions more."]
        md += ["",
               "<details><summary>Per-seed runs</summary>", "", per_seed_table(rep.runs), "",
               "</details>", "", f"Runtime for {rep.env}: {rep.elapsed_s:.0f} s.", ""]
    path = out / "RESULTS.md"
    path.write_text("\n".join(md))
    return path


# -- main -------------------------------------------------------------------------------------
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=HERE / "results",
                   help="output folder (default experiments/results)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 for the table (default 5)")
    p.add_argument("--time-limit", type=float, default=10.0,
                   help="seconds per stop='time' run (default 10)")
    p.add_argument("--envs", default="env1,env2", help="comma-separated (default env1,env2)")
    p.add_argument("--planners", default=",".join(PLANNERS),
                   help=f"comma-separated, must include bbt (default {','.join(PLANNERS)})")
    p.add_argument("--first-time-cap", type=float, default=300.0,
                   help="time cap of the stop-at-first-solution runs (default 300 s)")
    args = p.parse_args(argv)
    if args.seeds < 1 or not args.time_limit > 0:
        p.error("--seeds must be >= 1 and --time-limit > 0")
    args.env_list = [e.strip() for e in args.envs.split(",") if e.strip()]
    from bbt.plugins.planners import PLANNERS as known

    args.planner_list = tuple(n.strip() for n in args.planners.split(",") if n.strip())
    bad = [n for n in args.planner_list if n not in known]
    if bad or "bbt" not in args.planner_list:
        p.error(f"--planners: unknown {bad} (known: {', '.join(known)}); bbt is required")
    for env in args.env_list:
        if not env_file(env).is_file():
            p.error(f"no problem file {env_file(env)}")
    return args


def main(argv=None) -> int:
    global PLANNERS
    args = parse_args(argv)
    PLANNERS = args.planner_list
    argv = sys.argv[1:] if argv is None else argv
    command = " ".join(["python experiments/paper_figures.py", *map(shlex.quote, argv)])
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    load0 = os.getloadavg()[0]
    log(f"{command}  ->  {out}")
    reports = []
    for env in args.env_list:
        reports.append(run_environment(env, out, args.seeds, args.time_limit,
                                       args.first_time_cap))
        rows = reports[-1].rows
        for name, r in rows.items():
            log(f"  {env} {name.upper()}: solved {r['solved']}/{r['total']}, median first "
                f"{fmt(r['time'][1], '.2f')} s, median props {fmt(r['props'][1], '.0f')}, "
                f"median best {fmt(r['cost'][1], '.1f')}")
    elapsed = time.perf_counter() - t0
    path = write_results(out, command, reports, args, elapsed, (load0, os.getloadavg()[0]),
                         time.process_time() - c0)
    log(f"wrote {path} (total {elapsed:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
