"""Benchmarks (figures, not tests): ``bbt bench propagation``.

Measured in one run so that variants compare as ratios on a shared, noisy machine.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["bench_propagation"]


def _edges(n_pairs: int, steps: int, seed: int):
    """(P0, Pt0, EdgeData list) for the 4x4 double integrator with varying sensing noise."""
    from bbt.models import double_integrator
    from bbt.propagation import EdgeData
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

    def probabilities(self, means, covs, clearance=None):
        return np.zeros(len(means))


def bench_propagation(pairs: int = 1000, steps: int = 50, repeats: int = 3,
                      loop_pairs: int = 100, seed: int = 0) -> dict:
    """Covariance-recursion throughput: batched engine versus the per-pair reference loop.

    Both run the same recursion on the same (node, edge) pairs, without the chance check.
    Returns steps per second for each and their ratio (best of ``repeats``).
    """
    from bbt.propagation import Propagator, propagate_batch, propagate_reference

    m, P0, Pt0, edges = _edges(pairs, steps, seed)
    prop = Propagator(m, np.eye(2), _NoChance())
    best_b = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        res = propagate_batch(prop, P0, Pt0, edges)
        best_b = min(best_b, time.perf_counter() - t)
    best_l = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(loop_pairs):
            propagate_reference(prop, P0[i], Pt0[i], edges[i])
        best_l = min(best_l, time.perf_counter() - t)
    ref = propagate_reference(prop, P0[0], Pt0[0], edges[0])
    if not np.allclose(ref.P[-1], res.P[0], rtol=1e-9, atol=1e-12):
        raise RuntimeError("batched and reference propagation disagree")
    batched = pairs * steps / best_b
    loop = loop_pairs * steps / best_l
    return {"pairs": pairs, "steps_per_pair": steps, "batched_steps_per_s": batched,
            "loop_steps_per_s": loop, "speedup": batched / loop}
