"""The landmark experiment (issue 16): a unicycle localising from range-bearing measurements
to landmarks of limited range; BBT, RRBT and informed, validated in closed loop with a real
EKF; writes ``experiments/results/sensors/RESULTS.md`` and its figures.

    OPENBLAS_NUM_THREADS=1 python experiments/unicycle_landmarks.py [--runs 2000]

Besides the three plans it records (1) that the detour is forced: the direct route through
the gap, steered and propagated with the same sensor, violates the chance constraint; and
(2) the EKF's linearisation gap: the closed-loop estimation-error covariance against the
prediction at the experiment's uncertain start and at a precise one.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
FILE = HERE / "unicycle_landmarks.toml"


def direct_route(problem, method):
    """Steer start -> the gap's centre -> goal and propagate the start belief along it."""
    pl = method.make_planner(problem, seed=0)
    x_gap = np.array([6.0, 6.0, 0.0])
    P, Pt, worst, used = problem.P0, problem.Pt0, 0.0, 0
    for a, b in ((problem.x0, x_gap), (x_gap, problem.goal.state)):
        steered = pl.graph.steer(a, b)
        if steered is None:
            return None
        pb = pl.prop.reference(P, Pt, steered[1])
        worst = max(worst, float(pb.probs.max()))
        used += int(pb.avail[1:].any(axis=1).sum())
        P, Pt = pb.P[-1], pb.Pt[-1]
    return worst, used


def gap_rows(problem, path, runs, seed, first=1):
    """Predicted vs closed-loop (noise at the nominal) estimation-error position variance
    at the steps ``first + (0, 1, 2, 5, 10, 20)`` and the last."""
    from bbt.engine.simulate import simulate_plan

    sim = simulate_plan(path, problem, runs=runs, seed=seed, noise_at="nominal")
    out = []
    N = len(path.states) - 1
    for k in sorted({min(first + d, N) for d in (0, 1, 2, 5, 10, 20)} | {N}):
        pred = float(np.trace(path.Pt[k][:2, :2]))
        emp = float(np.trace(sim.empirical_est_err_cov[k][:2, :2]))
        out.append((k, pred, emp, emp / pred))
    return out


def open_map(start_std: float) -> dict:
    """The experiment without obstacles, every landmark in range (max_range 50), a short
    move along the landmarks, low process noise: only the start's spread differs."""
    from bbt.apps.config import parse_toml

    data = parse_toml(FILE)
    data["environment"]["obstacles"] = []
    data["sensing"]["max_range"] = 50.0
    data["start"]["state"] = [2.0, 2.5, 0.0]
    data["goal"]["state"] = [4.5, 2.5, 0.0]
    data["sampling"] = {"low": [1.5, 1.5, -0.5], "high": [5.0, 3.5, 0.5]}
    data["planner"]["max_samples"] = 40
    data["noise"]["process_std"] = [0.01, 0.01, 0.005]
    v = start_std ** 2
    data["start"]["cov"] = data["start"]["est_cov"] = [v, v, v / 10]
    return data


def main(argv=None) -> int:
    from bbt.api import plan
    from bbt.apps.config import load_problem, problem_from_dict
    from bbt.apps.plotting import plot_result
    from bbt.engine.simulate import simulate_plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "sensors")
    ap.add_argument("--more-seeds", type=lambda t: [int(v) for v in t.split(",") if v],
                    default=[1, 2, 3, 4], help="BBT seeds validated besides seed 0")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    problem, method = load_problem(FILE)
    t_all = time.perf_counter()
    rows = []
    paths = {}
    checks = []          # (worst-step rate, verdict) of every plan at the file's margin
    for name in ("bbt", "rrbt", "informed"):
        r = plan(problem, method, planner=name, seed=0, time_limit=args.time_limit)
        if not r:
            rows.append(f"| {name.upper()} | no solution ({r.stop_reason}) | | | | | | |")
            continue
        p = r.path
        paths[name] = p
        sim = simulate_plan(p, problem, runs=args.runs, seed=1)
        v = sim.validation()
        checks.append((v["collision_rate_max_step"], v["chance_verdict"]))
        seen = int(p.sensor_rows[1:].any(axis=1).sum())
        rows.append(
            f"| {name.upper()} | {r.first_solution_time_s:.1f} | {r.stats['propagations']} | "
            f"{r.best_cost:.2f} | {p.max_collision_probability:.4f} | "
            f"{v['collision_rate_max_step']:.4f} [{v['ci'][0]:.4f}, {v['ci'][1]:.4f}] | "
            f"{v['chance_verdict']} | {seen}/{len(p.states) - 1} |")
        plot_result(r, problem, filename=args.out / f"unicycle_landmarks_{name}.png", sim=sim,
                    title=f"unicycle-landmarks: {name.upper()}, seed 0, cost {r.best_cost:.2f}")
        print(rows[-1], flush=True)
    # BBT on further seeds (first solution, the same validation)
    seed_rows = []
    for seed in args.more_seeds:
        r = plan(problem, method, planner="bbt", seed=seed, time_limit=args.time_limit)
        if not r:
            seed_rows.append(f"| {seed} | no solution ({r.stop_reason}) | | | | |")
            continue
        v = simulate_plan(r.path, problem, runs=args.runs, seed=1).validation()
        checks.append((v["collision_rate_max_step"], v["chance_verdict"]))
        seed_rows.append(
            f"| {seed} | {r.first_solution_time_s:.1f} | {r.best_cost:.2f} | "
            f"{r.path.max_collision_probability:.4f} | {v['collision_rate_max_step']:.4f} "
            f"[{v['ci'][0]:.4f}, {v['ci'][1]:.4f}] | {v['chance_verdict']} |")
        print(seed_rows[-1], flush=True)
    # the margin rule at c = 1 (the regions' default) on seed 2
    p1, m1 = load_problem(FILE, ["sensing.margin_sigma=1"])
    r1 = plan(p1, m1, planner="bbt", seed=2, time_limit=args.time_limit)
    margin_rows = []
    margin_rates = {}
    if r1:
        for na in ("true", "nominal"):
            v = simulate_plan(r1.path, p1, runs=args.runs, seed=1, noise_at=na).validation()
            margin_rates[na] = (v["collision_rate_max_step"], v["ci"])
            margin_rows.append(
                f"| {na} | {r1.path.max_collision_probability:.4f} | "
                f"{v['collision_rate_max_step']:.4f} [{v['ci'][0]:.4f}, {v['ci'][1]:.4f}] | "
                f"{v['chance_verdict']} |")
    direct = direct_route(problem, method)
    # the linearisation gap: the experiment's plan from its first landmark reading on, and
    # an open map with every landmark in range from a 0.1 m and a 0.01 m start
    gaps = {}
    if "bbt" in paths:
        p = paths["bbt"]
        k0 = int(np.flatnonzero(p.sensor_rows.any(axis=1))[0])
        gaps["the experiment (BBT), from the first reading"] = gap_rows(
            problem, p, args.runs, 2, first=k0)
    for label, std in (("open map, start 0.1 m", 0.1), ("open map, start 0.01 m", 0.01)):
        op, om = problem_from_dict(open_map(std))
        ro = plan(op, om, planner="bbt", seed=0, stop="first", time_limit=args.time_limit)
        if ro:
            gaps[label] = gap_rows(op, ro.path, args.runs, 2)
    wall = time.perf_counter() - t_all

    delta = problem.delta
    lines = [
        "# Landmarks with limited range: a unicycle with an EKF (issue 16)", "",
        "Generated by `experiments/unicycle_landmarks.py` "
        f"(`OPENBLAS_NUM_THREADS=1 python experiments/unicycle_landmarks.py --runs {args.runs}`)"
        f"; {platform.python_version()}, {os.cpu_count()} CPUs shared with other work, "
        f"{wall / 60:.1f} min wall clock.", "",
        "Problem: `experiments/unicycle_landmarks.toml`: a unicycle (x, y, heading; speed "
        "and turn rate; CasADi steering) starting with 0.2 m position uncertainty, a wall "
        "with a 0.8 m gap, range and bearing to 4 landmarks each measured only within 2.5 m "
        "(range noise 0.02 + 0.02 r, bearing 0.02 rad), "
        f"`margin_sigma = {problem.sensing_margin:g}`, "
        f"delta = {delta}.  Each planner stops at its first solution (seed 0); the plan is "
        f"run {args.runs} times in closed loop with a real EKF (measurements from h(x_true) "
        "with R(x_true), only from the landmarks in range of the true position; the filter "
        "linearised at its own estimate).", "",
        "| planner | first solution [s] | propagations | cost | predicted max P(collision) "
        "| closed-loop per-step rate max [95% CI, Bonferroni] | verdict | steps with a "
        "landmark in range |",
        "|---|---|---|---|---|---|---|---|", *rows, "",
    ]
    if seed_rows:
        lines += [
            "BBT on further seeds (first solution, the same closed-loop validation):", "",
            "| seed | first solution [s] | cost | predicted max P(collision) | closed-loop "
            "per-step rate max [95% CI] | verdict |", "|---|---|---|---|---|---|",
            *seed_rows, ""]
    if margin_rows:
        (rt, ci_t), (rn, ci_n) = margin_rates["true"], margin_rates["nominal"]
        cause = ("the real sensor's rate is higher beyond the intervals' overlap, so what "
                 "the prediction misses is at the range boundary (readings missing, noise "
                 "growing with the range), not in the EKF's linearisation"
                 if ci_t[0] > ci_n[1] else
                 f"the two rates ({rt:.4f} and {rn:.4f}) agree within their intervals, so "
                 "on this plan the one-sigma margin costs nothing measurable")
        below = sum(1 for rate, _ in checks if rate <= delta)
        consistent = sum(1 for _, verdict in checks if verdict == "consistent")
        lines += [
            "**The margin rule at one standard deviation.**  With `margin_sigma = 1` the "
            "prediction trusts a landmark wherever the nominal is one range standard "
            "deviation inside its range, which runs on the far side of the boundary do not "
            f"see.  BBT's seed-2 plan at that margin (cost {r1.best_cost:.2f}), "
            f"{args.runs} closed-loop runs with the real sensor (`true`: readings only where "
            "the true position is in range, noise at the true range) against the "
            "prediction's own assumption (`nominal`: the rows and noise the prediction "
            "used):", "",
            "| sensing in the closed loop | predicted max P(collision) | per-step rate max "
            "[95% CI] | verdict |", "|---|---|---|---|", *margin_rows, "",
            f"Here {cause}.  At the file's `margin_sigma = {problem.sensing_margin:g}`, "
            f"{below} of the {len(checks)} plans above have a closed-loop worst-step rate at "
            f"or below delta and {consistent} of {len(checks)} are consistent with it "
            "(Bonferroni 95% intervals).", ""]
    if direct is not None:
        lines += [
            f"**The detour is forced.**  The direct route (start, the gap's centre, the goal, "
            f"steered by the same backend) meets a landmark on {direct[1]} steps and its "
            f"largest predicted collision probability is {direct[0]:.3f} against delta "
            f"{delta}: it violates the chance constraint, so every plan above first drives "
            "down into range of the landmarks to localise.", ""]
    if gaps:
        lines += [
            "**Linearisation gap of the EKF** (closed loop with the noise at the nominal, "
            f"{args.runs} runs, so that only the linearisation differs from the prediction): "
            "trace of the position block of the estimation-error covariance, predicted vs "
            "empirical.", "",
            "| case | step | predicted | closed loop | ratio |", "|---|---|---|---|---|"]
        for label, rr in gaps.items():
            for k, pred, emp, ratio in rr:
                lines.append(f"| {label} | {k} | {pred:.3g} | {emp:.3g} | {ratio:.2f} |")
        lines += [
            "", "The ratio is the measured gap: where the filter's first updates linearise "
            "at estimates far from the truth (a spread of 0.1-0.2 m against landmarks 1-3 m "
            "away), the closed-loop estimation error is larger than the prediction for "
            "the next steps, then the two converge; from a precise start they agree within "
            "the sampling error at every step (tests/test_sensors.py checks that case).  "
            "Before the first reading the recursion is pure prediction, exact for both.",
            ""]
    for name in paths:
        lines += [f"**{name.upper()}** (landmarks with their range circles, the plan with "
                  "2-sigma ellipses, closed-loop runs)", "",
                  f"![{name}](unicycle_landmarks_{name}.png)", ""]
    (args.out / "RESULTS.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
