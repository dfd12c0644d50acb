"""Cost of building the RRG-D graph alone (no belief search): microseconds per sample and
per edge on env1 and env2, five batches of 20 samples on seeds 0-9, best of three::

    OPENBLAS_NUM_THREADS=1 python experiments/bench_graph.py
    # another checkout, run alternately with this one (the machine's load drifts):
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=/tmp/before python experiments/bench_graph.py

The planner parameters are the derived defaults of ``experiments/tails.py``'s ``default``
variant (bridge sampling included), as in the first-solution benchmarks.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parent


def main() -> int:
    from bbt.apps.config import load_problem
    from bbt.base.registry import PLANNERS

    sys.path.insert(0, str(HERE))
    from tails import variant_params

    out = []
    for env in ("double_integrator_env1", "double_integrator_env2"):
        problem, method = load_problem(HERE / f"{env}.toml")
        m = method.with_planner_params(**variant_params("default", "bbt"))
        best, ns, edges = [], 0, 0
        for _ in range(3):
            tot, ns, edges = 0.0, 0, 0
            for seed in range(10):
                pl = PLANNERS.get("bbt")(problem, m, seed=seed)
                t0 = time.perf_counter()
                for _ in range(5):
                    pl.graph.batch(20, lambda v: None)
                tot += time.perf_counter() - t0
                ns += pl.graph.samples
                edges += len(pl.graph.edges)
            best.append(tot)
        out.append(f"{env[-4:]}: {1e6 * min(best) / ns:.0f} us/sample, "
                   f"{1e6 * min(best) / edges:.1f} us/edge ({edges / ns:.1f} edges/sample)")
    print(" | ".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
