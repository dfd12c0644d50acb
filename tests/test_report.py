"""``bbt report``: the ``tree`` block of the --json document, the HTML page, and the page
rendered in a real (headless) browser."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.cli import main
from bbt.apps.harness.compare import compare
from bbt.apps.report import ReportError, build_report, find_browser, load_section, render_in_browser

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"
# env1, seed 3: solves within 50 samples (see test_compare.SWEEP)
PLAN = ["plan", str(ENV1), "--seed", "3", "--stop", "exhaust", "--samples", "50", "--quiet"]


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    rc = main([*PLAN, "--json", str(d / "plan.json"), "--save", str(d / "plan.plan.json"),
               "--tree", "--validate", "50"])
    assert rc == 0
    main([*PLAN, "--json", str(d / "plain.json")])
    compare(ENV1, ["bbt", "rrbt"], [0, 3], stop="exhaust", max_samples=50, out=d / "sweep",
            plots=False)
    return d


def test_tree_block(outputs):
    doc = json.loads((outputs / "plan.json").read_text())
    t = doc["tree"]
    n = t["nodes"]
    assert t["sampled"]["nodes"] == [len(n["id"]), doc["stats"]["belief_nodes_created"]]
    assert len(t["vertices"]["xy"]) == doc["stats"]["vertices"]
    assert t["sampled"]["edges"][1] == doc["stats"]["edges"]
    assert n["id"] == sorted(n["id"]) and n["parent"][0] == -1
    kept = set(n["id"])
    assert all(p in kept for p in n["parent"] if p >= 0)
    assert sum(n["alive"]) == doc["stats"]["belief_nodes"]
    for alive, pa in zip(n["alive"], n["pruned_at"], strict=True):
        assert (pa == -1) == alive
    m = t["marks"]
    assert m["nodes"][-1] == doc["stats"]["belief_nodes_created"]
    assert m["vertices"][-1] == doc["stats"]["vertices"]
    assert np.all(np.diff(m["nodes"]) >= 0) and np.all(np.diff(m["time_s"]) >= 0)
    # snapshot index: the first mark whose count exceeds the id
    for nid, step in zip(n["id"], n["step"], strict=True):
        assert m["nodes"][step] > nid and (step == 0 or m["nodes"][step - 1] <= nid)
    p = t["path"]
    assert len(p["xy"]) == len(p["cov"]) == len(p["probs"]) == len(doc["path"]["probs"])
    assert max(p["probs"]) <= t["delta"]
    assert p["node_ids"][0] == 0 and all(i in kept for i in p["node_ids"])
    env = t["environment"]
    assert len(env["obstacles"]) == 2 and env["regions"][0]["noise_std"] == 0.01
    assert env["bounds"] == [[0.0, 10.0], [0.0, 10.0]]
    runs = doc["validation"]["runs_sample"]
    assert runs["sampled"] == [40, 50] and len(runs["xy"]) == 40


def test_tree_block_sampled():
    """Caps: deterministic, closed under parent, the solution kept, the counts recorded."""
    import bbt
    from bbt.apps.config import load_problem
    from bbt.engine.export import tree_block

    problem, method = load_problem(ENV1)
    res = bbt.plan(problem, method, seed=3, stop="exhaust", max_samples=50)
    pl = res.planner_obj
    a = tree_block(pl, res.path, max_nodes=60, max_edges=40, max_marks=3)
    b = tree_block(pl, res.path, max_nodes=60, max_edges=40, max_marks=3)
    assert a == b
    n = a["nodes"]
    total = len(pl.tree.nodes)
    assert a["sampled"]["nodes"][1] == total > 60
    assert len(n["id"]) <= 60
    kept = set(n["id"])
    assert all(p in kept for p in n["parent"] if p >= 0)
    assert set(a["path"]["node_ids"]) <= kept
    assert a["sampled"]["edges"] == [40, len(pl.graph.edges)]
    assert len(a["marks"]["nodes"]) == 3 and a["marks"]["nodes"][-1] == total
    json.dumps(a, allow_nan=False)


def test_sections(outputs):
    plan = load_section(outputs / "plan.json")
    assert plan["kind"] == "plan" and plan["tree"] is not None and plan["runs"] is not None
    pf = load_section(outputs / "plan.plan.json")         # a plan file: same tree
    assert pf["tree"] == plan["tree"] and pf["path"]["probs"] == plan["path"]["probs"]
    plain = load_section(outputs / "plain.json")          # no tree: the map from config
    assert plain["tree"] is None and plain["map"]["environment"]["obstacles"]
    sweep = load_section(outputs / "sweep")
    summary = json.loads((outputs / "sweep" / "summary.json").read_text())
    assert sweep["summary"] == summary["per_planner"]   # the table's numbers
    per = sweep["per_planner"]["bbt"]
    assert per["seeds"] == [0, 3] and per["first_solution_time_s"][0] is None
    # success over time ends at the fraction solved
    assert per["solved"][-1] == summary["per_planner"]["bbt"]["success_rate"]
    with pytest.raises(ReportError):
        load_section(outputs / "sweep" / "runs.csv")


def test_cli_report(outputs, capsys):
    out = outputs / "all.html"
    rc = main(["report", str(outputs / "plan.json"), str(outputs / "sweep"), "--out", str(out)])
    assert rc == 0
    assert "report written to" in capsys.readouterr().out
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and "Plotly" in text
    assert "https://" not in text.split('<script id="bbt-data"')[1]   # nothing to fetch
    data = text.split('<script id="bbt-data" type="application/json">')[1].split("</script>")[0]
    doc = json.loads(data.replace("<\\/", "</"))
    assert [s["kind"] for s in doc["sections"]] == ["plan", "sweep"]
    assert main(["report", str(outputs / "nothing.json"), "--out", str(out)]) == 2


# ------------------------------------------------------------------------------------------
# the real browser
@pytest.mark.slow
def test_report_renders_in_headless_chromium(outputs, tmp_path):
    browser = find_browser()
    if browser is None:
        pytest.skip("no Chromium found on PATH (Debian's chromium package; .ci/run installs "
                    "it with apt-get when it can)")
    try:
        subprocess.run([browser, "--version"], capture_output=True, timeout=60, check=True)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"{browser} does not start ({exc}): a broken browser install")
    page = tmp_path / "report.html"
    build_report([outputs / "plan.json", outputs / "sweep"], page)
    shot = tmp_path / "report.png"
    r = render_in_browser(page, screenshot=shot, browser=browser, timeout=240)
    assert r["ok"], r
    assert r["errors"] == [] and r["console_errors"] == [], r
    # two sections: the map, probabilities and cost trace; cost, success and three boxes
    assert r["plots"] >= 8, r
    assert {"bbt-map-0", "bbt-probs-0", "bbt-cost-1", "bbt-success-1",
            "bbt-table-1"} <= set(r["ids"]), r
    from matplotlib.image import imread

    img = imread(shot)
    assert img.shape[0] > 500 and img.shape[1] > 500
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05, "the screenshot is blank"
    assert (gray < 0.5).mean() > 0.005, "almost nothing drawn in the screenshot"
    assert r["render_ms"] > 0
    # hover (the goal's belief nodes listed), click (a path highlighted), slider half-way
    r = render_in_browser(page, browser=browser, timeout=240, selftest=True)
    assert r["ok"] and r["errors"] == [], r
    (plan,) = r["selftest"]
    assert plan["rows"] >= 1 and plan["highlight_points"] > 2, plan
    assert re.match(r"^ report \d+ / \d+: t = ", plan["label"]), plan
