"""Command line: ``bbt plan``, ``bbt simulate``, ``bbt compare``, ``bbt bench``,
``bbt plugins``, ``bbt check``, ``bbt report``, ``bbt demo`` (also ``python -m bbt``).

The choices of ``--planner`` / ``--planners`` and the keys ``--set`` accepts come from the
plugin registries (:mod:`bbt.base.registry`).  Exit codes: 0 solved, 1 no solution within
the budget, 2 bad input -- any :class:`bbt.base.errors.BBTError` -- with one line on stderr
naming the file and the field, and no traceback; 3 the plan was validated in closed loop
(``bbt plan --validate``, ``bbt simulate``) and a verdict is ``violated`` (see
:mod:`bbt.engine.simulate`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from bbt.apps.files import atomic_write as _atomic_write

__all__ = ["main"]

EXIT_SOLVED, EXIT_NO_SOLUTION, EXIT_BAD_INPUT, EXIT_VIOLATED = 0, 1, 2, 3


class BadInput(Exception):
    """A command-line argument that cannot be used (exit code 2)."""


def _positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {s!r}")
    return v


def _nonneg_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s!r}")
    return v


def _parser() -> argparse.ArgumentParser:
    from bbt.base.registry import PLANNERS
    from bbt.base.termination import STOP_MODES

    planners = PLANNERS.names()
    p = argparse.ArgumentParser(prog="bbt", description="Batch Belief Trees: motion planning "
                                "under motion and sensing uncertainty.")
    sub = p.add_subparsers(dest="command", required=True)

    pp = sub.add_parser("plan", help="plan a problem file")
    pp.add_argument("config", help="problem file (TOML)")
    pp.add_argument("--planner", choices=planners, default=None,
                    help="planner (default: the file's planner.name, else bbt)")
    pp.add_argument("--seed", type=_nonneg_int, default=0, help="sampling seed (default 0)")
    pp.add_argument("--time-limit", type=_positive_float, default=None, metavar="S",
                    help="wall-clock budget in seconds")
    pp.add_argument("--samples", type=_nonneg_int, default=None, metavar="N",
                    help="cap on the total number of samples")
    pp.add_argument("--stop", choices=STOP_MODES, default=None,
                    help="first solution | time limit | exhaust samples and queues")
    pp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a problem-file key, e.g. --set chance.delta=0.1")
    pp.add_argument("--json", type=Path, default=None, metavar="FILE", help="write results")
    pp.add_argument("--tree", action="store_true",
                    help="with --json / --save: add the map, graph, belief nodes and search "
                         "progress (capped) that bbt report draws")
    pp.add_argument("--save", type=Path, default=None, metavar="PLAN",
                    help="write an executable plan file (for bbt simulate)")
    pp.add_argument("--plot", type=Path, default=None, metavar="FILE", help="write a figure")
    pp.add_argument("--validate", type=_nonneg_int, default=0, metavar="RUNS",
                    help="closed-loop Monte-Carlo runs of the plan")
    pp.add_argument("--quiet", action="store_true", help="no summary on stdout")
    pp.add_argument("-v", "--verbose", action="store_true",
                    help="print every setting the run used and where it came from (the "
                         "file, a declared default, or derived from the problem)")
    pp.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="progress line on stderr (default: when stderr is a terminal)")

    pc = sub.add_parser("compare", help="run several planners on several seeds and "
                        "compare them (resumable; optionally on Dask)")
    pc.add_argument("config", help="problem file (TOML)")
    pc.add_argument("--planners", default="bbt,rrbt", metavar="LIST",
                    help=f"comma-separated planners out of {', '.join(planners)} "
                         "(default bbt,rrbt)")
    pc.add_argument("--seeds", default="5", metavar="N", help="run seeds 0..N-1 (default 5)")
    pc.add_argument("--time-limit", default=None, metavar="S",
                    help="wall-clock budget per run in seconds (required with --stop time)")
    pc.add_argument("--samples", default=None, metavar="N", help="sample budget per run")
    pc.add_argument("--stop", choices=STOP_MODES, default="time",
                    help="stop mode of every run (default: time)")
    pc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a problem-file key, e.g. --set chance.delta=0.1")
    where = pc.add_mutually_exclusive_group()
    where.add_argument("--workers", default=None, metavar="N",
                       help="run on a local Dask cluster of N worker processes")
    where.add_argument("--scheduler", default=None, metavar="ADDR",
                       help="run on an existing Dask cluster (scheduler address)")
    pc.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    pc.add_argument("--force", action="store_true", help="rerun runs already recorded")
    pc.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="progress bar on stderr (default: when stderr is a terminal)")

    ps = sub.add_parser("simulate", help="closed-loop Monte-Carlo execution of a saved plan")
    ps.add_argument("plan", type=Path, help="plan file written by bbt plan --save")
    ps.add_argument("--runs", type=_nonneg_int, default=500, help="simulated runs (default 500)")
    ps.add_argument("--seed", type=_nonneg_int, default=0)
    ps.add_argument("--noise-at", choices=["true", "nominal"], default="true",
                    help="sensing noise at the true position (default) or at the nominal one "
                         "(what the prediction assumed)")
    ps.add_argument("--json", type=Path, default=None, metavar="FILE")
    ps.add_argument("--plot", type=Path, default=None, metavar="FILE")
    ps.add_argument("--robot-from", type=Path, default=None, metavar="FILE",
                    help="execute the plan with the robot of this problem file's [robot] "
                         "table (no table: a point robot) instead of the one it was planned "
                         "for, e.g. a point robot's plan by a car with a footprint")

    pb = sub.add_parser("bench", help="performance benchmarks (figures, not tests)",
                        description="propagation: batched covariance recursion vs the "
                        "per-pair loop; chance: both chance evaluators on a real env1 run's "
                        "steps; planners: every planner on every experiment (first solution, "
                        "cost at time budgets, time shares); scaling: time per BBT batch as "
                        "the graph grows, and KD-tree vs brute-force nearest neighbours.")
    pb.add_argument("what", choices=["propagation", "chance", "planners", "scaling"],
                    help="what to measure")
    pb.add_argument("--pairs", type=_nonneg_int, default=1000,
                    help="propagation, chance: (node, edge) pairs per call (default 1000)")
    pb.add_argument("--steps", type=_nonneg_int, default=50,
                    help="propagation: steps per pair (default 50)")
    pb.add_argument("--seeds", type=_nonneg_int, default=5, metavar="N",
                    help="planners: seeds 0..N-1 per (config, planner) (default 5)")
    pb.add_argument("--configs", type=Path, nargs="+", default=None, metavar="TOML",
                    help="planners: problem files (default: every experiments/*.toml that "
                    "loads)")
    pb.add_argument("--budgets", default="1,3,10", metavar="LIST",
                    help="planners: comma-separated time budgets in seconds (default 1,3,10)")
    pb.add_argument("--include-slow", action="store_true",
                    help="planners: also run the casadi-steered configs (skipped by default)")
    pb.add_argument("--samples", type=_nonneg_int, default=None, metavar="N",
                    help="planners, chance: sample budget per planning run (default: the "
                    "file's)")
    pb.add_argument("--max-time", type=_positive_float, default=120.0, metavar="S",
                    help="planners: hard cap per run when no solution is found (default 120)")
    pb.add_argument("--vertices", type=_nonneg_int, default=5000, metavar="N",
                    help="scaling: grow the graph to N vertices (default 5000)")
    pb.add_argument("--seed", type=_nonneg_int, default=0,
                    help="chance, scaling: planning seed (default 0)")
    pb.add_argument("--plot", type=Path, default=None, metavar="FILE",
                    help="scaling: write the figure")
    pb.add_argument("--json", type=Path, default=None, metavar="FILE")

    pg = sub.add_parser("plugins", help="list the registered planners, steering backends, "
                        "models, chance evaluators and sensors with their parameters")
    pg.add_argument("kind", nargs="?", choices=["planner", "steering", "model", "chance",
                                                "sensor"],
                    default=None, help="only this kind (default: all)")
    pg.add_argument("--markdown", action="store_true", help="a Markdown table (the docs)")

    pk = sub.add_parser("check", help="validate a problem file, show the settings in effect "
                        "and probe it (exit 0: nothing blocks planning, 2: something does)")
    pk.add_argument("config", help="problem file (TOML)")
    pk.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a problem-file key, e.g. --set chance.delta=0.1")
    pk.add_argument("--plot", type=Path, default=None, metavar="FILE", help="draw the map")
    pk.add_argument("--json", type=Path, default=None, metavar="FILE",
                    help="write the findings and settings")

    pr = sub.add_parser("report", help="one self-contained HTML page (plotly, opens offline) "
                        "for plan results and compare folders")
    pr.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                    help="a bbt plan --json result (best with --tree), a plan file (bbt plan "
                         "--save) or a bbt compare output folder; one section each")
    pr.add_argument("--out", type=Path, default=Path("report.html"), metavar="FILE",
                    help="the page to write (default report.html)")
    pr.add_argument("--title", default=None, help="page title")

    pd = sub.add_parser("demo", help="plan the built-in example (env1) and write figures")
    pd.add_argument("--out", type=Path, default=Path("bbt-demo"), help="output folder")
    pd.add_argument("--seed", type=_nonneg_int, default=0)
    pd.add_argument("--validate", type=_nonneg_int, default=300, metavar="RUNS")
    return p


class ProgressLine:
    """Throttled one-line progress display on stderr."""

    def __init__(self, every: float = 0.5, stream=None):
        self.every = every
        self.stream = stream or sys.stderr
        self.last = -1e9
        self.shown = False

    def __call__(self, info: dict) -> None:
        if info["elapsed_s"] - self.last < self.every:
            return
        self.last = info["elapsed_s"]
        best = "-" if info["best_cost"] is None else f"{info['best_cost']:.3f}"
        self.stream.write(f"\r  {info['elapsed_s']:7.1f} s  samples {info['samples']:6d}  "
                          f"vertices {info['vertices']:6d}  nodes {info['belief_nodes']:7d}  "
                          f"propagations {info['propagations']:8d}  best {best}   ")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def _summary(result, problem, sim=None) -> str:
    s = result.stats
    lines = [f"{problem.name}: {result.planner.upper()} seed {result.seed}: "
             f"{result.status.value}"]
    if result.best_cost is not None:
        lines.append(f"  first solution {result.first_solution_time_s:.3f} s, "
                     f"best cost {result.best_cost:.3f}, "
                     f"max collision probability {result.path.max_collision_probability:.3f}"
                     f" (delta {problem.delta})")
    if getattr(problem.environment, "footprint", None) is not None:
        lines.append(f"  robot: {_robot_text(problem.environment)}")
    if result.note:
        lines.append(f"  note: {result.note}")
    if result.diagnosis is not None:
        lines.append("  diagnosis:\n" + result.diagnosis.text(indent="    "))
    if result.stop_reason:
        lines.append(f"  stopped by: {result.stop_reason.replace('_', ' ')}")
    lines.append(f"  {s['samples']} samples, {s['vertices']} vertices, {s['edges']} edges, "
                 f"{s['belief_nodes']} belief nodes, {s['propagations']} propagations, "
                 f"{s['pruned']} pruned, {result.elapsed_s:.2f} s")
    if sim is not None:
        lines.append(f"  validation: {sim.runs} runs, runs that ever collide "
                     f"{sim.collision_rate_any:.3f}")
        lines.extend(f"    {line}" for line in sim.lines())
    return "\n".join(lines)


def _robot_text(env) -> str:
    """``a point robot`` / ``a disc of radius 0.3`` / ``a footprint ...``."""
    fp = getattr(env, "footprint", None)
    if fp is not None:
        from bbt.engine.footprint import describe

        return describe(fp)
    if env.robot_radius > 0:
        return f"a disc of radius {env.robot_radius:g}"
    return "a point robot"


def _settings_text(result) -> str:
    """The run's settings with their provenance, one per line."""
    lines = ["  settings (source):"]
    for key, info in result.settings.items():
        value = info["value"]
        if isinstance(value, float):
            value = f"{value:.6g}"
        src = info["source"]
        if src == "derived":
            src = f"derived: {info['rule']}"
        lines.append(f"    {key} = {value}  ({src})")
    return "\n".join(lines)


def _validation_doc(sim, problem, runs: bool) -> dict:
    """``sim.summary()``, with a sample of the runs (``runs_sample``) for bbt report."""
    doc = sim.summary()
    if runs:
        from bbt.engine.export import simulation_block

        doc["runs_sample"] = simulation_block(sim, problem.model.position)
    return doc


def _run_plan(args) -> int:
    from bbt.api import plan
    from bbt.apps.config import apply_overrides, parse_toml, problem_from_dict
    from bbt.base.errors import BBTError

    show = sys.stderr.isatty() if args.progress is None else args.progress
    progress = ProgressLine() if show else None
    try:
        document = apply_overrides(parse_toml(args.config), args.set, str(args.config))
        problem, method = problem_from_dict(document, source=str(args.config))
        result = plan(problem, method, planner=args.planner, seed=args.seed, stop=args.stop,
                      time_limit=args.time_limit, max_samples=args.samples, progress=progress)
    except BBTError as exc:
        raise BadInput(str(exc)) from None
    finally:
        if progress is not None:
            progress.close()
    sim = None
    if args.validate and result.path is not None:
        from bbt.engine.simulate import simulate_plan

        sim = simulate_plan(result.path, problem, runs=args.validate, seed=args.seed)
    if not args.quiet:
        print(_summary(result, problem, sim))
        if args.verbose:
            print(_settings_text(result))
    for w in result.warnings:
        print(f"bbt: warning: {w}", file=sys.stderr)
    if args.json is not None:
        doc = result.to_dict(tree=args.tree)
        doc["problem"] = problem.name
        doc["config"] = str(args.config)
        if sim is not None:
            doc["validation"] = _validation_doc(sim, problem, args.tree)
        _atomic_write(args.json, json.dumps(doc, indent=1 if not args.tree else None))
    if args.plot is not None:
        from bbt.apps.plotting import plot_result

        args.plot.parent.mkdir(parents=True, exist_ok=True)
        plot_result(result, problem, args.plot, sim=sim)
    if args.save is not None:
        if result.path is None:
            print(f"bbt: no solution, so no plan file written to {args.save}", file=sys.stderr)
        else:
            from bbt.apps.planfile import save_plan

            save_plan(args.save, result, document, source=str(args.config), tree=args.tree,
                      validation=None if sim is None else _validation_doc(sim, problem,
                                                                          args.tree))
    if result.interrupted:
        print("bbt: interrupted; results are those found so far", file=sys.stderr)
    if sim is not None and sim.violated:
        return EXIT_VIOLATED
    return EXIT_SOLVED if result else EXIT_NO_SOLUTION


def _run_simulate(args) -> int:
    from bbt.apps.planfile import load_plan
    from bbt.base.errors import BBTError
    from bbt.engine.simulate import simulate_plan

    if args.runs < 1:
        raise BadInput("--runs must be at least 1")
    try:
        robot = None
        if args.robot_from is not None:
            from bbt.apps.config import parse_toml

            robot = parse_toml(args.robot_from).get("robot", {})
        problem, path, doc = load_plan(args.plan, robot=robot)
    except BBTError as exc:
        raise BadInput(str(exc)) from None
    sim = simulate_plan(path, problem, runs=args.runs, seed=args.seed, noise_at=args.noise_at)
    report = sim.report(path)
    print(f"{args.plan}: {problem.name}, {doc['planner'].upper()} seed {doc['seed']}, "
          f"{len(path.controls)} steps, {sim.runs} runs (sensing noise at the "
          f"{args.noise_at} position)")
    if robot is not None:
        print(f"  robot from {args.robot_from}: {_robot_text(problem.environment)} (the "
              f"plan was made for {_robot_text(load_plan(args.plan)[0].environment)}; its "
              "predicted probabilities are for that robot)")
    print(f"  predicted max collision probability {path.max_collision_probability:.4f}; "
          f"runs that ever collide {sim.collision_rate_any:.4f}")
    print(f"  position covariance, empirical vs predicted: max relative error "
          f"{report['position_cov_rel_error_max']:.3f}, final "
          f"{report['position_cov_rel_error_final']:.3f}")
    for line in sim.lines():
        print(f"  {line}")
    if args.json is not None:
        write_doc = {"plan": str(args.plan), **report}
        _atomic_write(args.json, json.dumps(write_doc, indent=1))
    if args.plot is not None:
        from bbt.apps.plotting import plot_simulation

        args.plot.parent.mkdir(parents=True, exist_ok=True)
        plot_simulation(path, problem, sim, args.plot)
    return EXIT_VIOLATED if sim.violated else EXIT_SOLVED


def _run_bench(args) -> int:
    import bbt.apps.harness.bench as bench

    if args.what == "chance":
        if args.pairs < 1:
            raise BadInput("--pairs must be at least 1")
        r = bench.bench_chance(pairs=args.pairs, seed=args.seed, run_samples=args.samples)
        print(bench.format_chance(r))
    elif args.what == "planners":
        try:
            budgets = [_positive_float(b) for b in args.budgets.split(",")]
        except argparse.ArgumentTypeError as exc:
            raise BadInput(f"--budgets: {exc}") from None
        if args.seeds < 1:
            raise BadInput("--seeds must be at least 1")
        for c in args.configs or ():
            if not c.is_file():
                raise BadInput(f"--configs: {c}: no such file")
        r = bench.bench_planners(configs=args.configs, seeds=args.seeds, budgets=budgets,
                                 include_slow=args.include_slow, max_samples=args.samples,
                                 max_time=args.max_time,
                                 log=lambda msg: print(msg, file=sys.stderr, flush=True))
        print(bench.format_planners(r))
    elif args.what == "scaling":
        if args.vertices < 3:
            raise BadInput("--vertices must be at least 3")
        r = bench.bench_scaling(vertices=args.vertices, seed=args.seed,
                                log=lambda msg: print(msg, file=sys.stderr, flush=True))
        print(bench.format_scaling(r))
        if args.plot is not None:
            bench.plot_scaling(r, args.plot)
    else:
        if args.pairs < 1 or args.steps < 1:
            raise BadInput("--pairs and --steps must be at least 1")
        r = bench.bench_propagation(pairs=args.pairs, steps=args.steps)
        print(bench.format_propagation(r))
    if args.json is not None:
        _atomic_write(args.json, json.dumps(r, indent=1))
    return EXIT_SOLVED


def _run_demo(args) -> int:
    from importlib import resources

    from bbt.api import plan
    from bbt.apps.config import load_problem
    from bbt.apps.plotting import plot_result
    from bbt.engine.simulate import simulate_plan

    cfg = resources.files("bbt") / "examples" / "double_integrator_env1.toml"
    with resources.as_file(cfg) as path:
        problem, method = load_problem(path)
    print(f"bbt demo: planning {problem.name} with BBT (seed {args.seed}) ...", flush=True)
    result = plan(problem, method, seed=args.seed)
    sim = None
    if result.path is not None and args.validate:
        sim = simulate_plan(result.path, problem, runs=args.validate, seed=args.seed)
    print(_summary(result, problem, sim))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    plot_result(result, problem, out / "plan.png", sim=sim, show_tree=False,
                title=f"{problem.name}: plan and {args.validate} closed-loop runs")
    plot_result(result, problem, out / "belief_tree.png", show_tree=True,
                title=f"{problem.name}: graph and belief tree (2-sigma) at the first solution")
    doc = result.to_dict(tree=True)
    doc["problem"] = problem.name
    if sim is not None:
        doc["validation"] = _validation_doc(sim, problem, True)
    _atomic_write(out / "result.json", json.dumps(doc))
    from bbt.apps.report import build_report

    build_report([out / "result.json"], out / "report.html")
    print(f"figures and results written to {out.resolve()}/ (plan.png, belief_tree.png, "
          "result.json, report.html)")
    return EXIT_SOLVED if result else EXIT_NO_SOLUTION


def _run_compare(args) -> int:
    from bbt.apps.harness.compare import compare
    from bbt.base.errors import BBTError

    def number(flag, value, conv):
        if value is None:
            return None
        try:
            return conv(value)
        except argparse.ArgumentTypeError as exc:
            raise BadInput(f"{flag}: {exc}") from None

    def positive_int(s: str) -> int:
        v = _nonneg_int(s)
        if v < 1:
            raise argparse.ArgumentTypeError(f"must be >= 1, got {s!r}")
        return v

    seeds = number("--seeds", args.seeds, positive_int)
    time_limit = number("--time-limit", args.time_limit, _positive_float)
    samples = number("--samples", args.samples, _nonneg_int)
    workers = number("--workers", args.workers, positive_int)
    show = sys.stderr.isatty() if args.progress is None else args.progress
    try:
        res = compare(args.config, args.planners, seeds, time_limit, max_samples=samples,
                      stop=args.stop, overrides=args.set, workers=workers,
                      scheduler=args.scheduler, out=args.out, force=args.force, progress=show)
    except BBTError as exc:
        raise BadInput(str(exc)) from None
    except OSError as exc:
        raise BadInput(f"{args.out}: {exc.strerror or exc}") from None
    print(res.table)
    n, total = len(res.records), res.summary["runs_total"]
    print(f"{n}/{total} runs ({len(res.ran)} run, {len(res.loaded)} loaded); "
          f"results in {res.out}/ (runs/, runs.csv, summary.json, cost_over_time.png, "
          "first_solution.png)")
    for (planner, seed), msg in res.failed.items():
        print(f"bbt compare: {planner} seed {seed} failed: {msg}", file=sys.stderr)
    if res.interrupted:
        print(f"bbt: interrupted ({n}/{total} runs done; rerun to resume)", file=sys.stderr)
        return 130
    return EXIT_SOLVED if res.any_solved else EXIT_NO_SOLUTION


def _run_check(args) -> int:
    from bbt.apps.check import check_file, format_report, plot_check

    report = check_file(args.config, args.set)
    print(format_report(report))
    if args.json is not None:
        _atomic_write(args.json, json.dumps(report.to_dict(), indent=1))
    if args.plot is not None and report.problem is not None:
        plot_check(report, args.plot)
    return EXIT_BAD_INPUT if report.blocked else EXIT_SOLVED


def _run_report(args) -> int:
    from bbt.apps.report import build_report

    info = build_report(args.paths, args.out, title=args.title)
    print(f"report written to {info['out']} ({info['bytes'] / 1e6:.1f} MB; sections: "
          f"{', '.join(info['sections'])})")
    return EXIT_SOLVED


def _run_plugins(args) -> int:
    from bbt.apps.plugins_doc import plugins_markdown, plugins_text

    kinds = [args.kind] if args.kind else None
    print(plugins_markdown(kinds) if args.markdown else plugins_text(kinds))
    return EXIT_SOLVED


def main(argv: list[str] | None = None) -> int:
    from bbt.base.errors import BBTError

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = _parser()
    args = parser.parse_args(argv)
    commands = {"plan": _run_plan, "demo": _run_demo, "simulate": _run_simulate,
                "bench": _run_bench, "compare": _run_compare, "plugins": _run_plugins,
                "check": _run_check, "report": _run_report}
    try:
        if args.command in commands:
            return commands[args.command](args)
    except (BadInput, BBTError) as exc:
        print(f"bbt: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("bbt: interrupted", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command}")
    return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
