"""The three front-ends (``bbt compare``, ``bbt bench planners``,
``experiments/paper_figures.py``) give the same statistics for the same runs: they all
compute them in :mod:`bbt.apps.harness.stats` (unsolved runs count as +inf)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import bbt.apps.harness.bench as bench
from bbt.apps.harness import compare, stats

ROOT = Path(__file__).resolve().parents[1]


def _paper_figures():
    spec = importlib.util.spec_from_file_location(
        "paper_figures", ROOT / "experiments" / "paper_figures.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_figures"] = mod          # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _rec(planner, seed, trace, props=None):
    solved = bool(trace)
    return {"planner": planner, "seed": seed, "status": "solved" if solved else "no_solution",
            "first_solution_time_s": trace[0][0] if solved else None,
            "first_solution_propagations": props if solved else None,
            "best_cost": trace[-1][1] if solved else None, "propagations": 1000 + seed,
            "samples": 10, "vertices": 12, "belief_nodes": 30, "elapsed_s": 10.0,
            "trace": [list(x) for x in trace]}


# bbt: 4 of 5 solved; rrbt: 2 of 5 solved (its median is +inf at every time).
RECORDS = [
    _rec("bbt", 0, [(0.5, 120.0), (3.0, 110.0)], 500),
    _rec("bbt", 1, [(1.5, 130.0)], 900),
    _rec("bbt", 2, [], None),
    _rec("bbt", 3, [(0.2, 125.0), (0.9, 118.0), (6.0, 101.0)], 300),
    _rec("bbt", 4, [(4.0, 140.0)], 2000),
    _rec("rrbt", 0, [(2.0, 150.0)], 700),
    _rec("rrbt", 1, [], None),
    _rec("rrbt", 2, [(0.1, 160.0)], 100),
    _rec("rrbt", 3, [], None),
    _rec("rrbt", 4, [], None),
]
TIMES = [0.3, 1.0, 2.0, 5.0, 10.0]


def _none_inf(x):
    return math.inf if x is None else x


@pytest.mark.parametrize("planner", ["bbt", "rrbt"])
def test_three_front_ends_same_statistics(planner):
    pf = _paper_figures()
    rs = [r for r in RECORDS if r["planner"] == planner]

    # median best cost at a few times
    grid = np.array(TIMES)
    c_cmp = compare.cost_over_time(RECORDS, planner, grid)["median"]
    runs = [bench._bench_run(r, TIMES) for r in rs]
    summ = bench._summarize("cfg", "p", planner, runs, TIMES)
    c_bench = [_none_inf(summ["best_cost_at"][f"{t:g}"]["median"]) for t in TIMES]
    c_pf = pf.cost_statistics([pf.RunSummary.from_record(r) for r in rs], grid)["median"]
    c_pf = np.where(np.isnan(c_pf), np.inf, c_pf)
    expected = [stats.cost_at(rs, t)["median"] for t in TIMES]
    assert list(c_cmp) == list(c_bench) == list(c_pf) == expected

    # first-solution medians (time, propagations) and the final best cost
    s_cmp = compare.summarize(RECORDS, [planner])["per_planner"][planner]
    rows = pf.table_rows({planner: rs})[planner]
    for key, pf_key in (("first_solution_time_s", "time"),
                        ("first_solution_propagations", "props"), ("best_cost", "cost")):
        want = stats.first_solution_stats(rs)[key]["median"]
        assert _none_inf(s_cmp[key]["median"]) == rows[pf_key][1] == want, key
        if key != "best_cost":
            q = summ[key]
            assert _none_inf(q["median"]) == want, key
    assert s_cmp["solved"] == rows["solved"] == summ["solved"]
    assert s_cmp["success_rate"] == summ["solved"] / summ["seeds"]


def test_unsolved_convention():
    bbt = [r for r in RECORDS if r["planner"] == "bbt"]
    rrbt = [r for r in RECORDS if r["planner"] == "rrbt"]
    # 4 of 5 solved: finite; 2 of 5 solved: +inf, with the success rate beside it
    assert stats.first_solution_stats(bbt)["first_solution_time_s"]["median"] == 1.5
    fs = stats.first_solution_stats(rrbt)
    assert math.isinf(fs["first_solution_time_s"]["median"]) and fs["success_rate"] == 0.4
    at = stats.cost_at(bbt, 1.0)          # seeds 0, 3 solved by t = 1: 2 of 5
    assert math.isinf(at["median"]) and at["solved"] == 2
    assert stats.cost_at(bbt, 5.0)["median"] == 130.0
    # failed runs are not counted
    failed = {"planner": "bbt", "seed": 9, "status": "failed", "trace": []}
    assert stats.first_solution_stats([*bbt, failed])["runs"] == 5
    # paired: common seeds only
    p = stats.paired(rrbt, bbt, lambda r: r["first_solution_propagations"])
    assert p["common_seeds"] == 1 and p["ratio_median"] == pytest.approx(700 / 500)
    assert (p["only_planner"], p["only_reference"]) == (1, 3)
