"""Two kernels of the first solution's time, timed against what they replaced, in one process.

1. *Monte Carlo chance of a propagated batch* (``kernels._mc_pairs``).  The calls of a BBT
   run to its first solution (env1 and env2, ``--seed``) are recorded, then replayed into
   this checkout's kernel and, with ``--before DIR``, into the kernel of another checkout's
   ``bbt/engine/kernels.py`` (loaded as a module of its own, uncached), alternating call
   sets; the decisions (max probability, worst step, violation) must be equal.
2. *Closed-form Connect* (``ClosedFormLinear.connect_many``) on groups shaped like RRG-D's
   (a sample and nine neighbours within 2 m, both directions): the compiled edges against
   the BLAS path (``kernels.use("numpy")``), microseconds per edge, alternating; the
   horizons must agree and the states to 1e-10.

    OPENBLAS_NUM_THREADS=1 python experiments/bench_kernels_ab.py [--before DIR] [--seed 0]

Best of ``--reps`` repetitions; ratios within one run are what to compare (the machine's
speed varies from run to run).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent


def _record(file: Path, seed: int) -> list:
    from bbt.api import plan
    from bbt.apps.config import load_problem
    from bbt.engine import kernels

    problem, method = load_problem(file)
    method = method.with_planner_params(bridge=None, bridge_std=None, park=True)
    calls = []
    inner = kernels._mc_pairs_jit

    def recorder(*args):
        calls.append(args)
        return inner(*args)

    kernels._mc_pairs_jit = recorder
    try:
        plan(problem, method, planner="bbt", seed=seed, stop="first", time_limit=60)
    finally:
        kernels._mc_pairs_jit = inner
    return calls


def _load_before(root: Path):
    src = (root / "bbt" / "engine" / "kernels.py").read_text().replace("cache=True",
                                                                        "cache=False")
    path = Path(os.environ.get("TMPDIR", "/tmp")) / "bbt_kernels_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("bbt_kernels_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _best(fn, reps: int) -> float:
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_chance(seed: int, before: Path | None, reps: int) -> None:
    from bbt.engine import kernels

    old = _load_before(before)._mc_pairs_jit if before else None
    for name in ("double_integrator_env1", "double_integrator_env2"):
        calls = _record(HERE / f"{name}.toml", seed)
        new = kernels._mc_pairs_jit
        fns = {"this checkout": new} | ({"before": old} if old is not None else {})
        outs = {k: [f(*a) for a in calls] for k, f in fns.items()}    # also compiles
        times = {k: np.inf for k in fns}
        for _ in range(reps):
            for k, f in fns.items():
                times[k] = min(times[k], _best(lambda f=f, c=calls: [f(*a) for a in c], 1))
        tested = sum(int(o[3]) for o in outs["this checkout"])
        steps = sum(int(a[0].sum()) for a in calls)
        line = (f"{name} seed {seed}: {len(calls)} calls, {steps} steps, {tested} points "
                f"tested; this checkout {times['this checkout'] * 1e3:.2f} ms")
        if old is not None:
            # the decisions (max probability, worst step, violation) and the finiteness
            # flag; the points tested may differ (a faster kernel may test fewer)
            same = all(all(np.array_equal(x, y) for x, y in zip(a[:3], b[:3], strict=True))
                       and a[4] == b[4]
                       for a, b in zip(outs["before"], outs["this checkout"], strict=True))
            before_tested = sum(int(o[3]) for o in outs["before"])
            line += (f", before {times['before'] * 1e3:.2f} ms ({before_tested} points), "
                     f"ratio {times['before'] / times['this checkout']:.2f}x, identical "
                     f"decisions: {same}")
        print(line, flush=True)


def bench_connect(reps: int) -> None:
    from bbt.apps.config import load_problem
    from bbt.engine import kernels

    problem, method = load_problem(HERE / "double_integrator_env1.toml")
    st = method.make_steering(problem)
    rng = np.random.default_rng(0)
    groups = []
    for _ in range(300):
        xa = np.r_[rng.uniform(0, 10, 2), 0.0, 0.0]
        pairs = []
        for _ in range(9):
            xb = np.r_[xa[:2] + rng.uniform(-2, 2, 2), 0.0, 0.0]
            pairs += [(xa, xb), (xb, xa)]
        groups.append(pairs)
    n = sum(len(g) for g in groups)

    def run():
        return [e for g in groups for e in st.connect_many(g)]

    compiled = run()
    with kernels.use("numpy"):
        blas = run()
    horizons = all(bool(a) == bool(b) and (not a or a.steps == b.steps)
                   for a, b in zip(compiled, blas, strict=True))
    err = max(float(np.abs(a.states - b.states).max()) for a, b in zip(compiled, blas,
                                                                       strict=True) if a)
    t_c = t_b = np.inf
    for _ in range(reps):
        t_c = min(t_c, _best(run, 1))
        with kernels.use("numpy"):
            t_b = min(t_b, _best(run, 1))
    print(f"closed-form connect_many, {n} edges in {len(groups)} groups: compiled "
          f"{t_c / n * 1e6:.2f} us/edge, BLAS path {t_b / n * 1e6:.2f} us/edge, ratio "
          f"{t_b / t_c:.2f}x; same horizons: {horizons}, largest state difference {err:.1e}")
    if not (horizons and err <= 1e-10):
        raise SystemExit("the compiled and BLAS closed forms disagree")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None,
                    help="another checkout whose Monte Carlo kernel to time against")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    bench_chance(args.seed, args.before, args.reps)
    bench_connect(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
