"""Plan files (save, load, schema), bbt simulate, budgets, SIGINT and determinism."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bbt.api import plan
from bbt.apps.cli import main
from bbt.apps.config import load_problem
from bbt.apps.planfile import SCHEMA, PlanFileError, load_plan

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    f = d / "plan.json"
    assert main(["plan", str(ENV1), "--save", str(f), "--quiet", "--set",
                 "chance.samples=800"]) == 0
    return f


def test_plan_file_round_trip(saved):
    doc = json.loads(saved.read_text())
    assert doc["schema"] == SCHEMA and doc["planner"] == "bbt" and doc["seed"] == 0
    assert doc["problem"]["chance"]["samples"] == 800          # overrides are kept
    problem, path, _ = load_plan(saved)
    assert problem.name == "double-integrator-env1"
    N = len(path.controls)
    assert path.states.shape == (N + 1, 4) and path.gains.shape == (N, 2, 4)
    assert path.kalman_gains.shape == (N, 4, 4) and path.P.shape == (N + 1, 4, 4)
    # The file alone reproduces the prediction: re-run the covariance recursion from it.
    m = problem.model
    Pt, Ph = problem.Pt0.copy(), problem.P0 - problem.Pt0
    for k in range(N):
        A, B, K, L = m.A, m.B, path.gains[k], path.kalman_gains[k]
        Pm = A @ Pt @ A.T + m.G @ m.G.T
        Pt = (np.eye(4) - L @ m.C) @ Pm
        Ph = (A + B @ K) @ Ph @ (A + B @ K).T + L @ m.C @ Pm
    np.testing.assert_allclose(Ph + Pt, path.P[-1], rtol=1e-9, atol=1e-14)
    # the Kalman gains stored are those of the stored sensing noise
    k = 3
    Pm = path.Pt[k - 1]
    Pm = m.A @ Pm @ m.A.T + m.G @ m.G.T
    L = Pm @ np.linalg.inv(Pm + path.noise_std[k] ** 2 * np.eye(4))
    np.testing.assert_allclose(L, path.kalman_gains[k - 1], rtol=1e-9)


def test_simulate_command(saved, tmp_path, capsys):
    out, fig = tmp_path / "s.json", tmp_path / "s.png"
    assert main(["simulate", str(saved), "--runs", "1500", "--noise-at", "nominal",
                 "--json", str(out), "--plot", str(fig)]) == 0
    d = json.loads(out.read_text())
    assert d["runs"] == 1500
    delta = 0.01
    assert d["collision_rate_max_step"] <= delta + 4 * np.sqrt(delta * (1 - delta) / 1500)
    assert d["position_cov_rel_error_max"] < 0.1     # prediction matches the closed loop
    assert len(d["per_step"]["collision_rate"]) == len(d["per_step"]["position_cov_rel_error"])
    assert fig.stat().st_size > 20_000
    text = capsys.readouterr().out
    assert "per-step collision rate" in text and "Clopper-Pearson" in text
    assert d["chance_verdict"] == "consistent" and "VIOLATED" not in text
    assert d["ci"][0] <= d["collision_rate_max_step"] <= d["ci"][1] and d["delta"] == delta


def test_simulate_violated_exits_3(saved, tmp_path, capsys):
    """The same plan against a bound far below its collision rate: exit 3 and VIOLATED."""
    d = json.loads(saved.read_text())
    d["problem"]["chance"]["delta"] = 1e-4
    f = tmp_path / "strict.json"
    f.write_text(json.dumps(d))
    out = tmp_path / "s.json"
    assert main(["simulate", str(f), "--runs", "3000", "--json", str(out)]) == 3
    assert "VIOLATED: chance constraint" in capsys.readouterr().out
    v = json.loads(out.read_text())
    assert v["chance_verdict"] == "violated" and v["verdict"] == "violated"
    assert v["ci"][0] > 1e-4


@pytest.mark.parametrize("mutate,expect", [
    (lambda d: d.update(schema="bbt.plan/0"), "schema: expected"),
    (lambda d: d.pop("plan"), "plan: missing"),
    (lambda d: d["plan"].update(gains=d["plan"]["gains"][:-1]), "plan.gains: expected shape"),
    (lambda d: d["plan"]["P"][0][0].__setitem__(0, float("nan")), "plan.P: contains NaN"),
    (lambda d: d["problem"]["chance"].update(delta=5), "problem: chance.delta"),
])
def test_bad_plan_files_exit_2(saved, tmp_path, capsys, mutate, expect):
    d = json.loads(saved.read_text())
    mutate(d)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(d))
    with pytest.raises(PlanFileError, match=expect):
        load_plan(f)
    assert main(["simulate", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(f) in err


def test_not_json_plan_file(tmp_path, capsys):
    f = tmp_path / "x.json"
    f.write_text("{not json")
    assert main(["simulate", str(f)]) == 2
    assert "not a JSON plan file" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["monte_carlo", "gaussian_bound"])
def test_determinism_everything_but_timings(method):
    problem, pc = load_problem(ENV1, [f"chance.method=\"{method}\""])
    runs = [plan(problem, pc, seed=5, max_samples=120, stop="exhaust") for _ in range(2)]
    a, b = (r.to_dict() for r in runs)
    for d in (a, b):
        d.pop("elapsed_s")
        d.pop("first_solution_time_s")
        d["trace"] = [c for _, c in d["trace"]]
    assert a == b


def test_time_limit_is_kept():
    problem, pc = load_problem(ENV1)
    for limit in (0.3, 1.0):
        r = plan(problem, pc, seed=2, stop="time", time_limit=limit, max_samples=100_000)
        assert r.elapsed_s <= limit + max(0.1 * limit, 0.2), (limit, r.elapsed_s)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_stops_and_writes_best_plan(tmp_path):
    out, save = tmp_path / "r.json", tmp_path / "p.json"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "bbt", "plan", str(ENV1), "--stop", "time", "--time-limit",
         "60", "--samples", "100000", "--json", str(out), "--save", str(save), "--quiet"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # the default SIGINT disposition even when this run ignores SIGINT (a background job
        # of a non-interactive shell), which the child would inherit (restore_signals=True
        # restores only SIGPIPE and SIGXFSZ)
        preexec_fn=_default_sigint)
    # wait until planning is under way (imports and the first solution take ~2-4 s)
    time.sleep(8)
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert time.perf_counter() - t0 < 5, "SIGINT must stop planning at once"
    assert proc.returncode == 0, err
    d = json.loads(out.read_text())
    assert d["interrupted"] is True and d["status"] == "solved"
    assert d["elapsed_s"] < 50
    load_plan(save)
    assert "interrupted" in err


class _Flaky:
    """A steering backend that raises, fails or returns non-finite edges now and then."""

    def __init__(self, inner):
        self.inner = inner
        self.capabilities = inner.capabilities - {"batched"}   # no connect_many here
        self.name = "flaky"
        self.calls = 0

    def connect(self, xa, xb):
        self.calls += 1
        if self.calls % 7 == 0:
            raise RuntimeError("solver crashed")
        edge = self.inner.connect(xa, xb)
        if self.calls % 11 == 0:
            from steering.base import ConnectFailure

            return ConnectFailure("singular_gramian", "injected")
        if self.calls % 13 == 0:
            from dataclasses import replace

            states = edge.states.copy()
            states[1, 0] = np.nan
            return replace(edge, states=states)
        return edge


def test_failures_inside_planning_are_counted_not_raised():
    from bbt.base.method import Method
    from bbt.base.termination import SampleBudget
    from bbt.plugins.planners import BBT

    problem, pc = load_problem(ENV1)
    flaky = _Flaky(pc.make_steering(problem))
    pl = BBT(problem, Method(), seed=0, steering=flaky, epsilon=1e-3)
    r = pl.solve(SampleBudget(80))
    f = r.stats["edge_failures"]
    assert f["steering_error:RuntimeError"] > 0
    assert f["connect:singular_gramian"] > 0
    assert f["connect:non_finite"] > 0
    assert r.stats["samples"] == 80
    # a pruned node is never expanded again: no child was created after its parent died
    for nd in pl.tree.nodes:
        if nd.pruned_at >= 0:
            assert all(c < nd.pruned_at for c in nd.children)
    assert pl.tree.pruned > 0
