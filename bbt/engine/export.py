"""The ``tree`` block of the ``--json`` document: what the HTML report (``bbt report``)
draws, in columns, capped in size.

:func:`tree_block` reads a finished planner and returns a JSON-able dict with

* ``environment``: ``bounds``, ``obstacles`` (each ``{"exterior": [[x, y], ...], "holes":
  [...]}``), ``regions`` (``polygon`` coordinates and ``noise_std``), ``default_noise_std``,
  ``goal_region`` (polygon coordinates or None), ``sensor`` (None for ``gps_regions``, else
  ``type``, ``landmarks`` positions or None, ``max_range`` or None), for a robot with a
  footprint the workspace map and ``footprint`` (``vertices`` in the body frame,
  ``heading`` state index); ``start``, ``goal`` (positions), ``delta``;
* ``vertices``: ``xy`` (positions, every vertex) and ``step`` (index of the progress mark at
  which the vertex exists first, see ``marks``);
* ``edges``: ``id``, ``source``, ``target``, ``step`` and ``points`` (at most
  ``edge_points`` positions of the nominal trajectory, first and last included);
* ``nodes`` (belief nodes): ``id`` (= creation order), ``vertex``, ``parent``, ``edge`` (graph
  edge from the parent), ``cost``, ``trP`` / ``trPt`` (trace of the position block of ``P``
  and ``P~``), ``alive`` (at the end), ``pruned_at`` (number of nodes created when it was
  pruned, -1 if alive), ``step``;
* ``marks``: ``nodes``, ``vertices``, ``edges``, ``time_s`` at every progress report of the
  planner (after each batch for BBT / informed, each sample for RRBT), then the end of the
  run: snapshot ``j`` holds the vertices, edges and nodes whose id is below the ``j``-th
  count, and a node is pruned in it when ``0 <= pruned_at < nodes[j]``;
* ``path`` (when solved): ``node_ids`` of the solution, ``xy`` (nominal positions per step),
  ``cov`` (``[Pxx, Pxy, Pyy]`` of the predicted position covariance per step), ``probs``
  (predicted collision probability per step), ``edge_starts``;
* ``sampled``: ``{"nodes": [kept, total], "edges": [kept, total], "marks": [kept, total]}``.

Big trees are sampled deterministically: the solution's nodes, then alive nodes, then
pruned ones, each group in a fixed pseudo-random order (seed 0), every node with its
ancestors, so every kept node's path to the root is kept; edges used by kept nodes first,
then the rest at a regular stride.  Numbers are rounded (positions to 1e-4, costs and
traces to 6 significant digits) to keep the document small.
"""

from __future__ import annotations

import numpy as np

__all__ = ["tree_block", "simulation_block", "MAX_NODES", "MAX_EDGES", "MAX_MARKS", "EDGE_POINTS"]

#: Default caps (a 5000-vertex env1 run stays at a few MB of JSON).
MAX_NODES = 30_000
MAX_EDGES = 20_000
MAX_MARKS = 2_000
EDGE_POINTS = 6


def _r(a, digits: int = 4) -> list:
    return np.round(np.asarray(a, dtype=float), digits).tolist()


def _sig(a, sig: int = 6) -> list:
    return [float(f"{v:.{sig}g}") for v in np.asarray(a, dtype=float).ravel().tolist()]


def _coords(geom) -> list:
    return _r(np.asarray(geom.coords)[:, :2])


def _polygon(poly) -> dict:
    if hasattr(poly, "vertices"):       # a 3-D Polyhedron: its x-y projection, and itself
        from scipy.spatial import ConvexHull

        xy = poly.vertices[:, :2]
        ring = xy[ConvexHull(xy).vertices]
        return {"exterior": _r(np.vstack([ring, ring[:1]])), "holes": [],
                "vertices3d": _r(poly.vertices), "faces3d": {"a": _r(poly.a, 9),
                                                             "b": _r(poly.b, 9)}}
    return {"exterior": _coords(poly.exterior), "holes": [_coords(h) for h in poly.interiors]}


def _environment(pl) -> dict:
    env = pl.env
    goal = pl.problem.goal
    footprint = getattr(env, "footprint", None)
    if footprint is not None:          # the workspace map, and the body-frame polygon
        env = env.workspace
    doc = {
        "bounds": np.asarray(env.bounds, dtype=float).tolist(),
        "obstacles": [_polygon(o) for o in env.obstacles],
        "regions": [{"polygon": _polygon(g), "noise_std": float(s)} for g, s in env.regions],
        "default_noise_std": float(env.default_noise_std),
        "goal_region": None if goal.region is None else _polygon(goal.region),
        "sensor": sensor_block(getattr(pl.problem, "sensor", None)),
    }
    if footprint is not None:
        doc["footprint"] = {"vertices": footprint.vertices.tolist(),
                            "heading": footprint.heading}
    return doc


def sensor_block(sensor) -> dict | None:
    """What the report draws of a sensor: its type, and a landmark sensor's landmark
    positions with their maximum range (null when unlimited); None for gps_regions."""
    if sensor is None:
        return None
    marks = getattr(sensor, "landmarks", None)
    rng = getattr(sensor, "max_range", None)
    return {"type": str(getattr(sensor, "name", type(sensor).__name__)),
            "landmarks": None if marks is None else _r(np.asarray(marks, dtype=float)),
            "max_range": None if rng is None else float(rng)}


def _stride_pick(candidates: np.ndarray, k: int) -> np.ndarray:
    """``k`` of ``candidates`` at a regular stride (all when there are no more than ``k``)."""
    if k <= 0 or candidates.size == 0:
        return candidates[:0]
    if candidates.size <= k:
        return candidates
    return candidates[np.linspace(0, candidates.size - 1, k).round().astype(int)]


def _sample_nodes(parent: np.ndarray, alive: np.ndarray, must: list[int], cap: int) -> np.ndarray:
    """Sorted ids of at most ``cap`` nodes (more only if ``must`` with its ancestors is
    longer), closed under ``parent``: ``must`` first, then alive nodes, then pruned ones,
    each group in a fixed pseudo-random order (seed 0), a node taken only when it fits with
    its ancestors."""
    n = parent.size
    if n <= cap:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    count = 0

    def chain(i: int) -> list[int]:
        out = []
        while i >= 0 and not keep[i]:
            out.append(i)
            i = int(parent[i])
        return out

    for i in must:
        c = chain(int(i))
        keep[c] = True
        count += len(c)
    rng = np.random.default_rng(0)
    for group in (np.flatnonzero(alive), np.flatnonzero(~alive)):
        misses = 0
        for i in rng.permutation(group).tolist():
            if count >= cap or misses > cap:
                break
            c = chain(i)
            if count + len(c) > cap:
                misses += 1
                continue
            keep[c] = True
            count += len(c)
    return np.flatnonzero(keep)


def tree_block(pl, path=None, *, max_nodes: int = MAX_NODES, max_edges: int = MAX_EDGES,
               max_marks: int = MAX_MARKS, edge_points: int = EDGE_POINTS,
               elapsed_s: float | None = None) -> dict:
    """The ``tree`` block of planner ``pl`` (see the module docstring); ``path`` is the
    :class:`bbt.engine.result.PlanPath` of the best solution (or None), ``elapsed_s`` the
    run's duration (the time of the last mark; default: the last report's time)."""
    g, tree = pl.graph, pl.tree
    pos = list(pl.model.position)
    ix = np.ix_(pos, pos)
    nodes = tree.nodes
    n_nodes = len(nodes)
    V = np.array([s[pos] for s in g.states], dtype=float).reshape(-1, 2)
    # progress marks, then the end of the run
    marks = [tuple(m) for m in pl.stats.marks]
    if elapsed_s is None:
        elapsed_s = marks[-1][3] if marks else 0.0
    marks.append((n_nodes, len(g.states), len(g.edges), float(elapsed_s)))
    n_marks = len(marks)
    if n_marks > max_marks:
        keep_m = np.unique(np.linspace(0, n_marks - 1, max_marks).round().astype(int))
        marks = [marks[i] for i in keep_m]
    M = np.array(marks, dtype=float).reshape(-1, 4)
    mark_nodes, mark_vertices, mark_edges = (M[:, i].astype(int) for i in range(3))

    parent = np.fromiter((nd.parent for nd in nodes), dtype=np.int64, count=n_nodes)
    alive = np.fromiter((nd.alive for nd in nodes), dtype=bool, count=n_nodes)
    sol_ids: list[int] = []
    if pl.best is not None:
        sol_ids = [nd.id for nd in tree.path_to(pl.best.node_id)]
    kept = _sample_nodes(parent, alive, sol_ids, max_nodes)
    sel = [nodes[i] for i in kept.tolist()]
    trP = [float(np.trace(nd.P[ix])) for nd in sel]
    trPt = [float(np.trace(nd.Pt[ix])) for nd in sel]
    node_edge = np.array([nd.edge for nd in sel], dtype=np.int64)

    n_edges = len(g.edges)
    if n_edges <= max_edges:
        ekept = np.arange(n_edges)
    else:
        used = np.zeros(n_edges, dtype=bool)
        used[node_edge[node_edge >= 0]] = True
        if pl.best is not None:
            used[list(pl.best.edge_ids)] = True
        need = np.flatnonzero(used)
        if need.size >= max_edges:
            ekept = _stride_pick(need, max_edges)
        else:
            rest = np.flatnonzero(~used)
            ekept = np.union1d(need, _stride_pick(rest, max_edges - need.size))
    points = []
    for eid in ekept.tolist():
        st = g.edges[eid].edge.states[:, pos]
        k = st.shape[0]
        idx = np.unique(np.linspace(0, k - 1, min(edge_points, k)).round().astype(int))
        points.append(_r(st[idx]))
    ges = [g.edges[i] for i in ekept.tolist()]

    block = {
        "schema": 1,
        "environment": _environment(pl),
        "start": _r(pl.problem.x0[pos]),
        "goal": _r(pl.problem.goal.state[pos]),
        "delta": float(pl.problem.delta),
        "vertices": {
            "xy": _r(V),
            "step": np.searchsorted(mark_vertices, np.arange(len(V)), side="right").tolist(),
        },
        "edges": {
            "id": ekept.tolist(),
            "source": [ge.source for ge in ges],
            "target": [ge.target for ge in ges],
            "step": np.searchsorted(mark_edges, ekept, side="right").tolist(),
            "points": points,
        },
        "nodes": {
            "id": kept.tolist(),
            "vertex": [nd.vertex for nd in sel],
            "parent": [nd.parent for nd in sel],
            "edge": node_edge.tolist(),
            "cost": _sig([nd.cost for nd in sel]),
            "trP": _sig(trP, 5),
            "trPt": _sig(trPt, 5),
            "alive": [bool(nd.alive) for nd in sel],
            "pruned_at": [nd.pruned_at for nd in sel],
            "step": np.searchsorted(mark_nodes, kept, side="right").tolist(),
        },
        "marks": {
            "nodes": mark_nodes.tolist(), "vertices": mark_vertices.tolist(),
            "edges": mark_edges.tolist(), "time_s": _sig(M[:, 3], 5),
        },
        "path": None,
        "sampled": {"nodes": [int(kept.size), n_nodes], "edges": [int(ekept.size), n_edges],
                    "marks": [len(marks), n_marks]},
    }
    if path is not None:
        P = np.asarray(path.P)[:, pos][:, :, pos]
        block["path"] = {
            "node_ids": sol_ids,
            "xy": _r(np.asarray(path.states)[:, pos]),
            "cov": [_sig(row, 5) for row in np.stack([P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]], 1)],
            "probs": _sig(path.probs, 5),
            "edge_starts": list(map(int, path.edge_starts)),
        }
    return block


def simulation_block(sim, position=(0, 1), max_runs: int = 40, max_steps: int = 400) -> dict:
    """A few closed-loop runs of a :class:`bbt.engine.simulate.SimulationResult` for the
    report: ``xy`` (per run, positions at up to ``max_steps`` steps), ``collided`` (whether
    the run ever collides), ``steps`` (the steps kept) with ``rate_per_step`` (the
    collision rate over all runs at those steps), ``sampled`` ``[kept, total]`` runs."""
    S = np.asarray(sim.states)
    runs, steps = S.shape[0], S.shape[1]
    r_idx = _stride_pick(np.arange(runs), max_runs)
    s_idx = np.unique(np.linspace(0, steps - 1, min(max_steps, steps)).round().astype(int))
    pos = list(position)
    return {
        "xy": [_r(S[i][s_idx][:, pos], 3) for i in r_idx.tolist()],
        "collided": [bool(sim.collided[i].any()) for i in r_idx.tolist()],
        "steps": s_idx.tolist(),
        "rate_per_step": _sig(np.asarray(sim.collision_rate_per_step)[s_idx], 5),
        "sampled": [int(r_idx.size), int(runs)],
    }
