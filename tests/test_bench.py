"""``bbt bench chance|planners|scaling`` on tiny sizes: the documented keys are there and the
figures are positive and finite.  No timing assertions (the machine is shared and noisy)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import bbt.apps.harness.bench as bench
from bbt.apps.cli import main

ROOT = Path(__file__).resolve().parents[1]
WALL = ROOT / "experiments" / "single_integrator_wall.toml"
CAR4 = ROOT / "experiments" / "car4_symbolic.toml"
PNG = b"\x89PNG\r\n\x1a\n"


def _positive(x) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def _count(x) -> bool:
    return isinstance(x, int) and x >= 0


# ------------------------------------------------------------------------------------------
CHANCE_RATES = ("mc_planner_s", "mc_planner_steps_per_s", "mc_planner_points_per_s",
                "mc_estimate_s", "mc_estimate_steps_per_s", "mc_estimate_points_per_s",
                "gb_s", "gb_steps_per_s", "gb_over_mc_planner")
CHANCE_COUNTS = ("pairs", "steps", "mc_samples", "mc_steps_skipped", "mc_steps_bounded",
                 "mc_steps_tested", "mc_points_tested", "mc_estimate_steps_tested",
                 "mc_estimate_points_tested", "mc_steps_over_delta", "gb_steps_over_delta")


@pytest.fixture(scope="module")
def chance(tmp_path_factory):
    out = tmp_path_factory.mktemp("chance") / "chance.json"
    assert main(["bench", "chance", "--pairs", "30", "--samples", "40", "--json",
                 str(out)]) == 0
    return json.loads(out.read_text())


def test_chance_keys_and_figures(chance):
    for k in CHANCE_RATES:
        assert _positive(chance[k]), k
    for k in CHANCE_COUNTS:
        assert _count(chance[k]), k
    assert chance["pairs"] == 30 and chance["steps"] > chance["pairs"]
    S = chance["steps"]
    # every step is skipped, bounded or tested; the full estimate tests at least as many
    assert (chance["mc_steps_skipped"] + chance["mc_steps_bounded"]
            + chance["mc_steps_tested"]) == S
    assert chance["mc_steps_tested"] <= chance["mc_estimate_steps_tested"] <= S
    # only the samples outside each step's clearance radius are tested
    assert chance["mc_points_tested"] <= chance["mc_steps_tested"] * chance["mc_samples"]
    assert chance["mc_estimate_points_tested"] >= chance["mc_points_tested"]
    assert chance["mc_points_tested"] > 0
    assert chance["mc_steps_over_delta"] <= S and chance["gb_steps_over_delta"] <= S


def test_chance_is_deterministic_in_its_counts():
    a = bench.bench_chance(pairs=10, run_samples=30, repeats=1)
    b = bench.bench_chance(pairs=10, run_samples=30, repeats=1)
    assert [a[k] for k in CHANCE_COUNTS] == [b[k] for k in CHANCE_COUNTS]


def test_propagation(tmp_path):
    out = tmp_path / "prop.json"
    assert main(["bench", "propagation", "--pairs", "20", "--steps", "5", "--json",
                 str(out)]) == 0
    r = json.loads(out.read_text())
    for k in ("batched_steps_per_s", "loop_steps_per_s", "speedup", "ekf_batched_steps_per_s"):
        assert _positive(r[k]), k
    assert (r["pairs"], r["steps_per_pair"]) == (20, 5)
    assert r["ekf_rows"] == 8
    from bbt.engine import kernels, lanes_gen

    # flops per step are the lane kernel's count; every GFLOP/s is flops x steps/s, and its
    # fraction of the measured peak is that over the dgemm figure
    assert r["flops_per_step"] == lanes_gen.flops(4)["total"]
    assert _positive(r["peak_gflops"]) and r["peak_method"].startswith("dgemm")
    assert r["engine_gflops"] == pytest.approx(r["batched_steps_per_s"] * r["flops_per_step"]
                                               / 1e9)
    assert r["engine_fraction_of_peak"] == pytest.approx(r["engine_gflops"] / r["peak_gflops"])
    if kernels.ENABLED:
        for k in ("kernel_steps_per_s", "scalar_kernel_steps_per_s", "kernel_over_scalar"):
            assert _positive(r[k]), k
        assert r["kernel_over_scalar"] == pytest.approx(
            r["kernel_steps_per_s"] / r["scalar_kernel_steps_per_s"])


# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def planners(tmp_path_factory):
    out = tmp_path_factory.mktemp("planners") / "planners.json"
    assert main(["bench", "planners", "--configs", str(WALL), "--seeds", "1",
                 "--samples", "60", "--budgets", "50,100", "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_planners_every_planner_and_keys(planners):
    from bbt.base.registry import PLANNERS

    assert planners["budgets_s"] == [50.0, 100.0]
    assert planners["configs"] == [str(WALL)]
    assert [s["planner"] for s in planners["results"]] == PLANNERS.names()
    for s in planners["results"]:
        assert s["problem"] == "single-integrator-wall"
        assert s["seeds"] == 1 and s["solved"] == 1, s["planner"]
        for key in ("first_solution_time_s", "first_solution_propagations"):
            for q in ("median", "q1", "q3"):
                assert _positive(s[key][q]), (s["planner"], key, q)
            assert s[key]["q1"] <= s[key]["median"] <= s[key]["q3"]
        for b in ("50", "100"):
            # the 60-sample runs end long before the budgets: the final best cost
            assert _positive(s["best_cost_at"][b]["median"]) and s["best_cost_at"][b][
                "solved"] == 1
        for key in ("time_shares_first", "time_shares_first_pooled", "time_shares_run"):
            shares = s[key]
            assert set(shares) == {*bench.SHARES, "append_belief", "sampling"}
            assert all(_positive(shares[c]) for c in bench.SHARES if c != "nearest")
            assert 0 <= shares["nearest"] < 1
            assert 0 <= shares["append_belief"] <= shares["bookkeeping"]
        run = s["runs"][0]
        assert math.isclose(sum(run["shares_first"][c] for c in bench.SHARES), 1.0)
        for key in ("seconds_first", "seconds_run"):
            sec = run[key]
            # the timed categories are measured ("bookkeeping" is the remainder): they
            # must fit in the run's wall time, and the planner's own loops take some of it
            timed = sum(sec[c] for c in bench.SHARES if c != "bookkeeping")
            assert all(sec[c] > 0 for c in ("steering", "propagation", "chance")), key
            assert 0 < timed < sec["total"], key
            assert sec["bookkeeping"] == pytest.approx(sec["total"] - timed), key
        # the first-solution snapshot is taken right after the solution's clock reading
        assert (run["first_solution_time_s"] <= run["seconds_first"]["total"]
                <= run["seconds_run"]["total"])
        assert run["seconds_first"]["total"] - run["first_solution_time_s"] < 0.1
        assert run["timed_calls"]["steering"] > 0 and run["timed_calls"]["chance"] > 0
        assert run["counters"]["propagations"] == run["propagations"]


def test_planners_leave_the_instrumentation_off(planners):
    from bbt.engine import instrument

    assert instrument.active() is None


def test_planners_skips_casadi_and_unloadable(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[model]\ntype = 'nonsense'\n")
    r = bench.bench_planners(configs=[CAR4, bad], seeds=1, budgets=[1.0])
    assert r["results"] == [] and r["configs"] == []
    reasons = {Path(s["config"]).name: s["reason"] for s in r["skipped"]}
    assert "casadi" in reasons["car4_symbolic.toml"]
    assert reasons["bad.toml"].startswith("does not load")


def test_time_shares_exclusive_nesting():
    """A timed call inside another is charged to the inner category only, and the two
    together account for the measured wall time of the outer call."""
    import time

    from bbt.engine import instrument

    clock = time.perf_counter
    spans = {}

    def busy(key):
        t0 = clock()
        sum(range(50000))
        spans[key] = clock() - t0

    outer = instrument.timed("propagation")(lambda f: (busy("outer"), f()))
    inner = instrument.timed("chance")(lambda: busy("inner"))
    outer(inner)                                   # off: nothing recorded, no error
    prof = instrument.Profile()
    with instrument.profiling(prof):
        t0 = clock()
        outer(inner)
        wall = clock() - t0
    assert instrument.active() is None
    assert prof.calls["propagation"] == 1 and prof.calls["chance"] == 1
    sec = prof.seconds
    assert sec["chance"] >= spans["inner"]
    assert spans["outer"] <= sec["propagation"] < spans["outer"] + 0.5 * spans["inner"]
    assert sec["chance"] + sec["propagation"] <= wall
    assert sec["chance"] + sec["propagation"] == pytest.approx(wall, rel=0.05, abs=2e-4)


def test_bench_bad_budgets():
    assert main(["bench", "planners", "--budgets", "1,x"]) == 2
    assert main(["bench", "planners", "--budgets", "0"]) == 2


# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scaling(tmp_path_factory):
    d = tmp_path_factory.mktemp("scaling")
    out, fig = d / "scaling.json", d / "scaling.png"
    assert main(["bench", "scaling", "--vertices", "50", "--json", str(out),
                 "--plot", str(fig)]) == 0
    return json.loads(out.read_text()), fig


def test_scaling_keys_and_figures(scaling):
    r, fig = scaling
    assert fig.read_bytes()[:8] == PNG
    assert r["vertices"] >= 50 and r["batches"] == len(r["rows"]) >= 2
    for k in ("total_s", "graph_s", "search_s"):
        assert _positive(r[k]), k
    assert r["total_s"] == pytest.approx(r["graph_s"] + r["search_s"])
    last = 0
    for row in r["rows"]:
        assert row["vertices"] > last
        last = row["vertices"]
        assert _count(row["edges"]) and _count(row["belief_nodes"])
        for k in ("graph_s", "search_s", "batch_s"):
            assert _positive(row[k]), k
    assert r["rows"][-1]["vertices"] == r["vertices"]
    assert sum(b["batches"] for b in r["bins"]) == r["batches"]
    sizes = [x["n"] for x in r["nn"]]
    assert sizes == sorted(sizes) and sizes[-1] == r["vertices"]
    for x in r["nn"]:
        assert x["mismatches"] == 0
        for k in ("kd_nearest_us", "kd_within_us", "brute_nearest_us", "brute_within_us",
                  "radius"):
            assert _positive(x[k]), k


def test_nn_sizes():
    assert bench._nn_sizes(5016) == [10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 5016]
    assert bench._nn_sizes(7) == [7]
    assert np.all(np.diff(bench._nn_sizes(123)) > 0)


def test_paired_costs_use_common_seeds_only():
    def runs(costs):
        return [{"seed": i, "best_cost_at": {"1": c}} for i, c in enumerate(costs)]

    r = {"budgets_s": [1.0], "results": [
        {"problem": "p", "planner": "bbt", "runs": runs([10.0, 20.0, None, 5.0])},
        {"problem": "p", "planner": "informed", "runs": runs([9.0, 30.0, 7.0, None])},
    ]}
    (p,) = bench.paired_costs(r)
    assert (p["planner"], p["reference"], p["budget_s"]) == ("informed", "bbt", "1")
    assert p["common_seeds"] == 2                      # seeds 0 and 1
    assert p["median"] == 19.5 and p["reference_median"] == 15.0
    assert (p["worse"], p["better"], p["only_planner"], p["only_reference"]) == (1, 1, 1, 1)
    assert "common seeds" in bench.format_planners({**r, "seeds": 4, "skipped": [],
                                                    "results": [], "paired": [p]})
