"""``bbt compare``: sweeps over planners and seeds, resumable, sequential or on Dask."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import bbt.apps.harness.run as runmod
from bbt.apps.cli import main
from bbt.apps.harness.compare import CSV_COLUMNS, compare, cost_curves, run_filename

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"

# A small deterministic sweep: exhaust 50 samples; seed 3 solves, seed 0 does not.
SWEEP = dict(planners=["bbt", "rrbt"], seeds=[0, 3], stop="exhaust", max_samples=50)
TIMING = ("elapsed_s", "first_solution_time_s")
PNG = b"\x89PNG\r\n\x1a\n"


def _untimed(rec: dict) -> dict:
    """A record without its timings (trace: costs only)."""
    d = {k: v for k, v in rec.items() if k not in TIMING}
    d["trace"] = [c for _, c in rec["trace"]]
    return d


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq")
    return compare(ENV1, out=out, **SWEEP)


def _fake_run_one(calls):
    def fake(request, spec, seed, on_plan=None):
        planner = spec.key
        calls.append((planner, seed))
        solved = seed % 2 == 0
        return {"planner": planner, "seed": seed,
                "status": "solved" if solved else "no_solution",
                "first_solution_time_s": 0.5 if solved else None,
                "first_solution_propagations": 100 + seed if solved else None,
                "best_cost": 10.0 + seed if solved else None, "propagations": 200,
                "samples": 5, "vertices": 6, "belief_nodes": 7, "elapsed_s": 1.0,
                "trace": [[0.5, 10.0 + seed]] if solved else []}
    return fake


# ------------------------------------------------------------------------------------------
def test_sequential_outputs(seq):
    out = seq.out
    assert seq.complete and not seq.loaded
    assert sorted(seq.ran) == [("bbt", 0), ("bbt", 3), ("rrbt", 0), ("rrbt", 3)]
    for name in ("runs.csv", "summary.json", "cost_over_time.png", "first_solution.png"):
        assert (out / name).is_file(), name
    for name in ("cost_over_time.png", "first_solution.png"):
        assert (out / name).read_bytes()[:8] == PNG
    recs = {(r["planner"], r["seed"]): r for r in seq.records}
    for (p, s), rec in recs.items():
        saved = json.loads((out / "runs" / run_filename(p, s)).read_text())
        assert saved == rec
        for k in ("planner", "seed", "status", "first_solution_time_s",
                  "first_solution_propagations", "best_cost", "propagations", "samples",
                  "vertices", "belief_nodes", "elapsed_s", "trace", "key"):
            assert k in saved, k
    assert recs[("bbt", 3)]["status"] == recs[("rrbt", 3)]["status"] == "solved"
    assert recs[("bbt", 0)]["status"] == recs[("rrbt", 0)]["status"] == "no_solution"
    assert recs[("bbt", 3)]["trace"][-1][1] == recs[("bbt", 3)]["best_cost"]

    with open(out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    assert set(CSV_COLUMNS) <= set(rows[0])
    for row in rows:
        rec = json.loads((out / "runs" / run_filename(row["planner"], int(row["seed"])))
                         .read_text())
        for k in CSV_COLUMNS:
            v = rec[k]
            if v is None:
                assert row[k] == ""
            elif isinstance(v, float):
                assert float(row[k]) == v, k
            else:
                assert row[k] == str(v), k


def test_same_seed_same_graph(seq):
    # The graph does not depend on the planner: with the exhaust stop and the same sample
    # budget, both planners draw the same samples and build the same vertices.
    recs = {(r["planner"], r["seed"]): r for r in seq.records}
    for s in (0, 3):
        b, r = recs[("bbt", s)], recs[("rrbt", s)]
        assert b["samples"] == r["samples"] == 50
        assert b["vertices"] == r["vertices"]
        assert b["edges"] == r["edges"]
    assert recs[("bbt", 0)]["vertices"] != recs[("bbt", 3)]["vertices"]


def test_summary(seq):
    summ = json.loads((seq.out / "summary.json").read_text())
    assert summ == json.loads(json.dumps(seq.summary))
    assert summ["runs_total"] == summ["runs_done"] == 4 and not summ["interrupted"]
    recs = {(r["planner"], r["seed"]): r for r in seq.records}
    for p in ("bbt", "rrbt"):
        s = summ["per_planner"][p]
        assert (s["runs"], s["solved"], s["success_rate"]) == (2, 1, 0.5)
        # one of two runs unsolved: it counts as +inf, so the median is +inf (null in
        # JSON), the minimum is the solved run's value
        t = recs[(p, 3)]["first_solution_time_s"]
        assert s["first_solution_time_s"]["median"] is None
        assert s["first_solution_time_s"]["min"] == t
        assert s["first_solution_propagations"]["min"] == \
            recs[(p, 3)]["first_solution_propagations"]
        assert s["best_cost"]["min"] == recs[(p, 3)]["best_cost"]
        assert s["best_cost"]["median"] is None
    ratios = summ["ratios_rrbt_over_bbt"]
    assert ratios["first_solution_propagations"] is None
    lines = seq.table.splitlines()
    assert lines[0].split()[0] == "planner"
    assert lines[1].split()[:2] == ["bbt", "1/2"]
    assert lines[2].split()[:2] == ["rrbt", "1/2"]
    assert len(lines) == 3                 # medians +inf: no rrbt/bbt ratio row


def test_cost_curves_infinite_until_solved():
    recs = [{"trace": [[1.0, 10.0], [2.0, 8.0]]}, {"trace": []}]
    cur = cost_curves(recs, np.array([0.0, 1.0, 1.5, 2.0, 3.0]))
    assert np.isposinf(cur[0, 0]) and np.isposinf(cur[1]).all()
    assert cur[0, 1:].tolist() == [10.0, 10.0, 8.0, 8.0]


# ------------------------------------------------------------------------------------------
def test_resume_runs_only_missing(seq, tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    shutil.copytree(seq.out, out)
    runs = out / "runs"
    (runs / run_filename("rrbt", 0)).unlink()
    mtimes = {f.name: f.stat().st_mtime_ns for f in runs.iterdir()}
    calls = []
    real = runmod.run_one

    def counting(*args):
        calls.append((args[1].key, args[2]))
        return real(*args)

    monkeypatch.setattr(runmod, "run_one", counting)
    res = compare(ENV1, out=out, **SWEEP)
    assert calls == [("rrbt", 0)]
    assert res.ran == [("rrbt", 0)] and len(res.loaded) == 3
    assert {f.name: f.stat().st_mtime_ns for f in runs.iterdir()
            if f.name in mtimes} == mtimes
    assert [_untimed(r) for r in res.records] == [_untimed(r) for r in seq.records]

    # --force reruns everything (a fake run_one keeps this fast).
    calls.clear()
    monkeypatch.setattr(runmod, "run_one", _fake_run_one(calls))
    res = compare(ENV1, out=out, force=True, **SWEEP)
    assert sorted(calls) == [("bbt", 0), ("bbt", 3), ("rrbt", 0), ("rrbt", 3)]
    assert not res.loaded
    assert json.loads((runs / run_filename("bbt", 0)).read_text())["propagations"] == 200


def test_resume_reruns_on_changed_settings(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(runmod, "run_one", _fake_run_one(calls))
    out = tmp_path / "cmp"
    compare(ENV1, ["bbt"], 2, stop="exhaust", max_samples=5, out=out)
    assert calls == [("bbt", 0), ("bbt", 1)]
    compare(ENV1, ["bbt"], 2, stop="exhaust", max_samples=5, out=out)
    assert len(calls) == 2                                  # all loaded
    res = compare(ENV1, ["bbt"], 2, stop="exhaust", max_samples=6, out=out)
    assert len(calls) == 4 and not res.loaded               # budget changed: rerun
    res = compare(ENV1, ["bbt"], 2, stop="exhaust", max_samples=6, out=out,
                  overrides=["chance.delta=0.02"])
    assert len(calls) == 6 and not res.loaded               # overrides changed: rerun
    rec = json.loads((out / "runs" / run_filename("bbt", 1)).read_text())
    assert rec["key"]["overrides"] == ["chance.delta=0.02"]
    assert rec["key"]["max_samples"] == 6 and rec["key"]["config_sha256"]
    # A different problem file content under the same name is not reused either.
    cfg = tmp_path / "env.toml"
    shutil.copy(ENV1, cfg)
    compare(cfg, ["bbt"], 2, stop="exhaust", max_samples=6, out=out,
            overrides=["chance.delta=0.02"])
    assert len(calls) == 6                                  # same content: loaded
    cfg.write_text(ENV1.read_text() + "\n# edited\n")
    compare(cfg, ["bbt"], 2, stop="exhaust", max_samples=6, out=out,
            overrides=["chance.delta=0.02"])
    assert len(calls) == 8


def test_interrupted_sweep_keeps_finished_runs(tmp_path, monkeypatch, capsys):
    calls = []
    fake = _fake_run_one(calls)

    def interrupting(*args):
        if len(calls) == 2:
            raise KeyboardInterrupt
        return fake(*args)

    monkeypatch.setattr(runmod, "run_one", interrupting)
    out = tmp_path / "cmp"
    rc = main(["compare", str(ENV1), "--seeds", "3", "--stop", "exhaust", "--samples", "5",
               "--out", str(out), "--no-progress"])
    assert rc == 130
    assert "interrupted" in capsys.readouterr().err
    assert sorted(f.name for f in (out / "runs").iterdir()) == [
        run_filename("bbt", 0), run_filename("rrbt", 0)]
    summ = json.loads((out / "summary.json").read_text())
    assert summ["interrupted"] and summ["runs_done"] == 2 and summ["runs_total"] == 6
    assert len(summ["missing"]) == 4
    assert (out / "runs.csv").read_text().count("\n") == 3
    # Resuming runs only what is missing.
    calls.clear()
    monkeypatch.setattr(runmod, "run_one", fake)
    assert main(["compare", str(ENV1), "--seeds", "3", "--stop", "exhaust", "--samples", "5",
                 "--out", str(out), "--progress"]) == 0
    assert sorted(calls) == [("bbt", 1), ("bbt", 2), ("rrbt", 1), ("rrbt", 2)]
    assert "runs" in capsys.readouterr().err               # the progress bar


def test_failed_run_does_not_stop_the_sweep(tmp_path, monkeypatch):
    calls = []
    fake = _fake_run_one(calls)

    def failing(*args):
        if args[1].key == "rrbt" and args[2] == 1:
            raise RuntimeError("boom")
        return fake(*args)

    monkeypatch.setattr(runmod, "run_one", failing)
    res = compare(ENV1, "bbt,rrbt", 2, stop="exhaust", max_samples=5, out=tmp_path)
    assert res.failed == {("rrbt", 1): "RuntimeError: boom"}
    assert len(res.records) == 3 and not res.complete
    assert not (tmp_path / "runs" / run_filename("rrbt", 1)).exists()


# ------------------------------------------------------------------------------------------
def test_cli_real_runs(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["compare", str(ENV1), "--planners", "bbt,rrbt", "--seeds", "1", "--stop",
               "first", "--time-limit", "60", "--out", str(out)])
    assert rc == 0
    stdout = capsys.readouterr().out
    lines = stdout.splitlines()
    assert lines[0].split()[0] == "planner"
    assert lines[1].split()[:2] == ["bbt", "1/1"] and lines[2].split()[:2] == ["rrbt", "1/1"]
    assert "2/2 runs" in stdout
    for p in ("bbt", "rrbt"):
        rec = json.loads((out / "runs" / run_filename(p, 0)).read_text())
        assert rec["status"] == "solved" and rec["key"]["stop"] == "first"
    assert (out / "cost_over_time.png").read_bytes()[:8] == PNG


def test_cli_no_solution_exit_1(tmp_path, capsys):
    rc = main(["compare", str(ENV1), "--planners", "bbt", "--seeds", "1", "--stop",
               "exhaust", "--samples", "3", "--out", str(tmp_path)])
    assert rc == 1
    assert "0/1" in capsys.readouterr().out


def test_dask_matches_sequential(seq, tmp_path):
    # Two solved runs (seed 3) in parallel on a local 2-worker cluster: the same records
    # as the sequential sweep, except the timings.
    res = compare(ENV1, out=tmp_path, workers=2, **{**SWEEP, "seeds": [3]})
    assert res.complete and sorted(res.ran) == [("bbt", 3), ("rrbt", 3)]
    expected = [_untimed(r) for r in seq.records if r["seed"] == 3]
    assert [_untimed(r) for r in res.records] == expected
    assert all(r["status"] == "solved" for r in res.records)
    for p, s in res.ran:
        saved = json.loads((tmp_path / "runs" / run_filename(p, s)).read_text())
        assert _untimed(saved) == _untimed(next(r for r in res.records if r["planner"] == p))


# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (["--planners", "bbt,foo", "--time-limit", "1"], "--planners"),
    (["--planners", "", "--time-limit", "1"], "--planners"),
    (["--seeds", "0", "--time-limit", "1"], "--seeds"),
    (["--seeds", "abc", "--time-limit", "1"], "--seeds"),
    (["--seeds", "2"], "--time-limit"),
    (["--time-limit", "-1"], "--time-limit"),
    (["--workers", "0", "--time-limit", "1"], "--workers"),
    (["--time-limit", "1", "--set", "chance.delta=2"], "chance.delta"),
    (["--time-limit", "1", "--set", "nonsense=1"], "nonsense"),
])
def test_bad_input_exit_2(args, needle, tmp_path, capsys):
    rc = main(["compare", str(ENV1), "--out", str(tmp_path / "o"), *args])
    assert rc == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1, cap.err
    assert needle in err[0]
    assert cap.out == ""
    assert not (tmp_path / "o" / "runs").exists()


def test_bad_config_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(ENV1.read_text().replace("[goal]", "[goal]\ncolour = 1"))
    rc = main(["compare", str(bad), "--time-limit", "1", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and "goal.colour" in err[0]
    rc = main(["compare", str(tmp_path / "missing.toml"), "--time-limit", "1",
               "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.toml" in err[0]
