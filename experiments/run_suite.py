"""Run the untuned problem suite (``experiments/suite/*.toml``) and write ``SUITE.md``.

Every suite file is planned by every planner (default ``bbt``, ``informed``, ``rrbt``) on
``--seeds`` seeds with the planner's and the steering's DEFAULT parameters (the files have
no tuning; see ``experiments/suite/NOTES.md``), through the benchmark harness
(:class:`bbt.apps.harness.benchmark.Benchmark` + :class:`Request`, the same machinery as
``bbt compare``).  Each run stops at its first solution (``stop = "first"``) or at the time
limit; every solved plan is validated in closed loop right away, in the process that
planned it (the harness's ``on_plan`` hook, :func:`bbt.engine.simulate.simulate_plan`,
``--validate`` runs, true-position sensing), and the validation is stored in the run's
record.  Records go to ``OUT/<file>/runs/<planner>-seed<S>.json``; a rerun with the same
settings loads them instead of planning again (``--force`` replans).

``--workers N`` runs the FILES in parallel on a local Dask cluster of ``N`` processes (each
file's runs stay sequential inside one worker, so the in-process validation hook works);
per-run timings are then measured on a machine shared by ``N`` runs.

The table (one row per file and planner): solved k/n, median time to the first solution
(unsolved runs count as +inf, so the median is finite only when more than half are
solved), median cost of the first solution, the largest validated per-step collision rate
over the solved runs against ``delta`` (with the binomial tolerance the slow test uses),
and for failures the stop reasons and the notes / diagnoses the planner gave.

    python experiments/run_suite.py                       # 5 seeds, 30 s per run
    python experiments/run_suite.py --seeds 3 --time-limit 20 --time-limit-others 10 \\
        --workers 2
"""

from __future__ import annotations

import argparse
import math
import shlex
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
SUITE = HERE / "suite"
PLANNERS = ("bbt", "informed", "rrbt")


def tolerance(delta: float, runs: int, k: float = 4.0) -> float:
    """Largest per-step collision rate accepted from ``runs`` closed-loop runs of a plan
    whose chance constraint is ``delta``: ``delta + k`` binomial standard deviations (the
    rate is a maximum over the plan's steps, hence the generous ``k``)."""
    return delta + k * math.sqrt(delta * (1.0 - delta) / max(int(runs), 1))


def _validation_hook(problem, runs: int, extras: dict):
    """The benchmark's ``on_plan`` hook: validate a solved plan in closed loop and keep
    what the record does not carry (stop reason, diagnosis, validation)."""
    from bbt.engine.simulate import simulate_plan

    def on_plan(spec, seed, result):
        extra = {"stop_reason": None if result.stop_reason is None else str(result.stop_reason)}
        if result.diagnosis is not None:
            # the first finding (the likeliest cause) and the first suggestion
            d = result.diagnosis.to_dict()
            parts = [f["text"] for f in d.get("findings", [])[:1]]
            parts += [f"try: {t}" for t in d.get("suggestions", [])[:1]]
            extra["diagnosis"] = " / ".join(parts)
        if not result:      # what the graph looked like when the run ended
            st = result.stats
            rej = ", ".join(f"{k} {v}" for k, v in sorted(
                (st.get("propagation_rejected") or {}).items()))
            extra["graph"] = (f"{st['samples']} samples, {st['vertices']} vertices, "
                              f"{st['edges'] / max(st['vertices'], 1):.1f} edges/vertex, "
                              f"{st['belief_nodes']} nodes; rejected: {rej or 'none'}")
        if result.path is not None and runs > 0:
            sim = simulate_plan(result.path, problem, runs=runs, seed=int(seed))
            extra["validation"] = {"runs": int(runs),
                                   "collision_rate_max_step": float(sim.collision_rate_max_step),
                                   "collision_rate_any": float(sim.collision_rate_any)}
        extras[(spec.key, int(seed))] = extra

    return on_plan


def run_file(config: str, planners, seeds, time_limits: dict, validate: int, out: str,
             force: bool = False, verbose: bool = True) -> list[dict]:
    """Every planner on every seed of one suite file; returns the records (with
    ``stop_reason``, ``validation``, ``diagnosis`` and ``delta`` added)."""
    from bbt.apps.config import load_problem
    from bbt.apps.harness import records as _records
    from bbt.apps.harness.benchmark import Benchmark, Request
    from bbt.apps.harness.executors import SequentialExecutor

    config = str(Path(config).resolve())
    problem, _ = load_problem(config)
    folder = Path(out) / Path(config).stem
    out_records = []
    for name in planners:
        extras: dict = {}
        bench = Benchmark(Request(config, (), time_limits[name], None, "first", list(seeds)),
                          folder, force=force)
        spec = bench.add_planner(name)
        bench.on_plan = _validation_hook(problem, validate, extras)

        def post_run(rec, spec=spec, extras=extras, bench=bench):
            rec.update(extras.pop((spec.key, rec["seed"]), {}))
            rec["delta"] = float(problem.delta)
            _records.save(bench._path(spec, rec["seed"]), rec)     # with the validation
            if verbose:
                v = rec.get("validation") or {}
                print(f"  {problem.name} {rec['planner']} seed {rec['seed']}: "
                      f"{rec['status']} ({rec.get('stop_reason')}, "
                      f"t_first {rec['first_solution_time_s']}, "
                      f"rate {v.get('collision_rate_max_step')})", file=sys.stderr, flush=True)

        bench.post_run.append(post_run)
        res = bench.run(SequentialExecutor())
        for rec in res.records:
            rec.setdefault("delta", float(problem.delta))
        out_records.extend(res.records)
        for (label, seed), reason in res.failed.items():
            out_records.append({"planner": label, "seed": seed, "status": "failed",
                                "error": reason, "problem": problem.name,
                                "delta": float(problem.delta)})
        if res.interrupted:
            raise KeyboardInterrupt
    return out_records


# ------------------------------------------------------------------------------------------
def _median(values):
    import numpy as np

    a = np.asarray([math.inf if v is None else float(v) for v in values], float)
    if a.size == 0:
        return None
    m = float(np.median(a))
    return m if math.isfinite(m) else None


def _short(text, n=160):
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def row(file_stem: str, planner: str, recs: list[dict], validate: int) -> dict:
    """The table row of one (file, planner)."""
    solved = [r for r in recs if r.get("status") == "solved"]
    delta = recs[0].get("delta") if recs else None
    rates = [r["validation"]["collision_rate_max_step"] for r in solved if r.get("validation")]
    runs = max([r["validation"]["runs"] for r in solved if r.get("validation")] or [validate])
    worst = max(rates) if rates else None
    ok = None if worst is None or delta is None else worst <= tolerance(delta, runs)
    failures = [r for r in recs if r.get("status") != "solved"]
    why = Counter(str(r.get("stop_reason") or r.get("error") or r.get("status"))
                  for r in failures)
    notes = Counter(_short(r[k]) for r in failures for k in ("note", "diagnosis")
                    if r.get(k))
    graphs = [r["graph"] for r in failures if r.get("graph")]
    return {
        "file": file_stem, "planner": planner, "solved": len(solved), "runs": len(recs),
        "t_first": _median([r.get("first_solution_time_s") for r in recs]),
        "cost": _median([r.get("best_cost") for r in recs]),
        "rate": worst, "delta": delta, "valid": ok, "unvalidated": len(solved) - len(rates),
        "why": ", ".join(f"{k} x{v}" for k, v in sorted(why.items())),
        "notes": "; ".join(f"{k} (x{v})" for k, v in sorted(notes.items())),
        "graph": graphs[0] if graphs else "",
    }


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def table(rows: list[dict]) -> str:
    head = ("file", "planner", "solved", "t_first median [s]", "first cost median",
            "max validated rate / delta", "failures: stop reason; note / diagnosis")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["rate"] is None:
            rate = "-"
        else:
            rate = f"{r['rate']:.3f} / {r['delta']:g}" + ("" if r["valid"] else " **over**")
        if r["unvalidated"]:
            rate += f" ({r['unvalidated']} not validated)"
        fail = r["why"] + (f"; {r['notes']}" if r["notes"] else "") + \
            (f"; e.g. {r['graph']}" if r["graph"] else "")
        lines.append("| " + " | ".join((
            r["file"], r["planner"], f"{r['solved']}/{r['runs']}", _fmt(r["t_first"], ".2f"),
            _fmt(r["cost"], ".1f"), rate, fail or "")) + " |")
    return "\n".join(lines)


def _machine() -> str:
    from bbt.apps.harness.records import machine as _machine_line

    return _machine_line()


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", help="suite files (default: experiments/suite/*.toml)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    ap.add_argument("--time-limit", type=float, default=30.0,
                    help="seconds per run (default 30)")
    ap.add_argument("--time-limit-others", type=float, default=None,
                    help="seconds per run for the planners other than bbt (default: "
                         "--time-limit)")
    ap.add_argument("--planners", default=",".join(PLANNERS),
                    help="comma-separated (default bbt,informed,rrbt)")
    ap.add_argument("--validate", type=int, default=500,
                    help="closed-loop runs per solved plan (default 500; 0: none)")
    ap.add_argument("--workers", type=int, default=None,
                    help="run the files in parallel on a local Dask cluster")
    ap.add_argument("--out", default="out/suite", help="folder of the run records")
    ap.add_argument("--results", default=str(HERE / "results" / "SUITE.md"),
                    help="the table (default experiments/results/SUITE.md)")
    ap.add_argument("--label", default="",
                    help="a line put under the title (e.g. which defaults were used)")
    ap.add_argument("--force", action="store_true", help="replan runs already recorded")
    args = ap.parse_args(argv)

    files = [str(Path(f).resolve()) for f in args.files] or \
        sorted(str(p) for p in SUITE.glob("*.toml"))
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    others = args.time_limit_others if args.time_limit_others is not None else args.time_limit
    limits = {p: (args.time_limit if p == "bbt" else others) for p in planners}
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    by_file: dict = {}
    if args.workers:
        from bbt.apps.harness.executors import DaskExecutor

        tasks = [((Path(f).stem, 0), (f, planners, seeds, limits, args.validate, args.out,
                                      args.force, False)) for f in files]

        def on_result(tag, recs):
            by_file[tag[0]] = recs
            n = sum(r.get("status") == "solved" for r in recs)
            print(f"{tag[0]}: {n}/{len(recs)} solved", file=sys.stderr, flush=True)

        def on_error(tag, reason, attempts):
            print(f"{tag[0]}: failed ({reason})", file=sys.stderr, flush=True)
            by_file[tag[0]] = []

        DaskExecutor(workers=args.workers).map(run_file, tasks, on_result, on_error)
    else:
        for f in files:
            print(f"{Path(f).stem}:", file=sys.stderr, flush=True)
            by_file[Path(f).stem] = run_file(f, planners, seeds, limits, args.validate,
                                             args.out, args.force)
    wall = time.perf_counter() - t0

    rows = []
    for f in files:
        stem = Path(f).stem
        recs = by_file.get(stem, [])
        for p in planners:
            rows.append(row(stem, p, [r for r in recs if r.get("planner") == p],
                            args.validate))
    cmd = "python experiments/run_suite.py " + shlex.join(argv if argv is not None
                                                         else sys.argv[1:])
    bbt_rows = [r for r in rows if r["planner"] == "bbt"]
    need = math.ceil(0.8 * len(seeds))
    passed = sum(r["solved"] >= need and r["valid"] is not False for r in bbt_rows)
    text = "\n".join([
        "# The untuned suite (`experiments/suite/`)",
        "",
        *( [args.label, ""] if args.label else [] ),
        f"Command: `{cmd.strip()}`  ",
        f"Commit: `{_commit()}`; machine: {_machine()}; wall time {wall / 60:.1f} min"
        + (f" ({args.workers} Dask workers, files in parallel)" if args.workers else "")
        + ".  ",
        f"Time limit per run: bbt {limits.get('bbt', args.time_limit):g} s"
        + (f", others {others:g} s" if others != args.time_limit else "")
        + f"; stop at the first solution; seeds 0..{len(seeds) - 1}; {args.validate} "
        "closed-loop runs per solved plan (true-position sensing).",
        "",
        "Every file uses the planner's and the steering's defaults (no `[planner]` table, "
        "`[steering]` only for the backend).  `solved` = runs with a solution within the "
        "limit; `t_first median` and `first cost median` count unsolved runs as +inf "
        "(`-` when more than half are unsolved); `max validated rate` is the largest "
        "closed-loop per-step collision rate of the solved runs, **over** when it exceeds "
        "delta + 4 binomial sd.  The failures column gives the stop reasons of the unsolved "
        "runs and the planner's notes / diagnoses.",
        "",
        f"BBT meets the acceptance rule (>= {need} of {len(seeds)} solved, validated within "
        f"delta) on **{passed} of {len(bbt_rows)}** files.",
        "",
        table(rows),
        "",
    ])
    out = Path(args.results)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
