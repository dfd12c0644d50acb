"""The partial order's relative tolerance (``planner.epsilon_rel``): what it does to the
first solution, the belief sets and the cost.

Every file is planned on seeds ``0..N-1`` with ``stop = "first"`` and a time limit, for each
tolerance in ``--values`` (the absolute ``epsilon`` is left to its derived value, 4e-3 x the
covariance scale, unless ``--absolute`` pins it), and the script prints, per file and value:
the solved fraction, the median first-solution time and propagation count (unsolved runs
count as +inf), the median number of samples drawn, the median first-solution cost over
the solved runs, and the median number of alive belief nodes per vertex when the run
ended::

    OPENBLAS_NUM_THREADS=1 python experiments/order_tolerance.py \\
        experiments/suite/dubins_gap_info.toml --values 0.004,0.02,0.05,0.1,0.2

Propagation counts are deterministic; times depend on the machine's load, so compare
values from the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    from bbt.api import plan
    from bbt.apps.config import load_problem

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--values", default="0.004,0.1",
                    help="comma-separated epsilon_rel values")
    ap.add_argument("--absolute", type=float, default=None,
                    help="pin planner.epsilon (default: its derived value)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--planner", default="bbt")
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    out = {}
    print(f"{'problem':24s} {'eps_rel':>7s} | solved | t_first med [s] | props med | "
          f"samples med | cost med | nodes/vertex med")
    for f in args.files:
        problem, method = load_problem(f)
        for value in (float(v) for v in args.values.split(",")):
            m = method.with_planner_params(epsilon=args.absolute, epsilon_rel=value)
            rows = []
            for seed in range(args.seeds):
                r = plan(problem, m, planner=args.planner, seed=seed, stop="first",
                         time_limit=args.time_limit)
                solved = r.first_solution_time_s is not None
                st = r.stats
                rows.append({
                    "seed": seed, "solved": solved,
                    "time_s": r.first_solution_time_s if solved else np.inf,
                    "propagations": r.first_solution_propagations if solved else np.inf,
                    "cost": r.best_cost if solved else np.nan,
                    "samples": st["samples"],
                    "nodes_per_vertex": st["belief_nodes"] / max(st["vertices"], 1)})
            t = float(np.median([x["time_s"] for x in rows]))
            p = float(np.median([x["propagations"] for x in rows]))
            costs = [x["cost"] for x in rows if x["solved"]]
            c = float(np.median(costs)) if costs else float("nan")
            npv = float(np.median([x["nodes_per_vertex"] for x in rows]))
            ns = float(np.median([x["samples"] for x in rows]))
            k = sum(x["solved"] for x in rows)
            out[f"{Path(f).stem}/{value:g}"] = rows
            print(f"{Path(f).stem:24s} {value:7g} | {k}/{len(rows)}    | {t:15.2f} | "
                  f"{p:9.0f} | {ns:11.0f} | {c:8.1f} | {npv:8.1f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
