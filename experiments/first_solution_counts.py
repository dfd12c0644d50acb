"""First-solution propagation counts and costs of every planner on env1 and env2, seeds 0-4.

The engine's decisions are deterministic, so these numbers must not change when a change is
meant to be only structural or only faster; compare two commits' JSON files::

    OPENBLAS_NUM_THREADS=1 python experiments/first_solution_counts.py before.json
    OPENBLAS_NUM_THREADS=1 python experiments/first_solution_counts.py after.json

Each entry is ``[first_solution_propagations, best_cost, propagations]`` for
``env/planner/seed`` with ``stop = "first"`` and a 20 s limit.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parent


def main(out: str) -> int:
    from bbt.api import plan
    from bbt.apps.config import load_problem

    counts = {}
    for env in ("double_integrator_env1", "double_integrator_env2"):
        problem, method = load_problem(HERE / f"{env}.toml")
        for planner in ("bbt", "rrbt", "informed"):
            for seed in range(5):
                r = plan(problem, method, planner=planner, seed=seed, stop="first",
                         time_limit=20)
                key = f"{env}/{planner}/{seed}"
                counts[key] = [r.first_solution_propagations, r.best_cost,
                               r.stats["propagations"]]
                print(key, counts[key], flush=True)
    Path(out).write_text(json.dumps(counts, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "first_solution_counts.json"))
