"""Time the footprint collision test (bbt.engine.footprint) per pose: the compiled
separating-axis kernel, its NumPy twin and shapely on the rotated polygons, and the Monte
Carlo chance evaluator with a footprint against the point robot's.

    python experiments/bench_footprint.py [--poses 200000]

Prints one line per variant (median of 5 repetitions, in nanoseconds per pose or
microseconds per step); all variants are checked to give the same answers.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import shapely

from bbt.engine import kernels
from bbt.engine.environment import Environment, box
from bbt.engine.footprint import Footprint, FootprintEnvironment, footprints_collide
from bbt.plugins.chance import MonteCarloChance


def _median_time(fn, reps: int = 5) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200_000)
    args = ap.parse_args(argv)
    ws = Environment([[0, 10], [0, 10]], [box(4, 0.5, 4.5, 3), box(1, 6, 2, 9),
                                          shapely.Polygon([(5, 5), (9, 5), (6, 8)])])
    fp = Footprint([[-1, -0.5], [1, -0.5], [1, 0.5], [-1, 0.5]], 2)
    rng = np.random.default_rng(0)
    n = args.poses
    poses = np.column_stack([rng.uniform(-0.5, 10.5, (n, 2)), rng.uniform(-4, 4, n)])
    footprints_collide(ws, fp, poses[:10])           # compile (cached on disk)
    ref = footprints_collide(ws, fp, poses)
    print(f"{n} poses, {len(ws.obstacles)} convex obstacles, 2 m x 1 m footprint, "
          f"{ref.mean():.2f} in collision")
    t = _median_time(lambda: footprints_collide(ws, fp, poses))
    print(f"  compiled separating axes: {t / n * 1e9:7.0f} ns/pose")
    with kernels.use("numpy"):
        assert (footprints_collide(ws, fp, poses) == ref).all()
        t = _median_time(lambda: footprints_collide(ws, fp, poses))
    print(f"  NumPy separating axes:    {t / n * 1e9:7.0f} ns/pose")
    union = shapely.union_all(ws.obstacles)
    shapely.prepare(union)
    inner = shapely.box(0, 0, 10, 10)

    def by_shapely():
        polys = fp.polygons(poses)
        return shapely.intersects(union, polys) | ~shapely.contains_properly(inner, polys)

    assert (by_shapely() == ref).all()
    t = _median_time(by_shapely, reps=3)
    print(f"  shapely (prepared union): {t / n * 1e9:7.0f} ns/pose")
    # the chance evaluator: 1000 draws per step, steps near the obstacles
    env = FootprintEnvironment.from_workspace(ws, fp)
    S = 400
    mu = np.column_stack([rng.uniform(2, 8, (S, 2)), rng.uniform(-1, 1, S)])
    cov = np.zeros((S, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = 0.05 ** 2
    cov[:, 2, 2] = 0.05 ** 2
    mc = MonteCarloChance(env, 0.02, samples=1000, seed=0)
    clr = env.clearance(mu)
    mc.probabilities(mu, cov, clr)
    t = _median_time(lambda: mc.probabilities(mu, cov, clr))
    print(f"  monte_carlo, footprint:   {t / S * 1e6:7.1f} us/step (1000 draws, {S} steps, "
          f"{np.mean(clr <= 0):.2f} of them within the circumscribed radius)")
    pmc = MonteCarloChance(ws, 0.02, samples=1000, seed=0)
    pclr = ws.clearance(mu[:, :2])
    t = _median_time(lambda: pmc.probabilities(mu[:, :2], cov[:, :2, :2], pclr))
    print(f"  monte_carlo, point robot: {t / S * 1e6:7.1f} us/step (same steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
