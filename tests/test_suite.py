"""The untuned problem suite (``experiments/suite/*.toml``).

Fast: every file loads, carries no planner or steering tuning (the defaults are what is
being tested), and the suite spans what it claims (map sizes 5..500 m, dt 0.05..1 s, every
model type, box and polygon obstacles, goal regions with a probability, the peer maps).

Slow, and only with ``BBT_SUITE=1`` (it plans 5 seeds x up to 30 s per file, far beyond
CI's budget): BBT with the defaults solves every file on at least 4 of 5 seeds within
30 s, and every plan it finds validates in closed loop within delta.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.config import load_problem

SUITE_DIR = Path(__file__).resolve().parents[1] / "experiments" / "suite"
SUITE = sorted(SUITE_DIR.glob("*.toml"))
IDS = [p.stem for p in SUITE]

#: the only [planner] keys a suite file may set (budgets and the planner's name)
PLANNER_KEYS = {"name", "max_samples", "time_limit", "stop"}
SEEDS = 5
NEED = 4
TIME_LIMIT = 30.0
RUNS = 500


def _doc(path: Path) -> dict:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def test_suite_is_large_enough():
    assert len(SUITE) >= 12


@pytest.mark.parametrize("path", SUITE, ids=IDS)
def test_suite_file_is_untuned_and_loads(path):
    doc = _doc(path)
    extra = set(doc.get("planner", {})) - PLANNER_KEYS
    assert not extra, f"{path.name}: [planner] tuning {sorted(extra)}"
    extra = set(doc.get("steering", {})) - {"backend"}
    assert not extra, f"{path.name}: [steering] tuning {sorted(extra)}"
    assert path.read_text(encoding="utf-8").startswith("#"), "needs a comment header"
    problem, _ = load_problem(path)
    assert 0.01 <= problem.delta <= 0.05


def test_suite_spans_the_required_ranges():
    docs = {p.stem: _doc(p) for p in SUITE}
    sizes = [max(hi - lo for lo, hi in d["environment"]["bounds"]) for d in docs.values()]
    assert min(sizes) <= 5.0 and max(sizes) >= 500.0, sizes
    dts = [d["model"].get("dt", 0.1) for d in docs.values()]
    assert min(dts) <= 0.05 and max(dts) >= 1.0, dts
    types = {d["model"]["type"] for d in docs.values()}
    assert {"double_integrator", "single_integrator", "dubins", "symbolic"} <= types
    symbolic = [d for d in docs.values() if d["model"]["type"] == "symbolic"]
    assert {len(d["model"]["states"]) for d in symbolic} >= {3, 4}   # unicycle and car
    assert all(d["steering"]["backend"] == "casadi" for d in symbolic)
    shapes = {k for d in docs.values() for o in d["environment"].get("obstacles", ())
              for k in o}
    assert {"box", "polygon"} <= shapes
    assert any("polygon" in r for d in docs.values()
               for r in d.get("sensing", {}).get("regions", ()))
    assert any("region" in d["goal"] and "probability" in d["goal"] for d in docs.values())
    # the two peer maps of the public Python RRBT: 100 x 100, wall x 45..55, start and goal
    peers = [d for d in docs.values()
             if d["environment"]["bounds"] == [[0.0, 100.0], [0.0, 100.0]]
             and d["start"]["state"] == [25.0, 50.0] and d["goal"]["state"] == [75.0, 50.0]]
    walls = {tuple(o["box"]) for d in peers for o in d["environment"]["obstacles"]}
    assert (45.0, 25.0, 55.0, 75.0) in walls
    assert any(b[0] == 45.0 and b[2] == 55.0 and b[3] - b[1] > 50.0 for b in walls)
    for d in peers:
        assert d["model"]["type"] == "single_integrator"
        assert all(r["box"][3] == 100.0 for r in d["sensing"]["regions"])  # along the top


def tolerance(delta: float, runs: int) -> float:
    """delta + 4 binomial sd: the per-step rate is a maximum over the plan's steps."""
    return delta + 4 * np.sqrt(delta * (1 - delta) / runs)


#: Known failures, kept visible (strict: the test fails once the file passes, so the mark
#: must then be removed).  See experiments/results/SUITE.md and the issue notes.  (Empty
#: since the relative order's tolerance became 0.1: experiments/results/ORDER_TOLERANCE.md.)
KNOWN: dict[str, str] = {}


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("BBT_SUITE") != "1",
                    reason="the suite takes up to an hour; set BBT_SUITE=1 to run it")
@pytest.mark.parametrize("path", [
    pytest.param(p, marks=pytest.mark.xfail(reason=KNOWN[p.stem], strict=True))
    if p.stem in KNOWN else p for p in SUITE], ids=IDS)
def test_suite_solves_with_the_defaults(path):
    from bbt.api import plan
    from bbt.engine.simulate import simulate_plan

    problem, method = load_problem(path)
    solved, failures, over = 0, [], []
    for seed in range(SEEDS):
        result = plan(problem, method, planner="bbt", seed=seed, time_limit=TIME_LIMIT)
        if not result:
            note = result.diagnosis.text() if result.diagnosis is not None else result.note
            failures.append(f"seed {seed}: {result.stop_reason} {note}".strip())
            continue
        solved += 1
        sim = simulate_plan(result.path, problem, runs=RUNS, seed=100 + seed)
        if sim.collision_rate_max_step > tolerance(problem.delta, RUNS):
            over.append((seed, sim.collision_rate_max_step))
    assert solved >= NEED, f"{path.name}: {solved}/{SEEDS} solved; {failures}"
    assert not over, f"{path.name}: validated rate over delta {problem.delta}: {over}"
