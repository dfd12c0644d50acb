"""Propagations to the first solution under different BBT batch schedules, against RRBT.

Each case is ``planner[,key=value...]`` (planner parameters, e.g. ``bbt,batch_size=5,
rounds_per_batch=4``; ``rounds_per_batch=none``, BBT's default, searches a batch until
nothing is left before the next); every case starts from the default variant of
``experiments/tails.py`` (bridge sampling, parking, the planner's own rounds) on env1 and
env2 and prints, over the seeds, the median and p90 of the propagations to the first
solution, the median number of samples drawn by then and the median time::

    OPENBLAS_NUM_THREADS=1 python experiments/bench_schedules.py --seeds 10 \\
        --cases "rrbt;bbt;bbt,rounds_per_batch=4;bbt,batch_size=5;informed"

With ``--oracle`` it prints instead, per seed, RRBT's propagations to its first solution
against BBT's when BBT is given exactly RRBT's samples in one batch (``batch_size`` = RRBT's
sample count): the fewest samples any batch schedule could draw, so the ratio bounds what
a schedule can gain over RRBT::

    OPENBLAS_NUM_THREADS=1 python experiments/bench_schedules.py --seeds 20 --oracle

Propagation and sample counts are deterministic; the times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
DEFAULT_CASES = ("rrbt;bbt,rounds_per_batch=4;bbt;bbt,batch_size=5,rounds_per_batch=4;"
                 "bbt,batch_size=5;bbt,batch_size=10,rounds_per_batch=8;informed")


def _value(v: str):
    if v in ("true", "false"):
        return v == "true"
    if v == "none":
        return None
    try:
        return int(v)
    except ValueError:
        return float(v)


def main(argv=None) -> int:
    from bbt.api import plan
    from bbt.apps.config import load_problem

    sys.path.insert(0, str(HERE))
    from tails import variant_params

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cases", default=DEFAULT_CASES)
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--oracle", action="store_true",
                    help="BBT on exactly RRBT's samples in one batch, per seed")
    args = ap.parse_args(argv)
    for name in ("double_integrator_env1", "double_integrator_env2"):
        problem, method = load_problem(HERE / f"{name}.toml")
        if args.oracle:
            _oracle(name, problem, method, args, plan, variant_params)
            continue
        for case in args.cases.split(";"):
            planner, *items = case.split(",")
            params = variant_params("default", planner)
            params.update({k: _value(v) for k, v in (it.split("=") for it in items)})
            m = method.with_planner_params(**params)
            props, samples, times = [], [], []
            for seed in range(args.seeds):
                r = plan(problem, m, planner=planner, seed=seed, stop="first",
                         time_limit=args.time_limit)
                solved = r.first_solution_time_s is not None
                props.append(r.first_solution_propagations if solved else np.inf)
                samples.append(r.stats.get("samples"))
                times.append(r.first_solution_time_s if solved else np.inf)
            print(f"{name:24s} {case:42s} propagations median {np.median(props):8.0f} "
                  f"p90 {np.percentile(props, 90):8.0f} | samples median "
                  f"{np.median(samples):6.1f} | time median {np.median(times):.3f} s",
                  flush=True)
    return 0


def _oracle(name, problem, method, args, plan, variant_params) -> None:
    rrbt = method.with_planner_params(**variant_params("default", "rrbt"))
    ratios, rows = [], []
    for seed in range(args.seeds):
        r = plan(problem, rrbt, planner="rrbt", seed=seed, stop="first",
                 time_limit=args.time_limit)
        n = r.stats["samples"]
        bbt = method.with_planner_params(**variant_params("default", "bbt"), batch_size=n)
        b = plan(problem, bbt, planner="bbt", seed=seed, stop="first",
                 time_limit=args.time_limit)
        if (r.first_solution_time_s is None or b.first_solution_time_s is None
                or b.stats["samples"] != n):
            rows.append(f"{seed}: -")
            continue
        ratios.append(r.first_solution_propagations / b.first_solution_propagations)
        rows.append(f"{seed}: {n} samples, {r.first_solution_propagations} / "
                    f"{b.first_solution_propagations}")
    print(f"{name}: RRBT / BBT-on-RRBT's-samples propagations, median "
          f"{np.median(ratios):.2f}x (min {min(ratios):.2f}, max {max(ratios):.2f}, "
          f"{len(ratios)} of {args.seeds} seeds)", flush=True)
    print("    " + "; ".join(rows), flush=True)


if __name__ == "__main__":
    sys.exit(main())
