"""First-solution distributions over many seeds: the tails of issue 14, before and after.

For each problem file, planner and sampling variant, every seed is planned with
``stop = "first"`` and a time limit; the script prints the median, p90 and maximum of the
first-solution time and propagation count and the number of seeds without a solution::

    OPENBLAS_NUM_THREADS=1 python experiments/tails.py --seeds 50 \\
        --planners bbt,informed,rrbt --variants uniform,default --json tails.json

Variants: ``default`` (the derived defaults: bridge sampling on maps with obstacles, BBT's
parking and each planner's own ``rounds_per_batch``), ``uniform`` (``bridge = 0``: uniform
sampling as in the paper, with parking) and ``paper`` (``bridge = 0``, ``park = false``:
Algorithm 1 as published, the settings the shipped experiments pin; ``park`` concerns BBT
only) and ``literal`` (the defaults with ``reexpand = true``: re-queued nodes
re-propagated along all their out-edges, as Algorithm 1 and RRBT read; the work the
paper's comparison counts).

Propagation counts are deterministic; times depend on the machine's load, so compare
variants from the same run.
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
#: ``rounds_per_batch = DEFAULT``: the planner's own default, not the file's pinned value.
DEFAULT = "planner default"
VARIANTS = {        # (the shipped experiments pin the paper's settings; these override them)
    "default": {"bridge": None, "bridge_std": None, "park": True, "rounds_per_batch": DEFAULT},
    "uniform": {"bridge": 0.0, "park": True, "rounds_per_batch": DEFAULT},
    "paper": {"bridge": 0.0, "park": False},
    # Algorithm 1 / RRBT literally: a re-queued node is re-propagated along every out-edge
    # of its vertex, also those it was already propagated along (same tree, more work)
    "literal": {"bridge": None, "bridge_std": None, "park": True, "reexpand": True,
                "rounds_per_batch": DEFAULT},
}


def variant_params(variant: str, planner: str) -> dict:
    """The planner parameters of ``variant`` for ``planner`` (``DEFAULT`` resolved to the
    planner's declared default; the env1/env2 files pin the published 4 rounds)."""
    from bbt.base.registry import PLANNERS

    params = dict(VARIANTS[variant])
    if params.get("rounds_per_batch") == DEFAULT:
        declared = {p.name: p.default for p in getattr(PLANNERS.get(planner), "params", ())}
        if "rounds_per_batch" in declared:
            params["rounds_per_batch"] = declared["rounds_per_batch"]
        else:
            del params["rounds_per_batch"]
    return params


def summary(values) -> dict:
    v = np.asarray(values, dtype=float)
    fin = v[np.isfinite(v)]
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "max": float(fin.max()) if fin.size else float("nan"),
            "failures": int(np.count_nonzero(~np.isfinite(v)))}


def main(argv=None) -> int:
    from bbt.api import plan
    from bbt.apps.config import load_problem

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", default=[str(HERE / "double_integrator_env1.toml"),
                                                 str(HERE / "double_integrator_env2.toml")])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--planners", default="bbt,informed,rrbt")
    ap.add_argument("--variants", default="uniform,default")
    ap.add_argument("--time-limit", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    out = {}
    print(f"{'problem':28s} {'planner':9s} {'variant':8s} | first-solution time s "
          f"(median / p90 / max) | propagations (median / p90 / max) | failures")
    for f in args.files:
        problem, method = load_problem(f)
        for planner in args.planners.split(","):
            for variant in args.variants.split(","):
                m = method.with_planner_params(**variant_params(variant, planner))
                times, props = [], []
                for seed in range(args.seeds):
                    r = plan(problem, m, planner=planner, seed=seed, stop="first",
                             time_limit=args.time_limit)
                    solved = r.first_solution_time_s is not None
                    times.append(r.first_solution_time_s if solved else np.inf)
                    props.append(r.first_solution_propagations if solved else np.inf)
                t, p = summary(times), summary(props)
                key = f"{Path(f).stem}/{planner}/{variant}"
                out[key] = {"time_s": t, "propagations": p, "times": times, "props": props}
                print(f"{Path(f).stem:28s} {planner:9s} {variant:8s} | {t['median']:7.3f} / "
                      f"{t['p90']:7.3f} / {t['max']:7.2f} | {p['median']:8.0f} / "
                      f"{p['p90']:8.0f} / {p['max']:8.0f} | {t['failures']}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
