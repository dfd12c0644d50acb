"""The diagnosis of a run without a solution, on env1 broken in four ways."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bbt.api import plan
from bbt.apps.cli import main
from bbt.apps.config import load_problem

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


def _ring(cx: float, cy: float, half: float = 1.0, wall: float = 0.3) -> str:
    """Four obstacle boxes enclosing (cx, cy) with no gap; the centre stays free."""
    x0, x1, y0, y1 = cx - half, cx + half, cy - half, cy + half
    boxes = [(x0, y0, x1, y0 + wall), (x0, y1 - wall, x1, y1),
             (x0, y0, x0 + wall, y1), (x1 - wall, y0, x1, y1)]
    return "".join(f"\n[[environment.obstacles]]\nbox = [{a}, {b}, {c}, {d}]\n"
                   for a, b, c, d in boxes)


def _walled(tmp_path, cx, cy, name, half=1.0) -> Path:
    src = ENV1.read_text().replace("[sampling]", _ring(cx, cy, half) + "\n[sampling]")
    path = tmp_path / name
    path.write_text(src)
    return path


def _finding(result, code):
    assert result.diagnosis is not None
    found = [f for f in result.diagnosis.findings if f["code"] == code]
    assert found, f"no {code!r} finding in {result.diagnosis.codes}"
    return found[0]


def test_goal_walled_off_no_nominal_path(tmp_path):
    problem, method = load_problem(_walled(tmp_path, 5.0, 8.0, "ring.toml"))
    res = plan(problem, method, seed=0, max_samples=300)
    assert not res
    f = _finding(res, "no_nominal_path")
    assert "no nominal path from the start to the goal" in f["text"]
    assert f["obstacle_failures"] > 0
    assert f["reach_goal"] < f["reached_from_start"]
    assert any("enclosed" in s for s in res.diagnosis.suggestions)
    # what a real solution would not have: the diagnosis is in the --json document
    d = res.to_dict()["diagnosis"]
    assert "no_nominal_path" in [x["code"] for x in d["findings"]]
    json.dumps(d)


def test_start_walled_off_has_no_edge(tmp_path):
    # a pocket 0.4 wide (almost never sampled) around a start with a small covariance
    problem, method = load_problem(_walled(tmp_path, 5.0, 2.8, "start.toml", half=0.5), [
        "chance.delta=0.5", "start.cov=[0.01, 0.01, 0.01, 0.01]",
        "start.est_cov=[0.01, 0.01, 0.01, 0.01]"])
    res = plan(problem, method, seed=0, max_samples=60)
    assert not res
    f = _finding(res, "start_no_edge")
    assert f["text"].startswith("the start vertex has no out-edge")
    assert f["connect_reasons"].get("obstacle", 0) > 0 and "obstacle" in f["text"]
    assert res.diagnosis.codes.index("start_no_edge") < res.diagnosis.codes.index(
        "no_nominal_path")
    assert "enclosed" in res.diagnosis.suggestions[0]


def test_informed_planner_is_diagnosed():
    problem, method = load_problem(ENV1)
    res = plan(problem, method, planner="informed", seed=0, stop="exhaust", max_samples=60)
    assert not res
    assert "diagnosis_error" not in res.diagnosis.codes
    assert "no_nominal_path" in res.diagnosis.codes


def test_tiny_near_radius_suggests_larger_max_radius():
    problem, method = load_problem(ENV1, ["planner.max_radius=0.05"])
    res = plan(problem, method, seed=0, max_samples=300)
    assert not res
    f = _finding(res, "radius_too_small")
    assert "near radius 0.05" in f["text"] and "% of the sampling box's extent 10" in f["text"]
    assert f["edges_per_vertex"] < 2.5
    s = res.diagnosis.suggestions[0]
    assert s.startswith("planner.max_radius = ")
    value = float(s.split("=")[1].split()[0])
    assert value > 10 * 0.05          # derived from the vertex density, not a fixed factor


@pytest.mark.parametrize("overrides", [
    ["chance.delta=1e-6"],                                            # monte_carlo
    ["chance.delta=1e-3", 'chance.method="gaussian_bound"'],
])
def test_tiny_delta_rejected_by_chance_constraint(overrides):
    problem, method = load_problem(ENV1, overrides)
    res = plan(problem, method, seed=0, max_samples=200)
    assert not res
    delta = problem.delta
    f = _finding(res, "chance_constraint")
    assert f["rejected"] == res.stats["propagation_rejected"]["chance_constraint"] > 0
    assert f["tightest_probability"] >= delta
    assert f"against delta = {delta:.3g}" in f["text"]
    # the tightest is the least of all recorded rejections
    log = res.planner_obj.stats.log
    assert f["tightest_probability"] == min(p for _, p in log.per_edge.values())
    assert res.diagnosis.codes.index("beliefs_rejected") < res.diagnosis.codes.index(
        "chance_constraint")
    assert any(s.startswith(("chance.", "sensing.")) for s in res.diagnosis.suggestions)
    assert len(res.diagnosis.points) > 0


def test_start_infeasible_diagnosis():
    problem, method = load_problem(ENV1, ["chance.delta=1e-6",
                                          'chance.method="gaussian_bound"'])
    res = plan(problem, method, seed=0, max_samples=50)
    f = _finding(res, "start_infeasible")
    assert "start belief itself violates" in f["text"]


def test_solved_run_has_no_diagnosis():
    problem, method = load_problem(ENV1)
    res = plan(problem, method, seed=0)
    assert res and res.diagnosis is None and res.to_dict()["diagnosis"] is None


def test_cli_prints_diagnosis(capsys):
    rc = main(["plan", str(ENV1), "--set", "planner.max_radius=0.05", "--samples", "200"])
    assert rc == 1
    out = capsys.readouterr().out
    assert "diagnosis:" in out and "near radius 0.05" in out and "try: planner.max_radius" in out


def _record_reference(log, res, eids, edges):
    """RejectionLog.record as a plain loop over the chance-rejected pairs, one at a time."""
    import heapq

    import numpy as np

    for i in np.flatnonzero(res.reason == 1).tolist():
        log.chance += 1
        p, eid, k, e = float(res.max_prob[i]), eids[i], int(res.worst_step[i]), edges[i]
        rec = log.per_edge.get(eid)
        if rec is None:
            log.per_edge[eid] = [1, p]
        else:
            rec[0] += 1
            rec[1] = min(rec[1], p)
        if len(log.points) < log.max_points:
            log.points.append((float(e.pos[k, 0]), float(e.pos[k, 1])))
        if len(log._tight) < log.keep or p < -log._tight[0][0]:
            item = (-p, log._tie, {"prob": p, "edge": eid, "step": k, "steps": int(e.T),
                                   "position": [float(v) for v in e.pos[k]]})
            log._tie += 1
            if len(log._tight) < log.keep:
                heapq.heappush(log._tight, item)
            else:
                heapq.heapreplace(log._tight, item)


def test_rejection_log_matches_the_one_by_one_loop():
    """The vectorised RejectionLog.record keeps what the pair-by-pair loop keeps: counts
    and least probabilities per edge (in order of first appearance), the first
    ``max_points`` positions and the ``keep`` tightest rejections (with their tie order),
    over chunks with repeated edges, ties and a points cap reached mid-chunk."""
    from types import SimpleNamespace

    import numpy as np

    from bbt.engine.diagnosis import RejectionLog

    rng = np.random.default_rng(7)
    edges = [SimpleNamespace(T=int(t), pos=rng.uniform(0, 9, (int(t) + 1, 2)))
             for t in rng.integers(3, 12, 15)]
    fast, ref = RejectionLog(keep=4, max_points=70), RejectionLog(keep=4, max_points=70)
    for _ in range(12):
        N = int(rng.integers(1, 30))
        pick = rng.integers(0, len(edges), N).tolist()
        es = [edges[j] for j in pick]
        probs = np.round(rng.uniform(0.01, 0.3, N), 2)          # ties
        res = SimpleNamespace(reason=rng.choice([0, 1, 1, 2], N), max_prob=probs,
                              worst_step=np.array([int(rng.integers(0, e.T + 1)) for e in es]))
        fast.record(res, pick, es)
        _record_reference(ref, res, pick, es)
        assert fast.chance == ref.chance
        assert list(fast.per_edge.items()) == list(ref.per_edge.items())
        assert fast.points == ref.points
        assert fast.tightest == ref.tightest and fast._tie == ref._tie
    assert len(ref.points) == 70 and ref.chance > 70
