"""Benchmarks (figures, not tests): ``bbt bench propagation|chance|planners|scaling``.

Measured in one run so that variants compare as ratios on a shared, noisy machine.

* :func:`bench_propagation` -- the batched covariance recursion versus the per-pair loop.
* :func:`bench_chance` -- both chance evaluators on the steps of (node, edge) pairs taken
  from a real BBT run on env1, batched in one call.
* :func:`bench_planners` -- every planner on every experiment: time and propagations to
  the first solution, best cost at fixed time budgets, and the share of the time spent in
  steering, propagation, chance constraints, nearest-neighbour search and bookkeeping
  (from the engine's own instrumentation, :mod:`bbt.engine.instrument`, recorded by the
  harness, :mod:`bbt.apps.harness.benchmark`).
* :func:`bench_scaling` -- time per BBT batch as the graph grows, and the nearest-neighbour
  query time of the KD-tree structure versus brute force at the same sizes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from bbt.apps.harness import stats as _stats
from bbt.apps.harness.benchmark import Benchmark, PlannerSpec, Request
from bbt.apps.harness.records import json_safe
from bbt.apps.harness.run import plan_one
from bbt.base.errors import HarnessError
from bbt.base.registry import CHANCE, PLANNERS

__all__ = ["bench_propagation", "bench_chance", "bench_planners", "bench_scaling",
           "SHARES", "default_configs", "format_chance", "format_planners",
           "format_propagation", "format_scaling", "peak_gflops", "plot_scaling"]

EXAMPLES = resources.files("bbt") / "examples"
ENV1 = Path(str(EXAMPLES / "double_integrator_env1.toml"))


def _edges(n_pairs: int, steps: int, seed: int):
    """(P0, Pt0, EdgeData list) for the 4x4 double integrator with varying sensing noise."""
    from bbt.engine.propagation import EdgeData
    from bbt.plugins.models import double_integrator
    from steering.gains import lqr_gain

    rng = np.random.default_rng(seed)
    m = double_integrator(0.1)
    K = lqr_gain(m.A, m.B, np.eye(4), np.eye(2))
    edges = []
    for _ in range(n_pairs):
        T = steps
        noise = np.where(rng.random(T + 1) < 0.3, 0.01, 1.0) ** 2
        edges.append(EdgeData(T=T, pos=rng.uniform(0, 10, (T + 1, 2)),
                              clearance=np.full(T + 1, np.inf), noise_var=noise, cost=1.0,
                              K=K))
    F = rng.standard_normal((n_pairs, 4, 4)) * 0.1
    Pt0 = F @ np.swapaxes(F, 1, 2) + 0.01 * np.eye(4)
    P0 = Pt0 + 0.05 * np.eye(4)
    return m, P0, Pt0, edges


class _NoChance:
    """Chance evaluator that accepts everything (isolates the covariance recursion)."""

    delta = 1.0
    name = "none"

    def probabilities(self, means, covs, clearance=None, decide=False):
        return np.zeros(len(means))


def peak_gflops(size: int = 512, repeats: int = 5) -> dict:
    """One core's achievable floating-point peak, measured: the best of ``repeats`` dense
    ``size x size`` matrix products (BLAS dgemm, ``2 size^3`` flops) in GFLOP/s.  It is one
    core's only when BLAS runs one thread (``OPENBLAS_NUM_THREADS=1``, which the result
    records)."""
    import os

    rng = np.random.default_rng(0)
    a = rng.random((size, size))
    b = rng.random((size, size))
    c = np.empty((size, size))
    np.matmul(a, b, out=c)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        np.matmul(a, b, out=c)
        best = min(best, time.perf_counter() - t)
    return {"peak_gflops": 2.0 * size ** 3 / best / 1e9,
            "peak_method": f"dgemm {size}x{size}, best of {repeats}",
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "unset")}


def _kernel_inputs(prop, P0, Pt0, edges):
    """The compiled recursion's inputs for constant-gain edges, as propagate_batch builds
    them (pairs sorted by length, per-step sensing variances padded)."""
    Ts = np.array([e.T for e in edges])
    order = np.argsort(-Ts, kind="stable")
    Tmax = int(Ts.max())
    noise_var = np.zeros((len(edges), Tmax + 1))
    for r, i in enumerate(order):
        noise_var[r, : edges[i].T + 1] = edges[i].noise_var
    K = edges[0].K
    A = prop.model.A
    return dict(P0=P0[order], Pt0=Pt0[order], T=Ts[order], noise_var=noise_var, depth=None,
                out_var=None, margin_sigma=prop.margin_sigma, pos=prop.pos, A=A,
                Acl=A + prop.model.B @ K, GG=prop.GG, KRK=K.T @ prop.dtR @ K)


def bench_propagation(pairs: int = 1000, steps: int = 50, repeats: int = 3,
                      loop_pairs: int = 100, seed: int = 0) -> dict:
    """Covariance-recursion throughput: batched engine versus the per-pair reference loop.

    Both run the same recursion on the same (node, edge) pairs, without the chance check.
    Returns steps per second for each and their ratio (best of ``repeats``); with Numba the
    batched engine runs the compiled kernel, and the NumPy batched path is timed as well
    (``numpy_batched_steps_per_s``), and so is the compiled recursion alone on the same
    pairs: the lane-parallel kernel the engine runs (``kernel_steps_per_s``) and the scalar
    kernel before it (``scalar_kernel_steps_per_s``), timed alternately in one loop.
    ``flops_per_step`` counts the lane kernel's operations
    (:func:`bbt.engine.lanes_gen.flops`); ``*_fraction_of_peak`` relates GFLOP/s to one
    core's measured peak (:func:`peak_gflops`).
    """
    from bbt.engine import kernels as _kernels
    from bbt.engine import lanes_gen
    from bbt.engine.propagation import Propagator, propagate_batch, propagate_reference

    loop_pairs = min(loop_pairs, pairs)
    m, P0, Pt0, edges = _edges(pairs, steps, seed)
    prop = Propagator(m, np.eye(2), _NoChance())
    compiled = _kernels.ENABLED
    best_b = best_np = np.inf
    res_np = None
    best_l = np.inf
    for _ in range(repeats):   # alternating, so that a change of load hits all three
        t = time.perf_counter()
        res = propagate_batch(prop, P0, Pt0, edges)
        best_b = min(best_b, time.perf_counter() - t)
        if compiled:   # the NumPy batched path on the same pairs
            with _kernels.use("numpy"):
                t = time.perf_counter()
                res_np = propagate_batch(prop, P0, Pt0, edges)
                best_np = min(best_np, time.perf_counter() - t)
        t = time.perf_counter()
        for i in range(loop_pairs):
            propagate_reference(prop, P0[i], Pt0[i], edges[i])
        best_l = min(best_l, time.perf_counter() - t)
    ref = propagate_reference(prop, P0[0], Pt0[0], edges[0])
    if not np.allclose(ref.P[-1], res.P[0], rtol=1e-9, atol=1e-12):
        raise RuntimeError("batched and reference propagation disagree")
    if res_np is not None and not np.allclose(res_np.P, res.P, rtol=1e-9, atol=1e-12):
        raise RuntimeError("compiled and NumPy batched propagation disagree")
    batched = pairs * steps / best_b
    loop = loop_pairs * steps / best_l
    numpy_batched = pairs * steps / best_np if res_np is not None else None
    flops = lanes_gen.flops(m.n)["total"] if m.n in lanes_gen.DIMENSIONS else None
    peak = peak_gflops(repeats=20)
    out = {"pairs": pairs, "steps_per_pair": steps, "compiled": bool(compiled),
           "batched_steps_per_s": batched, "numpy_batched_steps_per_s": numpy_batched,
           "loop_steps_per_s": loop, "speedup": batched / loop, "flops_per_step": flops,
           **peak, "kernel_steps_per_s": None, "scalar_kernel_steps_per_s": None}
    if compiled:
        inputs = _kernel_inputs(prop, P0, Pt0, edges)
        best_k = {"lanes": np.inf, "scalar": np.inf}
        got = {}
        for _ in range(max(repeats, 5)):
            for name in best_k:
                t = time.perf_counter()
                got[name] = _kernels.propagate_time_invariant(**inputs, kernel=name)
                best_k[name] = min(best_k[name], time.perf_counter() - t)
        if not all(np.array_equal(a, b, equal_nan=True)
                   for a, b in zip(got["lanes"], got["scalar"], strict=True)):
            raise RuntimeError("the lane and scalar kernels disagree")
        out["kernel_steps_per_s"] = pairs * steps / best_k["lanes"]
        out["scalar_kernel_steps_per_s"] = pairs * steps / best_k["scalar"]
        out["kernel_over_scalar"] = best_k["scalar"] / best_k["lanes"]
        out["kernel_over_loop"] = out["kernel_steps_per_s"] / loop
    if flops is not None:
        for key, rate in (("engine", batched), ("kernel", out["kernel_steps_per_s"]),
                          ("scalar_kernel", out["scalar_kernel_steps_per_s"])):
            if rate is not None:
                out[f"{key}_gflops"] = rate * flops / 1e9
                out[f"{key}_fraction_of_peak"] = out[f"{key}_gflops"] / peak["peak_gflops"]
    return {**out, **_bench_ekf(m, P0, Pt0, edges, repeats)}


def format_propagation(r: dict) -> str:
    """The report of :func:`bench_propagation`, one figure per line."""
    kind = "compiled kernel" if r["compiled"] else "NumPy"
    rows = [(f"batched engine ({kind})", f"{r['batched_steps_per_s']:12,.0f} steps/s")]
    if r.get("numpy_batched_steps_per_s"):
        rows.append(("NumPy batched path", f"{r['numpy_batched_steps_per_s']:12,.0f} steps/s"))
        rows.append(("engine / NumPy batched",
                     f"{r['batched_steps_per_s'] / r['numpy_batched_steps_per_s']:12.1f}x"))
    rows.append(("per-pair loop", f"{r['loop_steps_per_s']:12,.0f} steps/s"))
    rows.append(("engine / loop", f"{r['speedup']:12.1f}x"))
    if r.get("kernel_steps_per_s"):
        rows += [("recursion alone: lane kernel", f"{r['kernel_steps_per_s']:12,.0f} steps/s"),
                 ("recursion alone: scalar kernel",
                  f"{r['scalar_kernel_steps_per_s']:12,.0f} steps/s"),
                 ("lane / scalar kernel", f"{r['kernel_over_scalar']:12.2f}x"),
                 ("lane kernel / loop", f"{r['kernel_over_loop']:12.1f}x")]
    if r.get("flops_per_step"):
        rows.append(("flops per step (lane kernel count)", f"{r['flops_per_step']:12d}"))
        rows.append((f"one core's peak ({r['peak_method']}, BLAS threads "
                     f"{r['blas_threads']})", f"{r['peak_gflops']:12.1f} GFLOP/s"))
        for key, label in (("engine", "engine"), ("kernel", "lane kernel"),
                           ("scalar_kernel", "scalar kernel")):
            if f"{key}_gflops" in r:
                rows.append((f"{label}: GFLOP/s, fraction of peak",
                             f"{r[f'{key}_gflops']:12.2f}  {r[f'{key}_fraction_of_peak']:6.1%}"))
    if r.get("ekf_batched_steps_per_s"):
        rows.append((f"EKF path (landmarks, {r['ekf_rows']} rows, NumPy)",
                     f"{r['ekf_batched_steps_per_s']:12,.0f} steps/s"))
    width = max(len(label) for label, _ in rows) + 2
    return "\n".join(
        [f"covariance propagation, 4x4 double integrator, {r['pairs']} pairs x "
         f"{r['steps_per_pair']} steps (OPENBLAS_NUM_THREADS={r['blas_threads']})"]
        + [f"  {label:<{width}}{value}" for label, value in rows])


def _bench_ekf(model, P0, Pt0, edges, repeats: int) -> dict:
    """The EKF path (a nonlinear sensor, C_k and R_k per step) on the same pairs: range and
    bearing to 4 landmarks within 4 m (8 rows, availability with margin_sigma = 1), C_k, R_k
    and the availability evaluated along each nominal beforehand, as the graph does."""
    from bbt.engine.propagation import EdgeData, Propagator, propagate_batch, propagate_reference
    from bbt.engine.sensing import track
    from bbt.plugins.sensors import Landmarks

    sensor = Landmarks(model, landmarks=[[2.5, 2.5], [7.5, 2.5], [2.5, 7.5], [7.5, 7.5]],
                       max_range=4.0, noise_std={"range": "0.05 + 0.02*r",
                                                 "bearing": "0.02"})
    prop = Propagator(model, np.eye(2), _NoChance(), margin_sigma=1.0, sensor=sensor)
    out = []
    for e in edges:
        X = np.column_stack([e.pos, np.zeros((e.T + 1, 2))])
        tr = track(sensor, X)
        out.append(EdgeData(T=e.T, pos=e.pos, clearance=e.clearance,
                            noise_var=tr.var.min(axis=1), cost=e.cost, K=e.K, H=tr.H,
                            Rvar=tr.var, avail_g=tr.g, avail_dg=tr.dg))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        res = propagate_batch(prop, P0, Pt0, out)
        best = min(best, time.perf_counter() - t)
    ref = propagate_reference(prop, P0[0], Pt0[0], out[0])
    if not np.allclose(ref.P[-1], res.P[0], rtol=1e-9, atol=1e-12):
        raise RuntimeError("batched and reference EKF propagation disagree")
    steps = sum(e.T for e in out)
    return {"ekf_batched_steps_per_s": steps / best, "ekf_rows": int(sensor.ny)}


# ------------------------------------------------------------------------------------------
# shared helpers


def _load(config):
    from bbt.apps.config import load_problem

    return load_problem(config)


def _quartiles(values) -> dict | None:
    """Median and inter-quartile range, unsolved (None) as +inf (:mod:`.stats`); None when
    there are no values."""
    q = _stats.quartiles(values)
    if not q["n"]:
        return None
    return {"median": q["median"], "q1": q["q1"], "q3": q["q3"], "n": q["finite"]}


def _median(values) -> float | None:
    v = [float(x) for x in values if x is not None]
    return float(np.median(v)) if v else None


# ------------------------------------------------------------------------------------------
# chance constraints


class _RecordingChance:
    """Chance evaluator that accepts everything and keeps the inputs of its (single) call."""

    delta = 1.0
    name = "recorder"

    def probabilities(self, means, covs, clearance=None, decide=False):
        self.means = np.array(means, dtype=float)
        self.covs = np.array(covs, dtype=float)
        self.clearance = np.array(clearance, dtype=float)
        return np.zeros(len(self.means))


def _captured_pairs(config, seed: int, max_samples: int | None):
    """(P0, Pt0, edges) of every (node, edge) pair a BBT run to its first solution propagated
    (from the engine's ``propagate`` event)."""
    from bbt.engine.instrument import Profile

    calls = []

    def on_event(name, source, data):
        if name == "propagate":
            calls.append((np.array(data["P0"], dtype=float), np.array(data["Pt0"], dtype=float),
                          list(data["edges"])))

    result, _ = plan_one(Request(config, stop="first", max_samples=max_samples, seeds=[seed]),
                         PlannerSpec("bbt"), seed, profile=Profile(on_event=on_event))
    if result.interrupted:
        raise KeyboardInterrupt
    if not calls:
        raise RuntimeError("the planning run propagated no (node, edge) pair")
    P0 = np.concatenate([c[0] for c in calls])
    Pt0 = np.concatenate([c[1] for c in calls])
    edges = [e for c in calls for e in c[2]]
    return P0, Pt0, edges, result


def bench_chance(pairs: int = 1000, repeats: int = 5, seed: int = 0, config=None,
                 run_samples: int | None = None) -> dict:
    """Throughput of both chance evaluators, batched over all steps of many pairs in one call.

    A BBT run (``seed``) on ``config`` (default: env1) to its first solution records every
    (node, edge) pair it propagates; ``pairs`` of them (a seeded random subset) are propagated
    once more with a recording evaluator, which yields the position means, covariances and
    clearances of all their steps exactly as the planner hands them to the chance check in
    one call.  On these steps, in the same run (``repeats`` interleaved repetitions, median):

    * Monte Carlo in planner mode (``decide=True``: clearance skip, radial bound, then the
      samples of the remaining steps that lie outside the clearance radius tested point by
      point),
    * Monte Carlo full estimate (``decide=False``: clearance skip, all other steps tested),
    * the Gaussian bound (every step).

    The Monte Carlo counts are measured, not inferred: ``MonteCarloChance.points_tested``
    over an extra untimed call (planner mode stops counting a step at ``ceil(delta N)``
    hits).  Throughputs are
    steps per second over *all* steps, and for Monte Carlo also tested points per second
    (points actually tested only).  The keys are those of the returned dict (see the code);
    ``gb_over_mc_planner`` is the ratio of the steps-per-second figures.
    """
    from bbt.engine.propagation import Propagator, propagate_batch
    from bbt.plugins.chance import GaussianBoundChance, MonteCarloChance

    if pairs < 1 or repeats < 1:
        raise HarnessError("pairs and repeats must be at least 1")
    config = ENV1 if config is None else config
    problem, pc = _load(config)
    P0, Pt0, edges, _ = _captured_pairs(config, seed, run_samples)
    rng = np.random.default_rng(seed)
    take = np.sort(rng.choice(len(edges), size=min(pairs, len(edges)), replace=False))
    rec = _RecordingChance()
    propagate_batch(Propagator(problem.model, pc.weights(problem)[1], rec), P0[take], Pt0[take],
                    [edges[i] for i in take])
    means, covs, clear = rec.means, rec.covs, rec.clearance
    S = len(means)
    env = problem.environment
    mc = MonteCarloChance(env, problem.delta, **CHANCE.validate(
        "monte_carlo", {k: v for k, v in pc.chance_params.items()
                        if k in CHANCE.params("monte_carlo")}))
    gb = GaussianBoundChance(env, problem.delta)

    # Counts: sample points actually tested for collision (one untimed call each).
    before = mc.points_tested
    p_dec = mc.probabilities(means, covs, clear, decide=True)
    pts_dec = mc.points_tested - before
    before = mc.points_tested
    p_est = mc.probabilities(means, covs, clear)
    pts_est = mc.points_tested - before
    if not np.array_equal(p_dec < mc.delta, p_est < mc.delta):
        raise RuntimeError("Monte Carlo planner mode and full estimate decide differently")
    from bbt.plugins.chance import chol2

    skip = mc.skip_mask(covs, clear)
    skipped = int(np.count_nonzero(skip))
    bound = mc._radial_bound(*chol2(covs), clear)
    tested_est = int(np.count_nonzero(~skip))
    tested_dec = int(np.count_nonzero(~skip & (bound >= mc.delta * mc.samples)))

    from bbt.engine import kernels as _kernels

    compiled = _kernels.ENABLED
    t_dec, t_est, t_gb, t_np = [], [], [], []
    clock = time.perf_counter
    for _ in range(repeats):
        t = clock()
        mc.probabilities(means, covs, clear, decide=True)
        t_dec.append(clock() - t)
        if compiled:   # the NumPy twin of the compiled kernel, same inputs
            with _kernels.use("numpy"):
                t = clock()
                mc.probabilities(means, covs, clear, decide=True)
                t_np.append(clock() - t)
        t = clock()
        mc.probabilities(means, covs, clear)
        t_est.append(clock() - t)
        t = clock()
        p_gb = gb.probabilities(means, covs, clear)
        t_gb.append(clock() - t)
    s_dec, s_est, s_gb = (float(np.median(t)) for t in (t_dec, t_est, t_gb))
    s_np = float(np.median(t_np)) if t_np else None
    return {
        "mc_compiled": bool(compiled),
        "mc_planner_numpy_s": s_np,
        "mc_compiled_over_numpy": None if s_np is None else s_np / s_dec,
        "config": str(config), "problem": problem.name, "seed": seed, "repeats": repeats,
        "pairs": int(len(take)), "pairs_available": len(edges), "steps": S,
        "delta": mc.delta, "mc_samples": mc.samples,
        "mc_steps_skipped": skipped,
        "mc_steps_bounded": int(S - skipped - tested_dec),
        "mc_steps_tested": int(tested_dec), "mc_points_tested": int(pts_dec),
        "mc_planner_s": s_dec, "mc_planner_steps_per_s": S / s_dec,
        "mc_planner_points_per_s": pts_dec / s_dec,
        "mc_estimate_steps_tested": int(tested_est), "mc_estimate_points_tested": int(pts_est),
        "mc_estimate_s": s_est, "mc_estimate_steps_per_s": S / s_est,
        "mc_estimate_points_per_s": pts_est / s_est,
        "gb_s": s_gb, "gb_steps_per_s": S / s_gb,
        "gb_over_mc_planner": (S / s_gb) / (S / s_dec),
        "mc_steps_over_delta": int(np.count_nonzero(p_est >= mc.delta)),
        "gb_steps_over_delta": int(np.count_nonzero(p_gb >= gb.delta)),
    }


def format_chance(r: dict) -> str:
    """Markdown table of :func:`bench_chance`."""
    S = r["steps"]
    lines = [
        f"chance constraints on {r['problem']}: {r['pairs']} (node, edge) pairs of a BBT run "
        f"(seed {r['seed']}, {r['pairs_available']} propagated to its first solution), "
        f"{S} steps in one call, delta {r['delta']}, median of {r['repeats']}",
        "",
        "| evaluator | steps | skipped (clearance) | decided by radial bound | tested steps "
        "| tested points | time [s] | steps/s | tested points/s | steps with P >= delta |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| Monte Carlo ({r['mc_samples']} samples), planner mode | {S} | "
        f"{r['mc_steps_skipped']} | {r['mc_steps_bounded']} | {r['mc_steps_tested']} | "
        f"{r['mc_points_tested']:,} | {r['mc_planner_s']:.4f} | "
        f"{r['mc_planner_steps_per_s']:,.0f} | {r['mc_planner_points_per_s']:,.0f} | "
        f"{r['mc_steps_over_delta']} |",
        f"| Monte Carlo ({r['mc_samples']} samples), full estimate | {S} | "
        f"{r['mc_steps_skipped']} | - | {r['mc_estimate_steps_tested']} | "
        f"{r['mc_estimate_points_tested']:,} | {r['mc_estimate_s']:.4f} | "
        f"{r['mc_estimate_steps_per_s']:,.0f} | {r['mc_estimate_points_per_s']:,.0f} | "
        f"{r['mc_steps_over_delta']} |",
        *([f"| Monte Carlo, planner mode, NumPy path | {S} | {r['mc_steps_skipped']} | "
           f"{r['mc_steps_bounded']} | {r['mc_steps_tested']} | - | "
           f"{r['mc_planner_numpy_s']:.4f} | {S / r['mc_planner_numpy_s']:,.0f} | - | "
           f"{r['mc_steps_over_delta']} |"] if r.get("mc_planner_numpy_s") else []),
        f"| Gaussian bound | {S} | - | - | {S} | - | {r['gb_s']:.4f} | "
        f"{r['gb_steps_per_s']:,.0f} | - | {r['gb_steps_over_delta']} |",
        "",
        f"Gaussian bound / Monte Carlo (planner mode), steps per second: "
        f"{r['gb_over_mc_planner']:.2f}x",
    ]
    if r.get("mc_compiled_over_numpy"):
        lines.append(f"Monte Carlo planner mode, compiled kernel / NumPy path: "
                     f"{r['mc_compiled_over_numpy']:.1f}x")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------
# time shares of a planning run

SHARES = ("steering", "propagation", "chance", "nearest", "bookkeeping")
#: Parts of bookkeeping that the engine times separately (reported beside the shares).
_PARTS = ("append_belief", "sampling")


def _seconds(snap: dict | None) -> dict | None:
    """Seconds per share of an engine profile snapshot (:meth:`Profile.snapshot`):
    ``bookkeeping`` is everything but steering, propagation, chance and nearest (of which
    ``append_belief`` and ``sampling`` are timed parts)."""
    if snap is None:
        return None
    s = {c: float(snap.get(c, 0.0)) for c in SHARES[:-1]}
    s["bookkeeping"] = max(float(snap["total"]) - sum(s.values()), 0.0)
    for c in _PARTS:
        s[c] = float(snap.get(c, 0.0))
    s["total"] = float(snap["total"])
    return s


def _shares(seconds: dict | None) -> dict | None:
    if seconds is None or not seconds["total"] > 0:
        return None
    return {c: seconds[c] / seconds["total"] for c in (*SHARES, *_PARTS)}


def _cost_at(trace, budget: float) -> float | None:
    costs = [c for t, c in trace if t <= budget]
    return float(min(costs)) if costs else None


def _bench_run(rec: dict, budgets: Sequence[float]) -> dict:
    """The per-run entry of :func:`bench_planners`: the harness record plus its time shares.

    The run (``Request(profile=True, horizon=max(budgets))``) lasts until the largest budget
    has passed *and* a solution was found (so that the time to the first solution is never
    censored by the budgets), or until the sample budget and the queues are exhausted, or at
    the latest ``max_time`` seconds.  Up to the first solution the run is the one
    ``stop="first"`` would make; best cost at a budget ``b`` is the best solution found by
    ``b``, as ``stop="time"`` with ``time_limit=b`` reports it.
    """
    prof = rec.get("profile") or {}
    first, run = _seconds(prof.get("seconds_first")), _seconds(prof.get("seconds_run"))
    out = dict(rec)
    out.update({
        "best_cost_at": {f"{b:g}": _cost_at(rec["trace"], b) for b in budgets},
        "run_s": None if run is None else run["total"],
        "seconds_first": first, "seconds_run": run,
        "shares_first": _shares(first), "shares_run": _shares(run),
        "timed_calls": dict(prof.get("calls") or {}),
        "counters": dict(prof.get("counters") or {}),
    })
    return out


def default_configs() -> list[Path]:
    """The problem files shipped with the package (``bbt/examples/*.toml``, sorted)."""
    return sorted(Path(str(EXAMPLES)).glob("*.toml"))


def _select_configs(configs, include_slow: bool):
    chosen, skipped = [], []
    for path in configs:
        try:
            problem, pc = _load(path)
        except Exception as exc:  # "every experiment that loads": report the others
            skipped.append({"config": str(path), "reason": f"does not load: {exc}"})
            continue
        if pc.steering == "casadi" and not include_slow:
            skipped.append({"config": str(path), "reason": "casadi steering (slow); "
                            "--include-slow runs it"})
            continue
        chosen.append((Path(path), problem.name))
    return chosen, skipped


def _summarize(config, name, planner, runs, budgets) -> dict:
    solved = [r for r in runs if r["first_solution_time_s"] is not None]

    def share_medians(key, rs):
        rs = [r[key] for r in rs if r[key] is not None]
        if not rs:
            return None
        return {c: float(np.median([x[c] for x in rs])) for c in (*SHARES, *_PARTS)}

    def pooled(key, rs):
        rs = [r[key] for r in rs if r[key] is not None]
        total = sum(x["total"] for x in rs)
        if not rs or not total > 0:
            return None
        return {c: sum(x[c] for x in rs) / total for c in (*SHARES, *_PARTS)}

    cost_at = {}
    for b in budgets:        # unsolved by b: +inf (bbt.apps.harness.stats)
        q = _stats.cost_at(runs, b)
        cost_at[f"{b:g}"] = {"median": q["median"], "q1q3": [q["q1"], q["q3"]],
                             "solved": q["solved"]}
    return {
        "config": str(config), "problem": name, "planner": planner,
        "seeds": len(runs), "solved": len(solved),
        "first_solution_time_s": _quartiles(r["first_solution_time_s"] for r in runs),
        "first_solution_propagations":
            _quartiles(r["first_solution_propagations"] for r in runs),
        "best_cost_at": cost_at,
        "time_shares_first": share_medians("shares_first", solved),
        "time_shares_first_pooled": pooled("seconds_first", solved),
        "time_shares_run": share_medians("shares_run", runs),
        "runs": runs,
    }


def bench_planners(configs: Sequence | None = None, seeds: int = 5,
                   budgets: Sequence[float] = (1.0, 3.0, 10.0), include_slow: bool = False,
                   max_samples: int | None = None, max_time: float = 120.0,
                   planners: Sequence[str] | None = None,
                   log: Callable[[str], None] | None = None) -> dict:
    """Every planner on every experiment config, seeds ``0..seeds-1``.

    Per (config, planner): time and propagations to the first solution (median and IQR over
    the solved seeds), best cost at each time budget (median over the seeds solved by then),
    and the share of the time to the first solution (``time_shares_first``: median over the
    solved seeds of each run's share; ``..._pooled``: summed seconds over summed time) and of
    the whole run (``time_shares_run``) spent in ``steering``, ``propagation``, ``chance``,
    ``nearest`` and ``bookkeeping`` (the rest; ``append_belief`` is the part of it spent in
    AppendBelief), measured by :class:`TimeShares`.  See :func:`_profiled_run` for when a
    run stops.  Runs are interleaved (seed-major) so that machine noise spreads over all
    variants.  ``configs`` defaults to :func:`default_configs`; files that do not load are
    reported under ``skipped``, as are casadi-steered ones unless ``include_slow``.
    """

    budgets = sorted(float(b) for b in budgets)
    if not budgets or not all(b > 0 and math.isfinite(b) for b in budgets):
        raise HarnessError("budgets must be positive finite numbers")
    if seeds < 1:
        raise HarnessError("seeds must be at least 1")
    names = PLANNERS.names() if planners is None else list(planners)
    chosen, skipped = _select_configs(default_configs() if configs is None else configs,
                                      include_slow)
    runs: dict = {(str(c), p): [] for c, _ in chosen for p in names}
    horizon = max(budgets)
    for config, name in chosen:
        bench = Benchmark(Request(config, stop="time", time_limit=max(max_time, horizon),
                                  max_samples=max_samples, seeds=seeds, profile=True,
                                  horizon=horizon))
        for planner in names:
            bench.add_planner(planner)

        def post(rec, config=config, name=name):
            run = _bench_run(rec, budgets)
            runs[(str(config), rec["planner"])].append(run)
            if log is not None:
                t = run["first_solution_time_s"]
                log(f"{name} {run['planner']} seed {run['seed']}: {run['status']}, first "
                    f"solution {'-' if t is None else f'{t:.2f} s'}, run {run['run_s']:.1f} s")

        def failed(spec, seed, reason):
            raise RuntimeError(f"{spec.key} seed {seed}: {reason}")

        bench.post_run.append(post)
        bench.on_failed.append(failed)
        res = bench.run()
        if res.interrupted:
            raise KeyboardInterrupt
    results = [_summarize(c, name, p, runs[(str(c), p)], budgets)
               for c, name in chosen for p in names]
    out = {"seeds": seeds, "budgets_s": budgets, "planners": names,
           "max_samples": max_samples, "max_time_s": max_time,
           "configs": [str(c) for c, _ in chosen], "skipped": skipped, "results": results}
    out["paired"] = paired_costs(out)
    return json_safe(out)


def paired_costs(r: dict, reference: str = "bbt") -> list[dict]:
    """Best cost at each budget, each planner against ``reference`` on the seeds that both
    have solved by then (the per-planner medians of :func:`_summarize` are over different
    seed sets).  Per (problem, planner, budget): the number of common seeds, both medians
    over them, and on how many of them the planner's cost is higher (relative 1e-9)."""
    by = {(s["problem"], s["planner"]): s for s in r["results"]}
    out = []
    for (problem, planner), s in by.items():
        ref = by.get((problem, reference))
        if planner == reference or ref is None:
            continue
        for b in (f"{x:g}" for x in r["budgets_s"]):
            p = _stats.paired(s["runs"], ref["runs"], lambda run, b=b: run["best_cost_at"][b])
            del p["ratio_median"]
            out.append({"problem": problem, "planner": planner, "reference": reference,
                        "budget_s": b, **p})
    return out


def format_planners(r: dict) -> str:
    """Markdown tables of :func:`bench_planners`."""

    def q(d, spec):
        if d is None:
            return "-"

        def f(x):   # None: +inf, the run(s) it depends on are unsolved
            return "inf" if x is None else format(x, spec)

        return f"{f(d['median'])} [{f(d['q1'])}, {f(d['q3'])}]"

    def pct(d, c):
        return "-" if d is None else f"{100 * d[c]:.1f}"

    bud = [f"{b:g}" for b in r["budgets_s"]]
    head = ("| problem | planner | solved | first solution [s] median [IQR] | propagations "
            "median [IQR] | " + " | ".join(f"cost @ {b} s (n)" for b in bud) + " |")
    out = [f"{r['seeds']} seeds per (problem, planner); budgets {', '.join(bud)} s", "",
           head, "|" + "---|" * (5 + len(bud))]
    for s in r["results"]:
        costs = []
        for b in bud:
            c = s["best_cost_at"][b]
            costs.append("-" if c["median"] is None else f"{c['median']:.2f} ({c['solved']})")
        out.append(f"| {s['problem']} | {s['planner']} | {s['solved']}/{s['seeds']} | "
                   f"{q(s['first_solution_time_s'], '.2f')} | "
                   f"{q(s['first_solution_propagations'], '.0f')} | " + " | ".join(costs) + " |")
    for key, title in (("time_shares_first", "to the first solution"),
                       ("time_shares_run", f"over the whole run (until {bud[-1]} s and a "
                        "first solution, or until exhausted)")):
        out += ["", f"share of the time {title}, % (median over seeds; bookkeeping = the "
                "rest, of which AppendBelief in parentheses)", "",
                "| problem | planner | steering | propagation | chance | nearest | "
                "bookkeeping (AppendBelief) |", "|---|---|---:|---:|---:|---:|---:|"]
        for s in r["results"]:
            d = s[key]
            out.append(f"| {s['problem']} | {s['planner']} | " + " | ".join(
                pct(d, c) for c in SHARES[:-1]) + f" | {pct(d, 'bookkeeping')} "
                f"({pct(d, 'append_belief')}) |")
    paired = r.get("paired") or paired_costs(r)
    if paired:
        out += ["", "best cost at each budget on the seeds solved by both (planner vs "
                f"{paired[0]['reference']}): medians over the common seeds, and on how many "
                "of them the planner is worse / better; 'only' counts seeds solved by one "
                "side only", "",
                "| problem | planner | budget [s] | common seeds | planner median | "
                "reference median | worse | better | only planner | only reference |",
                "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        def fmt(v):
            return "-" if v is None else f"{v:.2f}"

        for p in paired:
            out.append(f"| {p['problem']} | {p['planner']} | {p['budget_s']} | "
                       f"{p['common_seeds']} | {fmt(p['median'])} | "
                       f"{fmt(p['reference_median'])} | {p['worse']} | {p['better']} | "
                       f"{p['only_planner']} | {p['only_reference']} |")
    for sk in r["skipped"]:
        out.append(f"\nskipped {sk['config']}: {sk['reason']}")
    return "\n".join(out)


# ------------------------------------------------------------------------------------------
# scaling


def _nn_sizes(n: int) -> list[int]:
    sizes = [m * 10**e for e in range(1, 8) for m in (1, 2, 5) if m * 10**e < n]
    return [*sizes, n]


def _kd_nearest(nn, Q, W, WQ, r):
    return [nn.nearest(q)[0] for q in Q]


def _kd_within(nn, Q, W, WQ, r):
    return [nn.within(q, r) for q in Q]


def _brute_nearest(nn, Q, W, WQ, r):
    return [int(np.argmin(np.sqrt(((W - wq) ** 2).sum(axis=1)))) for wq in WQ]


def _brute_within(nn, Q, W, WQ, r):
    out = []
    for wq in WQ:
        d = np.sqrt(((W - wq) ** 2).sum(axis=1))
        idx = np.flatnonzero(d <= r)
        out.append(idx[np.lexsort((idx, d[idx]))])
    return out


_NN_QUERIES = (("kd_nearest", _kd_nearest), ("brute_nearest", _brute_nearest),
               ("kd_within", _kd_within), ("brute_within", _brute_within))


def _nn_timing(states: np.ndarray, weights, low, high, radius_of, sizes, queries: int,
               repeats: int, seed: int) -> list[dict]:
    """Per-query time of NearestNeighbors (KD-tree + tail) versus a brute-force scan (one
    vectorised numpy pass over all vertices per query, the same metric and result order)."""
    from bbt.engine.nearest import NearestNeighbors

    rng = np.random.default_rng(seed)
    dim = states.shape[1]
    rows = []
    clock = time.perf_counter
    for n in sizes:
        nn = NearestNeighbors(dim, weights)
        for x in states[:n]:
            nn.add(x)
        W = nn.w * states[:n]
        r = radius_of(n)
        Q = low + (high - low) * rng.random((queries, dim))
        args = (nn, Q, W, nn.w * Q, r)
        times: dict[str, list[float]] = {k: [] for k, _ in _NN_QUERIES}
        res = {}
        for _ in range(repeats):
            for key, fn in _NN_QUERIES:
                t = clock()
                res[key] = fn(*args)
                times[key].append(clock() - t)
        mismatches = sum(a != b for a, b in zip(res["kd_nearest"], res["brute_nearest"],
                                                strict=True))
        mismatches += sum(not np.array_equal(a, b) for a, b in zip(res["kd_within"],
                                                                   res["brute_within"],
                                                                   strict=True))
        row = {"n": int(n), "radius": float(r), "queries": queries,
               "mean_neighbors": float(np.mean([len(a) for a in res["kd_within"]])),
               "mismatches": int(mismatches)}
        for key, ts in times.items():
            row[f"{key}_us"] = 1e6 * float(np.median(ts)) / queries
        row["kd_us"] = row["kd_nearest_us"] + row["kd_within_us"]
        row["brute_us"] = row["brute_nearest_us"] + row["brute_within_us"]
        rows.append(row)
    return rows


def _bins(rows: list[dict], n: int) -> list[dict]:
    edges = sorted({max(1, round(n * f)) for f in (0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0)})
    out, lo = [], 0
    for hi in edges:
        sel = [r for r in rows if lo < r["vertices"] <= hi] if hi < edges[-1] else \
            [r for r in rows if r["vertices"] > lo]
        if sel:
            out.append({
                "vertices_from": lo, "vertices_to": int(max(r["vertices"] for r in sel)),
                "batches": len(sel),
                "edges_at_end": int(max(r["edges"] for r in sel)),
                "belief_nodes_at_end": int(max(r["belief_nodes"] for r in sel)),
                "graph_s": _median(r["graph_s"] for r in sel),
                "search_s": _median(r["search_s"] for r in sel),
                "batch_s": _median(r["batch_s"] for r in sel),
            })
        lo = hi
    return out


def bench_scaling(vertices: int = 5000, seed: int = 0, config=None, queries: int = 200,
                  repeats: int = 3, log: Callable[[str], None] | None = None) -> dict:
    """Time per BBT batch (RRG-D batch + the search rounds up to the next batch) as the graph
    grows to ``vertices`` vertices, and nearest-neighbour query times at the same sizes.

    BBT runs on ``config`` (default: env1) with ``stop="exhaust"`` and a sample budget far
    above what ``vertices`` needs; it is stopped at the first batch boundary once the graph
    has ``vertices`` vertices.  ``rows`` holds one entry per batch: ``vertices``, ``edges``,
    ``belief_nodes`` after its RRG-D part, ``graph_s`` (RRG-D), ``search_s`` (the search
    rounds that follow) and ``batch_s`` (their sum); ``bins`` medians over ranges of sizes.
    ``nn`` times, per size ``n`` of the run's own vertex set, ``queries`` random queries of
    ``NearestNeighbors`` (the KD-tree plus tail) against a vectorised brute-force scan, for
    ``nearest`` and for ``within`` the RRG radius at ``n`` (microseconds per query, median
    of ``repeats``); ``mismatches`` counts queries where the two disagree (should be 0).
    """
    from bbt.base.termination import SampleBudget, TerminationCondition
    from bbt.engine.instrument import Profile

    class GraphSize(TerminationCondition):
        """Stop once the graph has ``n`` vertices (checked at the planner's stop checks)."""

        reason = "graph_size"

        def __init__(self, n: int) -> None:
            self.n = n

        def fired(self, progress):
            return self.reason if len(progress.graph.states) >= self.n else None

    if vertices < 3:
        raise HarnessError("vertices must be at least 3")
    config = ENV1 if config is None else config
    problem, pc = _load(config)
    settings = SimpleNamespace(**PLANNERS.validate("bbt", pc.params_for(PLANNERS.get("bbt"))))
    rows: list[dict] = []
    state: dict = {"end": None, "done": False, "t0": None, "logged": 0, "batch_t0": None}
    clock = time.perf_counter

    def on_event(name, source, data):
        # the engine's events: an RRG-D batch starts (graph) / BBT reported after it (planner)
        if state["done"]:
            return
        if name == "batch_start":
            t0 = clock()
            if state["t0"] is None:
                state["t0"] = t0
            if rows:
                rows[-1]["search_s"] = t0 - state["end"]
                rows[-1]["batch_s"] = rows[-1]["graph_s"] + rows[-1]["search_s"]
            if len(source.states) >= vertices:
                state["done"] = True         # GraphSize ends the run at its next check
                return
            state["batch_t0"] = t0
        elif name == "report" and state["batch_t0"] is not None:
            pl = source
            t1 = clock()
            rows.append({"batch": len(rows) + 1, "vertices": len(pl.graph.states),
                         "edges": len(pl.graph.edges), "samples": pl.graph.samples,
                         "graph_s": t1 - state["batch_t0"], "search_s": 0.0,
                         "batch_s": t1 - state["batch_t0"], "elapsed_s": t1 - state["t0"],
                         "belief_nodes": pl.tree.alive_count()})
            state["batch_t0"] = None
            if log is not None and len(pl.graph.states) >= state["logged"] + 500:
                state["logged"] = len(pl.graph.states)
                log(f"  {rows[-1]['elapsed_s']:7.1f} s  {len(pl.graph.states)} vertices")
            state["end"] = clock()
        elif name == "run_end":
            state["run_end"] = clock()

    prof = Profile(on_event=on_event)
    request = Request(config, stop="exhaust", max_samples=max(50 * vertices, 1000),
                      seeds=[seed])
    result, _ = plan_one(request, PlannerSpec("bbt"), seed, profile=prof,
                         termination=GraphSize(vertices) | SampleBudget(request.max_samples))
    if result.interrupted:
        raise KeyboardInterrupt
    if rows and not state["done"]:
        rows[-1]["search_s"] = state["run_end"] - state["end"]
        rows[-1]["batch_s"] = rows[-1]["graph_s"] + rows[-1]["search_s"]
    pl = result.planner_obj
    g = pl.graph
    n = len(g.states)
    d = max(pl.sampler.dim, 1)

    def radius_of(k: int) -> float:
        k = max(k, 2)
        return min(g.gamma * (math.log(k) / k) ** (1.0 / d), g.max_radius)

    nn = _nn_timing(np.array(g.states), settings.metric_weights, problem.sample_low,
                    problem.sample_high, radius_of, _nn_sizes(n), queries, repeats, seed)
    graph_s = sum(r["graph_s"] for r in rows)
    search_s = sum(r["search_s"] for r in rows)
    return {
        "config": str(config), "problem": problem.name, "seed": seed,
        "target_vertices": vertices, "vertices": n, "edges": len(g.edges),
        "samples": g.samples, "batches": len(rows), "batch_size": settings.batch_size,
        "belief_nodes": pl.tree.alive_count(), "propagations": pl.stats.propagations,
        "first_solution_time_s": result.first_solution_time_s,
        "total_s": graph_s + search_s, "graph_s": graph_s, "search_s": search_s,
        "rows": rows, "bins": _bins(rows, n), "nn": nn,
    }


def format_scaling(r: dict) -> str:
    """Markdown tables of :func:`bench_scaling`."""
    out = [f"BBT on {r['problem']} (seed {r['seed']}, {r['batch_size']} samples per batch): "
           f"{r['batches']} batches to {r['vertices']} vertices, {r['edges']} edges, "
           f"{r['belief_nodes']} belief nodes, {r['propagations']} propagations; "
           f"{r['total_s']:.1f} s in all, {r['graph_s']:.1f} s graph (RRG-D), "
           f"{r['search_s']:.1f} s search", "",
           "| vertices | batches | edges at end | belief nodes at end | graph [s/batch] | "
           "search [s/batch] | batch [s] (median) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for b in r["bins"]:
        out.append(f"| {b['vertices_from']}-{b['vertices_to']} | {b['batches']} | "
                   f"{b['edges_at_end']} | {b['belief_nodes_at_end']} | {b['graph_s']:.3f} | "
                   f"{b['search_s']:.3f} | {b['batch_s']:.3f} |")
    out += ["", "nearest-neighbour query time, us per query (median of repeats; "
            f"{r['nn'][0]['queries']} random queries per size)", "",
            "| vertices | radius | neighbours | KD nearest | brute nearest | KD within | "
            "brute within | brute / KD | mismatches |", "|" + "---:|" * 9]
    for x in r["nn"]:
        out.append(f"| {x['n']} | {x['radius']:.2f} | {x['mean_neighbors']:.1f} | "
                   f"{x['kd_nearest_us']:.1f} | {x['brute_nearest_us']:.1f} | "
                   f"{x['kd_within_us']:.1f} | {x['brute_within_us']:.1f} | "
                   f"{x['brute_us'] / x['kd_us']:.2f} | {x['mismatches']} |")
    return "\n".join(out)


def plot_scaling(r: dict, filename) -> None:
    """Two log-log panels: time per batch versus vertices, and NN query time versus size."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    rows = r["rows"]
    v = np.array([x["vertices"] for x in rows], dtype=float)
    for key, label, color in (("batch_s", "batch (graph + search)", "k"),
                              ("graph_s", "graph (RRG-D)", "tab:blue"),
                              ("search_s", "search rounds", "tab:orange")):
        y = np.array([x[key] for x in rows], dtype=float)
        ok = y > 0
        ax1.scatter(v[ok], y[ok], s=6, alpha=0.35, color=color)
        w = max(1, len(y) // 25)
        if len(y) >= w:
            med = np.array([np.median(y[max(0, i - w):i + w + 1]) for i in range(len(y))])
            ax1.plot(v[ok], med[ok], color=color, label=f"{label}, running median")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("graph vertices")
    ax1.set_ylabel(f"seconds per batch ({r['batch_size']} samples)")
    ax1.set_title(f"BBT on {r['problem']}: time per batch")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    nn = r["nn"]
    n = [x["n"] for x in nn]
    for key, label, style in (("kd_nearest_us", "KD-tree nearest", "o-"),
                              ("kd_within_us", "KD-tree within r(n)", "s-"),
                              ("brute_nearest_us", "brute-force nearest", "o--"),
                              ("brute_within_us", "brute-force within r(n)", "s--")):
        ax2.plot(n, [x[key] for x in nn], style, label=label, ms=4)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("vertices")
    ax2.set_ylabel("microseconds per query")
    ax2.set_title("nearest-neighbour queries")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    Path(filename).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(filename, dpi=120)
