"""Figures: environment, RRG graph, belief tree (covariance ellipses), plan, simulations.

Matplotlib with the non-interactive Agg backend; every function draws on a given Axes (or
makes one) and returns it.  Never imported by the core.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

__all__ = ["draw_environment", "draw_graph", "draw_belief_tree", "draw_plan",
           "draw_simulation", "plot_result", "plot_simulation", "plot_cost_over_time",
           "ellipse"]


def ellipse(mean, cov, nsig: float = 2.0, **kw) -> Ellipse:
    """The ``nsig``-sigma ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(xy=mean, width=2 * nsig * np.sqrt(vals[1]), height=2 * nsig * np.sqrt(vals[0]),
                   angle=angle, **kw)


def draw_environment(ax, env) -> None:
    (x0, x1), (y0, y1) = env.bounds
    for geom, _std in env.regions:
        ax.add_patch(MplPolygon(np.asarray(geom.exterior.coords), closed=True,
                                facecolor="#9ecae1", edgecolor="#3182bd", alpha=0.6, lw=0.8,
                                label=None))
    for geom in env.obstacles:
        ax.add_patch(MplPolygon(np.asarray(geom.exterior.coords), closed=True,
                                facecolor="0.45", edgecolor="0.2", lw=0.8))
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="k", lw=1.0)
    ax.set_xlim(x0 - 0.02 * (x1 - x0), x1 + 0.02 * (x1 - x0))
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    ax.set_aspect("equal")


def draw_graph(ax, graph, pos=(0, 1), max_edges: int = 20000) -> None:
    segs = [ge.edge.states[:, list(pos)] for ge in graph.edges[:max_edges]]
    if segs:
        ax.add_collection(LineCollection(segs, colors="0.6", linewidths=0.3, alpha=0.5,
                                         zorder=1))
    st = np.array(graph.states)
    ax.plot(st[:, pos[0]], st[:, pos[1]], ".", color="0.3", ms=2, zorder=2)


def draw_belief_tree(ax, planner, nsig: float = 2.0) -> None:
    """Every alive belief node as its position-covariance ellipse at its vertex."""
    pos = list(planner.model.position)
    ix = np.ix_(pos, pos)
    for vertex, ids in planner.tree.at_vertex.items():
        x = planner.graph.states[vertex][pos]
        for nid in ids:
            nd = planner.tree.nodes[nid]
            ax.add_patch(ellipse(x, nd.P[ix], nsig, facecolor="none", edgecolor="#d62728",
                                 lw=0.5, alpha=0.7, zorder=3))


def draw_plan(ax, path, pos=(0, 1), nsig: float = 2.0, every: int = 5, color="#2ca02c") -> None:
    p = path.states[:, list(pos)]
    ax.plot(p[:, 0], p[:, 1], "-", color=color, lw=1.8, zorder=5, label="nominal plan")
    ix = np.ix_(list(pos), list(pos))
    for k in range(0, len(p), every):
        ax.add_patch(ellipse(p[k], path.P[k][ix], nsig, facecolor="none", edgecolor=color,
                             lw=0.7, zorder=5))
    v = path.vertices[:, list(pos)]
    ax.plot(v[:, 0], v[:, 1], "o", color=color, ms=3, zorder=6)


def draw_simulation(ax, sim, pos=(0, 1), max_runs: int = 100) -> None:
    segs = [s[:, list(pos)] for s in sim.states[:max_runs]]
    ax.add_collection(LineCollection(segs, colors="0.25", linewidths=0.3, alpha=0.35, zorder=4))


def _endpoints(ax, problem):
    pos = list(problem.model.position)
    region = getattr(problem.goal, "region", None)
    if region is not None:
        ax.add_patch(MplPolygon(np.asarray(region.exterior.coords), closed=True,
                                facecolor="#fdd0a2", edgecolor="#e6550d", alpha=0.5, lw=1.0,
                                zorder=1, label=f"goal region (P >= {problem.goal.probability})"))
    s, g = problem.x0[pos], problem.goal.state[pos]
    ax.plot(*s, "s", color="#1f77b4", ms=7, zorder=7, label="start")
    ax.plot(*g, "*", color="#ff7f0e", ms=11, zorder=7, label="goal")


def plot_result(result, problem, filename=None, sim=None, title=None, show_tree=True):
    """Environment, graph, belief tree and solution (and simulated runs if given)."""
    pl = result.planner_obj
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_environment(ax, problem.environment)
    pos = problem.model.position
    if pl is not None:
        draw_graph(ax, pl.graph, pos)
        if show_tree:
            draw_belief_tree(ax, pl)
    if sim is not None:
        draw_simulation(ax, sim, pos)
    if result.path is not None:
        draw_plan(ax, result.path, pos)
    _endpoints(ax, problem)
    if title is None:
        cost = "none" if result.best_cost is None else f"{result.best_cost:.2f}"
        title = f"{problem.name}: {result.planner.upper()}, seed {result.seed}, cost {cost}"
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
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
    pos = list(problem.model.position)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.5),
                                  gridspec_kw={"width_ratios": [1.1, 1]})
    draw_environment(ax, problem.environment)
    draw_simulation(ax, sim, pos, max_runs=200)
    draw_plan(ax, path, pos)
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
