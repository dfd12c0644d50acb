"""Passages of a 2-D map: the widest geometric path from start to goal on a conservative
occupancy grid, and its narrowest point.

``bbt check`` draws the path and compares its narrowest gap with the start's spread; the
planner's derived defaults use the gap's width (:func:`bottleneck_clearance`) to decide
whether the map has a passage that uniform sampling would hardly hit
(:mod:`bbt.engine.defaults`, ``planner.bridge``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy import ndimage

__all__ = ["GridPath", "grid_widest_path", "bottleneck_clearance"]


@dataclass
class GridPath:
    """The widest grid path: points start..goal, its smallest cell clearance and where."""

    points: np.ndarray
    bottleneck: float
    narrowest: np.ndarray
    cell: float


def _grid(env, max_cells: int, exact: bool = True):
    """Cell centres, free flags and clearances of the occupancy grid.  ``exact``: a cell is
    free when its square misses every obstacle (shapely); else when the clearance of its
    centre exceeds its half-diagonal (as conservative, and without building the squares)."""
    (x0, x1), (y0, y1) = env.bounds
    W, H = x1 - x0, y1 - y0
    h = min(max(W, H) / 200.0, float(np.sqrt(W * H / 40_000.0)))
    h = max(h, float(np.sqrt(W * H / max_cells)))
    nx, ny = max(int(np.ceil(W / h)), 1), max(int(np.ceil(H / h)), 1)
    hx, hy = W / nx, H / ny
    xs = x0 + (np.arange(nx) + 0.5) * hx
    ys = y0 + (np.arange(ny) + 0.5) * hy
    X, Y = np.meshgrid(xs, ys, indexing="ij")          # (nx, ny)
    centers = np.stack([X.ravel(), Y.ravel()], axis=1)
    free = np.ones(nx * ny, dtype=bool)
    clr = env.clearance(centers)
    if not exact:
        free = clr > 0.5 * float(np.hypot(hx, hy))
    elif env.obstacles:
        boxes = shapely.box(centers[:, 0] - hx / 2, centers[:, 1] - hy / 2,
                            centers[:, 0] + hx / 2, centers[:, 1] + hy / 2)
        hit, _ = shapely.STRtree(list(env.obstacles)).query(boxes, predicate="intersects")
        free[hit] = False
    clr = np.where(free, clr, 0.0)
    return (nx, ny), (hx, hy), centers, free, clr


def _attach(env, point, centers, free, shape, cell) -> int | None:
    """The free cell the point connects to by a free straight segment (its own cell, else
    the nearest such within three cells)."""
    (nx, ny), (hx, hy) = shape, cell
    (x0, _), (y0, _) = env.bounds
    i = min(max(int((point[0] - x0) / hx), 0), nx - 1)
    j = min(max(int((point[1] - y0) / hy), 0), ny - 1)
    cand = []
    for di in range(-3, 4):
        for dj in range(-3, 4):
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and free[a * ny + b]:
                k = a * ny + b
                cand.append((float(np.hypot(*(centers[k] - point))), k))
    for _, k in sorted(cand):
        if env.path_free(np.array([point, centers[k]])):
            return k
    return None


def _centred_path(mask: np.ndarray, clr: np.ndarray, shape, cell, s: int, g: int,
                  b: float) -> list[int] | None:
    """The cheapest 4-connected path from cell ``s`` to ``g`` through ``mask``, a step
    costing its length times ``1 + (b / clearance)^4``: it keeps away from the walls except
    where it must pass at the bottleneck ``b``, so its least clearance is at the real gap."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    nx, ny = shape
    idx = np.arange(nx * ny).reshape(shape)
    w = np.ones_like(clr)
    pos = clr > 0
    w[pos] += (b / clr[pos]) ** 4
    rows, cols, vals = [], [], []
    for a, c, step in ((idx[:-1, :], idx[1:, :], cell[0]), (idx[:, :-1], idx[:, 1:], cell[1])):
        a, c = a.ravel(), c.ravel()
        ok = mask[a] & mask[c]
        rows.append(a[ok])
        cols.append(c[ok])
        vals.append(step * 0.5 * (w[a[ok]] + w[c[ok]]))
    G = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(nx * ny, nx * ny)).tocsr()
    dist, prev = dijkstra(G, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    out = [g]
    while out[-1] != s:
        out.append(int(prev[out[-1]]))
    return out[::-1]


def _bottleneck(shape, free, clr, s: int, g: int) -> float | None:
    """Bisection over the clearance levels with connected-component labelling (4- or
    6-connected cells): the largest level at which cells ``s`` and ``g`` stay connected
    (None: not even at 0)."""
    structure = ndimage.generate_binary_structure(len(shape), 1)

    def connected(t: float) -> bool:
        mask = (free & (clr >= t)).reshape(shape)
        lab, _ = ndimage.label(mask, structure=structure)
        lab = lab.ravel()
        return bool(lab[s] > 0 and lab[s] == lab[g])

    if not connected(0.0):
        return None
    top = min(clr[s], clr[g])
    levels = np.unique(clr[free & (clr <= top)])
    lo, hi = 0, len(levels) - 1               # connected(levels[lo]) holds
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if connected(levels[mid]):
            lo = mid
        else:
            hi = mid - 1
    return float(levels[lo]) if len(levels) else 0.0


def grid_widest_path(env, start, goal, max_cells: int = 300_000) -> GridPath | None:
    """The path on a conservative occupancy grid that maximises its smallest clearance
    (bottleneck path, by bisection over the clearance threshold with connected-component
    labelling), or ``None`` if the grid connects start and goal by no path.

    A cell is free only if its square misses every obstacle, cells are 4-connected, and the
    start and goal attach to a cell by a free segment, so the returned polyline is
    collision-free.  Cell size ``min(extent / 200, sqrt(area / 40000))``, at most
    ``max_cells`` cells."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    shape, cell, centers, free, clr = _grid(env, max_cells)
    s = _attach(env, start, centers, free, shape, cell)
    g = _attach(env, goal, centers, free, shape, cell)
    if s is None or g is None:
        return None
    b = _bottleneck(shape, free, clr, s, g)
    if b is None:
        return None
    cells = _centred_path(free & (clr >= b), clr, shape, cell, s, g, b)
    assert cells is not None
    k = cells[int(np.argmin(clr[cells]))]
    pts = np.vstack([start, centers[cells], goal])
    return GridPath(points=pts, bottleneck=float(clr[k]), narrowest=centers[k].copy(),
                    cell=float(max(cell)))


def _voxels(env, max_cells: int):
    """A conservative voxel grid of a 3-D map: a voxel is free only if it misses every
    obstacle's bounding box (exact for boxes); centres, free mask and clearances."""
    lo, hi = env.bounds[:, 0], env.bounds[:, 1]
    ext = hi - lo
    h = max(float(ext.max()) / 100.0, float(np.prod(ext) / max_cells) ** (1.0 / 3.0))
    shape = tuple(max(int(np.ceil(e / h)), 1) for e in ext)
    cell = ext / np.array(shape)
    axes = [lo[i] + (np.arange(shape[i]) + 0.5) * cell[i] for i in range(3)]
    centers = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    free = np.ones(len(centers), dtype=bool)
    for o in env.obstacles:
        free &= ~((centers + cell / 2 >= o.bbox[:3]).all(axis=1)
                  & (centers - cell / 2 <= o.bbox[3:]).all(axis=1))
    clr = np.where(free, env.clearance(centers), 0.0)
    return shape, cell, centers, free, clr


def _voxel_of(env, point, shape, cell, centers, free) -> int | None:
    """The free voxel ``point`` reaches by a free straight segment (its own, else the
    nearest such within two voxels)."""
    ijk = np.clip(((point - env.bounds[:, 0]) / cell).astype(int), 0, np.array(shape) - 1)
    cand = []
    for d in np.ndindex(5, 5, 5):
        q = ijk + np.array(d) - 2
        if (q >= 0).all() and (q < np.array(shape)).all():
            k = int(np.ravel_multi_index(tuple(q), shape))
            if free[k]:
                cand.append((float(np.linalg.norm(centers[k] - point)), k))
    for _, k in sorted(cand):
        if env.path_free(np.array([point, centers[k]])):
            return k
    return None


def bottleneck_clearance(env, start, goal, max_cells: int = 40_000) -> float | None:
    """The largest ``b`` such that a grid path from ``start`` to ``goal`` keeps clearance
    at least ``b`` (half the width of the narrowest gap the widest route must pass), on a
    grid of at most ``max_cells`` cells; ``None`` if the grid connects them by no path.
    The grid is conservative, so ``b`` errs low by up to a cell.  A 3-D map uses the
    6-connected voxel grid of :func:`_voxels`."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if np.asarray(env.bounds).shape[0] == 3:
        shape, cell, centers, free, clr = _voxels(env, max_cells)
        s = _voxel_of(env, start, shape, cell, centers, free)
        g = _voxel_of(env, goal, shape, cell, centers, free)
        if s is None or g is None:
            return None
        return _bottleneck(shape, free, clr, s, g)
    shape, cell, centers, free, clr = _grid(env, max_cells, exact=False)
    s = _attach(env, start, centers, free, shape, cell)
    g = _attach(env, goal, centers, free, shape, cell)
    if s is None or g is None:
        return None
    return _bottleneck(shape, free, clr, s, g)
