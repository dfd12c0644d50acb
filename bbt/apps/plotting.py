"""Figures: environment, RRG graph, belief tree (covariance ellipses), plan, simulations.

Matplotlib with the non-interactive Agg backend; every function draws on a given Axes (or
makes one) and returns it.  Never imported by the core.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection, LineCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

__all__ = ["draw_environment", "draw_sensor", "draw_graph", "draw_belief_tree", "draw_plan",
           "draw_simulation", "plot_result", "plot_simulation", "plot_cost_over_time",
           "ellipse", "MAX_EDGES", "MAX_ELLIPSES"]

#: Caps on what a figure draws of a large graph / belief tree (an evenly spread,
#: deterministic subset is drawn and the figure says "showing k of n").
MAX_EDGES = 3000
MAX_ELLIPSES = 1500


def _subset(n: int, cap: int) -> np.ndarray:
    """Indices of an evenly spread subset of ``range(n)`` of at most ``cap`` items."""
    if n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


def _ellipse_params(covs: np.ndarray, nsig: float):
    """Widths, heights and angles (degrees) of the ``nsig``-sigma ellipses of stacked 2x2
    covariances, in closed form (the same ellipses as :func:`ellipse`)."""
    a, c = covs[:, 0, 0], covs[:, 1, 1]
    b = 0.5 * (covs[:, 0, 1] + covs[:, 1, 0])
    mid, rad = 0.5 * (a + c), np.sqrt((0.5 * (a - c)) ** 2 + b * b)
    big, small = np.clip(mid + rad, 0, None), np.clip(mid - rad, 0, None)
    angle = np.degrees(0.5 * np.arctan2(2 * b, a - c))
    return 2 * nsig * np.sqrt(big), 2 * nsig * np.sqrt(small), angle


def ellipse(mean, cov, nsig: float = 2.0, **kw) -> Ellipse:
    """The ``nsig``-sigma ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(xy=mean, width=2 * nsig * np.sqrt(vals[1]), height=2 * nsig * np.sqrt(vals[0]),
                   angle=angle, **kw)


def draw_environment(ax, env) -> None:
    """Bounds, information regions and obstacles; for a robot with a radius, the workspace
    obstacles filled and the grown ones (where its centre may not go) dashed."""
    cspace = env if env.workspace is not None else None
    if cspace is not None:
        env = env.workspace
    if getattr(cspace, "footprint", None) is not None:
        cspace = None      # a footprint is drawn along the plan (draw_plan), not as a disc
    (x0, x1), (y0, y1) = env.bounds
    for geom, _std in env.regions:
        ax.add_patch(MplPolygon(np.asarray(geom.exterior.coords), closed=True,
                                facecolor="#9ecae1", edgecolor="#3182bd", alpha=0.6, lw=0.8,
                                label=None))
    for geom in env.obstacles:
        ax.add_patch(MplPolygon(np.asarray(geom.exterior.coords), closed=True,
                                facecolor="0.45", edgecolor="0.2", lw=0.8))
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="k", lw=1.0)
    if cspace is not None:
        for geom in cspace.obstacles:
            ax.add_patch(MplPolygon(np.asarray(geom.exterior.coords), closed=True,
                                    fill=False, edgecolor="0.3", lw=0.7, ls="--"))
        (c0, c1), (d0, d1) = cspace.bounds
        ax.plot([c0, c1, c1, c0, c0], [d0, d0, d1, d1, d0], color="0.3", lw=0.7, ls="--",
                label=f"robot radius {cspace.robot_radius:g}: centre's limits")
    ax.set_xlim(x0 - 0.02 * (x1 - x0), x1 + 0.02 * (x1 - x0))
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    ax.set_aspect("equal")


def draw_sensor(ax, sensor) -> None:
    """A landmark sensor's landmarks, each with its range circle (max_range) when it has
    one; nothing for the other sensors."""
    marks = getattr(sensor, "landmarks", None)
    if marks is None:
        return
    from matplotlib.patches import Circle

    marks = np.asarray(marks, dtype=float)
    rng = getattr(sensor, "max_range", None)
    label = "landmark" + (f" (range {rng:g})" if rng is not None else "")
    ax.plot(marks[:, 0], marks[:, 1], "^", color="#7b3294", ms=8, label=label, zorder=5)
    if rng is not None:
        for x, y in marks:
            ax.add_patch(Circle((x, y), rng, facecolor="#c2a5cf", edgecolor="#7b3294",
                                alpha=0.25, lw=0.8, zorder=0))


def draw_graph(ax, graph, pos=(0, 1), max_edges: int | None = None) -> tuple[int, int]:
    """The graph's nominal edges (an evenly spread subset of at most ``max_edges``, default
    :data:`MAX_EDGES`) and vertices; returns (edges shown, edges)."""
    max_edges = MAX_EDGES if max_edges is None else max_edges
    n = len(graph.edges)
    idx = _subset(n, max_edges)
    segs = [graph.edges[i].edge.states[:, list(pos)] for i in idx.tolist()]
    if segs:
        ax.add_collection(LineCollection(segs, colors="0.6", linewidths=0.3, alpha=0.5,
                                         zorder=1))
    st = np.array(graph.states)
    ax.plot(st[:, pos[0]], st[:, pos[1]], ".", color="0.3", ms=2, zorder=2)
    return len(idx), n


TREE_COLOR = "#d62728"


def draw_belief_tree(ax, planner, nsig: float = 2.0,
                     max_ellipses: int | None = None) -> tuple[int, int]:
    """The alive belief nodes as the ``nsig``-sigma ellipses of the position block of their
    state covariance ``P`` (= P^ + P~), centred at their vertex: an evenly spread subset (in
    node-id order) of at most ``max_ellipses`` (default :data:`MAX_ELLIPSES`), in one
    collection.  Returns (shown, alive)."""
    max_ellipses = MAX_ELLIPSES if max_ellipses is None else max_ellipses
    pos = list(planner.model.position)
    ix = (slice(None), *np.ix_(pos, pos))
    ids = sorted(nid for v_ids in planner.tree.at_vertex.values() for nid in v_ids)
    pick = [ids[i] for i in _subset(len(ids), max_ellipses).tolist()]
    if pick:
        nodes = [planner.tree.nodes[i] for i in pick]
        xy = np.array([planner.graph.states[nd.vertex][pos] for nd in nodes])
        w, h, ang = _ellipse_params(np.array([nd.P for nd in nodes])[ix], nsig)
        ax.add_collection(EllipseCollection(w, h, ang, units="xy", offsets=xy,
                                            offset_transform=ax.transData,
                                            facecolors="none", edgecolors=TREE_COLOR,
                                            linewidths=0.5, alpha=0.7, zorder=3))
    return len(pick), len(ids)


def draw_rejections(ax, diagnosis) -> None:
    """The recorded positions of rejected steps (worst step of each chance-rejected
    propagation) and the tightest one."""
    pts = np.asarray(diagnosis.points, dtype=float).reshape(-1, 2)
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], "x", color="#9467bd", ms=3, mew=0.6, alpha=0.6,
                zorder=4, label=f"chance-rejected step ({len(pts)} of "
                f"{diagnosis.points_total} rejections)")
    for f in diagnosis.findings:
        if f["code"] == "chance_constraint" and "tightest_position" in f:
            x, y = f["tightest_position"][:2]
            ax.plot(x, y, "D", mfc="none", mec="#9467bd", ms=8, mew=1.2, zorder=8,
                    label=f"tightest rejection, P = {f['tightest_probability']:.2g} "
                    f"(delta {f['delta']:.2g})")


def draw_footprints(ax, states, footprint, pos=(0, 1), every: int = 10, color="#2ca02c",
                    label=None) -> None:
    """The robot's footprint (:class:`bbt.engine.footprint.Footprint`) placed at every
    ``every``-th of the (full) nominal ``states``, and at the last one."""
    from matplotlib.collections import PolyCollection

    ks = np.unique(np.append(np.arange(0, len(states), max(int(every), 1)), len(states) - 1))
    poses = np.asarray(states, float)[ks][:, [*pos, footprint.heading]]
    ax.add_collection(PolyCollection(footprint.place(poses), closed=True, facecolors="none",
                                     edgecolors=color, linewidths=0.6, alpha=0.8, zorder=5,
                                     label=label))


def draw_plan(ax, path, pos=(0, 1), nsig: float = 2.0, every: int = 5, color="#2ca02c",
              footprint=None) -> None:
    """The nominal plan, a ``nsig``-sigma ellipse every ``every`` steps, its vertices, and
    (``footprint``) the robot's footprint every ``2 every`` steps."""
    if footprint is not None:
        draw_footprints(ax, path.states, footprint, pos, every=2 * every, color=color,
                        label=f"footprint at the nominal, every {2 * every} steps")
    p = path.states[:, list(pos)]
    ax.plot(p[:, 0], p[:, 1], "-", color=color, lw=1.8, zorder=5, label="nominal plan")
    ks = np.arange(0, len(p), every)
    w, h, ang = _ellipse_params(path.P[ks][(slice(None), *np.ix_(list(pos), list(pos)))],
                                nsig)
    ax.add_collection(EllipseCollection(w, h, ang, units="xy", offsets=p[ks],
                                        offset_transform=ax.transData, facecolors="none",
                                        edgecolors=color, linewidths=0.7, zorder=5))
    v = path.vertices[:, list(pos)]
    ax.plot(v[:, 0], v[:, 1], "o", color=color, ms=3, zorder=6)


def draw_simulation(ax, sim, pos=(0, 1), max_runs: int = 100) -> None:
    segs = [s[:, list(pos)] for s in sim.states[:max_runs]]
    ax.add_collection(LineCollection(segs, colors="0.25", linewidths=0.3, alpha=0.35, zorder=4))


def _endpoints(ax, problem):
    pos = list(problem.model.position)
    region = problem.goal.region
    if region is not None:
        ax.add_patch(MplPolygon(np.asarray(region.exterior.coords), closed=True,
                                facecolor="#fdd0a2", edgecolor="#e6550d", alpha=0.5, lw=1.0,
                                zorder=1, label=f"goal region (P >= {problem.goal.probability})"))
    s, g = problem.x0[pos], problem.goal.state[pos]
    ax.plot(*s, "s", color="#1f77b4", ms=7, zorder=7, label="start")
    ax.plot(*g, "*", color="#ff7f0e", ms=11, zorder=7, label="goal")


def plot_result(result, problem, filename=None, sim=None, title=None, show_tree=True,
                nsig: float = 2.0):
    """Environment, graph, belief tree and solution (and simulated runs if given); for a
    run without a solution, the graph, the tree and the rejected steps the diagnosis
    recorded.  Large graphs and trees are drawn in part (the figure says how much).
    A 3-D problem gets the 3-D view and projections of :mod:`bbt.apps.plotting3d`."""
    if len(problem.model.position) == 3:
        from bbt.apps.plotting3d import plot_result_3d

        return plot_result_3d(result, problem, filename, sim=sim, title=title, nsig=nsig)
    pl = result.planner_obj
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_environment(ax, problem.environment)
    draw_sensor(ax, getattr(problem, "sensor", None))
    pos = problem.model.position
    shown = []
    handles = []
    if pl is not None:
        k, n = draw_graph(ax, pl.graph, pos)
        if k < n:
            shown.append(f"{k} of {n} edges")
        if show_tree:
            k, n = draw_belief_tree(ax, pl, nsig)
            if k < n:
                shown.append(f"{k} of {n} belief nodes")
            handles.append(Line2D([], [], color=TREE_COLOR, lw=0.8, marker="o", mfc="none",
                                  ls="none", ms=8, label=f"belief node: {nsig:g}-sigma ellipse "
                                  "of position block of P (state cov.)"))
    if sim is not None:
        draw_simulation(ax, sim, pos)
    if result.path is not None:
        draw_plan(ax, result.path, pos, nsig,
                  footprint=getattr(problem.environment, "footprint", None))
        handles.append(Line2D([], [], color="#2ca02c", lw=0.8, marker="o", mfc="none",
                              ls="none", ms=8, label=f"plan: {nsig:g}-sigma ellipse of "
                              "predicted P (position), every 5 steps"))
    diag = result.diagnosis
    if diag is not None:
        draw_rejections(ax, diag)
    _endpoints(ax, problem)
    if title is None:
        if result.path is None:
            first = diag.findings[0]["code"].replace("_", " ") if diag and diag.findings else ""
            title = (f"{problem.name}: {result.planner.upper()}, seed {result.seed}: NO "
                     f"SOLUTION" + (f" ({first})" if first else ""))
        else:
            title = (f"{problem.name}: {result.planner.upper()}, seed {result.seed}, "
                     f"cost {result.best_cost:.2f}")
    ax.set_title(title, fontsize=9)
    if shown:
        ax.text(0.01, 0.01, "showing " + ", ".join(shown), transform=ax.transAxes,
                fontsize=7, ha="left", va="bottom", color="0.2",
                bbox={"facecolor": "white", "alpha": 0.7, "lw": 0}, zorder=9)
    h, _ = ax.get_legend_handles_labels()
    ax.legend(handles=h + handles, loc="upper right", fontsize=6)
    fig.tight_layout()
    if filename is not None:
        fig.savefig(filename, dpi=150)
        plt.close(fig)
    return fig


def plot_cost_over_time(traces: dict, filename=None, title="best cost over time"):
    """``traces``: planner name -> list of [(time, cost), ...] per seed (step curves)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (name, runs) in enumerate(traces.items()):
        color = f"C{i}"
        for j, tr in enumerate(runs):
            if not tr:
                continue
            t, c = np.array(tr).T
            ax.step(t, c, where="post", color=color, alpha=0.6,
                    label=name.upper() if j == 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("best cost")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    if filename is not None:
        fig.savefig(filename, dpi=150)
        plt.close(fig)
    return fig


def plot_simulation(path, problem, sim, filename=None):
    """Simulated runs around the mean path, and predicted versus empirical position std."""
    if len(problem.model.position) == 3:
        from bbt.apps.plotting3d import plot_simulation_3d

        return plot_simulation_3d(path, problem, sim, filename)
    pos = list(problem.model.position)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.5),
                                  gridspec_kw={"width_ratios": [1.1, 1]})
    draw_environment(ax, problem.environment)
    draw_sensor(ax, getattr(problem, "sensor", None))
    draw_simulation(ax, sim, pos, max_runs=200)
    draw_plan(ax, path, pos, footprint=getattr(problem.environment, "footprint", None))
    _endpoints(ax, problem)
    ax.set_title(f"{problem.name}: {sim.runs} closed-loop runs, per-step collision rate max "
                 f"{sim.collision_rate_max_step:.3f} (delta {problem.delta})", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    t = np.concatenate([[0.0], np.cumsum(path.dts)])
    for j, (i, name) in enumerate(zip(pos, ("x", "y"), strict=True)):
        ax2.plot(t, np.sqrt(path.P[:, i, i]), color=f"C{j}", lw=1.5,
                 label=f"predicted std {name}")
        ax2.plot(t, np.sqrt(sim.empirical_cov[:, i, i]), "--", color=f"C{j}", lw=1.2,
                 label=f"empirical std {name}")
    ax3 = ax2.twinx()
    ax3.plot(t, sim.collision_rate_per_step, color="C3", lw=0.8, alpha=0.7,
             label="collision rate")
    ax3.plot(t, path.probs, ":", color="C3", lw=0.8, label="predicted P(collision)")
    ax3.axhline(problem.delta, color="C3", lw=0.6, ls="-.")
    ax3.set_ylabel("collision rate", color="C3")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("position std")
    h1, l1 = ax2.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax2.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    fig.tight_layout()
    if filename is not None:
        fig.savefig(filename, dpi=140)
        plt.close(fig)
    return fig
