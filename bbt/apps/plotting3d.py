"""Figures of 3-D problems: a 3-D view (matplotlib ``mplot3d``) with the obstacles, the
information regions, the nominal path, its 2-sigma ellipsoids and closed-loop runs, and the
three axis-aligned projections (x-y, x-z, y-z) with the projected 2-sigma ellipses.

:func:`bbt.apps.plotting.plot_result` and :func:`~bbt.apps.plotting.plot_simulation` hand a
problem with a 3-D position to :func:`plot_result_3d` / :func:`plot_simulation_3d`.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection, LineCollection  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # noqa: E402

__all__ = ["plot_result_3d", "plot_simulation_3d", "ellipsoid_mesh", "PROJECTIONS"]

#: The projections drawn: (axis indices, axis names).
PROJECTIONS = (((0, 1), ("x", "y")), ((0, 2), ("x", "z")), ((1, 2), ("y", "z")))
_OBST = {"facecolor": "0.55", "edgecolor": "0.25"}
_REGION = {"facecolor": "#9ecae1", "edgecolor": "#3182bd"}
_GOAL = {"facecolor": "#fdd0a2", "edgecolor": "#e6550d"}
_PLAN = "#2ca02c"


def _faces(poly) -> list[np.ndarray]:
    """The faces of a convex polyhedron as vertex loops (ordered around each face)."""
    v = poly.vertices
    out = []
    for a, b in zip(poly.a, poly.b, strict=True):
        on = np.flatnonzero(np.abs(v @ a - b) <= 1e-9 * max(1.0, np.abs(v).max()))
        if on.size < 3:
            continue
        f = v[on]
        c = f.mean(axis=0)
        u = f[0] - c
        u /= np.linalg.norm(u)
        w = np.cross(a, u)
        ang = np.arctan2((f - c) @ w, (f - c) @ u)
        out.append(f[np.argsort(ang)])
    return out


def _projection(poly, axes) -> np.ndarray:
    """The projection of a convex polyhedron on two axes: the 2-D hull of its vertices."""
    from scipy.spatial import ConvexHull

    p = poly.vertices[:, list(axes)]
    return p[ConvexHull(p).vertices]


def ellipsoid_mesh(mean, cov, nsig: float = 2.0, n: int = 12):
    """``(X, Y, Z)`` grids of the ``nsig``-sigma ellipsoid of a 3-D Gaussian."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    r = nsig * np.sqrt(np.clip(w, 0, None))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    pts = (sphere * r) @ V.T + mean
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _ellipses(covs: np.ndarray, nsig: float):
    a, c = covs[:, 0, 0], covs[:, 1, 1]
    b = 0.5 * (covs[:, 0, 1] + covs[:, 1, 0])
    mid, rad = 0.5 * (a + c), np.sqrt((0.5 * (a - c)) ** 2 + b * b)
    big, small = np.clip(mid + rad, 0, None), np.clip(mid - rad, 0, None)
    return 2 * nsig * np.sqrt(big), 2 * nsig * np.sqrt(small), np.degrees(
        0.5 * np.arctan2(2 * b, a - c))


def _env_3d(ax, env) -> None:
    ws = env.workspace if env.workspace is not None else env
    for geom, _ in ws.regions:
        ax.add_collection3d(Poly3DCollection(_faces(geom), alpha=0.25, lw=0.3, **_REGION))
    for geom in ws.obstacles:
        ax.add_collection3d(Poly3DCollection(_faces(geom), alpha=0.35, lw=0.4, **_OBST))
    (x0, x1), (y0, y1), (z0, z1) = ws.bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(z0, z1)
    ax.set_box_aspect((x1 - x0, y1 - y0, z1 - z0))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")


def _env_2d(ax, env, axes, names) -> None:
    ws = env.workspace if env.workspace is not None else env
    for geom, _ in ws.regions:
        ax.add_patch(MplPolygon(_projection(geom, axes), closed=True, alpha=0.5, lw=0.6,
                                **_REGION))
    for geom in ws.obstacles:
        ax.add_patch(MplPolygon(_projection(geom, axes), closed=True, alpha=0.45, lw=0.6,
                                **_OBST))
    if env.workspace is not None:       # the centre's limits for a robot with a radius
        for geom in env.obstacles:
            ax.add_patch(MplPolygon(_projection(geom, axes), closed=True, fill=False,
                                    edgecolor="0.3", lw=0.5, ls="--"))
    b = ws.bounds
    i, j = axes
    ax.plot([b[i, 0], b[i, 1], b[i, 1], b[i, 0], b[i, 0]],
            [b[j, 0], b[j, 0], b[j, 1], b[j, 1], b[j, 0]], color="k", lw=0.8)
    pad_i, pad_j = 0.02 * (b[i, 1] - b[i, 0]), 0.02 * (b[j, 1] - b[j, 0])
    ax.set_xlim(b[i, 0] - pad_i, b[i, 1] + pad_i)
    ax.set_ylim(b[j, 0] - pad_j, b[j, 1] + pad_j)
    ax.set_aspect("equal")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(f"projection on {names[0]}-{names[1]}" + (" (all obstacles overlaid)"
                                                          if ws.obstacles else ""), fontsize=8)


def _draw_all(fig, problem, path=None, sim=None, graph_states=None, nsig: float = 2.0,
              every: int = 5, max_runs: int = 60) -> list:
    pos = list(problem.model.position)
    env = problem.environment
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    axes2 = [fig.add_subplot(2, 2, k) for k in (2, 3, 4)]
    _env_3d(ax3, env)
    for ax, (axes, names) in zip(axes2, PROJECTIONS, strict=True):
        _env_2d(ax, env, axes, names)
    region = problem.goal.region
    if region is not None:
        ax3.add_collection3d(Poly3DCollection(_faces(region), alpha=0.3, lw=0.4, **_GOAL))
        for ax, (axes, _) in zip(axes2, PROJECTIONS, strict=True):
            ax.add_patch(MplPolygon(_projection(region, axes), closed=True, alpha=0.5,
                                    lw=0.8, label=f"goal region (P >= "
                                    f"{problem.goal.probability})", **_GOAL))
    if graph_states is not None and len(graph_states):
        st = np.asarray(graph_states)[:, pos]
        for ax, (axes, _) in zip(axes2, PROJECTIONS, strict=True):
            ax.plot(st[:, axes[0]], st[:, axes[1]], ".", color="0.5", ms=1.5, zorder=2)
    if sim is not None:
        runs = [s[:, pos] for s in sim.states[:max_runs]]
        ax3.add_collection3d(Line3DCollection(runs, colors="0.25", linewidths=0.3, alpha=0.3))
        for ax, (axes, _) in zip(axes2, PROJECTIONS, strict=True):
            ax.add_collection(LineCollection([r[:, list(axes)] for r in runs], colors="0.25",
                                             linewidths=0.3, alpha=0.3, zorder=3))
    if path is not None:
        p = path.states[:, pos]
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=_PLAN, lw=1.8, label="nominal plan")
        ks = np.arange(0, len(p), every)
        Pp = path.P[:, pos][:, :, pos]
        for k in ks[:: max(1, len(ks) // 25)]:
            X, Y, Z = ellipsoid_mesh(p[k], Pp[k], nsig)
            ax3.plot_wireframe(X, Y, Z, color=_PLAN, lw=0.3, alpha=0.5)
        for ax, (axes, _) in zip(axes2, PROJECTIONS, strict=True):
            ia = list(axes)
            ax.plot(p[:, ia[0]], p[:, ia[1]], "-", color=_PLAN, lw=1.5, zorder=5,
                    label="nominal plan")
            w, h, ang = _ellipses(Pp[ks][:, ia][:, :, ia], nsig)
            ax.add_collection(EllipseCollection(w, h, ang, units="xy", offsets=p[ks][:, ia],
                                                offset_transform=ax.transData,
                                                facecolors="none", edgecolors=_PLAN,
                                                linewidths=0.6, zorder=5))
    s, g = problem.x0[pos], problem.goal.state[pos]
    ax3.scatter(*s, marker="s", color="#1f77b4", s=30, label="start")
    ax3.scatter(*g, marker="*", color="#ff7f0e", s=60, label="goal")
    for ax, (axes, _) in zip(axes2, PROJECTIONS, strict=True):
        ia = list(axes)
        ax.plot(*s[ia], "s", color="#1f77b4", ms=6, zorder=7, label="start")
        ax.plot(*g[ia], "*", color="#ff7f0e", ms=10, zorder=7, label="goal")
    return [ax3, *axes2]


def plot_result_3d(result, problem, filename=None, sim=None, title=None, nsig: float = 2.0):
    """The 3-D view and the three projections of a plan (see the module docstring)."""
    fig = plt.figure(figsize=(12, 10))
    pl = result.planner_obj
    states = pl.graph.states if pl is not None else None
    axes = _draw_all(fig, problem, result.path, sim, states, nsig)
    if title is None:
        title = (f"{problem.name}: {result.planner.upper()}, seed {result.seed}, "
                 + (f"cost {result.best_cost:.2f}" if result.path is not None
                    else "NO SOLUTION"))
        if sim is not None:
            title += (f"; {sim.runs} closed-loop runs, per-step collision rate max "
                      f"{sim.collision_rate_max_step:.3f} (delta {problem.delta})")
    title += f"\n{nsig:g}-sigma ellipsoids (ellipses in the projections) of the predicted P"
    fig.suptitle(title, fontsize=9)
    axes[1].legend(loc="upper right", fontsize=6)
    fig.tight_layout(w_pad=4.0)
    if filename is not None:
        fig.savefig(filename, dpi=130)
        plt.close(fig)
    return fig


def plot_simulation_3d(path, problem, sim, filename=None):
    """Closed-loop runs around the plan: the 3-D view and the projections, titled with the
    per-step collision rate."""
    fig = plt.figure(figsize=(12, 10))
    axes = _draw_all(fig, problem, path, sim, None, max_runs=200)
    fig.suptitle(f"{problem.name}: {sim.runs} closed-loop runs, per-step collision rate max "
                 f"{sim.collision_rate_max_step:.3f} (delta {problem.delta})", fontsize=9)
    axes[1].legend(loc="upper right", fontsize=6)
    fig.tight_layout(w_pad=4.0)
    if filename is not None:
        fig.savefig(filename, dpi=130)
        plt.close(fig)
    return fig


def plot_check_3d(rep, filename) -> None:
    """``bbt check --plot`` of a 3-D map: the 3-D view and projections with the voxel
    path of the probe, its narrowest point and the start's 2-sigma ellipsoid."""
    problem = rep.problem
    pos = list(problem.model.position)
    fig = plt.figure(figsize=(12, 10))
    axes = _draw_all(fig, problem)
    ax3, axes2 = axes[0], axes[1:]
    s = problem.x0[pos]
    X, Y, Z = ellipsoid_mesh(s, problem.P0[np.ix_(pos, pos)], 2.0)
    ax3.plot_wireframe(X, Y, Z, color="#1f77b4", lw=0.3, alpha=0.6)
    if rep.path is not None:
        p = rep.path
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=_PLAN, lw=1.2, label="widest voxel path")
        for ax, (ia, _) in zip(axes2, PROJECTIONS, strict=True):
            ax.plot(p[:, ia[0]], p[:, ia[1]], "-", color=_PLAN, lw=1.0,
                    label="widest voxel path")
            if rep.narrowest is not None:
                ax.plot(rep.narrowest[ia[0]], rep.narrowest[ia[1]], "x", color="#d62728",
                        ms=9, mew=2, label=f"narrowest (clearance "
                        f"{rep.narrowest_clearance:.3g})")
    verdict = "blocked" if rep.blocked else "nothing blocks planning"
    fig.suptitle(f"bbt check {problem.name}: {verdict}", fontsize=10)
    axes2[0].legend(loc="upper right", fontsize=6)
    fig.tight_layout(w_pad=4.0)
    from pathlib import Path

    Path(filename).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(filename, dpi=110)
    plt.close(fig)
