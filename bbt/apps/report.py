"""``bbt report``: one self-contained HTML page (plotly.js inlined, no server, opens
offline) for planning results and benchmark sweeps.

Sources (one section of the page each):

* a ``bbt plan --json FILE`` document -- with ``--tree`` it carries the map, graph, belief
  nodes and search progress (:mod:`bbt.engine.export`); without it the page shows the plan
  (and the map, when the problem file named in ``config`` is still there);
* a plan file (``bbt plan --save``; its problem document rebuilds the map);
* a ``bbt compare`` output folder (``summary.json`` and ``runs/*.json``).

The plan view draws the map (obstacles, information regions, goal region), the nominal
graph, the belief tree, the chosen path with 2-sigma ellipses per step and the closed-loop
runs when the plan was validated; hovering a vertex lists its belief nodes (cost, tr P,
tr P~, alive or pruned), clicking a node (or a vertex) highlights its path to the root, and a
slider replays the search (snapshots at each progress report, or by node creation order).
A second figure shows the collision probability along the path against ``delta``.

The sweep view draws the best cost over time (median and a 95 % band over seeds, unsolved
runs as +inf, :mod:`bbt.apps.harness.stats`), the success rate over time, the time and
propagations to the first solution and the final cost as box plots with every run, and
the table of ``summary.json``.

The page sets ``<div id="bbt-ok" data-render-ms=...>`` once every figure has rendered (and
lists script errors in ``#bbt-errors``), which the browser test reads.
"""

from __future__ import annotations

import html
import json
import math
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from bbt.apps.files import atomic_write
from bbt.base.errors import BBTError

__all__ = ["ReportError", "build_report", "load_section", "render_html", "find_browser",
           "render_in_browser"]


class ReportError(BBTError, ValueError):
    """A report source that cannot be read."""


# ------------------------------------------------------------------------------------------
# sources
def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReportError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: not a JSON document: {exc}") from None


def _finite(x):
    """JSON-safe: non-finite floats become None (recursively)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    if isinstance(x, np.generic):
        return _finite(x.item())
    return x


def _env_from_problem(problem) -> dict:
    """The ``environment`` part of a tree block, from a Problem (no planner needed)."""
    from bbt.engine.export import _polygon, sensor_block

    env = problem.environment
    if getattr(env, "footprint", None) is not None:
        env = env.workspace            # the map, not its circumscribed-disc space
    return {
        "bounds": np.asarray(env.bounds, dtype=float).tolist(),
        "obstacles": [_polygon(o) for o in env.obstacles],
        "regions": [{"polygon": _polygon(g), "noise_std": float(s)} for g, s in env.regions],
        "default_noise_std": float(env.default_noise_std),
        "goal_region": None if problem.goal.region is None else _polygon(problem.goal.region),
        "sensor": sensor_block(getattr(problem, "sensor", None)),
    }


def _map_only(problem) -> dict:
    pos = list(problem.model.position)
    return {"environment": _env_from_problem(problem),
            "start": np.asarray(problem.x0)[pos].tolist(),
            "goal": np.asarray(problem.goal.state)[pos].tolist(),
            "delta": float(problem.delta), "position": pos}


def _plan_section(path: Path, result: dict, plan: dict | None, problem) -> dict:
    """A plan section from a ``--json`` document (``result``) and, for a plan file, its
    ``plan`` arrays and problem."""
    tree = result.get("tree")
    base = None
    if tree is None and problem is not None:
        base = _map_only(problem)
    pos = [0, 1]
    if problem is not None:
        pos = list(problem.model.position)
    p = None
    if tree is not None and tree.get("path") is not None:
        p = tree["path"]
    elif plan is not None:
        P = np.asarray(plan["P"], dtype=float)[:, pos][:, :, pos]
        xy = np.asarray(plan["states"], dtype=float)[:, pos]
        p = {"xy": xy.tolist(),
             "cov": np.stack([P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]], 1).tolist(),
             "probs": list(plan["probs"]), "edge_starts": plan.get("edge_starts"),
             "node_ids": None}
    elif result.get("path") is not None:
        rp = result["path"]
        xy = np.asarray(rp["nominal"], dtype=float)[:, pos]
        p = {"xy": xy.tolist(), "cov": None, "probs": rp.get("probs"), "edge_starts": None,
             "node_ids": None}
    summary = {k: result.get(k) for k in (
        "status", "planner", "seed", "first_solution_time_s", "first_solution_propagations",
        "best_cost", "elapsed_s", "stop_reason", "problem")}
    if summary["problem"] is None and problem is not None:
        summary["problem"] = problem.name
    validation = result.get("validation")
    runs = None
    if validation is not None:
        validation = dict(validation)
        runs = validation.pop("runs_sample", None)
    delta = (tree or base or {}).get("delta")
    return {
        "kind": "plan", "source": str(path), "summary": summary, "stats": result.get("stats"),
        "max_collision_probability": (result.get("path") or {}).get(
            "max_collision_probability"),
        "trace": result.get("trace") or [], "tree": tree, "map": base, "path": p,
        "delta": delta, "validation": validation, "runs": runs,
        "diagnosis": result.get("diagnosis"),
    }


def _sweep_section(folder: Path, grid_points: int = 200) -> dict:
    from bbt.apps.harness import records as _records
    from bbt.apps.harness import stats as _stats

    summary = _read_json(folder / "summary.json")
    recs = []
    for f in sorted((folder / "runs").glob("*.json")):
        r = _records.load(f)
        if r is not None and r.get("status") != _records.FAILED:
            recs.append(r)
    planners = list(summary.get("planners") or sorted({r["planner"] for r in recs}))
    key = summary.get("key") or {}
    t_max = key.get("time_limit")
    if not t_max:
        t_max = max([float(r.get("elapsed_s") or 0.0) for r in recs] + [1e-3])
    grid = np.linspace(0.0, float(t_max), grid_points)
    per = {}
    for name in planners:
        rs = [r for r in recs if r["planner"] == name]
        if rs:
            C = _stats.cost_on_grid(rs, grid)
            lo, med, hi = (_stats.quantile(C, q) for q in (0.025, 0.5, 0.975))
            solved = np.isfinite(C).mean(axis=0)
        else:
            lo = med = hi = solved = np.full(grid.size, np.nan)
        per[name] = {
            "median": med, "lo": lo, "hi": hi, "solved": solved,
            "seeds": [r["seed"] for r in rs],
            "first_solution_time_s": [r.get("first_solution_time_s") for r in rs],
            "first_solution_propagations": [r.get("first_solution_propagations") for r in rs],
            "best_cost": [r.get("best_cost") for r in rs],
        }
    return _finite({
        "kind": "sweep", "source": str(folder), "problem": summary.get("problem"),
        "planners": planners, "seeds": summary.get("seeds"), "key": key,
        "runs_done": summary.get("runs_done"), "runs_total": summary.get("runs_total"),
        "failed": summary.get("failed") or [], "grid": grid, "per_planner": per,
        "summary": summary.get("per_planner") or {},
        "ratios": summary.get("ratios_rrbt_over_bbt"),
    })


def load_section(path: str | Path) -> dict:
    """Read one source (see the module docstring) into the data of one page section."""
    path = Path(path)
    if path.is_dir():
        if not (path / "summary.json").is_file():
            raise ReportError(f"{path}: not a bbt compare folder (no summary.json)")
        return _sweep_section(path)
    doc = _read_json(path)
    if not isinstance(doc, dict):
        raise ReportError(f"{path}: not a bbt result")
    if "schema" in doc:                                   # a plan file
        from bbt.apps.planfile import load_plan

        try:
            problem, _, _ = load_plan(path)
        except BBTError as exc:
            raise ReportError(str(exc)) from None
        result = dict(doc.get("result") or {})
        result.setdefault("problem", problem.name)
        return _finite(_plan_section(path, result, doc["plan"], problem))
    if "status" not in doc or "stats" not in doc:
        raise ReportError(f"{path}: not a bbt plan --json document, plan file or compare "
                          "folder")
    problem = None
    if doc.get("tree") is None and doc.get("config"):
        cfg = Path(doc["config"])
        if cfg.is_file():
            try:
                from bbt.apps.config import load_problem

                problem, _ = load_problem(cfg)
            except (BBTError, OSError):
                problem = None
    return _finite(_plan_section(path, doc, None, problem))


# ------------------------------------------------------------------------------------------
# the page
def _script_safe(text: str) -> str:
    return text.replace("</", "<\\/")


def render_html(sections: list[dict], title: str = "bbt report") -> str:
    """The page for ``sections`` (from :func:`load_section`)."""
    try:
        from plotly.offline import get_plotlyjs
    except ImportError as exc:  # pragma: no cover - plotly is a dependency
        raise ReportError("bbt report needs plotly (pip install plotly)") from exc
    data = json.dumps({"title": title, "sections": sections}, separators=(",", ":"),
                      allow_nan=False)
    return (_PAGE.replace("%TITLE%", html.escape(title))
            .replace("%CSS%", _CSS)
            .replace("%PLOTLY%", _script_safe(get_plotlyjs()))
            .replace("%DATA%", _script_safe(data))
            .replace("%APP%", _APP))


def build_report(paths, out: str | Path, title: str | None = None) -> dict:
    """Write the report of ``paths`` (sources, see the module docstring) to ``out``;
    returns ``{"out", "bytes", "sections"}``."""
    paths = [Path(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
    if not paths:
        raise ReportError("no source given")
    sections = [load_section(p) for p in paths]
    if title is None:
        names = []
        for s in sections:
            nm = s.get("problem") if s["kind"] == "sweep" else s["summary"].get("problem")
            names.append(str(nm or Path(s["source"]).name))
        title = "bbt report: " + ", ".join(dict.fromkeys(names))
    text = render_html(sections, title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, text)
    return {"out": str(out), "bytes": len(text.encode("utf-8")),
            "sections": [s["kind"] for s in sections]}


# ------------------------------------------------------------------------------------------
# the page in a real browser (the test and the measurements of experiments/results)
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_browser() -> str | None:
    """The path of a Chromium-family browser on ``PATH``, or None."""
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    return None


def _chromium(browser: str, args: list[str], url: str, timeout: float):
    with tempfile.TemporaryDirectory(prefix="bbt-chromium-") as profile:
        cmd = [browser, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run",
               "--disable-extensions", "--enable-logging=stderr", "--v=0",
               f"--user-data-dir={profile}", *args, url]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return proc, time.perf_counter() - t0


def render_in_browser(page: str | Path, screenshot: str | Path | None = None,
                      browser: str | None = None, timeout: float = 120.0,
                      window: tuple[int, int] = (1400, 2400), selftest: bool = False) -> dict:
    """Open ``page`` in headless Chromium, read the rendered DOM and optionally save a
    screenshot.

    Returns ``ok`` (the page set ``#bbt-ok``: every figure rendered, no script error),
    ``render_ms`` (from the navigation start to the last figure rendered, measured by the
    page), ``script_ms`` (navigation start to the page's own script: HTML and plotly.js
    parsed), ``plots`` (plotly figures in the DOM), ``ids`` (element ids ``bbt-*``),
    ``errors`` (the page's ``#bbt-errors`` entries), ``console_errors`` (the browser log's
    console lines that report an error), ``wall_s`` (the browser's run time, start-up
    included) and ``screenshot``.  ``selftest=True`` opens ``page#selftest``: each plan
    section then lists the goal vertex's belief nodes (as hovering it does), highlights the
    first one's path (as clicking it does) and moves the slider half-way, and ``selftest``
    holds what each section reports (``rows`` listed, ``highlight_points``, the slider's
    ``label``).
    """
    browser = browser or find_browser()
    if browser is None:
        raise ReportError("no Chromium browser found (" + ", ".join(BROWSERS) + ")")
    url = Path(page).resolve().as_uri()
    proc, wall = _chromium(browser, ["--dump-dom"], url + ("#selftest" if selftest else ""),
                           timeout)
    dom = proc.stdout
    ok = re.search(r'<div id="bbt-ok"([^>]*)>', dom)
    attrs = dict(re.findall(r'data-([\w-]+)="([^"]*)"', ok.group(1))) if ok else {}
    errors = [html.unescape(e) for e in
              re.findall(r'<div class="bbt-error">(.*?)</div>', dom, flags=re.S)]
    console = [line for line in proc.stderr.splitlines() if "CONSOLE" in line and
               re.search(r"Uncaught|Error|error", line)]
    out = {"ok": ok is not None and not errors, "render_ms": int(attrs.get("render-ms", -1)),
           "script_ms": int(attrs.get("script-ms", -1)),
           "plots": dom.count("js-plotly-plot"),
           "ids": sorted(set(re.findall(r'id="(bbt-[\w-]+)"', dom))),
           "errors": errors, "console_errors": console, "wall_s": wall,
           "returncode": proc.returncode, "screenshot": None, "selftest": None}
    st = re.search(r'<div id="bbt-selftest" data-result="([^"]*)"', dom)
    if st:
        out["selftest"] = json.loads(html.unescape(st.group(1)))
    if screenshot is not None:
        shot = Path(screenshot).resolve()
        shot.parent.mkdir(parents=True, exist_ok=True)
        _chromium(browser, [f"--screenshot={shot}", f"--window-size={window[0]},{window[1]}",
                            "--hide-scrollbars", "--virtual-time-budget=10000"], url, timeout)
        out["screenshot"] = str(shot) if shot.is_file() else None
    return out


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>%TITLE%</title>
<style>%CSS%</style>
<script>%PLOTLY%</script>
</head><body>
<h1>%TITLE%</h1>
<div id="bbt-errors"></div>
<div id="bbt-root"></div>
<script id="bbt-data" type="application/json">%DATA%</script>
<script>%APP%</script>
</body></html>
"""

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1em 2em; color: #222; background: #fff; }
h1 { font-size: 1.4em; } h2 { font-size: 1.2em; margin-top: 1.5em;
  border-bottom: 1px solid #ccc; }
.bbt-note { color: #8a5a00; background: #fff6e0; padding: 0.3em 0.6em; margin: 0.3em 0; }
.bbt-summary { font-family: ui-monospace, monospace; font-size: 0.9em; white-space: pre-wrap; }
.bbt-row { display: flex; gap: 1em; align-items: flex-start; flex-wrap: wrap; }
.bbt-map { width: 820px; height: 760px; }
.bbt-side { width: 360px; font-size: 0.85em; max-height: 760px; overflow-y: auto; }
.bbt-side table { border-collapse: collapse; width: 100%; }
.bbt-side td, .bbt-side th { padding: 1px 4px; text-align: right; }
.bbt-side tr.bbt-node { cursor: pointer; } .bbt-side tr.bbt-node:hover { background: #eef; }
.bbt-side tr.dead { color: #999; }
.bbt-fig { width: 820px; height: 340px; }
.bbt-fig-small { width: 600px; height: 360px; }
.bbt-slider { margin: 0.4em 0; font-size: 0.9em; }
.bbt-slider input[type=range] { width: 520px; vertical-align: middle; }
table.bbt-table { border-collapse: collapse; font-size: 0.9em; }
table.bbt-table td, table.bbt-table th { border: 1px solid #ccc; padding: 2px 6px;
  text-align: right; }
#bbt-errors { color: #b00; }
"""

# The page's script: builds every figure from the embedded data (no network access).
_APP = r"""
(function () {
"use strict";
var errors = [];
function fail(msg) {
  errors.push(String(msg));
  var e = document.getElementById("bbt-errors");
  if (e) { var d = document.createElement("div"); d.className = "bbt-error";
           d.textContent = "error: " + msg; e.appendChild(d); }
}
window.addEventListener("error", function (ev) { fail(ev.message); });
var origError = console.error;
console.error = function () { fail(Array.prototype.join.call(arguments, " "));
                              origError.apply(console, arguments); };

var T_START = performance.now();
var DATA = JSON.parse(document.getElementById("bbt-data").textContent);
var T_DATA = performance.now();
var root = document.getElementById("bbt-root");
var pending = [];
var SELFTEST = [];      // with #selftest in the URL: hover, click and slider, scripted
var COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2"];
var CONFIG = {responsive: false, displaylogo: false};

function el(tag, attrs, parent, text) {
  var e = document.createElement(tag);
  for (var k in (attrs || {})) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}
function fmt(x, d) {
  if (x === null || x === undefined) return "-";
  if (typeof x !== "number") return String(x);
  d = d === undefined ? 3 : d;
  return Math.abs(x) >= 1e5 ? x.toExponential(2) : x.toFixed(d);
}
function plot(div, traces, layout) {
  layout.margin = layout.margin || {l: 60, r: 20, t: 40, b: 45};
  if (layout.title) { layout.title.x = 0.01; layout.title.xanchor = "left"; }
  var p = Plotly.newPlot(div, traces, layout, CONFIG);
  pending.push(p);
  return p;
}
function polyXY(coords, xs, ys) {
  for (var i = 0; i < coords.length; i++) { xs.push(coords[i][0]); ys.push(coords[i][1]); }
  xs.push(null); ys.push(null);
}

// ---------------------------------------------------------------- plan view
function mapTraces(info) {
  var env = info.environment, out = [];
  var b = env.bounds;
  out.push({x: [b[0][0], b[0][1], b[0][1], b[0][0], b[0][0]],
            y: [b[1][0], b[1][0], b[1][1], b[1][1], b[1][0]], mode: "lines",
            line: {color: "#000", width: 1}, name: "bounds", hoverinfo: "skip",
            showlegend: false});
  env.regions.forEach(function (r, i) {
    var xs = [], ys = []; polyXY(r.polygon.exterior, xs, ys);
    out.push({x: xs, y: ys, fill: "toself", mode: "lines", fillcolor: "rgba(100,160,255,0.25)",
              line: {color: "rgba(60,120,220,0.6)", width: 1},
              name: i ? "region " + i : "information region",
              legendgroup: "regions", showlegend: i === 0,
              hoverinfo: "text", text: "sensing noise std " + r.noise_std, hoveron: "fills"});
  });
  var sen = env.sensor;
  if (sen && sen.landmarks) {
    if (sen.max_range) {
      var cx = [], cy = [];
      sen.landmarks.forEach(function (l) {
        for (var t = 0; t <= 64; t++) {
          cx.push(l[0] + sen.max_range * Math.cos(2 * Math.PI * t / 64));
          cy.push(l[1] + sen.max_range * Math.sin(2 * Math.PI * t / 64));
        }
        cx.push(null); cy.push(null);
      });
      out.push({x: cx, y: cy, mode: "lines", line: {color: "rgba(123,50,148,0.5)", width: 1},
                name: "landmark range " + sen.max_range, hoverinfo: "skip"});
    }
    out.push({x: sen.landmarks.map(function (l) { return l[0]; }),
              y: sen.landmarks.map(function (l) { return l[1]; }), mode: "markers",
              marker: {symbol: "triangle-up", size: 10, color: "#7b3294"}, name: "landmarks",
              hoverinfo: "text", text: sen.landmarks.map(function (l, i) {
                return "landmark " + i; })});
  }
  var xs = [], ys = [];
  env.obstacles.forEach(function (o) { polyXY(o.exterior, xs, ys); });
  if (xs.length) out.push({x: xs, y: ys, fill: "toself", mode: "lines",
                           fillcolor: "rgba(90,90,90,0.85)", line: {color: "#333", width: 1},
                           name: "obstacles", hoverinfo: "skip"});
  var hx = [], hy = [];
  env.obstacles.forEach(function (o) { o.holes.forEach(function (h) { polyXY(h, hx, hy); }); });
  if (hx.length) out.push({x: hx, y: hy, fill: "toself", mode: "lines", fillcolor: "#fff",
                           line: {color: "#333", width: 1}, showlegend: false,
                           hoverinfo: "skip"});
  if (env.goal_region) {
    var gx = [], gy = []; polyXY(env.goal_region.exterior, gx, gy);
    out.push({x: gx, y: gy, fill: "toself", mode: "lines", fillcolor: "rgba(40,180,40,0.15)",
              line: {color: "#1a8f1a", dash: "dash"}, name: "goal region", hoverinfo: "skip"});
  }
  return out;
}

function ellipseXY(path, every) {
  var xs = [], ys = [], n = 24;
  if (!path.cov) return [xs, ys];
  for (var k = 0; k < path.xy.length; k += every) {
    var c = path.cov[k], a = c[0], b = c[1], d = c[2];
    var tr = (a + d) / 2, det = Math.sqrt(Math.max(((a - d) / 2) * ((a - d) / 2) + b * b, 0));
    var l1 = Math.max(tr + det, 0), l2 = Math.max(tr - det, 0);
    var th = 0.5 * Math.atan2(2 * b, a - d);
    var r1 = 2 * Math.sqrt(l1), r2 = 2 * Math.sqrt(l2);
    for (var i = 0; i <= n; i++) {
      var t = 2 * Math.PI * i / n, u = r1 * Math.cos(t), v = r2 * Math.sin(t);
      xs.push(path.xy[k][0] + u * Math.cos(th) - v * Math.sin(th));
      ys.push(path.xy[k][1] + u * Math.sin(th) + v * Math.cos(th));
    }
    xs.push(null); ys.push(null);
  }
  return [xs, ys];
}

function planSection(sec, box, idx) {
  var s = sec.summary, st = sec.stats || {};
  el("h2", {}, box, "Plan: " + (s.problem || sec.source) + " \u2014 " +
     String(s.planner).toUpperCase() + " seed " + s.seed + ": " + s.status);
  var lines = [];
  lines.push("source: " + sec.source);
  if (s.best_cost !== null) lines.push("first solution " + fmt(s.first_solution_time_s) +
    " s (" + s.first_solution_propagations + " propagations), best cost " + fmt(s.best_cost) +
    ", max collision probability " + fmt(sec.max_collision_probability, 4) +
    " (delta " + sec.delta + ")");
  lines.push("stopped by: " + s.stop_reason + "; " + st.samples + " samples, " +
    st.vertices + " vertices, " + st.edges + " edges, " + st.belief_nodes + " belief nodes (" +
    st.belief_nodes_created + " created), " + st.propagations + " propagations, " +
    fmt(s.elapsed_s, 2) + " s");
  if (sec.validation) {
    var v = sec.validation;
    lines.push("validation: " + v.runs + " closed-loop runs, runs that ever collide " +
      fmt(v.collision_rate_any, 3) + ", worst per-step rate " +
      fmt(v.collision_rate_max_step, 4) + " (95% CI [" + fmt(v.ci[0], 4) + ", " +
      fmt(v.ci[1], 4) + "]): " + v.verdict);
  }
  if (sec.diagnosis && sec.diagnosis.findings) sec.diagnosis.findings.forEach(function (f) {
    lines.push("diagnosis: " + f.text); });
  el("div", {"class": "bbt-summary"}, box, lines.join("\n"));
  var T = sec.tree, info = T || sec.map;
  if (T && T.sampled) {
    var sm = T.sampled, parts = [];
    ["nodes", "edges", "marks"].forEach(function (k) {
      if (sm[k] && sm[k][0] < sm[k][1]) parts.push(k + " " + sm[k][0] + " of " + sm[k][1]);
    });
    if (parts.length) el("div", {"class": "bbt-note bbt-sampled"}, box,
      "Sampled to keep the page small: " + parts.join(", ") + " (deterministic: the " +
      "solution and alive nodes first, every kept node with its path to the root).");
  }
  if (!T) el("div", {"class": "bbt-note"}, box, "No search data in this result (plan with " +
    "bbt plan --json FILE --tree for the graph, the belief tree and the replay).");
  if (sec.runs && sec.runs.sampled[0] < sec.runs.sampled[1]) el("div", {"class": "bbt-note"},
    box, "Closed-loop runs drawn: " + sec.runs.sampled[0] + " of " + sec.runs.sampled[1] + ".");

  var row = el("div", {"class": "bbt-row"}, box);
  var mapDiv = el("div", {"class": "bbt-map", id: "bbt-map-" + idx}, row);
  var side = el("div", {"class": "bbt-side", id: "bbt-side-" + idx}, row);
  side.innerHTML = "<b>Belief nodes</b><br>Hover a vertex to list its belief nodes; " +
    "click a node (or a vertex) to highlight its path to the root.";
  var traces = info ? mapTraces(info) : [];
  var dyn = {};          // name -> trace index of the traces the slider updates
  function add(t, key) { if (key) dyn[key] = traces.length; traces.push(t); }
  var nodeIndex = null, N = null, V = null;
  if (T) {
    N = T.nodes; V = T.vertices;
    nodeIndex = {};
    for (var i = 0; i < N.id.length; i++) nodeIndex[N.id[i]] = i;
    var edgeIndex = {};
    for (var j = 0; j < T.edges.id.length; j++) edgeIndex[T.edges.id[j]] = j;
    T._edgeIndex = edgeIndex;
    var bigGraph = T.edges.id.length > 3000;
    add({x: [], y: [], mode: "lines",
         name: "graph (nominal edges)" + (bigGraph ? ": click to show" : ""),
         line: {color: "rgba(150,150,150,0.35)", width: 1}, hoverinfo: "skip",
         visible: bigGraph ? "legendonly" : true}, "graph");
    add({x: [], y: [], mode: "lines", name: "belief tree: pruned",
         line: {color: "rgba(230,120,120,0.35)", width: 1}, hoverinfo: "skip",
         visible: "legendonly"}, "pruned");
    add({x: [], y: [], mode: "lines", name: "belief tree: alive",
         line: {color: "rgba(31,119,180,0.55)", width: 1}, hoverinfo: "skip"}, "alive");
    add({x: [], y: [], mode: "markers", name: "vertices",
         marker: {size: 4, color: "#555"}, customdata: [],
         hovertemplate: "vertex %{customdata[0]}<br>%{customdata[1]} alive belief nodes" +
                        "<extra></extra>"}, "vertices");
  }
  if (sec.runs) {
    var rx = [], ry = [], cx = [], cy = [];
    sec.runs.xy.forEach(function (r, i) {
      var X = sec.runs.collided[i] ? cx : rx, Y = sec.runs.collided[i] ? cy : ry;
      polyXY(r, X, Y);
    });
    add({x: rx, y: ry, mode: "lines", name: "closed-loop runs",
         line: {color: "rgba(255,127,14,0.45)", width: 1}, hoverinfo: "skip"});
    if (cx.length) add({x: cx, y: cy, mode: "lines",
         name: "closed-loop runs (colliding)", line: {color: "rgba(200,0,0,0.7)", width: 1},
         hoverinfo: "skip"});
  }
  var path = sec.path;
  if (path) {
    var e = ellipseXY(path, 1);
    if (e[0].length) add({x: e[0], y: e[1], mode: "lines",
         name: "2-sigma ellipses (each step)", line: {color: "rgba(44,160,44,0.35)", width: 1},
         hoverinfo: "skip"});
    add({type: "scatter", x: path.xy.map(function (p) { return p[0]; }),
         y: path.xy.map(function (p) { return p[1]; }), mode: "lines", name: "plan (nominal)",
         line: {color: "#2ca02c", width: 3},
         text: path.xy.map(function (p, k) { return "step " + k + ", P(collision) " +
           (path.probs ? fmt(path.probs[k], 5) : "-"); }), hoverinfo: "text"});
  }
  if (T) add({type: "scatter", x: [], y: [], mode: "lines", name: "highlighted path",
              line: {color: "#9400d3", width: 4}, hoverinfo: "skip"}, "highlight");
  if (info) {
    add({type: "scatter", x: [info.start[0]], y: [info.start[1]], mode: "markers",
         marker: {size: 12, color: "#000", symbol: "circle"}, name: "start"});
    add({type: "scatter", x: [info.goal[0]], y: [info.goal[1]], mode: "markers",
         marker: {size: 14, color: "#1a8f1a", symbol: "star"}, name: "goal"});
  }
  var layout = {title: {text: "map, graph, belief tree and plan"}, hovermode: "closest",
                xaxis: {title: {text: "x"}}, yaxis: {title: {text: "y"}, scaleanchor: "x"},
                legend: {orientation: "h", y: -0.08}, margin: {l: 50, r: 10, t: 40, b: 40}};
  if (info) {
    var bb = info.environment.bounds;
    layout.xaxis.range = [bb[0][0], bb[0][1]]; layout.yaxis.range = [bb[1][0], bb[1][1]];
  }

  // ---- replay state
  var M = T ? T.marks : null, snap = M ? M.nodes.length - 1 : 0, byOrder = false, orderN = 0;
  function current() {
    // (nodes created, vertices, edges, label) of the state shown
    if (!M) return null;
    if (!byOrder) return {n: M.nodes[snap], v: M.vertices[snap], e: M.edges[snap],
                          t: M.time_s[snap], j: snap};
    var j = 0; while (j < M.nodes.length - 1 && M.nodes[j] <= orderN) j++;
    return {n: orderN, v: M.vertices[j], e: M.edges[j], t: M.time_s[j], j: j};
  }
  function isAlive(i, c) {
    if (N.id[i] >= c.n) return false;
    var pa = N.pruned_at[i];
    return pa < 0 || pa >= c.n;
  }
  function edgeXY(eid, xs, ys, fromV, toV) {
    var j = T._edgeIndex[eid];
    if (j !== undefined) { polyXY(T.edges.points[j], xs, ys); return; }
    xs.push(V.xy[fromV][0], V.xy[toV][0], null); ys.push(V.xy[fromV][1], V.xy[toV][1], null);
  }
  var aliveCount = null;
  function computeDynamic() {
    var c = current(), gx = [], gy = [], ax = [], ay = [], px = [], py = [];
    var E = T.edges;
    for (var j = 0; j < E.id.length; j++) if (E.id[j] < c.e) polyXY(E.points[j], gx, gy);
    aliveCount = new Array(V.xy.length).fill(0);
    for (var i = 0; i < N.id.length; i++) {
      if (N.id[i] >= c.n) continue;
      var alive = isAlive(i, c);
      if (alive) aliveCount[N.vertex[i]]++;
      if (N.parent[i] < 0) continue;
      var pi = nodeIndex[N.parent[i]];
      var fromV = pi === undefined ? N.vertex[i] : N.vertex[pi];
      if (alive) edgeXY(N.edge[i], ax, ay, fromV, N.vertex[i]);
      else edgeXY(N.edge[i], px, py, fromV, N.vertex[i]);
    }
    var vx = [], vy = [], cd = [];
    for (var v = 0; v < Math.min(c.v, V.xy.length); v++) {
      vx.push(V.xy[v][0]); vy.push(V.xy[v][1]); cd.push([v, aliveCount[v]]);
    }
    var upd = {};
    upd[dyn.graph] = {x: gx, y: gy}; upd[dyn.alive] = {x: ax, y: ay};
    upd[dyn.pruned] = {x: px, y: py}; upd[dyn.vertices] = {x: vx, y: vy, customdata: cd};
    return {c: c, upd: upd};
  }
  if (T) {
    var first = computeDynamic();
    for (var k in first.upd) { var t = traces[+k]; for (var f in first.upd[k])
      t[f] = first.upd[k][f]; }
  }
  plot(mapDiv, traces, layout);

  function nodeRows(vertex) {
    var c = current(), rows = [];
    for (var i = 0; i < N.id.length; i++)
      if (N.vertex[i] === vertex && N.id[i] < c.n) rows.push(i);
    rows.sort(function (a, b) { return N.cost[a] - N.cost[b]; });
    var h = "<b>vertex " + vertex + "</b> (" + fmt(V.xy[vertex][0], 2) + ", " +
      fmt(V.xy[vertex][1], 2) + "): " + rows.length + " belief nodes" +
      (T.sampled.nodes[0] < T.sampled.nodes[1] ? " (of those kept)" : "") +
      "<table><tr><th>node</th><th>cost</th><th>tr P</th><th>tr P~</th><th></th></tr>";
    rows.slice(0, 200).forEach(function (i) {
      var alive = isAlive(i, c);
      h += "<tr class='bbt-node" + (alive ? "" : " dead") + "' data-node='" + i + "'><td>" +
        N.id[i] + "</td><td>" + fmt(N.cost[i]) + "</td><td>" + fmt(N.trP[i], 4) + "</td><td>" +
        fmt(N.trPt[i], 4) + "</td><td>" + (alive ? "alive" : "pruned" +
        (N.pruned_at[i] >= 0 ? " @" + N.pruned_at[i] : "")) + "</td></tr>";
    });
    if (rows.length > 200) h += "<tr><td colspan=5>... " + (rows.length - 200) +
      " more</td></tr>";
    side.innerHTML = h + "</table>";
    return rows;
  }
  function highlight(i) {
    var xs = [], ys = [], guard = 0, cur = i, info = [];
    while (cur !== undefined && N.parent[cur] >= 0 && guard++ < 100000) {
      var pi = nodeIndex[N.parent[cur]];
      var fromV = pi === undefined ? N.vertex[cur] : N.vertex[pi];
      var seg = [], sy = [];
      edgeXY(N.edge[cur], seg, sy, fromV, N.vertex[cur]);
      xs = seg.concat(xs); ys = sy.concat(ys);
      info.push(N.id[cur]);
      cur = pi;
    }
    Plotly.restyle(mapDiv, {x: [xs], y: [ys], name: ["path of node " + N.id[i] + " (cost " +
                            fmt(N.cost[i]) + ")"]}, [dyn.highlight]);
    var lab = document.getElementById("bbt-highlight-" + idx);
    if (lab) lab.textContent = "highlighted: node " + N.id[i] + ", cost " + fmt(N.cost[i]) +
      ", " + info.length + " edges to the root";
  }
  if (T) {
    side.addEventListener("click", function (ev) {
      var tr = ev.target.closest ? ev.target.closest("tr.bbt-node") : null;
      if (tr) highlight(+tr.getAttribute("data-node"));
    });
    mapDiv.on("plotly_hover", function (ev) {
      var p = ev.points && ev.points[0];
      if (p && p.curveNumber === dyn.vertices) nodeRows(p.customdata[0]);
    });
    mapDiv.on("plotly_click", function (ev) {
      var p = ev.points && ev.points[0];
      if (!p || p.curveNumber !== dyn.vertices) return;
      var rows = nodeRows(p.customdata[0]), c = current();
      var best = rows.filter(function (i) { return isAlive(i, c); })[0];
      if (best === undefined) best = rows[0];
      if (best !== undefined) highlight(best);
    });
    // slider
    var sl = el("div", {"class": "bbt-slider"}, box);
    var mode = el("select", {id: "bbt-mode-" + idx}, sl);
    el("option", {value: "snap"}, mode, "replay by progress report (batch / sample)");
    el("option", {value: "order"}, mode, "replay by node creation order");
    var range = el("input", {type: "range", min: 0, max: M.nodes.length - 1, value: snap,
                             id: "bbt-slider-" + idx}, sl);
    var play = el("button", {type: "button"}, sl, "play");
    var label = el("span", {id: "bbt-slider-label-" + idx}, sl);
    el("div", {id: "bbt-highlight-" + idx}, box);
    var nTotal = M.nodes[M.nodes.length - 1];
    function setLabel(c) {
      var alive = aliveCount.reduce(function (a, b) { return a + b; }, 0);
      label.textContent = " report " + c.j + " / " + (M.nodes.length - 1) + ": t = " +
        fmt(c.t, 2) + " s, " + c.v + " vertices, " + c.e + " edges, " + c.n +
        " nodes created, " + alive + " alive (of the nodes kept)";
    }
    var chain = Promise.resolve(), queued = false;
    function redraw() {
      var r = computeDynamic(), idxs = [], upd = {x: [], y: []};
      [dyn.graph, dyn.pruned, dyn.alive, dyn.vertices].forEach(function (ti) {
        idxs.push(ti); upd.x.push(r.upd[ti].x); upd.y.push(r.upd[ti].y);
      });
      return Plotly.restyle(mapDiv, upd, idxs).then(function () {
        return Plotly.restyle(mapDiv, {customdata: [r.upd[dyn.vertices].customdata]},
                              [dyn.vertices]);
      }).then(function () { setLabel(r.c); });
    }
    function update() {       // coalesces the slider's events: one redraw at a time
      if (queued) return chain;
      queued = true;
      chain = chain.then(function () { queued = false; return redraw(); });
      return chain;
    }
    setLabel(current());
    mode.addEventListener("change", function () {
      byOrder = mode.value === "order";
      range.max = byOrder ? 200 : M.nodes.length - 1;
      range.value = range.max; snap = M.nodes.length - 1; orderN = nTotal; update();
    });
    range.addEventListener("input", function () {
      if (byOrder) orderN = Math.round(nTotal * (+range.value) / 200);
      else snap = +range.value;
      update();
    });
    SELFTEST.push(function () {
      var rows = nodeRows(1);                 // vertex 1 is the goal
      if (rows.length) highlight(rows[0]);
      range.value = Math.floor(M.nodes.length / 2);
      range.dispatchEvent(new Event("input"));
      return update().then(function () {
        var hl = document.getElementById("bbt-map-" + idx).data[dyn.highlight];
        return {section: idx, rows: side.querySelectorAll("tr.bbt-node").length,
                highlight_points: hl.x.length, label: label.textContent};
      });
    });
    var timer = null;
    play.addEventListener("click", function () {
      if (timer) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
      play.textContent = "pause";
      if (+range.value >= +range.max) range.value = 0;
      timer = setInterval(function () {
        if (+range.value >= +range.max) { clearInterval(timer); timer = null;
          play.textContent = "play"; return; }
        range.value = +range.value + Math.max(1, Math.round(range.max / 100));
        range.dispatchEvent(new Event("input"));
      }, 150);
    });
  }

  // collision probability along the path, and the cost over time
  var row2 = el("div", {"class": "bbt-row"}, box);
  if (path && path.probs) {
    var pd = el("div", {"class": "bbt-fig", id: "bbt-probs-" + idx}, row2);
    var ks = path.probs.map(function (_, k) { return k; });
    var tr = [{x: ks, y: path.probs, mode: "lines", name: "predicted P(collision)",
               line: {color: "#2ca02c"}}];
    if (sec.delta !== null && sec.delta !== undefined)
      tr.push({x: [0, ks.length - 1], y: [sec.delta, sec.delta], mode: "lines",
               name: "delta = " + sec.delta, line: {color: "#d62728", dash: "dash"}});
    if (sec.runs && sec.runs.rate_per_step) tr.push({x: sec.runs.steps,
               y: sec.runs.rate_per_step, mode: "lines", name: "closed-loop rate per step",
               line: {color: "#ff7f0e"}});
    if (path.edge_starts) tr.push({x: path.edge_starts, y: path.edge_starts.map(function () {
               return 0; }), mode: "markers", name: "vertices of the plan",
               marker: {symbol: "line-ns-open", size: 10, color: "#555"}});
    plot(pd, tr, {title: {text: "collision probability along the plan vs delta"},
                  xaxis: {title: {text: "step"}}, yaxis: {title: {text: "probability"},
                  rangemode: "tozero"}});
  }
  if (sec.trace && sec.trace.length) {
    var cd2 = el("div", {"class": "bbt-fig-small", id: "bbt-trace-" + idx}, row2);
    var tx = [], ty = [];
    sec.trace.forEach(function (p) { tx.push(p[0]); ty.push(p[1]); });
    tx.push(s.elapsed_s); ty.push(ty[ty.length - 1]);
    plot(cd2, [{x: tx, y: ty, mode: "lines+markers", line: {shape: "hv"}, name: "best cost"}],
         {title: {text: "best cost over time"}, xaxis: {title: {text: "s"}},
          yaxis: {title: {text: "cost"}}});
  }
}

// ---------------------------------------------------------------- sweep view
function sweepSection(sec, box, idx) {
  var key = sec.key || {};
  el("h2", {}, box, "Sweep: " + (sec.problem || sec.source) + " \u2014 " +
     sec.planners.join(", ") + " \u00d7 " + (sec.seeds ? sec.seeds.length : "?") + " seeds");
  el("div", {"class": "bbt-summary"}, box, "source: " + sec.source + "\nstop " + key.stop +
     (key.time_limit ? ", time limit " + key.time_limit + " s" : "") +
     (key.max_samples ? ", samples " + key.max_samples : "") +
     (key.overrides && key.overrides.length ? ", --set " + key.overrides.join(" ") : "") +
     "; runs " + sec.runs_done + "/" + sec.runs_total +
     (sec.failed.length ? ", " + sec.failed.length + " failed" : ""));
  el("div", {"class": "bbt-note"}, box, "Unsolved runs count as +inf cost (and +inf time " +
     "to the first solution): a median is drawn once more than half of the runs are " +
     "solved; the 95 % band (2.5 % - 97.5 % quantiles over seeds) is open to the top " +
     "(drawn to the figure's edge) while its upper end is not solved.");
  var row = el("div", {"class": "bbt-row"}, box);
  var cdiv = el("div", {"class": "bbt-fig", id: "bbt-cost-" + idx}, row);
  var sdiv = el("div", {"class": "bbt-fig-small", id: "bbt-success-" + idx}, row);
  var traces = [], succ = [], top = -Infinity, bottom = Infinity;
  sec.planners.forEach(function (p) {
    var d = sec.per_planner[p];
    [d.median, d.lo, d.hi].forEach(function (a) { a.forEach(function (v) {
      if (v !== null) { top = Math.max(top, v); bottom = Math.min(bottom, v); } }); });
  });
  var cap = isFinite(top) ? top + 0.05 * Math.max(top - bottom, 1) : null;
  sec.planners.forEach(function (p, i) {
    var d = sec.per_planner[p], c = COLORS[i % COLORS.length];
    var hi = d.hi.map(function (v, k) { return v === null && d.lo[k] !== null ? cap : v; });
    traces.push({x: sec.grid, y: d.lo, mode: "lines", line: {width: 0, color: c},
                 legendgroup: p, showlegend: false, hoverinfo: "skip"});
    traces.push({x: sec.grid, y: hi, mode: "lines", line: {width: 0, color: c}, fill: "tonexty",
                 fillcolor: hexA(c, 0.18), legendgroup: p,
                 name: p + " 95 % band", hoverinfo: "skip"});
    traces.push({x: sec.grid, y: d.median, mode: "lines", line: {color: c, width: 2},
                 legendgroup: p, name: p + " median"});
    succ.push({x: sec.grid, y: d.solved, mode: "lines", line: {color: c, width: 2}, name: p});
  });
  plot(cdiv, traces, {title: {text: "best cost over time (median, 95 % band over seeds)"},
                      xaxis: {title: {text: "time [s]"}}, yaxis: {title: {text: "best cost"}}});
  plot(sdiv, succ, {title: {text: "success rate over time"}, xaxis: {title: {text: "time [s]"}},
                    yaxis: {title: {text: "fraction of runs solved"}, range: [0, 1.05]}});
  var row2 = el("div", {"class": "bbt-row"}, box);
  [["first_solution_time_s", "time to the first solution [s]"],
   ["first_solution_propagations", "propagations to the first solution"],
   ["best_cost", "final best cost"]].forEach(function (q, j) {
    var div = el("div", {"class": "bbt-fig-small", id: "bbt-box-" + q[0] + "-" + idx}, row2);
    var tr = sec.planners.map(function (p, i) {
      var d = sec.per_planner[p], ys = [], txt = [], miss = 0;
      d[q[0]].forEach(function (v, k) {
        if (v === null) miss++; else { ys.push(v); txt.push("seed " + d.seeds[k]); } });
      return {type: "box", y: ys, text: txt, name: p + (miss ? " (" + miss + " unsolved)" : ""),
              boxpoints: "all", jitter: 0.4, pointpos: 0, marker: {color: COLORS[i % 7]},
              hovertemplate: "%{text}: %{y}<extra></extra>"};
    });
    plot(div, tr, {title: {text: q[1]}, showlegend: false,
                   yaxis: {type: j === 1 ? "log" : "linear"}});
  });
  // the summary.json table
  var tb = el("table", {"class": "bbt-table", id: "bbt-table-" + idx}, box);
  var head = el("tr", {}, tb);
  ["planner", "runs", "solved", "success rate", "t_first median [s]", "t_first q1", "t_first q3",
   "prop_first median", "prop_first q1", "prop_first q3", "best cost median", "best cost q1",
   "best cost q3"].forEach(function (h) { el("th", {}, head, h); });
  sec.planners.forEach(function (p) {
    var s = sec.summary[p]; if (!s) return;
    var r = el("tr", {}, tb);
    var cells = [p, s.runs, s.solved, fmt(s.success_rate, 2)];
    [["first_solution_time_s", 3], ["first_solution_propagations", 0], ["best_cost", 3]]
      .forEach(function (kq) { ["median", "q1", "q3"].forEach(function (q) {
        cells.push(fmt(s[kq[0]][q], kq[1])); }); });
    cells.forEach(function (c) { el("td", {}, r, c); });
  });
  if (sec.ratios) {
    var r = el("tr", {}, tb), rt = sec.ratios;
    ["rrbt/bbt", "", "", "", fmt(rt.first_solution_time_s, 2) + "x", "", "",
     fmt(rt.first_solution_propagations, 2) + "x", "", "", fmt(rt.best_cost, 3) + "x", "", ""]
      .forEach(function (c) { el("td", {}, r, c); });
  }
  el("div", {"class": "bbt-summary"}, box, "The table holds the numbers of summary.json " +
     "(unsolved runs as +inf, shown as -).");
}
function hexA(c, a) {
  var n = parseInt(c.slice(1), 16);
  return "rgba(" + (n >> 16 & 255) + "," + (n >> 8 & 255) + "," + (n & 255) + "," + a + ")";
}

// ---------------------------------------------------------------- build
try {
  DATA.sections.forEach(function (sec, i) {
    var box = el("section", {"class": "bbt-section bbt-" + sec.kind, id: "bbt-section-" + i},
                 root);
    if (sec.kind === "plan") planSection(sec, box, i); else sweepSection(sec, box, i);
  });
} catch (e) { fail(e && e.stack ? e.stack : e); }
function selftest() {
  if (location.hash !== "#selftest") return Promise.resolve();
  return SELFTEST.reduce(function (p, f) {
    return p.then(function (acc) { return f().then(function (r) { acc.push(r); return acc; }); });
  }, Promise.resolve([])).then(function (res) {
    var d = document.createElement("div");
    d.id = "bbt-selftest";
    d.setAttribute("data-result", JSON.stringify(res));
    document.body.appendChild(d);
  });
}
var RENDER_MS = null;
Promise.all(pending).then(function () {
  RENDER_MS = performance.now();    // since the navigation started: parse, data, figures
  return selftest();
}).then(function () {
  var ms = RENDER_MS;
  var ok = document.createElement("div");
  ok.id = errors.length ? "bbt-failed" : "bbt-ok";
  ok.setAttribute("data-render-ms", ms.toFixed(0));
  ok.setAttribute("data-script-ms", T_START.toFixed(0));
  ok.setAttribute("data-json-ms", (T_DATA - T_START).toFixed(0));
  ok.setAttribute("data-plots", String(document.querySelectorAll(".js-plotly-plot").length));
  ok.textContent = "rendered in " + ms.toFixed(0) + " ms";
  ok.style.cssText = "color:#888;font-size:0.8em";
  document.body.appendChild(ok);
  document.title = document.title + (errors.length ? " [errors]" : " [ok]");
}, function (e) { fail("plot failed: " + e); });
})();
"""
