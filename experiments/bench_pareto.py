"""The Pareto set at scale: AppendBelief with per-vertex indexes against the plain
all-pairs test, on the exact partial order (``epsilon = epsilon_rel = 0``), env1.

1. *Replay.*  An exact-order env1 run (100 samples, ``--stop exhaust``) is recorded for
   ``--record`` seconds: every ``append_batch`` call (candidates, parents, costs,
   covariances).  The recording is replayed into two fresh trees, plain
   (``index=False``) and indexed, in one process, alternating batch by batch, so that
   the machine's load hits both alike.  Both must decide every candidate identically
   (checked).  Reported: nodes per vertex at the end, and time per candidate against
   the size of the candidate's vertex set (binned), plain / indexed as a ratio, with the
   index's work counters (blocks skipped, pairs tested).
2. *End to end.*  The exact-order env1 run with 100 samples and ``--stop exhaust``,
   indexed and plain, each with a wall-clock limit, with the instrument timers (where
   the time goes: AppendBelief vs propagation) and the tree's size when it stopped; and
   the relative order (``epsilon_rel = 4e-3``) for reference.

    OPENBLAS_NUM_THREADS=1 python experiments/bench_pareto.py [--record 20] [--limit 120]
    OPENBLAS_NUM_THREADS=1 python experiments/bench_pareto.py --end-to-end-only --limit 120
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
EXACT = ["planner.epsilon=0.0", "planner.epsilon_rel=0.0"]
BINS = (0, 100, 300, 1000, 3000, 10**9)


def _load(over):
    from bbt.api import load

    return load(HERE / "double_integrator_env1.toml", over)


def record(seconds: float):
    """The root and every append_batch call of an exact-order env1 run."""
    from bbt.api import plan
    from bbt.engine import belief as B

    calls, roots = [], []
    orig_batch, orig_root = B.BeliefTree.append_batch, B.BeliefTree.add_root

    def rec_batch(self, vertices, Ps, Pts, costs, parents, edges, max_probs=None):
        calls.append(([int(v) for v in vertices], np.array(Ps), np.array(Pts),
                      np.array(costs, dtype=float), np.array(parents), np.array(edges)))
        return orig_batch(self, vertices, Ps, Pts, costs, parents, edges, max_probs)

    def rec_root(self, vertex, P, Pt):
        roots.append((vertex, np.array(P), np.array(Pt)))
        return orig_root(self, vertex, P, Pt)

    problem, method = _load(EXACT)
    B.BeliefTree.append_batch, B.BeliefTree.add_root = rec_batch, rec_root
    try:
        r = plan(problem, method, planner="bbt", seed=0, stop="exhaust", max_samples=100,
                 time_limit=seconds)
    finally:
        B.BeliefTree.append_batch, B.BeliefTree.add_root = orig_batch, orig_root
    return roots[-1], calls, r


def replay(root, calls):
    """Replay into a plain and an indexed tree, alternating; per batch: candidates, the
    mean set size at their vertices, seconds plain / indexed."""
    from bbt.engine.belief import BeliefTree

    trees = {False: BeliefTree(epsilon=0.0, index=False),
             True: BeliefTree(epsilon=0.0, index=True)}
    for t in trees.values():
        t.add_root(*root)
    rows = []
    for vertices, Ps, Pts, costs, parents, edges in calls:
        sizes = [len(trees[False].at_vertex.get(v, ())) for v in vertices]
        secs, stats = {}, {}
        for flag in ((False, True) if len(rows) % 2 == 0 else (True, False)):
            t0 = time.perf_counter()
            _, st = trees[flag].append_batch(vertices, Ps, Pts, costs, parents, edges)
            secs[flag] = time.perf_counter() - t0
            stats[flag] = st
        if not np.array_equal(stats[False], stats[True]):
            raise AssertionError("indexed and plain AppendBelief disagree")
        rows.append((len(vertices), sizes, secs[False], secs[True]))
    a, b = trees[False], trees[True]
    if [nd.alive for nd in a.nodes] != [nd.alive for nd in b.nodes]:
        raise AssertionError("indexed and plain trees differ")
    return rows, a, b


def report_replay(rows, plain, indexed) -> None:
    per_vertex = np.array(sorted(len(v) for v in plain.at_vertex.values()))
    print(f"replayed {len(rows)} batches, {sum(r[0] for r in rows)} candidates: "
          f"{len(plain.nodes)} nodes created, {plain.alive_count()} alive on "
          f"{per_vertex.size} vertices; identical decisions")
    print(f"alive nodes per vertex: median {np.median(per_vertex):.0f}, "
          f"p90 {np.percentile(per_vertex, 90):.0f}, max {per_vertex.max()}")
    # batches binned by the mean size of the set at their candidates' vertices (AppendBelief
    # runs a batch at a time, so time per candidate is a batch's time over its candidates)
    mean_size = np.array([np.mean(r[1]) for r in rows])
    ncand = np.array([r[0] for r in rows])
    t_plain = np.array([r[2] for r in rows])
    t_index = np.array([r[3] for r in rows])
    print("mean set size at the candidates' vertices | batches | candidates | "
          "plain us/cand | indexed us/cand | ratio")
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = (mean_size >= lo) & (mean_size < hi)
        if not m.any():
            continue
        tp = t_plain[m].sum() / ncand[m].sum() * 1e6
        ti = t_index[m].sum() / ncand[m].sum() * 1e6
        label = f"{lo}-{hi}" if hi < 10**9 else f">= {lo}"
        print(f"{label:>41} | {int(m.sum()):7d} | {int(ncand[m].sum()):10d} | {tp:13.1f} | "
              f"{ti:15.1f} | {tp / ti:5.1f}x")
    cand_size = np.concatenate([np.asarray(r[1]) for r in rows])
    tp, ti = sum(r[2] for r in rows), sum(r[3] for r in rows)
    print(f"{'all':>41} | {len(rows):7d} | {cand_size.size:10d} | total {tp:.2f} s | "
          f"total {ti:.2f} s | {tp / ti:5.1f}x")
    c = indexed.index_counters
    pairs = int(c[2] + c[3] + c[4])
    allpairs = int(cand_size.sum())
    print(f"index work: {c[0]} blocks skipped, {c[1]} scanned ({c[0] / max(c[0] + c[1], 1):.0%}"
          f" skipped); {pairs} pair tests (found a dominator {c[2]}, found none {c[3]}, "
          f"dominated search {c[4]}) vs {allpairs} candidate-member pairs in the plain test; "
          f"{c[5]} candidates dominated")


def end_to_end(limit: float, exact_indexed_only: bool = False) -> None:
    from bbt.api import plan
    from bbt.engine import instrument as I

    runs = (("exact, indexed", EXACT, True), ("exact, plain", EXACT, False),
            ("relative 4e-3, indexed", ["planner.epsilon=0.0", "planner.epsilon_rel=0.004"],
             True),
            ("relative 4e-3, plain", ["planner.epsilon=0.0", "planner.epsilon_rel=0.004"],
             False))
    for label, over, flag in runs[:1] if exact_indexed_only else runs:
        problem, method = _load(over)
        prof = I.Profile()
        t0 = time.perf_counter()
        with I.profiling(prof):
            r = plan(problem, method, planner="bbt", seed=0, stop="exhaust", max_samples=100,
                     time_limit=limit, pareto_index=flag)
        wall = time.perf_counter() - t0
        s = r.stats
        done = s["samples"] >= 100 and wall < limit
        secs = ", ".join(f"{k} {v:.2f}" for k, v in sorted(prof.seconds.items(),
                                                           key=lambda kv: -kv[1]) if v >= 0.01)
        how = "exhausted" if done else f"stopped at the {limit:g} s limit"
        print(f"{label}: wall {wall:.2f} s ({how}), "
              f"{s['samples']} samples, {s['vertices']} vertices, {s['propagations']} "
              f"propagations, {s['belief_nodes']} alive / {s['belief_nodes_created']} created "
              f"belief nodes, best cost {r.best_cost}")
        print(f"    seconds: {secs}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", type=float, default=20.0, help="seconds of run to record")
    ap.add_argument("--limit", type=float, default=120.0, help="end-to-end wall limit (s)")
    ap.add_argument("--skip-end-to-end", action="store_true")
    ap.add_argument("--end-to-end-only", action="store_true",
                    help="only the exact-order indexed end-to-end run (no replay)")
    args = ap.parse_args(argv)
    from bbt.engine import kernels

    if not kernels.ENABLED:
        print("the index needs numba")
        return 1
    if args.end_to_end_only:
        end_to_end(args.limit, exact_indexed_only=True)
        return 0
    root, calls, _ = record(args.record)
    rows, plain, indexed = replay(root, calls)
    report_replay(rows, plain, indexed)
    if not args.skip_end_to_end:
        end_to_end(args.limit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
