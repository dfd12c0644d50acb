"""The Dask executor survives a worker killed in the middle of a run: no finished run is
lost, the sweep finishes, and the killed run is retried once, then recorded as failed."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import cloudpickle
import pytest

import bbt.apps.harness.run as runmod
from bbt.apps.harness.benchmark import Benchmark, Request
from bbt.apps.harness.executors import DaskExecutor, SequentialExecutor
from bbt.apps.harness.records import run_filename

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"
TARGET = ("bbt", 1)

# The fake runner is shipped to the workers by value (this module is not importable there).
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _runner(request, spec, seed, on_plan=None):
    """Reports its pid in {marks}/{label}-{seed}-{attempt}.pid; the target run's first
    ``kills`` attempts sleep long enough to be killed, every other run finishes
    quickly with a fake record."""
    opts = dict(o.split("=", 1) for o in request.overrides)   # the test's settings
    marks, kills = Path(opts["marks"]), int(opts["kills"])
    attempt = len(list(marks.glob(f"{spec.key}-{seed}-*.pid")))
    (marks / f"{spec.key}-{seed}-{attempt}.pid").write_text(str(os.getpid()))
    slow = (spec.key, seed) == TARGET and attempt < kills
    time.sleep(30 if slow else 0.3)
    return {"planner": spec.key, "seed": seed, "status": "solved",
            "first_solution_time_s": 0.1, "first_solution_propagations": 10 + seed,
            "best_cost": 100.0 + seed, "propagations": 20, "samples": 5, "vertices": 6,
            "belief_nodes": 7, "elapsed_s": 0.3, "trace": [[0.1, 100.0 + seed]],
            "pid": os.getpid()}


def _killer(marks: Path, kills: int, stop: threading.Event, killed: list):
    """Kill the worker running the target run, ``kills`` times (once per attempt)."""
    for attempt in range(kills):
        f = marks / f"{TARGET[0]}-{TARGET[1]}-{attempt}.pid"
        while not f.exists() or not f.read_text():
            if stop.wait(0.05):
                return
        pid = int(f.read_text())
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)


@pytest.mark.parametrize("kills", [1, 2])
def test_worker_killed_mid_run(kills, tmp_path, monkeypatch):
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setattr(runmod, "run_one", _runner)
    bench = Benchmark(Request(ENV1, [f"marks={marks}", f"kills={kills}"], stop="first",
                              seeds=range(4)), tmp_path / "out")
    bench.add_planner("bbt")
    stop, killed = threading.Event(), []
    th = threading.Thread(target=_killer, args=(marks, kills, stop, killed), daemon=True)
    th.start()
    t0 = time.time()
    try:
        res = bench.run(DaskExecutor(workers=2))
    finally:
        stop.set()
        th.join(5)
    assert len(killed) == kills, (killed, res.failed)
    assert time.time() - t0 < 60
    assert not res.interrupted
    runs = tmp_path / "out" / "runs"
    others = [s for s in range(4) if s != TARGET[1]]
    for s in others:                                        # no finished run was lost
        rec = json.loads((runs / run_filename("bbt", s)).read_text())
        assert rec["status"] == "solved" and rec["seed"] == s
    assert sorted(r["seed"] for r in res.records if r["seed"] != TARGET[1]) == others
    attempts = len(list(marks.glob(f"{TARGET[0]}-{TARGET[1]}-*.pid")))
    assert attempts == 2                                    # retried once, not more
    failed = runs / run_filename(*TARGET, failed=True)
    if kills == 2:      # killed again on the retry: recorded as failed, with the reason
        assert res.failed[TARGET].startswith("KilledWorker")
        rec = json.loads(failed.read_text())
        assert rec["status"] == "failed" and rec["attempts"] == 2
        assert "KilledWorker" in rec["error"]
        assert not (runs / run_filename(*TARGET)).exists()
    else:
        assert not res.failed and not failed.exists()
        rec = json.loads((runs / run_filename(*TARGET)).read_text())
        assert rec["status"] == "solved" and rec["pid"] not in killed


def test_sequential_executor_records_a_failure_and_goes_on():
    calls = []

    def fn(x):
        calls.append(x)
        if x == 1:
            raise RuntimeError("boom")
        return {"x": x}

    got, errs = [], []
    SequentialExecutor().map(fn, [((("p", i)), (i,)) for i in range(3)],
                             lambda tag, rec: got.append(rec),
                             lambda tag, reason, n: errs.append((tag, reason, n)))
    assert got == [{"x": 0}, {"x": 2}] and errs == [(("p", 1), "RuntimeError: boom", 1)]
