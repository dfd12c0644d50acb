"""A car with a 2 m x 1 m footprint through a doorway: plan for a point robot and for the
footprint, and validate both plans in closed loop with the footprint.

    python experiments/car_footprint.py                    # seeds 0-4, 2000 runs, 90 s limit
    python experiments/car_footprint.py --seeds 0,1 --runs 500 --out /tmp/car

For every seed, ``experiments/car_footprint.toml`` is planned twice with BBT (first
solution, at most ``--time-limit`` seconds): once as it is (the footprint) and once with its
``[robot]`` table removed (a point robot: the same map, model, noise and planner).  Each
plan is then executed ``--runs`` times in closed loop (true-position sensing) by the car
(:func:`bbt.engine.simulate.simulate_plan` with the footprint problem, which is what
``bbt simulate PLAN --robot-from experiments/car_footprint.toml`` does); the point plan is
also executed by the point robot it was planned for.  Writes ``RESULTS.md``,
``results.json`` and, for the first seed where both plans exist, ``plans.png`` (both
plans with the footprint along them and 100 closed-loop runs) and ``collision_rate.png``
(the per-step collision rate of the car along each plan).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONFIG = HERE / "car_footprint.toml"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _validation(sim) -> dict:
    s = sim.summary()
    return {k: s[k] for k in ("runs", "collision_rate_max_step", "worst_step", "ci",
                              "chance_verdict", "collision_rate_any")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--time-limit", type=float, default=90.0)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "car_footprint")
    args = ap.parse_args(argv)
    import numpy as np

    import bbt
    from bbt.apps.config import load_problem
    from bbt.engine.simulate import simulate_plan

    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    args.out.mkdir(parents=True, exist_ok=True)
    car, method = load_problem(CONFIG)
    point, method_point = load_problem(CONFIG, ["robot={}"])
    rows, keep = [], None
    t_all = time.perf_counter()
    for seed in seeds:
        row = {"seed": seed}
        plans = {}
        for label, problem, meth in (("point", point, method_point), ("car", car, method)):
            res = bbt.plan(problem, meth, seed=seed, time_limit=args.time_limit)
            row[label] = {"solved": bool(res), "time_s": res.elapsed_s,
                          "first_solution_time_s": res.first_solution_time_s,
                          "cost": res.best_cost, "stop_reason": str(res.stop_reason),
                          "predicted_max_p": (None if res.path is None
                                              else res.path.max_collision_probability)}
            if res.path is not None:
                plans[label] = res.path
                row[label]["car_validation"] = _validation(
                    simulate_plan(res.path, car, runs=args.runs, seed=seed))
                if label == "point":
                    row[label]["own_validation"] = _validation(
                        simulate_plan(res.path, point, runs=args.runs, seed=seed))
            print(f"seed {seed} {label}: " + json.dumps(row[label]), flush=True)
        rows.append(row)
        if keep is None and len(plans) == 2:
            keep = (seed, plans)
    elapsed = time.perf_counter() - t_all
    (args.out / "results.json").write_text(json.dumps(
        {"config": str(CONFIG.relative_to(HERE.parent)), "runs": args.runs,
         "time_limit_s": args.time_limit, "rows": rows}, indent=1))
    if keep is not None:
        _figures(keep[0], keep[1], car, args.runs, args.out, np)
    _write_md(rows, args, elapsed, keep, car)
    return 0


def _figures(seed, plans, car, runs, out, np) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bbt.apps.plotting import draw_environment, draw_plan, draw_simulation
    from bbt.engine.simulate import simulate_plan

    fp = car.environment.footprint
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    fig2, ax2 = plt.subplots(figsize=(7, 3.6))
    for ax, (label, title) in zip(axes, (("point", "planned for a point robot"),
                                         ("car", "planned with the footprint")), strict=True):
        path = plans[label]
        sim = simulate_plan(path, car, runs=runs, seed=seed)
        draw_environment(ax, car.environment)
        draw_simulation(ax, sim, (0, 1), max_runs=100)
        draw_plan(ax, path, (0, 1), footprint=fp)
        ax.plot(*car.x0[:2], "s", color="#1f77b4", ms=7, zorder=7)
        ax.plot(*car.goal.state[:2], "*", color="#ff7f0e", ms=11, zorder=7)
        ax.set_title(f"seed {seed}, {title}, executed by the car ({runs} runs):\n"
                     f"per-step collision rate up to {sim.collision_rate_max_step:.3f} "
                     f"(delta {car.delta:g}); runs that ever collide "
                     f"{sim.collision_rate_any:.3f}", fontsize=8)
        ax.legend(loc="upper right", fontsize=6)
        t = np.concatenate([[0.0], np.cumsum(path.dts)])
        ax2.plot(t, sim.collision_rate_per_step, lw=1.2, label=f"car along the plan {title}")
    ax2.axhline(car.delta, color="k", lw=0.8, ls="--", label=f"delta = {car.delta:g}")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel(f"per-step collision rate ({runs} runs)")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig2.tight_layout()
    fig.savefig(out / "plans.png", dpi=140)
    fig2.savefig(out / "collision_rate.png", dpi=140)
    plt.close(fig)
    plt.close(fig2)


def _fmt_val(v) -> str:
    if v is None:
        return "-"
    lo, hi = v["ci"]
    return (f"{v['collision_rate_max_step']:.4f} [{lo:.4f}, {hi:.4f}] "
            f"**{v['chance_verdict']}**; any {v['collision_rate_any']:.3f}")


def _write_md(rows, args, elapsed, keep, car) -> None:
    import numpy as np

    fp = car.environment.footprint
    lines = [
        "# A car with a footprint through a doorway (`experiments/car_footprint.toml`)",
        "",
        f"Command: `python experiments/car_footprint.py --seeds {args.seeds} --runs "
        f"{args.runs} --time-limit {args.time_limit:g}`  ",
        f"Commit: `{_commit()}`; machine: {platform.machine()}, Python "
        f"{platform.python_version()}; wall time {elapsed / 60:.1f} min.",
        "",
        "A 4-state car (symbolic model, CasADi steering, time-varying LQR) with a "
        f"{np.ptp(fp.vertices[:, 0]):g} m x {np.ptp(fp.vertices[:, 1]):g} m footprint "
        "(circumscribed radius "
        f"{fp.radius:.3g} m about its centre) drives from (1.5, 3) to (8.5, 3) through a "
        "doorway 1.6 m wide in a 0.4 m wall; sensing is poor (noise std 0.6) except in an "
        "information area below the start (0.02); delta = 0.02 per step.  Each seed is "
        "planned by BBT twice, for a point robot (the file with `[robot]` removed) and for "
        "the footprint (the file as it is), first solution, at most "
        f"{args.time_limit:g} s.  Both plans are executed {args.runs} times in closed loop by "
        "the car (`bbt simulate PLAN --robot-from experiments/car_footprint.toml`); the point "
        "plan also by the point robot.  Rates: the worst step's collision rate with its "
        "Bonferroni 95% interval and verdict (violated when the interval's lower end "
        "exceeds delta), and the rate of runs that ever collide.",
        "",
        "| seed | point plan: t_first [s], cost, predicted max P | point plan, point robot "
        "| point plan, **car** | footprint plan: t_first [s], cost, predicted max P "
        "| footprint plan, **car** |",
        "|---|---|---|---|---|---|",
    ]

    def plan_cell(r):
        if not r["solved"]:
            return f"unsolved ({r['stop_reason']}, {r['time_s']:.0f} s)"
        return (f"{r['first_solution_time_s']:.1f}, {r['cost']:.2f}, "
                f"{r['predicted_max_p']:.3f}")

    for row in rows:
        p, c = row["point"], row["car"]
        lines.append(f"| {row['seed']} | {plan_cell(p)} | {_fmt_val(p.get('own_validation'))} "
                     f"| {_fmt_val(p.get('car_validation'))} | {plan_cell(c)} "
                     f"| {_fmt_val(c.get('car_validation'))} |")
    if keep is not None:
        lines += ["", f"![both plans, seed {keep[0]}](plans.png)", "",
                  f"![the car's per-step collision rate along both plans, seed {keep[0]}]"
                  "(collision_rate.png)"]
    (args.out / "RESULTS.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
