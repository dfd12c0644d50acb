"""The 2-D workspace: bounds, obstacles and information-rich sensing regions (shapely 2).

The collision set is the union of the obstacles and of the *outside* of the bounds box:
leaving the workspace counts as a collision everywhere.  All closed sets: a point on an
obstacle's boundary or on the bounds' boundary is in collision.

Collision queries are vectorised.  Convex obstacles are tested in numpy through their
half-plane description ``{p : a_j . p <= b_j for all faces j}`` (axis-aligned boxes with four
plain comparisons), non-convex ones with :func:`shapely.intersects_xy` on prepared
geometries.  Points are processed in chunks, and an obstacle is only tested against a chunk
whose bounding box meets the obstacle's, so spatially coherent inputs (Monte Carlo samples
ordered step by step along a trajectory) only pay for the obstacles they come near.

The half-plane test accepts a tiny absolute slack :attr:`Environment.tolerance` (``1e-12``
times the workspace scale) so that points on a slanted face, for which the rounded value of
``a_j . p`` may exceed ``b_j`` by a few ulps, are still reported in collision (boundary counts
as inside).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import accumulate

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from bbt.engine import kernels as _kernels
from bbt.engine.geometry import convex_halfplanes

__all__ = [
    "Environment",
    "EnvironmentSpecError",
    "box",
    "polygon",
]

_CHUNK = 16384


class EnvironmentSpecError(ValueError):
    """An invalid environment specification (bounds, polygons or noise levels)."""


def box(xmin: float, ymin: float, xmax: float, ymax: float) -> Polygon:
    """Axis-aligned rectangle ``[xmin, xmax] x [ymin, ymax]`` as a shapely Polygon."""
    if not (np.isfinite([xmin, ymin, xmax, ymax]).all() and xmin < xmax and ymin < ymax):
        raise EnvironmentSpecError(
            f"box needs finite xmin < xmax and ymin < ymax, got ({xmin}, {ymin}, {xmax}, {ymax})"
        )
    return shapely.box(float(xmin), float(ymin), float(xmax), float(ymax))


def polygon(points: Iterable[Sequence[float]]) -> Polygon:
    """Simple polygon through ``points`` (an (N, 2) sequence of vertices, N >= 3, unclosed
    or closed)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise EnvironmentSpecError(f"polygon needs an (N >= 3, 2) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise EnvironmentSpecError("polygon vertices must be finite")
    return Polygon(pts)


def _is_convex(poly: Polygon) -> bool:
    """Exact convexity test of a valid polygon: no holes and all turns of the same sign."""
    if len(poly.interiors) > 0:
        return False
    ring = np.asarray(poly.exterior.coords, dtype=float)[:-1]
    # Drop repeated vertices.
    keep = np.any(ring != np.roll(ring, 1, axis=0), axis=1)
    ring = ring[keep]
    if ring.shape[0] < 3:
        return False
    e = np.roll(ring, -1, axis=0) - ring
    e_next = np.roll(e, -1, axis=0)
    cross = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
    return bool(np.all(cross >= 0) or np.all(cross <= 0))


def _check_polygon(geom: object, what: str) -> Polygon:
    if not isinstance(geom, Polygon):
        raise EnvironmentSpecError(f"{what} must be a shapely Polygon, got {type(geom).__name__}")
    if geom.is_empty:
        raise EnvironmentSpecError(f"{what} is empty")
    if not geom.is_valid:
        raise EnvironmentSpecError(
            f"{what} is not a valid polygon: {shapely.is_valid_reason(geom)}"
        )
    if not geom.area > 0:
        raise EnvironmentSpecError(f"{what} has zero area")
    if not np.isfinite(geom.bounds).all():
        raise EnvironmentSpecError(f"{what} has non-finite coordinates")
    return geom


def _check_std(value: object, what: str) -> float:
    try:
        std = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise EnvironmentSpecError(f"{what} must be a number, got {value!r}") from exc
    if not (np.isfinite(std) and std > 0):
        raise EnvironmentSpecError(f"{what} must be positive and finite, got {value!r}")
    return std


class Environment:
    """A rectangular 2-D workspace with polygonal obstacles and sensing regions.

    Parameters
    ----------
    bounds : (2, 2) array_like
        ``[[xmin, xmax], [ymin, ymax]]``; finite with ``min < max``.  The outside of this box
        is part of the collision set.
    obstacles : sequence of shapely.Polygon
        Obstacles (convex or not, holes allowed); valid, non-empty.
    regions : sequence of (shapely.Polygon, float)
        Information-rich regions and the sensing-noise standard deviation inside each.
    default_noise_std : float
        Sensing-noise standard deviation outside all regions.

    Attributes
    ----------
    bounds : (2, 2) ndarray
    obstacles : tuple of Polygon
    regions : tuple of (Polygon, float)
    default_noise_std : float
    convex : tuple of bool
        Whether each obstacle is convex (tested with half-planes) or not (tested by shapely).
    tolerance : float
        Absolute slack of the half-plane collision test.

    Raises
    ------
    EnvironmentSpecError
        On invalid bounds, polygons or noise levels.
    """

    def __init__(
        self,
        bounds: Sequence[Sequence[float]],
        obstacles: Sequence[Polygon] = (),
        regions: Sequence[tuple[Polygon, float]] = (),
        default_noise_std: float = 1.0,
    ) -> None:
        try:
            bnd = np.array(bounds, dtype=float)
        except (TypeError, ValueError) as exc:
            raise EnvironmentSpecError(
                f"bounds must be [[xmin, xmax], [ymin, ymax]]: {exc}"
            ) from exc
        if bnd.shape != (2, 2):
            raise EnvironmentSpecError(f"bounds must have shape (2, 2), got {bnd.shape}")
        if not np.isfinite(bnd).all() or not (bnd[:, 0] < bnd[:, 1]).all():
            raise EnvironmentSpecError(f"bounds must be finite with min < max, got {bnd.tolist()}")
        bnd.setflags(write=False)
        self.bounds = bnd
        (self._xmin, self._xmax), (self._ymin, self._ymax) = bnd.tolist()
        scale = float(np.max(np.abs(bnd)))
        self.tolerance = 1e-12 * max(1.0, scale)

        if isinstance(obstacles, Polygon):
            obstacles = (obstacles,)
        self.obstacles: tuple[Polygon, ...] = tuple(
            _check_polygon(o, f"obstacle {i}") for i, o in enumerate(obstacles)
        )
        regs = []
        for i, item in enumerate(regions):
            try:
                geom, std = item
            except (TypeError, ValueError) as exc:
                raise EnvironmentSpecError(
                    f"region {i} must be a (Polygon, noise_std) pair, got {item!r}"
                ) from exc
            regs.append(
                (_check_polygon(geom, f"region {i}"), _check_std(std, f"region {i} noise_std"))
            )
        self.regions: tuple[tuple[Polygon, float], ...] = tuple(regs)
        self.default_noise_std = _check_std(default_noise_std, "default_noise_std")
        #: the robot's disc radius and the workspace map, when this is the configuration
        #: space of a robot with a size (see :meth:`for_robot_radius`)
        self.robot_radius = 0.0
        self.workspace: Environment | None = None

        self._build()

    def for_robot_radius(self, radius: float) -> Environment:
        """The configuration space of a disc robot of ``radius`` (its centre's map).

        The disc meets an obstacle exactly when its centre lies in the obstacle grown by
        ``radius`` (the Minkowski sum), and stays inside the bounds when its centre stays
        ``radius`` inside them.  Obstacles are grown with mitred corners (shapely's
        ``buffer(radius, join_style="mitre")``): a box stays a box (and keeps the compiled
        box paths), and every grown polygon contains the exact Minkowski sum, so collision
        tests, clearances and both chance evaluators are exact along faces and conservative
        only near convex corners.  Information regions are not grown (the sensor sits at
        the centre).  ``radius = 0`` returns ``self``.
        """
        r = float(radius)
        if not (np.isfinite(r) and r >= 0):
            raise EnvironmentSpecError(f"robot radius must be a finite number >= 0, got {radius}")
        if r == 0:
            return self
        (x0, x1), (y0, y1) = self.bounds.tolist()
        if 2 * r >= min(x1 - x0, y1 - y0):
            raise EnvironmentSpecError(
                f"a robot of radius {r:g} does not fit inside the bounds {self.bounds.tolist()}")
        grown = [o.buffer(r, join_style="mitre") for o in self.obstacles]
        env = Environment([[x0 + r, x1 - r], [y0 + r, y1 - r]], grown, self.regions,
                          default_noise_std=self.default_noise_std)
        env.robot_radius = r
        env.workspace = self
        return env

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        obs = self.obstacles
        self.convex = tuple(_is_convex(o) for o in obs)
        self._obstacle_halfplanes = tuple(convex_halfplanes(o) for o in obs)
        for a, b in self._obstacle_halfplanes:
            a.setflags(write=False)
            b.setflags(write=False)
        self._wall_halfplanes = tuple(
            (np.array([n], dtype=float), np.array([off], dtype=float))
            for n, off in (
                ((1.0, 0.0), self._xmin),  # x <= xmin
                ((-1.0, 0.0), -self._xmax),  # x >= xmax
                ((0.0, 1.0), self._ymin),  # y <= ymin
                ((0.0, -1.0), -self._ymax),  # y >= ymax
            )
        )
        for a, b in self._wall_halfplanes:
            a.setflags(write=False)
            b.setflags(write=False)

        is_box = [c and o.equals(o.envelope) for c, o in zip(self.convex, obs, strict=True)]
        self._obs_bbox = np.array([o.bounds for o in obs], dtype=float) if obs else np.zeros((0, 4))
        self._box_idx = np.flatnonzero(is_box)
        self._gen_idx = np.array(
            [i for i, (c, bx) in enumerate(zip(self.convex, is_box, strict=True)) if c and not bx],
            dtype=int,
        )
        self._ncv_idx = np.array([i for i, c in enumerate(self.convex) if not c], dtype=int)
        # General convex obstacles: stacked faces and per-obstacle face offsets.
        if self._gen_idx.size:
            faces = [self._obstacle_halfplanes[i] for i in self._gen_idx]
            self._gen_a = np.concatenate([f[0] for f in faces])
            self._gen_b = np.concatenate([f[1] for f in faces])
            self._gen_start = np.cumsum([0] + [len(f[1]) for f in faces])
        for i in self._ncv_idx:
            shapely.prepare(obs[i])
        for geom, _ in self.regions:
            shapely.prepare(geom)

        self._union = shapely.union_all(obs) if obs else None
        if self._union is not None:
            shapely.prepare(self._union)
        self._tree = shapely.STRtree(list(obs)) if obs else None

    # ------------------------------------------------------------------ properties
    @property
    def obstacle_boxes(self) -> np.ndarray:
        """(k, 2, 2) ``[[mins], [maxs]]`` of every obstacle's bounding box clipped to the
        bounds (a box of zero extent where an obstacle lies outside them)."""
        if not self.obstacles:
            return np.zeros((0, 2, 2))
        bb = self._obs_bbox.reshape(-1, 2, 2)
        lo = np.clip(bb[:, 0], self.bounds[:, 0], self.bounds[:, 1])
        hi = np.clip(bb[:, 1], self.bounds[:, 0], self.bounds[:, 1])
        return np.stack([lo, hi], axis=1)

    @property
    def obstacle_halfplanes(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Per obstacle, ``(a, b)`` with ``a`` (F, 2) unit outward normals and ``b`` (F,):
        the convex hull of the obstacle is ``{p : a @ p <= b}`` (exact for convex ones)."""
        return self._obstacle_halfplanes

    @property
    def wall_halfplanes(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The outside of the bounds as four closed half-planes, each ``(a (1, 2), b (1,))``:
        ``x <= xmin``, ``x >= xmax``, ``y <= ymin``, ``y >= ymax``."""
        return self._wall_halfplanes

    def __repr__(self) -> str:
        return (
            f"Environment(bounds={self.bounds.tolist()}, obstacles={len(self.obstacles)}, "
            f"regions={len(self.regions)}, default_noise_std={self.default_noise_std})"
        )

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _as_points(points: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
        p = np.asarray(points, dtype=float)
        if p.ndim == 0 or p.shape[-1] != 2:
            raise ValueError(f"points must have shape (..., 2), got {p.shape}")
        return p.reshape(-1, 2), p.shape[:-1]

    def in_collision(self, points: np.ndarray) -> np.ndarray:
        """Whether each point is in collision (inside an obstacle or not strictly inside the
        bounds).

        Parameters
        ----------
        points : (..., 2) array_like

        Returns
        -------
        (...) bool ndarray
            True inside or on the boundary of any obstacle, outside or on the bounds, or for
            non-finite points.
        """
        p, shape = self._as_points(points)
        n = p.shape[0]
        out = np.empty(n, dtype=bool)
        for s in range(0, n, _CHUNK):
            out[s : s + _CHUNK] = self._collide_chunk(p[s : s + _CHUNK])
        return out.reshape(shape)

    def _collide_chunk(self, p: np.ndarray) -> np.ndarray:
        x = p[:, 0]
        y = p[:, 1]
        hit = ~((x > self._xmin) & (x < self._xmax) & (y > self._ymin) & (y < self._ymax))
        if not self.obstacles:
            return hit
        free = ~hit
        all_free = bool(free.all())
        if all_free:
            fx, fy = x, y
        elif free.any():
            fx, fy = x[free], y[free]
        else:
            return hit
        cx0, cx1, cy0, cy1 = fx.min(), fx.max(), fy.min(), fy.max()
        bb = self._obs_bbox
        near = (bb[:, 0] <= cx1) & (bb[:, 2] >= cx0) & (bb[:, 1] <= cy1) & (bb[:, 3] >= cy0)
        if not near.any():
            return hit
        sub = np.zeros(fx.shape[0], dtype=bool)

        boxes = self._box_idx[near[self._box_idx]]
        if boxes.size:
            bx = bb[boxes]
            inside = (
                (fx[:, None] >= bx[:, 0])
                & (fx[:, None] <= bx[:, 2])
                & (fy[:, None] >= bx[:, 1])
                & (fy[:, None] <= bx[:, 3])
            )
            sub |= inside.any(axis=1)

        gens = np.flatnonzero(near[self._gen_idx]) if self._gen_idx.size else ()
        for k in gens:
            i = self._gen_idx[k]
            x0, y0, x1, y1 = bb[i]
            cand = np.flatnonzero(~sub & (fx >= x0) & (fx <= x1) & (fy >= y0) & (fy <= y1))
            if cand.size == 0:
                continue
            lo, hi = self._gen_start[k], self._gen_start[k + 1]
            a, b = self._gen_a[lo:hi], self._gen_b[lo:hi]
            val = fx[cand, None] * a[:, 0] + fy[cand, None] * a[:, 1] - b
            sub[cand[(val <= self.tolerance).all(axis=1)]] = True

        for i in self._ncv_idx[near[self._ncv_idx]] if self._ncv_idx.size else ():
            x0, y0, x1, y1 = bb[i]
            cand = np.flatnonzero(~sub & (fx >= x0) & (fx <= x1) & (fy >= y0) & (fy <= y1))
            if cand.size == 0:
                continue
            sub[cand[shapely.intersects_xy(self.obstacles[i], fx[cand], fy[cand])]] = True

        if all_free:
            return sub
        hit[free] = sub
        return hit

    def path_free(self, points: np.ndarray) -> bool:
        """Whether the polyline through ``points`` lies entirely in free space.

        Exact segment test: the shapely LineString must not intersect (touching counts) any
        obstacle and every vertex must be strictly inside the bounds (the box is convex, so
        the segments then are too).

        Parameters
        ----------
        points : (K, 2) array_like
            Polyline vertices, ``K >= 1`` (a single point is tested as a point).

        Returns
        -------
        bool
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            p = p.reshape(1, -1)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise ValueError(f"points must have shape (K >= 1, 2), got {np.shape(points)}")
        if not np.isfinite(p).all():
            return False
        x, y = p[:, 0], p[:, 1]
        if not ((x > self._xmin) & (x < self._xmax) & (y > self._ymin) & (y < self._ymax)).all():
            return False
        if self._union is None:
            return True
        # Remove consecutive duplicates; a lone point is tested as a point.
        keep = np.ones(p.shape[0], dtype=bool)
        keep[1:] = np.any(p[1:] != p[:-1], axis=1)
        p = p[keep]
        if p.shape[0] == 1:
            return not bool(shapely.intersects_xy(self._union, p[0, 0], p[0, 1]))
        return not bool(self._union.intersects(LineString(p)))

    def paths_free(self, polylines) -> np.ndarray:
        """:meth:`path_free` for many polylines in vectorised calls.

        Parameters
        ----------
        polylines : sequence of (K_i, 2) array_like, each ``K_i >= 1``

        Returns
        -------
        (len(polylines),) bool ndarray
        """
        lines = [np.asarray(p, dtype=float) for p in polylines]
        if not lines:
            return np.zeros(0, dtype=bool)
        for p in lines:
            if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
                raise ValueError(f"points must have shape (K >= 1, 2), got {p.shape}")
        # (index sums of a few dozen polylines: Python's are faster than NumPy's here)
        lens = [p.shape[0] for p in lines]
        ends = list(accumulate(lens))
        first = np.array([e - k for e, k in zip(ends, lens, strict=True)], dtype=np.int64)
        P = lines[0] if len(lines) == 1 else np.concatenate(lines)
        x, y = P[:, 0], P[:, 1]
        # (comparisons with NaN are False and do not warn)
        inside = (np.isfinite(P).all(axis=1) & (x > self._xmin) & (x < self._xmax)
                  & (y > self._ymin) & (y < self._ymax))
        ok = np.logical_and.reduceat(inside, first)
        if self._union is None:
            return ok
        hit = _kernels.polylines_hit_boxes(self, P, first, np.array(ends, dtype=np.int64))
        if hit is not None:
            return ok & ~hit
        cand = np.flatnonzero(ok)
        if cand.size == 0:
            return ok
        g = np.repeat(np.arange(len(lines)), lens)
        sel = ok[g]
        P, g = P[sel], g[sel]
        # Remove consecutive duplicates within each polyline; a lone point is a point.
        keep = np.ones(P.shape[0], dtype=bool)
        keep[1:] = (g[1:] != g[:-1]) | np.any(P[1:] != P[:-1], axis=1)
        P, g = P[keep], g[keep]
        counts = np.bincount(g, minlength=len(lines))[cand]
        single = cand[counts == 1]
        multi = cand[counts > 1]
        hit = np.zeros(len(lines), dtype=bool)
        if single.size:
            m = np.isin(g, single)
            hit[g[m]] = shapely.intersects_xy(self._union, P[m, 0], P[m, 1])
        if multi.size:
            m = np.isin(g, multi)
            ids, dense = np.unique(g[m], return_inverse=True)
            geoms = shapely.linestrings(P[m], indices=dense)
            hit[ids] = shapely.intersects(self._union, geoms)
        return ok & ~hit

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance from each point to the collision set.

        The distance to the nearest obstacle or to the bounds' boundary, whichever is
        smaller; 0 for points in collision.

        Parameters
        ----------
        points : (..., 2) array_like

        Returns
        -------
        (...) float ndarray
        """
        p, shape = self._as_points(points)
        fast = _kernels.box_clearance(self, p)
        if fast is not None:
            return fast.reshape(shape)
        x, y = p[:, 0], p[:, 1]
        d = np.minimum(
            np.minimum(x - self._xmin, self._xmax - x), np.minimum(y - self._ymin, self._ymax - y)
        )
        if self._tree is not None and p.shape[0]:
            finite = np.isfinite(p).all(axis=1)
            idx = np.flatnonzero(finite)
            if idx.size:
                (inp, _), dist = self._tree.query_nearest(
                    shapely.points(p[idx]), all_matches=False, return_distance=True
                )
                dobs = np.full(idx.size, np.inf)
                dobs[inp] = dist
                d[idx] = np.minimum(d[idx], dobs)
        d = np.where(np.isnan(d), 0.0, d)
        d = np.maximum(d, 0.0)
        d[self.in_collision(p)] = 0.0
        return d.reshape(shape)

    def sensing_std(self, points: np.ndarray) -> np.ndarray:
        """Sensing-noise standard deviation at each point.

        The smallest ``noise_std`` among the regions containing the point (boundary
        included), else ``default_noise_std``.

        Parameters
        ----------
        points : (..., 2) array_like

        Returns
        -------
        (...) float ndarray
        """
        p, shape = self._as_points(points)
        std, _ = self._noise_regions(p)
        std[np.isinf(std)] = self.default_noise_std
        return std.reshape(shape)

    def sensing_depth(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the boundary of the region that sets its sensing noise
        (the smallest-noise region containing it); 0 for points outside every region.

        Used by the conservative sensing model of the belief propagation: the precise
        sensing of a region is only assumed where the robot is inside it with high
        probability (see :mod:`bbt.engine.propagation`).
        """
        p, shape = self._as_points(points)
        _, which = self._noise_regions(p)
        depth = np.zeros(p.shape[0])
        for r, (geom, _) in enumerate(self.regions):
            sel = which == r
            if sel.any():
                depth[sel] = shapely.distance(geom.exterior, shapely.points(p[sel]))
        return depth.reshape(shape)

    def _noise_regions(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For (N, 2) points: the smallest ``noise_std`` among the regions containing each
        (boundary included; ``inf`` where none does) and the index of the first region with
        that noise (``-1`` where none)."""
        std = np.full(p.shape[0], np.inf)
        which = np.full(p.shape[0], -1)
        for r, (geom, s) in enumerate(self.regions):
            better = shapely.intersects_xy(geom, p[:, 0], p[:, 1]) & (s < std)
            std[better] = s
            which[better] = r
        return std, which

    def sample_free(self, n: int, rng: np.random.Generator, max_rounds: int = 1000) -> np.ndarray:
        """``n`` points drawn uniformly from the free space (rejection sampling).

        Parameters
        ----------
        n : int
        rng : numpy.random.Generator
        max_rounds : int
            Give up (RuntimeError) after this many batches.

        Returns
        -------
        (n, 2) ndarray
        """
        out: list[np.ndarray] = []
        have = 0
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        for _ in range(max_rounds):
            if have >= n:
                break
            cand = rng.uniform(lo, hi, size=(max(2 * (n - have), 16), 2))
            cand = cand[~self.in_collision(cand)]
            out.append(cand)
            have += cand.shape[0]
        else:
            if have < n:
                raise RuntimeError("could not sample enough free points; is the space blocked?")
        if not out:
            return np.zeros((0, 2))
        return np.concatenate(out)[:n]
