"""Variants of the compiled 4x4 covariance recursion, timed against each other in ONE process
(best of N, alternating), so that the ratios hold on a shared, noisy machine.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python experiments/bench_propagation_variants.py

Variants (all on the same inputs, the bench's 4x4 double integrator with sensing noise
switching between 0.01^2 and 1):

* ``scalar``  -- ``kernels._propagate_ti4``, one pair at a time (the kernel before this round).
* ``lanes``   -- the generated lane-parallel kernel (``bbt.engine._lanes.lanes4``, landed):
                 bit for bit the scalar kernel's results (checked here).
* ``recip``   -- NOT landed: ``lanes`` with each division by a Cholesky pivot replaced by a
                 multiplication with its reciprocal (4 divisions a step instead of 38);
                 results differ at round-off, so it is not bit-identical; it measures how
                 much of ``lanes``' time the divider takes.

Also: the division throughput of this core (a vectorised ``x / y`` loop, measured), the bound
it puts on a kernel with 38 divisions a step, and the engine (``propagate_batch``) with either
kernel.  Configurations: batch sizes 16 .. 10 000 pairs of 50 steps; mixed edge lengths with
the sensing-margin rule.
"""

from __future__ import annotations

import re
import sys
import time

import numba
import numpy as np

from bbt.apps.harness.bench import _edges, _kernel_inputs, _NoChance, peak_gflops
from bbt.engine import kernels, lanes_gen
from bbt.engine.propagation import Propagator, propagate_batch

REPEATS = 9


def _contract_kernel():
    """``lanes4`` compiled with ``fastmath={"contract"}``: LLVM may fuse a multiplication and
    the addition that follows into one FMA (rounded once: not bit-identical)."""
    return numba.njit(nogil=True, error_model="numpy", fastmath={"contract"})(
        kernels._lanes.lanes4)


def _recip_kernel():
    """``lanes4`` with ``/ l{a}_{a}`` (the pivots) replaced by ``* r{a}_{a}``, where
    ``r{a}_{a} = 1.0 / l{a}_{a}`` is computed once after the pivot's square root."""
    src = lanes_gen._kernel(4)
    src = re.sub(r"/ l(\d)_\1\b", r"* r\1_\1", src)
    src = re.sub(r"^(\s*)l(\d)_\2 = np\.sqrt\(s\)$", r"\g<0>\n\1r\2_\2 = 1.0 / l\2_\2", src,
                 flags=re.M)
    ns = {"np": np}
    exec(compile(src, "<recip lanes4>", "exec"), ns)
    return numba.njit(nogil=True, error_model="numpy")(ns["lanes4"])


def _division_rate(n: int = 2048, reps: int = 2000) -> float:
    """Divisions per second of a vectorised loop ``z[i] = z[i] / y[i]`` on L1-resident
    arrays (independent across ``i``, so the divider's throughput, not its latency)."""

    @numba.njit(error_model="numpy")
    def divide(z, y, reps):
        for _ in range(reps):
            for i in range(z.shape[0]):
                z[i] = z[i] / y[i]

    z = np.random.default_rng(0).uniform(1, 2, n)
    y = np.full(n, 1.0000001)
    divide(z, y, 1)
    best = np.inf
    for _ in range(REPEATS):
        t = time.perf_counter()
        divide(z, y, reps)
        best = min(best, time.perf_counter() - t)
    return n * reps / best


def _mul_add_rate(n: int = 2048, reps: int = 2000) -> float:
    """Flops per second of a vectorised loop of separate multiplications and additions (no
    ``fastmath``, so no fused multiply-add: the instruction mix of the kernels), 8 per
    element and repetition, independent across elements."""

    @numba.njit
    def mul_add(z, reps):
        for _ in range(reps):
            for i in range(z.shape[0]):
                x = z[i]
                z[i] = (((x * 0.5 + 0.25) * 1.5 + 0.125) * 0.75 + 0.0625) * 0.8 + 0.05

    z = np.random.default_rng(0).uniform(0, 1, n)
    mul_add(z, 1)
    best = np.inf
    for _ in range(REPEATS):
        t = time.perf_counter()
        mul_add(z, reps)
        best = min(best, time.perf_counter() - t)
    return 8 * n * reps / best


def _inputs(pairs: int, steps: int, mixed: bool, seed: int = 0):
    m, P0, Pt0, edges = _edges(pairs, steps, seed)
    prop = Propagator(m, np.eye(2), _NoChance())
    inp = _kernel_inputs(prop, P0, Pt0, edges)
    if mixed:   # lengths 1..steps, sorted as the engine sorts them, and the margin rule
        rng = np.random.default_rng(seed + 1)
        inp["T"] = np.sort(rng.integers(1, steps + 1, pairs))[::-1].copy()
        inp["depth"] = rng.uniform(0.0, 2.0, inp["noise_var"].shape)
        inp["out_var"] = np.full(pairs, 4.0)
        inp["margin_sigma"] = 1.0
    return prop, P0, Pt0, edges, inp


def time_kernels(inp, recip) -> dict:
    """Best-of-REPEATS seconds of each variant, alternating; checks lanes == scalar exactly."""
    mats = {k: np.asarray(inp[k], float).reshape(1, 1, 4, 4) for k in ("A", "Acl", "GG", "KRK")}
    args = kernels._run_args(**{**inp, **mats})
    runs = {"scalar": kernels._propagate_ti4_jit, "lanes": kernels._lanes_jit[4],
            "recip": recip[0], "contract": recip[1]}
    out = {name: f(*args) for name, f in runs.items()}
    if not all(np.array_equal(a, b, equal_nan=True)
               for a, b in zip(out["lanes"], out["scalar"], strict=True)):
        raise SystemExit("lanes and scalar kernels disagree")
    def rel(name):
        return max(float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
                   for a, b in zip(out[name][:3], out["scalar"][:3], strict=True))

    best = dict.fromkeys(runs, np.inf)
    for _ in range(REPEATS):
        for name, f in runs.items():
            t = time.perf_counter()
            f(*args)
            best[name] = min(best[name], time.perf_counter() - t)
    best["recip_rel_diff"] = rel("recip")
    best["contract_rel_diff"] = rel("contract")
    return best


def time_engine(prop, P0, Pt0, edges) -> dict:
    """Best-of-REPEATS seconds of propagate_batch with the lane and the scalar kernel."""
    original = kernels.propagate_time_invariant

    def scalar(*a, **k):
        return original(*a, **k, kernel="scalar")

    best = {"engine_lanes": np.inf, "engine_scalar": np.inf}
    for _ in range(REPEATS):
        for name in best:
            kernels.propagate_time_invariant = original if name == "engine_lanes" else scalar
            try:
                t = time.perf_counter()
                propagate_batch(prop, P0, Pt0, edges)
                best[name] = min(best[name], time.perf_counter() - t)
            finally:
                kernels.propagate_time_invariant = original
    return best


def main() -> int:
    if not kernels.ENABLED:
        print("numba is not available: nothing to compare", file=sys.stderr)
        return 1
    recip = (_recip_kernel(), _contract_kernel())
    flops = lanes_gen.flops(4)
    peak = peak_gflops(repeats=20)
    div_rate = _division_rate()
    ma_rate = _mul_add_rate()
    print(f"one core's peak: {peak['peak_gflops']:.1f} GFLOP/s ({peak['peak_method']}, "
          f"OPENBLAS_NUM_THREADS={peak['blas_threads']})")
    print(f"flops per 4x4 step (lane kernel count): {flops}")
    print(f"vectorised division throughput: {div_rate / 1e6:,.0f} M divisions/s -> at most "
          f"{div_rate / flops['div'] / 1e6:,.1f} M steps/s for {flops['div']} divisions a step")
    print(f"vectorised separate multiply and add: {ma_rate / 1e9:.1f} GFLOP/s -> at most "
          f"{ma_rate / (flops['add'] + flops['mul']) / 1e6:,.1f} M steps/s for "
          f"{flops['add'] + flops['mul']} additions and multiplications a step")
    print()
    print("| pairs x steps | case | scalar M steps/s | lanes M steps/s | lanes/scalar | "
          "recip/lanes (rel. diff) | contract/lanes (rel. diff) | lanes GFLOP/s | of peak |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for pairs, mixed in ((16, False), (64, False), (1000, False), (10000, False),
                         (1000, True)):
        prop, P0, Pt0, edges, inp = _inputs(pairs, 50, mixed)
        steps = int(np.sum(inp["T"]))
        b = time_kernels(inp, recip)
        rate = {k: steps / b[k] / 1e6 for k in ("scalar", "lanes", "recip", "contract")}
        gf = rate["lanes"] * 1e6 * flops["total"] / 1e9
        case = "mixed T, margin" if mixed else "T = 50"
        print(f"| {pairs} x 50 | {case} | {rate['scalar']:.2f} | {rate['lanes']:.2f} | "
              f"{rate['lanes'] / rate['scalar']:.2f}x | {rate['recip'] / rate['lanes']:.2f}x "
              f"({b['recip_rel_diff']:.0e}) | {rate['contract'] / rate['lanes']:.2f}x "
              f"({b['contract_rel_diff']:.0e}) | {gf:.1f} | {gf / peak['peak_gflops']:.0%} |")
    print()
    prop, P0, Pt0, edges, inp = _inputs(1000, 50, False)
    e = time_engine(prop, P0, Pt0, edges)
    k = time_kernels(inp, recip)
    steps = 1000 * 50
    print("engine (propagate_batch, 1000 x 50, no chance check):")
    for name in ("engine_scalar", "engine_lanes"):
        print(f"  {name:<14} {steps / e[name] / 1e6:6.2f} M steps/s  ({e[name] * 1e3:.2f} ms)")
    print(f"  engine lanes / scalar: {e['engine_scalar'] / e['engine_lanes']:.2f}x; outside "
          f"the kernel: {(e['engine_lanes'] - k['lanes']) * 1e3:.2f} ms of "
          f"{e['engine_lanes'] * 1e3:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
