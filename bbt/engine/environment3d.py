"""The 3-D workspace: bounds, convex polyhedral obstacles and sensing regions (plain NumPy).

The same interface as the 2-D :class:`bbt.engine.environment.Environment` (the engine, the
chance evaluators, the simulation and the plots call the same methods and attributes), for
points of shape ``(..., 3)``.  The collision set is the union of the obstacles and of the
*outside* of the bounds box; all sets are closed (a point on a face is in collision).

Every obstacle and region is a convex polyhedron :class:`Polyhedron`, given as a box
``[xmin, ymin, zmin, xmax, ymax, zmax]`` or as the convex hull of vertices, and kept in its
half-space form ``{p : a_j . p <= b_j}`` (unit outward normals).  What the planner needs is then
closed-form and vectorised:

* point in obstacle (Monte Carlo samples): ``max_j (a_j . p - b_j) <= tol``, boxes by six
  comparisons, with a bounding-box broad phase per chunk of points;
* segment against obstacle (nominal edges, ObstacleFree): Cyrus-Beck clipping of the segment
  by the faces -- exact for a convex polyhedron;
* clearance: the Euclidean distance to a box in closed form (exact); for a general polyhedron
  the largest face distance ``max_j (a_j . p - b_j)``, a lower bound of the distance (exact
  where the nearest feature is a face), so the Monte Carlo evaluator's skip stays exact;
* the depth of a point inside a region: ``min_j (b_j - a_j . p)``, exact for convex regions.

Why not python-fcl or coal: ``experiments/bench_geometry3d.py`` measures the choice; the
queries above are batched over tens of thousands of points per call, where a per-object
collision library pays a Python call per point, and their exact distances are only needed for
the skip test, for which the closed-form bound suffices.  No extra dependency is needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bbt.engine.environment import EnvironmentSpecError

__all__ = ["Environment3D", "Polyhedron", "box3", "polyhedron"]

_CHUNK = 16384


class Polyhedron:
    """A bounded convex polyhedron ``{p in R^3 : a @ p <= b}``.

    Attributes
    ----------
    a : (F, 3) ndarray
        Unit outward face normals.
    b : (F,) ndarray
    vertices : (V, 3) ndarray
    bbox : (6,) ndarray
        ``[xmin, ymin, zmin, xmax, ymax, zmax]`` of the vertices.
    is_box : bool
        Axis-aligned box (then ``bbox`` is the polyhedron).
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, vertices: np.ndarray,
                 is_box: bool = False) -> None:
        self.a = np.ascontiguousarray(a, dtype=float)
        self.b = np.ascontiguousarray(b, dtype=float)
        self.vertices = np.ascontiguousarray(vertices, dtype=float)
        self.bbox = np.concatenate([self.vertices.min(axis=0), self.vertices.max(axis=0)])
        self.is_box = bool(is_box)
        for arr in (self.a, self.b, self.vertices, self.bbox):
            arr.setflags(write=False)

    def __repr__(self) -> str:
        if self.is_box:
            return f"Polyhedron(box={self.bbox.tolist()})"
        return f"Polyhedron(faces={len(self.b)}, vertices={len(self.vertices)})"

    @property
    def bounds(self) -> tuple[float, ...]:
        """``(xmin, ymin, zmin, xmax, ymax, zmax)`` (as shapely's ``bounds`` in 2-D)."""
        return tuple(float(v) for v in self.bbox)

    @property
    def volume(self) -> float:
        from scipy.spatial import ConvexHull

        return float(ConvexHull(self.vertices).volume)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """(...) bool: inside or on the boundary (closed set), with absolute slack ``tol``."""
        p = np.asarray(points, dtype=float)
        flat = p.reshape(-1, 3)
        if self.is_box:
            lo, hi = self.bbox[:3], self.bbox[3:]
            out = ((flat >= lo - tol) & (flat <= hi + tol)).all(axis=1)
        else:
            out = (flat @ self.a.T - self.b <= tol).all(axis=1)
        return out.reshape(p.shape[:-1])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance from (N, 3) points to the polyhedron: exact for a box, else the
        largest face distance (a lower bound); 0 inside."""
        p = np.asarray(points, dtype=float)
        if self.is_box:
            lo, hi = self.bbox[:3], self.bbox[3:]
            g = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            return np.sqrt(np.einsum("ij,ij->i", g, g))
        return np.maximum((p @ self.a.T - self.b).max(axis=1), 0.0)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance from (N, 3) points inside to the boundary (exact: the smallest
        face distance); <= 0 outside."""
        p = np.asarray(points, dtype=float)
        return (self.b - p @ self.a.T).min(axis=1)

    def grown(self, r: float) -> Polyhedron:
        """Every face pushed out by ``r``: contains the Minkowski sum with a ball of radius
        ``r`` (equal to it along faces; a box stays a box, with square corners)."""
        if self.is_box:
            lo, hi = self.bbox[:3] - r, self.bbox[3:] + r
            return box3(*lo, *hi)
        from scipy.spatial import HalfspaceIntersection

        b = self.b + r
        centre = self.vertices.mean(axis=0)
        hs = HalfspaceIntersection(np.column_stack([self.a, -b]), centre)
        return Polyhedron(self.a, b, hs.intersections)


def box3(xmin: float, ymin: float, zmin: float, xmax: float, ymax: float,
         zmax: float) -> Polyhedron:
    """Axis-aligned box ``[xmin, xmax] x [ymin, ymax] x [zmin, zmax]``."""
    v = np.array([xmin, ymin, zmin, xmax, ymax, zmax], dtype=float)
    if not (np.isfinite(v).all() and (v[:3] < v[3:]).all()):
        raise EnvironmentSpecError(
            f"box needs finite xmin < xmax, ymin < ymax, zmin < zmax, got {v.tolist()}")
    lo, hi = v[:3], v[3:]
    a = np.vstack([-np.eye(3), np.eye(3)])
    b = np.concatenate([-lo, hi])
    corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)]
                        for k in range(8)])
    return Polyhedron(a, b, corners, is_box=True)


def polyhedron(vertices: Sequence[Sequence[float]]) -> Polyhedron:
    """The convex hull of ``vertices`` ((V >= 4, 3), not all coplanar)."""
    from scipy.spatial import ConvexHull, QhullError

    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise EnvironmentSpecError(f"polyhedron needs an (N >= 4, 3) array, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise EnvironmentSpecError("polyhedron vertices must be finite")
    try:
        hull = ConvexHull(v)
    except QhullError as exc:
        raise EnvironmentSpecError("polyhedron vertices are coplanar (zero volume)") from exc
    if not hull.volume > 0:
        raise EnvironmentSpecError("polyhedron has zero volume")
    eq = hull.equations                      # rows [n, c] with n . p + c <= 0 inside
    scale = max(1.0, float(np.abs(v).max()))
    key = np.round(np.column_stack([eq[:, :3], eq[:, 3] / scale]), 9)
    _, first = np.unique(key, axis=0, return_index=True)   # merge coplanar triangles
    eq = eq[np.sort(first)]
    hv = v[hull.vertices]
    lo, hi = hv.min(axis=0), hv.max(axis=0)
    is_box = (len(eq) == 6 and np.allclose(np.abs(eq[:, :3]).max(axis=1), 1.0)
              and hv.shape[0] == 8)
    if is_box:
        return box3(*lo, *hi)
    return Polyhedron(eq[:, :3], -eq[:, 3], hv)


def _check_std(value: object, what: str) -> float:
    try:
        std = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise EnvironmentSpecError(f"{what} must be a number, got {value!r}") from exc
    if not (np.isfinite(std) and std > 0):
        raise EnvironmentSpecError(f"{what} must be positive and finite, got {value!r}")
    return std


def _check_poly(geom: object, what: str) -> Polyhedron:
    if not isinstance(geom, Polyhedron):
        raise EnvironmentSpecError(f"{what} must be a Polyhedron (box3 or polyhedron), "
                                   f"got {type(geom).__name__}")
    return geom


class Environment3D:
    """A box-shaped 3-D workspace with convex polyhedral obstacles and sensing regions.

    Parameters
    ----------
    bounds : (3, 2) array_like
        ``[[xmin, xmax], [ymin, ymax], [zmin, zmax]]``; finite with ``min < max``.
    obstacles : sequence of Polyhedron
    regions : sequence of (Polyhedron, float)
        Information-rich regions and the sensing-noise standard deviation inside each.
    default_noise_std : float
        Sensing-noise standard deviation outside all regions.

    The attributes and methods are those of the 2-D
    :class:`~bbt.engine.environment.Environment` with 3-vectors: ``bounds``, ``obstacles``,
    ``regions``, ``default_noise_std``, ``tolerance``, ``robot_radius``, ``workspace``,
    ``convex``, ``obstacle_halfplanes``, ``wall_halfplanes``, :meth:`in_collision`,
    :meth:`path_free`, :meth:`paths_free`, :meth:`clearance`, :meth:`sensing_std`,
    :meth:`sensing_depth`, :meth:`sample_free`, :meth:`for_robot_radius`.
    """

    dim = 3

    def __init__(self, bounds: Sequence[Sequence[float]], obstacles: Sequence[Polyhedron] = (),
                 regions: Sequence[tuple[Polyhedron, float]] = (),
                 default_noise_std: float = 1.0) -> None:
        try:
            bnd = np.array(bounds, dtype=float)
        except (TypeError, ValueError) as exc:
            raise EnvironmentSpecError(
                f"bounds must be [[xmin, xmax], [ymin, ymax], [zmin, zmax]]: {exc}") from exc
        if bnd.shape != (3, 2):
            raise EnvironmentSpecError(f"bounds must have shape (3, 2), got {bnd.shape}")
        if not np.isfinite(bnd).all() or not (bnd[:, 0] < bnd[:, 1]).all():
            raise EnvironmentSpecError(f"bounds must be finite with min < max, got {bnd.tolist()}")
        bnd.setflags(write=False)
        self.bounds = bnd
        self._lo = np.ascontiguousarray(bnd[:, 0])
        self._hi = np.ascontiguousarray(bnd[:, 1])
        self.tolerance = 1e-12 * max(1.0, float(np.max(np.abs(bnd))))
        if isinstance(obstacles, Polyhedron):
            obstacles = (obstacles,)
        self.obstacles: tuple[Polyhedron, ...] = tuple(
            _check_poly(o, f"obstacle {i}") for i, o in enumerate(obstacles))
        regs = []
        for i, item in enumerate(regions):
            try:
                geom, std = item
            except (TypeError, ValueError) as exc:
                raise EnvironmentSpecError(
                    f"region {i} must be a (Polyhedron, noise_std) pair, got {item!r}") from exc
            regs.append((_check_poly(geom, f"region {i}"),
                         _check_std(std, f"region {i} noise_std")))
        self.regions: tuple[tuple[Polyhedron, float], ...] = tuple(regs)
        self.default_noise_std = _check_std(default_noise_std, "default_noise_std")
        self.robot_radius = 0.0
        self.workspace: Environment3D | None = None
        self.convex = tuple(True for _ in self.obstacles)
        self._obs_bbox = (np.array([o.bbox for o in self.obstacles]) if self.obstacles
                          else np.zeros((0, 6)))
        self._box_idx = np.array([i for i, o in enumerate(self.obstacles) if o.is_box], int)
        self._gen_idx = np.array([i for i, o in enumerate(self.obstacles) if not o.is_box], int)
        walls = []
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            walls.append((e[None].copy(), np.array([self._lo[i]])))     # p_i <= lo_i
            walls.append((-e[None], np.array([-self._hi[i]])))          # p_i >= hi_i
        self._wall_halfplanes = tuple(walls)

    def __repr__(self) -> str:
        return (f"Environment3D(bounds={self.bounds.tolist()}, obstacles={len(self.obstacles)}, "
                f"regions={len(self.regions)}, default_noise_std={self.default_noise_std})")

    @property
    def obstacle_boxes(self) -> np.ndarray:
        """(k, 2, 3) ``[[mins], [maxs]]`` of every obstacle's bounding box clipped to the
        bounds (as :attr:`bbt.engine.environment.Environment.obstacle_boxes`)."""
        if not self.obstacles:
            return np.zeros((0, 2, 3))
        bb = np.array([o.bbox for o in self.obstacles], dtype=float).reshape(-1, 2, 3)
        lo = np.clip(bb[:, 0], self.bounds[:, 0], self.bounds[:, 1])
        hi = np.clip(bb[:, 1], self.bounds[:, 0], self.bounds[:, 1])
        return np.stack([lo, hi], axis=1)

    @property
    def obstacle_halfplanes(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Per obstacle ``(a (F, 3), b (F,))``: the obstacle is ``{p : a @ p <= b}``."""
        return tuple((o.a, o.b) for o in self.obstacles)

    @property
    def wall_halfplanes(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The outside of the bounds as six closed half-spaces ``(a (1, 3), b (1,))``:
        ``x <= xmin``, ``x >= xmax``, ``y <= ymin``, ``y >= ymax``, ``z <= zmin``,
        ``z >= zmax``."""
        return self._wall_halfplanes

    def for_robot_radius(self, radius: float) -> Environment3D:
        """The configuration space of a sphere robot of ``radius`` (its centre's map): the
        obstacles' faces pushed out by ``radius`` (:meth:`Polyhedron.grown`, which contains
        the exact Minkowski sum and equals it along faces: conservative only near edges and
        corners) and the bounds shrunk by it.  Regions are not grown.  ``0`` returns self."""
        r = float(radius)
        if not (np.isfinite(r) and r >= 0):
            raise EnvironmentSpecError(f"robot radius must be a finite number >= 0, got {radius}")
        if r == 0:
            return self
        if 2 * r >= float(np.min(self._hi - self._lo)):
            raise EnvironmentSpecError(
                f"a robot of radius {r:g} does not fit inside the bounds {self.bounds.tolist()}")
        env = Environment3D(np.column_stack([self._lo + r, self._hi - r]),
                            [o.grown(r) for o in self.obstacles], self.regions,
                            default_noise_std=self.default_noise_std)
        env.robot_radius = r
        env.workspace = self
        return env

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _as_points(points: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
        p = np.asarray(points, dtype=float)
        if p.ndim == 0 or p.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        return p.reshape(-1, 3), p.shape[:-1]

    def in_collision(self, points: np.ndarray) -> np.ndarray:
        """(...) bool for (..., 3) points: inside or on an obstacle, outside or on the
        bounds, or not finite."""
        p, shape = self._as_points(points)
        out = np.empty(p.shape[0], dtype=bool)
        for s in range(0, p.shape[0], _CHUNK):
            out[s:s + _CHUNK] = self._collide_chunk(p[s:s + _CHUNK])
        return out.reshape(shape)

    def _collide_chunk(self, p: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            hit = ~((p > self._lo) & (p < self._hi)).all(axis=1)
        if not self.obstacles or hit.all():
            return hit
        free = np.flatnonzero(~hit)
        fp = p[free]
        cmin, cmax = fp.min(axis=0), fp.max(axis=0)
        bb = self._obs_bbox
        near = (bb[:, :3] <= cmax).all(axis=1) & (bb[:, 3:] >= cmin).all(axis=1)
        sub = np.zeros(fp.shape[0], dtype=bool)
        boxes = self._box_idx[near[self._box_idx]] if self._box_idx.size else self._box_idx
        if boxes.size:
            bx = bb[boxes]
            inside = ((fp[:, None, :] >= bx[None, :, :3])
                      & (fp[:, None, :] <= bx[None, :, 3:])).all(axis=2)
            sub |= inside.any(axis=1)
        for i in self._gen_idx[near[self._gen_idx]] if self._gen_idx.size else ():
            o = self.obstacles[i]
            cand = np.flatnonzero(~sub & (fp >= o.bbox[:3]).all(axis=1)
                                  & (fp <= o.bbox[3:]).all(axis=1))
            if cand.size:
                sub[cand[o.contains(fp[cand], self.tolerance)]] = True
        hit[free] = sub
        return hit

    def path_free(self, points: np.ndarray) -> bool:
        """Whether the polyline through (K >= 1, 3) ``points`` lies in free space (exact:
        every vertex strictly inside the bounds, no segment meets an obstacle)."""
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            p = p.reshape(1, -1)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
            raise ValueError(f"points must have shape (K >= 1, 3), got {np.shape(points)}")
        return bool(self.paths_free([p])[0])

    def paths_free(self, polylines) -> np.ndarray:
        """:meth:`path_free` for many polylines, vectorised over all their segments."""
        lines = [np.asarray(p, dtype=float) for p in polylines]
        out = np.zeros(len(lines), dtype=bool)
        if not lines:
            return out
        for p in lines:
            if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
                raise ValueError(f"points must have shape (K >= 1, 3), got {p.shape}")
        lens = np.array([p.shape[0] for p in lines])
        first = np.cumsum(lens) - lens
        P = np.concatenate(lines)
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(P).all(axis=1) & ((P > self._lo) & (P < self._hi)).all(axis=1)
        ok = np.logical_and.reduceat(inside, first)
        if not self.obstacles or not ok.any():
            return ok
        g = np.repeat(np.arange(len(lines)), lens)
        # segments (P[j], P[j+1]) within one polyline; a lone point is a zero-length segment
        last = np.zeros(P.shape[0], dtype=bool)
        last[first + lens - 1] = True
        seg0 = np.flatnonzero(~last)
        single = first[lens == 1]
        i0 = np.concatenate([seg0, single])
        i1 = np.concatenate([seg0 + 1, single])
        sel = ok[g[i0]]
        i0, i1 = i0[sel], i1[sel]
        hit = self._segments_hit(P[i0], P[i1])
        blocked = np.zeros(len(lines), dtype=bool)
        blocked[g[i0[hit]]] = True
        return ok & ~blocked

    def _segments_hit(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """(S,) bool: whether segment ``[p0, p1]`` meets any obstacle (Cyrus-Beck)."""
        hit = np.zeros(p0.shape[0], dtype=bool)
        smin, smax = np.minimum(p0, p1), np.maximum(p0, p1)
        d = p1 - p0
        tol = self.tolerance
        for o in self.obstacles:
            cand = np.flatnonzero(~hit & (smin <= o.bbox[3:] + tol).all(axis=1)
                                  & (smax >= o.bbox[:3] - tol).all(axis=1))
            if cand.size == 0:
                continue
            num = o.b[None, :] + tol - p0[cand] @ o.a.T      # (C, F): a.(p0 + t d) <= b
            den = d[cand] @ o.a.T
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            t_lo = np.where(den < 0, t, -np.inf).max(axis=1, initial=0.0)
            t_hi = np.where(den > 0, t, np.inf).min(axis=1, initial=1.0)
            parallel_out = ((den == 0) & (num < 0)).any(axis=1)
            hit[cand[(t_lo <= t_hi) & ~parallel_out]] = True
        return hit

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(...) distance from (..., 3) points to the collision set: to the bounds' faces
        and to the obstacles (exact for boxes, a lower bound for other polyhedra, see the
        module docstring); 0 in collision."""
        p, shape = self._as_points(points)
        d = np.minimum(p - self._lo, self._hi - p).min(axis=1)
        for o in self.obstacles:
            d = np.minimum(d, o.distance(p))
        d = np.where(np.isnan(d), 0.0, d)
        d = np.maximum(d, 0.0)
        d[self.in_collision(p)] = 0.0
        return d.reshape(shape)

    def _noise_regions(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = np.full(p.shape[0], np.inf)
        which = np.full(p.shape[0], -1)
        for r, (geom, s) in enumerate(self.regions):
            better = geom.contains(p, self.tolerance) & (s < std)
            std[better] = s
            which[better] = r
        return std, which

    def sensing_std(self, points: np.ndarray) -> np.ndarray:
        """(...) sensing-noise standard deviation: the smallest ``noise_std`` among the
        regions containing the point (boundary included), else ``default_noise_std``."""
        p, shape = self._as_points(points)
        std, _ = self._noise_regions(p)
        std[np.isinf(std)] = self.default_noise_std
        return std.reshape(shape)

    def sensing_depth(self, points: np.ndarray) -> np.ndarray:
        """(...) distance to the boundary of the region that sets the point's noise (0
        outside every region)."""
        p, shape = self._as_points(points)
        _, which = self._noise_regions(p)
        depth = np.zeros(p.shape[0])
        for r, (geom, _) in enumerate(self.regions):
            sel = which == r
            if sel.any():
                depth[sel] = np.maximum(geom.depth(p[sel]), 0.0)
        return depth.reshape(shape)

    def sample_free(self, n: int, rng: np.random.Generator, max_rounds: int = 1000) -> np.ndarray:
        """``n`` points drawn uniformly from the free space (rejection sampling)."""
        out: list[np.ndarray] = []
        have = 0
        for _ in range(max_rounds):
            if have >= n:
                break
            cand = rng.uniform(self._lo, self._hi, size=(max(2 * (n - have), 16), 3))
            cand = cand[~self.in_collision(cand)]
            out.append(cand)
            have += cand.shape[0]
        else:
            if have < n:
                raise RuntimeError("could not sample enough free points; is the space blocked?")
        if not out:
            return np.zeros((0, 3))
        return np.concatenate(out)[:n]
