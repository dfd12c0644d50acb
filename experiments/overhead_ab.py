"""Time to the first solution of two checkouts, interleaved run by run (issue 14, overhead).

The machine's load changes from minute to minute, so two commits are compared in one
driver: two worker processes (one per checkout, each importing its own ``bbt``) plan the
same (problem, planner, seed) one after the other, alternating which goes first, and the
driver reports per planner the median over seeds of the wall time to the first solution
(``first_solution_time_s``) and of the process CPU time to it, for both, with their ratio,
and whether the propagation counts and costs agree::

    git archive <old-commit> | tar -x -C /tmp/before
    OPENBLAS_NUM_THREADS=1 python experiments/overhead_ab.py --before /tmp/before \\
        --seeds 10 --planners bbt,informed,rrbt

``--variant`` picks the planner settings as in ``experiments/tails.py`` (``default``: the
derived defaults, bridge sampling and parking; ``paper``: the shipped files' settings).
``--reps r`` plans every case ``r`` times per checkout and keeps the fastest.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(root: str) -> None:
    """Read ``problem planner seed variant`` lines, plan, print one JSON line each."""
    sys.path.insert(0, str(Path(root) / "experiments"))
    try:
        from tails import variant_params
    except ImportError:         # an older checkout: one parameter set for every planner
        from tails import VARIANTS

        def variant_params(variant, planner):
            return VARIANTS[variant]

    from bbt.apps.config import load_problem
    from bbt.engine import search

    consider = search.BeliefPlanner._consider_solution
    mark: dict = {}

    def patched(self, node):
        had = self.first_solution_time
        consider(self, node)
        if had is None and self.first_solution_time is not None:
            mark["cpu"] = time.process_time()

    search.BeliefPlanner._consider_solution = patched
    cache: dict = {}
    for line in sys.stdin:
        path, planner, seed, variant = line.split()
        if (path, variant, planner) not in cache:
            problem, method = load_problem(path)
            if variant != "file":
                method = method.with_planner_params(**variant_params(variant, planner))
            cache[path, variant, planner] = problem, method
        problem, method = cache[path, variant, planner]
        pl = method.replace(planner=planner).make_planner(problem, seed=int(seed))
        term = pl.default_termination("first", 20.0, None)
        mark.clear()
        c0 = time.process_time()
        r = pl.solve(term)
        print(json.dumps({"t": r.first_solution_time_s,
                          "cpu": mark["cpu"] - c0 if "cpu" in mark else None,
                          "props": r.first_solution_propagations, "cost": r.best_cost}),
              flush=True)


def main(argv=None) -> int:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="root of the checkout to compare with")
    ap.add_argument("--after", default=str(HERE.parent), help="default: this checkout")
    ap.add_argument("files", nargs="*", default=[str(HERE / "double_integrator_env1.toml"),
                                                 str(HERE / "double_integrator_env2.toml")])
    ap.add_argument("--planners", default="bbt,informed,rrbt")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--variant", default="default")
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    procs = {}
    for name, root in (("before", args.before), ("after", args.after)):
        env = dict(os.environ, PYTHONPATH=root, OPENBLAS_NUM_THREADS="1")
        procs[name] = subprocess.Popen([sys.executable, __file__, "--worker", root],
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                       text=True, env=env)

    def ask(name, cmd):
        procs[name].stdin.write(cmd + "\n")
        procs[name].stdin.flush()
        return json.loads(procs[name].stdout.readline())

    for name in procs:                       # load the compiled kernels, warm the caches
        ask(name, f"{args.files[0]} bbt 0 {args.variant}")
    runs: dict = {}
    k = 0
    for f in args.files:
        for planner in args.planners.split(","):
            for seed in range(args.seeds):
                for _ in range(args.reps):
                    for name in (("before", "after") if k % 2 == 0 else ("after", "before")):
                        r = ask(name, f"{f} {planner} {seed} {args.variant}")
                        runs.setdefault((f, planner, name), {}).setdefault(seed, []).append(r)
                    k += 1
    for p in procs.values():
        p.stdin.close()
        p.wait()
    out = {}
    print(f"{'problem/planner':34s} | wall s: before  after  ratio | cpu s: before  after  "
          f"ratio | same counts, costs")

    def best(rs, key):
        v = [x[key] for x in rs if x[key] is not None]
        return min(v) if v else float("inf")

    for f in args.files:
        for planner in args.planners.split(","):
            row = {}
            for name in ("before", "after"):
                d = runs[(f, planner, name)]
                row[name] = {"wall": [best(d[s], "t") for s in range(args.seeds)],
                             "cpu": [best(d[s], "cpu") for s in range(args.seeds)],
                             "props": [d[s][0]["props"] for s in range(args.seeds)],
                             "cost": [d[s][0]["cost"] for s in range(args.seeds)]}
            b, a = row["before"], row["after"]
            same = b["props"] == a["props"] and b["cost"] == a["cost"]
            mw = [float(np.median(x["wall"])) for x in (b, a)]
            mc = [float(np.median(x["cpu"])) for x in (b, a)]
            key = f"{Path(f).stem}/{planner}"
            print(f"{key:34s} | {mw[0]:13.4f} {mw[1]:6.4f} {mw[0] / mw[1]:6.2f} | "
                  f"{mc[0]:12.4f} {mc[1]:6.4f} {mc[0] / mc[1]:6.2f} | {same}", flush=True)
            out[key] = {**row, "same": same}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        worker(sys.argv[2])
        sys.exit(0)
    sys.exit(main())
