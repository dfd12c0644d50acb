"""Median time per ``connect(x_a, x_b)`` call for every available steering backend.

Usage::

    OPENBLAS_NUM_THREADS=1 python experiments/bench_connect.py [--pairs 200] [--seed 0]

For every (backend, model) pair below that can be built here, the same seeded random pairs
of states (positions uniform in a 10 x 10 box, targets within 2.5 of the start, as the
RRG near radius gives; headings uniform in [-pi, pi), velocities / speeds as noted) are
connected twice: the first pass includes one-off setup work done lazily by some backends
(the CasADi backend builds one Ipopt solver per horizon length, cvxpy one problem per
horizon), the second pass is the steady state a planner sees after a few samples.
Printed: pairs, successful connects, median and 90th percentile per call (ms).

Models: the paper's double integrator (``bbt.plugins.models.double_integrator``), the same declared
symbolically (``SymbolicModel``), the unit-speed Dubins/unicycle model (``DubinsModel`` and
its symbolic twin) and the 4-state car of ``experiments/car4_symbolic.toml``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import steering  # noqa: E402
from bbt.plugins.models import double_integrator  # noqa: E402
from bbt.plugins.models.dubins import DubinsModel  # noqa: E402
from bbt.plugins.models.symbolic import SymbolicModel  # noqa: E402

HERE = Path(__file__).resolve().parent


def unicycle() -> SymbolicModel:
    return SymbolicModel(
        states=["px", "py", "th"], controls=["om"],
        dynamics=["px + v*cos(th)*dt", "py + v*sin(th)*dt", "th + om*dt"], dt=0.1,
        position=("px", "py"), process_std=[0.02, 0.02, 0.02], angles=("th",),
        params={"v": 1.0}, name="unicycle")


def di_symbolic() -> SymbolicModel:
    return SymbolicModel(
        states=["px", "py", "vx", "vy"], controls=["ax", "ay"],
        dynamics=["px + vx*dt + 0.5*ax*dt**2", "py + vy*dt + 0.5*ay*dt**2",
                  "vx + ax*dt", "vy + ay*dt"], dt=0.1, position=("px", "py"),
        process_std=[0.03, 0.03, 0.02, 0.02], name="double_integrator_symbolic")


def car4():
    from bbt.apps.config import load_problem

    problem, method = load_problem(HERE / "car4_symbolic.toml")
    return problem.model, dict(method.steering_params)


def pairs(kind: str, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        pa = rng.uniform(0.0, 10.0, 2)
        pb = pa + rng.uniform(-2.5, 2.5, 2)
        if kind == "di":          # velocities in [-0.5, 0.5]
            xa = np.r_[pa, rng.uniform(-0.5, 0.5, 2)]
            xb = np.r_[pb, rng.uniform(-0.5, 0.5, 2)]
        elif kind == "unicycle":  # headings in [-pi, pi)
            xa = np.r_[pa, rng.uniform(-math.pi, math.pi)]
            xb = np.r_[pb, rng.uniform(-math.pi, math.pi)]
        else:                     # car4: heading and speed in [0.8, 1.2] (the file's box)
            xa = np.r_[pa, rng.uniform(-math.pi, math.pi), rng.uniform(0.8, 1.2)]
            xb = np.r_[pb, rng.uniform(-math.pi, math.pi), rng.uniform(0.8, 1.2)]
        out.append((xa, xb))
    return out


def cases():
    """(label backend, label model, factory of the backend, pair kind)."""
    di = double_integrator(0.1)
    yield "closed_form", "double_integrator", \
        lambda: steering.get_backend("closed_form", model=di, time_weight=10.0,
                                     max_steps=60), "di"
    if "cvxpy" in steering.available_backends():
        yield "cvxpy", "double_integrator", \
            lambda: steering.get_backend("cvxpy", model=di, time_weight=10.0,
                                         max_steps=60), "di"
    yield "dubins", "dubins", \
        lambda: steering.get_backend("dubins", model=DubinsModel(dt=0.1)), "unicycle"
    yield "casadi", "double_integrator (symbolic, T=30)", \
        lambda: steering.get_backend("casadi", model=di_symbolic(), horizon=30), "di"
    yield "casadi", "unicycle (symbolic)", \
        lambda: steering.get_backend("casadi", model=unicycle()), "unicycle"

    def make_car():
        model, opts = car4()
        return steering.get_backend("casadi", model=model, **opts)

    yield "casadi", "car4 (symbolic, TOML)", make_car, "car4"


def run(backend, work) -> tuple[int, np.ndarray]:
    times = np.empty(len(work))
    ok = 0
    for i, (xa, xb) in enumerate(work):
        t0 = time.perf_counter()
        edge = backend.connect(xa, xb)
        times[i] = time.perf_counter() - t0
        ok += bool(edge)
    return ok, times


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    header = (f"{'backend':<12} {'model':<36} {'pairs':>5} {'ok':>5} "
              f"{'1st pass med':>12} {'med ms':>8} {'p90 ms':>8}")
    print(f"median time per connect call, {args.pairs} seeded random pairs (seed {args.seed})")
    print(header)
    print("-" * len(header))
    for name, label, factory, kind in cases():
        try:
            backend = factory()
        except Exception as exc:  # an unavailable/unfinished backend: report and go on
            print(f"{name:<12} {label:<36} unavailable: {type(exc).__name__}: {exc}")
            continue
        work = pairs(kind, args.pairs, args.seed)
        _, cold = run(backend, work)
        ok, warm = run(backend, work)
        print(f"{name:<12} {label:<36} {len(work):>5} {ok:>5} "
              f"{1e3 * np.median(cold):>12.3f} {1e3 * np.median(warm):>8.3f} "
              f"{1e3 * np.percentile(warm, 90):>8.3f}")


if __name__ == "__main__":
    main()
