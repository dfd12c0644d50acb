r"""Robot footprints: a polygon in the body frame, placed by the state's position and heading.

A :class:`Footprint` is a simple polygon given in the body frame (its origin is the model's
reference point, the state's position; its x axis points along the heading).  At a pose
``(x, y, th)`` it occupies ``{(x, y) + Rot(th) b : b in footprint}``.

:class:`FootprintEnvironment` is the map such a robot plans in.  Queries with *poses*
(``(..., 3)`` arrays ``x, y, th``) are exact for the footprint: a pose collides when the
placed polygon meets an obstacle (touching counts) or is not strictly inside the bounds.
Queries with bare positions (``(..., 2)``, no heading) answer for every heading at once,
that is for the footprint's circumscribed disc about the reference point (radius
:attr:`Footprint.radius`): the inherited :class:`~bbt.engine.environment.Environment` is the
configuration space of that disc (:meth:`Environment.for_robot_radius`, mitred, so it
contains the exact Minkowski sum).  The analytic chance bound (``gaussian_bound``) therefore
sees the circumscribed disc -- conservative -- while the Monte Carlo evaluator places the
footprint at every draw, heading included (:func:`bbt.plugins.chance`).

Collision tests are vectorised in NumPy: a convex footprint against a convex obstacle (boxes
and convex polygons, through their half-planes) by the separating-axis theorem -- two convex
polygons are disjoint exactly when the face normals of one of them separate them, so it is
enough to test the obstacle's outward normals against the placed footprint's vertices and
the placed footprint's outward normals against the obstacle's vertices; shapely serves the
non-convex footprints and obstacles.  Every obstacle is tested only against the poses whose
placed footprint's bounding box meets the obstacle's.

Nominal paths (:meth:`FootprintEnvironment.paths_free` with poses) are checked with the
footprint *swept* between consecutive nominal states, conservatively: between two steps the
reference point is taken to move on the straight segment and the heading to turn at a
constant rate the shorter way (as the point robot's polyline check takes the segments between
steps), and every body point then stays within ``R (1 - cos(dth / 2))`` of the chord between
its two placements (``R`` the circumscribed radius, ``dth`` the heading change), so the
region swept over the step lies in the convex hull of the two placed footprints grown by
that distance.  That hull (exact for a convex footprint that only translates) is what is
tested.  Clearances (the Monte Carlo evaluator's exact skip) are the reference point's
distance to the collision set minus ``R``: no placed footprint comes closer.
"""

from __future__ import annotations

import numpy as np
import shapely

from bbt.engine import kernels as _kernels
from bbt.engine.environment import Environment, EnvironmentSpecError
from bbt.engine.geometry import wrap_angle

__all__ = ["Footprint", "FootprintEnvironment", "collision_coords"]

_CHUNK = 8192


class Footprint:
    """A simple polygon in the body frame and the index of the heading state.

    Parameters
    ----------
    vertices : (V, 2) array_like
        The polygon's vertices in the body frame (V >= 3; closed or not; either orientation).
        Must be finite, simple (no self-intersections) and of positive area.
    heading : int
        The index of the heading state that rotates it.

    Attributes
    ----------
    vertices : (V, 2) ndarray
        Counter-clockwise, without the closing vertex.
    radius : float
        Circumscribed radius about the reference point: ``max ||v||``.
    min_width : float
        The polygon's least width over all directions (that of its convex hull, attained
        across one of the hull's edges): the narrowest gap it passes facing through it.
    convex : bool
    polygon : shapely.Polygon
        The body-frame polygon.
    """

    def __init__(self, vertices, heading: int) -> None:
        try:
            v = np.asarray(vertices, dtype=float)
        except (TypeError, ValueError) as exc:
            raise EnvironmentSpecError(f"footprint must be a list of [x, y] vertices: {exc}") \
                from None
        if v.ndim != 2 or v.shape[1] != 2:
            raise EnvironmentSpecError(
                f"footprint must be a list of [x, y] vertices, got shape {v.shape}")
        if not np.isfinite(v).all():
            raise EnvironmentSpecError("footprint vertices must be finite")
        if v.shape[0] >= 2 and np.array_equal(v[0], v[-1]):
            v = v[:-1]
        if v.shape[0] < 3:
            raise EnvironmentSpecError(
                f"footprint needs at least 3 distinct vertices, got {v.shape[0]}")
        poly = shapely.Polygon(v)
        if not poly.is_valid:
            raise EnvironmentSpecError(
                f"footprint is not a simple polygon: {shapely.is_valid_reason(poly)}")
        if not poly.area > 0:
            raise EnvironmentSpecError("footprint has zero area")
        poly = shapely.orient_polygons(poly, exterior_cw=False)
        ring = np.asarray(poly.exterior.coords, dtype=float)[:-1]
        keep = np.any(ring != np.roll(ring, 1, axis=0), axis=1)
        ring = np.ascontiguousarray(ring[keep])
        ring.setflags(write=False)
        if int(heading) != heading or heading < 0:
            raise EnvironmentSpecError(f"heading index must be an integer >= 0, got {heading}")
        self.heading = int(heading)
        self.vertices = ring
        self.polygon = poly
        self.radius = float(np.max(np.hypot(ring[:, 0], ring[:, 1])))
        hull = np.asarray(poly.convex_hull.exterior.coords, dtype=float)
        he = np.diff(hull, axis=0)
        hn = np.column_stack([he[:, 1], -he[:, 0]]) / np.hypot(he[:, 0], he[:, 1])[:, None]
        proj = hull[:-1] @ hn.T
        self.min_width = float(np.min(proj.max(axis=0) - proj.min(axis=0)))
        e = np.roll(ring, -1, axis=0) - ring
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        self.convex = bool(np.all(cross >= -1e-12 * max(self.radius, 1.0) ** 2))
        length = np.hypot(e[:, 0], e[:, 1])
        ok = length > 0
        # outward normals of the CCW ring and the offsets n . v of its edges (body frame)
        self._normals = np.column_stack([e[ok, 1], -e[ok, 0]]) / length[ok, None]
        self._offsets = np.einsum("ij,ij->i", self._normals, ring[ok])

    def __repr__(self) -> str:
        return (f"Footprint({self.vertices.tolist()}, heading={self.heading}, "
                f"radius={self.radius:.4g})")

    def place(self, poses: np.ndarray) -> np.ndarray:
        """(N, V, 2) vertices of the footprint placed at (N, 3) poses ``x, y, th``."""
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        bx, by = self.vertices[:, 0], self.vertices[:, 1]
        out = np.empty((p.shape[0], bx.size, 2))
        out[:, :, 0] = p[:, 0, None] + c[:, None] * bx - s[:, None] * by
        out[:, :, 1] = p[:, 1, None] + s[:, None] * bx + c[:, None] * by
        return out

    def polygons(self, poses: np.ndarray) -> np.ndarray:
        """The placed footprints as an array of shapely polygons."""
        return shapely.polygons(self.place(poses))


def collision_coords(model, environment) -> list[int]:
    """The state indices a collision test needs: the model's position, and the heading when
    the environment is a :class:`FootprintEnvironment` (the chance constraint's marginal)."""
    fp = getattr(environment, "footprint", None)
    return list(model.position) + ([fp.heading] if fp is not None else [])


class FootprintEnvironment(Environment):
    """The map of a robot with a polygonal footprint (see the module docstring).

    Built from the workspace map with :meth:`from_workspace`; :attr:`workspace` is that map,
    :attr:`footprint` the footprint.  The inherited geometry (bounds, obstacles, half-planes)
    is the configuration space of the circumscribed disc.
    """

    footprint: Footprint

    @classmethod
    def from_workspace(cls, workspace: Environment, footprint: Footprint
                       ) -> FootprintEnvironment:
        if not isinstance(footprint, Footprint):
            raise EnvironmentSpecError("footprint must be a Footprint")
        if workspace.workspace is not None:
            raise EnvironmentSpecError("a footprint needs the workspace map, not a "
                                       "configuration space")
        try:
            disc = workspace.for_robot_radius(footprint.radius)
            fits = True
        except EnvironmentSpecError:
            # a long robot in a narrow map: its circumscribed disc fits nowhere, so every
            # heading-free query collides (the analytic bound refuses such a map)
            disc, fits = workspace, False
        env = cls(disc.bounds, disc.obstacles, disc.regions,
                  default_noise_std=disc.default_noise_std)
        #: whether the circumscribed disc fits inside the bounds somewhere
        env.disc_fits = fits
        env.workspace = workspace
        env.footprint = footprint
        # the disc's radius is not the robot's: plots and messages speak of the footprint
        env.robot_radius = 0.0
        env.circumscribed_radius = footprint.radius
        return env

    def __repr__(self) -> str:
        return f"FootprintEnvironment({self.workspace!r}, {self.footprint!r})"

    # ------------------------------------------------------------------ pose queries
    @staticmethod
    def _is_pose(points) -> bool:
        return np.shape(points)[-1:] == (3,)

    def in_collision(self, points: np.ndarray) -> np.ndarray:
        """Poses ``(..., 3)``: whether the placed footprint meets an obstacle or is not
        strictly inside the bounds (exact).  Positions ``(..., 2)``: whether the footprint
        collides at some heading, by its circumscribed disc (conservative)."""
        if not self._is_pose(points):
            if not self.disc_fits:
                return np.ones(self._as_points(points)[1], dtype=bool)
            return super().in_collision(points)
        p = np.asarray(points, dtype=float)
        flat = p.reshape(-1, 3)
        out = np.empty(flat.shape[0], dtype=bool)
        for s in range(0, flat.shape[0], _CHUNK):
            out[s:s + _CHUNK] = footprints_collide(self.workspace, self.footprint,
                                                   flat[s:s + _CHUNK])
        return out.reshape(p.shape[:-1])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """A lower bound of the distance from the placed footprint (any heading) to the
        collision set: the reference point's clearance in the workspace minus the
        circumscribed radius, at least 0.  Accepts poses or positions."""
        p = np.asarray(points, dtype=float)
        if self._is_pose(p):
            p = p[..., :2]
        return np.maximum(self.workspace.clearance(p) - self.footprint.radius, 0.0)

    def path_free(self, points: np.ndarray) -> bool:
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            p = p.reshape(1, -1)
        return bool(self.paths_free([p])[0])

    def paths_free(self, polylines) -> np.ndarray:
        """Poses ``(K_i, 3)``: whether the footprint swept along each polyline of poses stays
        free (conservative, see the module docstring).  Positions: the circumscribed disc."""
        lines = [np.asarray(p, dtype=float) for p in polylines]
        if not lines or not all(self._is_pose(p) for p in lines):
            if not self.disc_fits:
                return np.zeros(len(lines), dtype=bool)
            return super().paths_free(lines)
        for p in lines:
            if p.ndim != 2 or p.shape[0] < 1:
                raise ValueError(f"poses must have shape (K >= 1, 3), got {p.shape}")
        return swept_free(self.workspace, self.footprint, lines)


# ---------------------------------------------------------------------- the tests
def _sat_hit(V: np.ndarray, poses: np.ndarray, fp: Footprint, a: np.ndarray, b: np.ndarray,
             W: np.ndarray, tol: float) -> np.ndarray:
    """Separating-axis test of placed convex footprints (vertices ``V`` (C, V, 2) at ``poses``
    (C, 3)) against one convex obstacle ``{p : a p <= b}`` with vertices ``W`` (M, 2): True
    where no axis separates them by more than ``tol`` (closed sets: touching collides)."""
    # obstacle faces: the footprint lies beyond face j when all its vertices do
    proj = V @ a.T                                           # (C, V, F)
    sep = (proj.min(axis=1) - b > tol).any(axis=1)
    # footprint faces, rotated: n(th) = Rot(th) n_e, offset n_e . v_e + n(th) . centre
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    nb = fp._normals
    nx = c[:, None] * nb[:, 0] - s[:, None] * nb[:, 1]         # (C, E)
    ny = s[:, None] * nb[:, 0] + c[:, None] * nb[:, 1]
    off = fp._offsets + nx * poses[:, 0, None] + ny * poses[:, 1, None]
    wproj = nx[:, :, None] * W[:, 0] + ny[:, :, None] * W[:, 1]   # (C, E, M)
    sep |= (wproj.min(axis=2) - off > tol).any(axis=1)
    return ~sep


def _obstacle_vertices(env: Environment) -> list[np.ndarray]:
    got = getattr(env, "_footprint_obstacle_vertices", None)
    if got is None:
        got = [np.ascontiguousarray(np.asarray(o.convex_hull.exterior.coords, float)[:-1])
               for o in env.obstacles]
        env._footprint_obstacle_vertices = got
    return got


# ---------------------------------------------------------------------- compiled twins
def _place(px, py, c, s, bx, by, vx, vy, xmin, xmax, ymin, ymax):  # pragma: no cover
    """Place the footprint's vertices at ``(px, py)`` with heading ``(cos, sin) = (c, s)``
    into ``vx, vy``.  Returns their bounding box ``lo_x, hi_x, lo_y, hi_y``, the least
    distance of a vertex to a side of the bounds, and whether every vertex is strictly
    inside them."""
    lo_x = np.inf
    hi_x = -np.inf
    lo_y = np.inf
    hi_y = -np.inf
    wall = np.inf
    inside = True
    for j in range(bx.shape[0]):
        x = px + c * bx[j] - s * by[j]
        y = py + s * bx[j] + c * by[j]
        inside = inside and (x > xmin and x < xmax and y > ymin and y < ymax)
        vx[j] = x
        vy[j] = y
        wall = min(wall, x - xmin, xmax - x, y - ymin, ymax - y)
        lo_x = min(lo_x, x)
        hi_x = max(hi_x, x)
        lo_y = min(lo_y, y)
        hi_y = max(hi_y, y)
    return lo_x, hi_x, lo_y, hi_y, wall, inside


def _sat_gap(o, px, py, c, s, vx, vy, face_start, face_a, face_b, vert_start, verts, fnx,
             fny, foff, stop):  # pragma: no cover - compiled
    """The separating-axis gap between the placed footprint (``vx, vy``) and obstacle
    ``o``: the largest, over the obstacle's and the footprint's unit face normals, of the
    distance between the two projections (> 0: separated, and a lower bound of their
    Euclidean distance).  Returns the first gap above ``stop`` as soon as it is found."""
    g = -np.inf
    for f in range(face_start[o], face_start[o + 1]):
        m = np.inf
        for j in range(vx.shape[0]):
            m = min(m, vx[j] * face_a[f, 0] + vy[j] * face_a[f, 1])
        g = max(g, m - face_b[f])
        if g > stop:
            return g
    for e in range(fnx.shape[0]):
        nx = c * fnx[e] - s * fny[e]
        ny = s * fnx[e] + c * fny[e]
        off = foff[e] + nx * px + ny * py
        m = np.inf
        for w in range(vert_start[o], vert_start[o + 1]):
            m = min(m, nx * verts[w, 0] + ny * verts[w, 1])
        g = max(g, m - off)
        if g > stop:
            return g
    return g


_place_jit = (None if _kernels.numba is None
              else _kernels.numba.njit(inline="always")(_place))
_sat_gap_jit = (None if _kernels.numba is None
                else _kernels.numba.njit(inline="always")(_sat_gap))


def _pose_hit(px, py, th, bx, by, vx, vy, xmin, xmax, ymin, ymax, obs_bbox, face_start,
              face_a, face_b, vert_start, verts, fnx, fny, foff, tol):  # pragma: no cover
    """One pose of :func:`footprints_collide` for a convex footprint and convex obstacles
    (the compiled twin of the NumPy code: the same tests, point by point)."""
    c = np.cos(th)
    s = np.sin(th)
    lo_x, hi_x, lo_y, hi_y, _, inside = _place_jit(px, py, c, s, bx, by, vx, vy, xmin, xmax,
                                                   ymin, ymax)
    if not inside:
        return True
    for o in range(obs_bbox.shape[0]):
        if (lo_x > obs_bbox[o, 2] or hi_x < obs_bbox[o, 0] or lo_y > obs_bbox[o, 3]
                or hi_y < obs_bbox[o, 1]):
            continue
        if not (_sat_gap_jit(o, px, py, c, s, vx, vy, face_start, face_a, face_b, vert_start,
                             verts, fnx, fny, foff, tol) > tol):
            return True
    return False


_pose_hit_jit = (None if _kernels.numba is None
                 else _kernels.numba.njit(inline="always")(_pose_hit))


def _poses_hit(P, bx, by, xmin, xmax, ymin, ymax, obs_bbox, face_start, face_a, face_b,
               vert_start, verts, fnx, fny, foff, tol):  # pragma: no cover - compiled
    n = P.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    vx = np.empty(bx.shape[0])
    vy = np.empty(bx.shape[0])
    for i in range(n):
        if not (np.isfinite(P[i, 0]) and np.isfinite(P[i, 1]) and np.isfinite(P[i, 2])):
            out[i] = True
            continue
        out[i] = _pose_hit_jit(P[i, 0], P[i, 1], P[i, 2], bx, by, vx, vy, xmin, xmax, ymin,
                               ymax, obs_bbox, face_start, face_a, face_b, vert_start, verts,
                               fnx, fny, foff, tol)
    return out


#: Draws per block of :func:`_mc_counts` (the count is tested against its limit per block).
_MC_BLOCK = 64


def _mc_counts(mu, L, start, limit, z, bx, by, xmin, xmax, ymin, ymax, obs_bbox, face_start,
               face_a, face_b, vert_start, verts, fnx, fny, foff, tol):  # pragma: no cover
    """Per step: how many draws ``mu + L z[i]``, ``i >= start``, place the footprint in
    collision, counting up to ``limit``; and how many were tested.

    The tests of :func:`_pose_hit`, a block of :data:`_MC_BLOCK` draws at a time: the poses
    and placed vertices into arrays, then the bounds, each obstacle's bounding box and its
    separating-axis gap over the block's draws, without branches or early exits (the same
    expressions in the same order; an early exit only skips terms of a running maximum that
    is already above the tolerance, so each draw's test is unchanged), with the gaps of an
    obstacle computed only when its box meets a placement of the block.  The count is
    tested against the limit per block; in the block where it reaches the limit the flags
    are read one draw at a time, so the counts and the draws tested are exactly those of a
    loop that stops at the ``limit``-th hit.  The cosines and sines are taken in a loop
    with an inner loop (the placement), which the compiler does not vectorise, so they are
    the scalar functions' values, as everywhere else."""
    S = mu.shape[0]
    N = z.shape[0]
    nv = bx.shape[0]
    hits = np.zeros(S, dtype=np.int64)
    tested = np.zeros(S, dtype=np.int64)
    px = np.empty(_MC_BLOCK)                # a block's poses: position, cos and sin
    py = np.empty(_MC_BLOCK)
    cs = np.empty(_MC_BLOCK)
    sn = np.empty(_MC_BLOCK)
    vx = np.empty((nv, _MC_BLOCK))          # their placed vertices
    vy = np.empty((nv, _MC_BLOCK))
    lo_x = np.empty(_MC_BLOCK)              # and the vertices' bounding boxes
    hi_x = np.empty(_MC_BLOCK)
    lo_y = np.empty(_MC_BLOCK)
    hi_y = np.empty(_MC_BLOCK)
    gap = np.empty(_MC_BLOCK)
    near = np.empty(_MC_BLOCK, dtype=np.uint8)
    hit = np.empty(_MC_BLOCK, dtype=np.uint8)
    for s in range(S):
        cnt = 0
        lim = limit[s]
        st = start[s]
        t = N - st if N > st else 0
        i0 = st
        while i0 < N:
            n = min(_MC_BLOCK, N - i0)
            for k in range(n):
                z0, z1, z2 = z[i0 + k, 0], z[i0 + k, 1], z[i0 + k, 2]
                p0 = mu[s, 0] + (L[s, 0, 0] * z0 + L[s, 0, 1] * z1 + L[s, 0, 2] * z2)
                p1 = mu[s, 1] + (L[s, 1, 0] * z0 + L[s, 1, 1] * z1 + L[s, 1, 2] * z2)
                p2 = mu[s, 2] + (L[s, 2, 0] * z0 + L[s, 2, 1] * z1 + L[s, 2, 2] * z2)
                c = np.cos(p2)
                si = np.sin(p2)
                px[k] = p0
                py[k] = p1
                cs[k] = c
                sn[k] = si
                for j in range(nv):                     # _place
                    vx[j, k] = p0 + c * bx[j] - si * by[j]
                    vy[j, k] = p1 + si * bx[j] + c * by[j]
            for k in range(n):
                lo_x[k] = np.inf
                hi_x[k] = -np.inf
                lo_y[k] = np.inf
                hi_y[k] = -np.inf
                hit[k] = 0
            for j in range(nv):
                for k in range(n):      # a vertex not strictly inside the bounds: a hit
                    x = vx[j, k]
                    y = vy[j, k]
                    hit[k] |= 1 - int((x > xmin) & (x < xmax) & (y > ymin) & (y < ymax))
                    lo_x[k] = min(lo_x[k], x)
                    hi_x[k] = max(hi_x[k], x)
                    lo_y[k] = min(lo_y[k], y)
                    hi_y[k] = max(hi_y[k], y)
            for o in range(obs_bbox.shape[0]):
                ox0, oy0, ox1, oy1 = obs_bbox[o, 0], obs_bbox[o, 1], obs_bbox[o, 2], obs_bbox[o, 3]
                any_near = 0
                for k in range(n):      # inside the bounds, and the boxes meet
                    near[k] = (1 - hit[k]) * (1 - int((lo_x[k] > ox1) | (hi_x[k] < ox0)
                                                      | (lo_y[k] > oy1) | (hi_y[k] < oy0)))
                    any_near |= near[k]
                if any_near == 0:
                    continue
                for k in range(n):      # _sat_gap without its early exits
                    gap[k] = -np.inf
                for f in range(face_start[o], face_start[o + 1]):
                    fa0, fa1, fb = face_a[f, 0], face_a[f, 1], face_b[f]
                    for k in range(n):
                        m = np.inf
                        for j in range(nv):
                            m = min(m, vx[j, k] * fa0 + vy[j, k] * fa1)
                        gap[k] = max(gap[k], m - fb)
                for e in range(fnx.shape[0]):
                    ex, ey, eo = fnx[e], fny[e], foff[e]
                    for k in range(n):
                        nx = cs[k] * ex - sn[k] * ey
                        ny = sn[k] * ex + cs[k] * ey
                        off = eo + nx * px[k] + ny * py[k]
                        m = np.inf
                        for w in range(vert_start[o], vert_start[o + 1]):
                            m = min(m, nx * verts[w, 0] + ny * verts[w, 1])
                        gap[k] = max(gap[k], m - off)
                for k in range(n):      # not separated by more than tol: a hit
                    hit[k] |= near[k] & (1 - int(gap[k] > tol))
            cnt, stop = _kernels._block_count_jit(hit, n, cnt, lim)
            if stop >= 0:
                t = i0 + stop + 1 - st
                break
            i0 += n
        hits[s] = cnt
        tested[s] = t
    return hits, tested


def _pose_clearances(P, bx, by, xmin, xmax, ymin, ymax, obs_bbox, face_start, face_a,
                     face_b, vert_start, verts, fnx, fny, foff, tol):  # pragma: no cover
    """Per pose, a lower bound of the distance from the placed footprint (convex) to the
    collision set (convex obstacles and the outside of the bounds); 0 where they meet.

    Bounds: the least distance of a placed vertex to a side (the footprint and the box are
    convex).  Each obstacle: the larger of the distance to its bounding box and the
    separating-axis gap, the largest over the obstacle's and the footprint's unit face
    normals of the distance between the two projections (a gap along any unit direction
    is a lower bound of the Euclidean distance)."""
    n = P.shape[0]
    out = np.zeros(n)
    vx = np.empty(bx.shape[0])
    vy = np.empty(bx.shape[0])
    for i in range(n):
        px, py, th = P[i, 0], P[i, 1], P[i, 2]
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(th)):
            continue
        c = np.cos(th)
        s = np.sin(th)
        lo_x, hi_x, lo_y, hi_y, best, _ = _place_jit(px, py, c, s, bx, by, vx, vy, xmin,
                                                     xmax, ymin, ymax)
        if best <= 0.0:
            continue
        for o in range(obs_bbox.shape[0]):
            gx = max(obs_bbox[o, 0] - hi_x, lo_x - obs_bbox[o, 2], 0.0)
            gy = max(obs_bbox[o, 1] - hi_y, lo_y - obs_bbox[o, 3], 0.0)
            g = np.sqrt(gx * gx + gy * gy)
            if g >= best:
                continue
            g = max(g, _sat_gap_jit(o, px, py, c, s, vx, vy, face_start, face_a, face_b,
                                    vert_start, verts, fnx, fny, foff, np.inf))
            best = min(best, max(g, 0.0))
            if best <= 0.0:
                break
        out[i] = max(best, 0.0)
    return out


_poses_hit_jit = _kernels._njit(_poses_hit)
_mc_counts_jit = _kernels._njit(_mc_counts)
_pose_clearances_jit = _kernels._njit(_pose_clearances)


def _warm_up() -> None:
    """Compile (or load) the footprint kernels on a tiny map, so that a planner's clock does
    not include it (registered in :data:`bbt.engine.kernels.WARMERS`)."""
    if _kernels._off() or _poses_hit_jit is None:
        return
    from bbt.engine.environment import box

    env = Environment([[0.0, 2.0], [0.0, 2.0]], [box(1.0, 1.0, 1.5, 1.5)])
    fp = Footprint([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], 2)
    poses = np.array([[0.5, 0.5, 0.0], [1.2, 1.2, 0.3]])
    footprints_collide(env, fp, poses)
    pose_clearances(env, fp, poses)
    mc_counts(env, fp, poses, np.broadcast_to(np.eye(3), (2, 3, 3)) * 0.01,
              np.zeros(2, np.int64), np.ones(2, np.int64), np.zeros((4, 3)))


_kernels.WARMERS.append(_warm_up)


def _kernel_geometry(env: Environment, fp: Footprint):
    """The arrays the compiled tests take, or None when they cannot serve (Numba off, a
    non-convex footprint or obstacle)."""
    if _kernels._off() or _poses_hit_jit is None or not fp.convex or not all(env.convex):
        return None
    key = ("_footprint_kernel_geometry", id(fp))
    geo = getattr(env, "_footprint_kernel_cache", {}).get(key)
    if geo is None:
        hp = env.obstacle_halfplanes
        verts = _obstacle_vertices(env)
        face_start = np.cumsum([0] + [len(b) for _, b in hp]).astype(np.int64)
        vert_start = np.cumsum([0] + [len(v) for v in verts]).astype(np.int64)
        def cat(xs, k):
            return (np.ascontiguousarray(np.concatenate(xs)) if xs
                       else np.zeros((0, k)) if k else np.zeros(0))
        (xmin, xmax), (ymin, ymax) = env.bounds.tolist()
        geo = (np.ascontiguousarray(fp.vertices[:, 0]), np.ascontiguousarray(fp.vertices[:, 1]),
               float(xmin), float(xmax), float(ymin), float(ymax),
               np.ascontiguousarray(env._obs_bbox, dtype=float).reshape(-1, 4), face_start,
               cat([a for a, _ in hp], 2), cat([b for _, b in hp], 0), vert_start,
               cat(verts, 2), np.ascontiguousarray(fp._normals[:, 0]),
               np.ascontiguousarray(fp._normals[:, 1]), np.ascontiguousarray(fp._offsets),
               float(env.tolerance))
        cache = getattr(env, "_footprint_kernel_cache", None)
        if cache is None:
            cache = env._footprint_kernel_cache = {}
        cache[key] = (fp, geo)       # keep fp alive so that its id stays unique
        return geo
    return geo[1]


def pose_clearances(env: Environment, fp: Footprint, poses) -> np.ndarray | None:
    """(N,) lower bounds of the distance from the footprint placed at each (N, 3) pose to
    the collision set of ``env`` (compiled, :func:`_pose_clearances`), or None when the
    compiled tests cannot serve (Numba off, a non-convex footprint or obstacle)."""
    geo = _kernel_geometry(env, fp)
    if geo is None:
        return None
    return _pose_clearances_jit(np.ascontiguousarray(np.asarray(poses, dtype=float)
                                                     .reshape(-1, 3)), *geo)


def mc_counts(env: Environment, fp: Footprint, mu, L, start, limit, z):
    """Compiled Monte Carlo hit counts for footprints (see :func:`_mc_counts`), or None."""
    geo = _kernel_geometry(env, fp)
    if geo is None:
        return None
    return _mc_counts_jit(np.ascontiguousarray(mu, dtype=float),
                          np.ascontiguousarray(L, dtype=float),
                          np.asarray(start, dtype=np.int64), np.asarray(limit, dtype=np.int64),
                          np.ascontiguousarray(z, dtype=float), *geo)


def footprints_collide(env: Environment, fp: Footprint, poses: np.ndarray) -> np.ndarray:
    """(N,) bool: the footprint placed at each (N, 3) pose meets an obstacle of ``env`` or is
    not strictly inside its bounds (non-finite poses collide).  Exact; convex pairs by the
    separating-axis theorem, the others by shapely.  A compiled twin serves convex
    footprints among convex obstacles (same tests, same results)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    geo = _kernel_geometry(env, fp)
    if geo is not None:
        return _poses_hit_jit(np.ascontiguousarray(poses), *geo)
    n = poses.shape[0]
    finite = np.isfinite(poses).all(axis=1)
    safe = np.where(finite[:, None], poses, 0.0)
    V = fp.place(safe)                                         # (N, V, 2)
    (x0, x1), (y0, y1) = env.bounds.tolist()
    vx, vy = V[:, :, 0], V[:, :, 1]
    hit = ~finite | ~((vx > x0) & (vx < x1) & (vy > y0) & (vy < y1)).all(axis=1)
    if not env.obstacles or n == 0:
        return hit
    lo = V.min(axis=1)
    hi = V.max(axis=1)
    bb = env._obs_bbox
    tol = env.tolerance
    verts = _obstacle_vertices(env)
    polys = None
    for i, obstacle in enumerate(env.obstacles):
        cand = np.flatnonzero(~hit & (lo[:, 0] <= bb[i, 2]) & (hi[:, 0] >= bb[i, 0])
                              & (lo[:, 1] <= bb[i, 3]) & (hi[:, 1] >= bb[i, 1]))
        if cand.size == 0:
            continue
        if fp.convex and env.convex[i]:
            a, b = env.obstacle_halfplanes[i]
            hit[cand] = _sat_hit(V[cand], safe[cand], fp, a, b, verts[i], tol)
        else:
            if polys is None:
                polys = np.empty(n, dtype=object)
            need = cand[[polys[j] is None for j in cand]]
            if need.size:
                polys[need] = shapely.polygons(V[need])
            hit[cand] = shapely.intersects(obstacle, polys[cand])
    return hit


def swept_free(env: Environment, fp: Footprint, lines: list[np.ndarray]) -> np.ndarray:
    """Per polyline of (K, 3) poses: whether the footprint swept along it (conservatively:
    the convex hull of consecutive placements grown by ``R (1 - cos(dth / 2))``) stays
    strictly inside the bounds and off every obstacle."""
    out = np.zeros(len(lines), dtype=bool)
    if not lines:
        return out
    lens = np.array([p.shape[0] for p in lines])
    P = np.concatenate(lines)
    g = np.repeat(np.arange(len(lines)), lens)
    bad_line = np.zeros(len(lines), dtype=bool)
    bad_line[g[~np.isfinite(P).all(axis=1)]] = True
    P = np.where(np.isfinite(P), P, 0.0)
    # every placement itself (exact)
    hit = footprints_collide(env, fp, P)
    bad_line[g[hit]] = True
    # the steps between consecutive placements of one polyline
    same = g[1:] == g[:-1]
    k = np.flatnonzero(same & ~bad_line[g[:-1]])
    if k.size:
        p0, p1 = P[k], P[k + 1]
        R = fp.radius
        dth = np.abs(wrap_angle(p1[:, 2] - p0[:, 2]))
        eps = R * (1.0 - np.cos(0.5 * dth))
        step = np.hypot(p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1])
        # the swept region lies within R + step of the first reference point
        near = env.clearance(p0[:, :2]) <= R + step + eps + 4 * env.tolerance
        k, p0, p1, eps = k[near], p0[near], p1[near], eps[near]
        if k.size:
            ends = np.concatenate([fp.place(p0), fp.place(p1)], axis=1)     # (M, 2V, 2)
            (x0, x1), (y0, y1) = env.bounds.tolist()
            ex, ey = ends[:, :, 0], ends[:, :, 1]
            e = eps[:, None]
            inside = ((ex > x0 + e) & (ex < x1 - e) & (ey > y0 + e) & (ey < y1 - e)).all(axis=1)
            blocked = ~inside
            if env.obstacles:
                cand = np.flatnonzero(inside)
                if cand.size:
                    hulls = shapely.convex_hull(shapely.multipoints(ends[cand]))
                    union = env._union
                    d = shapely.distance(union, hulls)
                    blocked[cand] = d <= eps[cand] + env.tolerance
            bad_line[g[k[blocked]]] = True
    out[:] = ~bad_line
    return out


def describe(fp: Footprint) -> str:
    """One line for summaries."""
    return (f"a polygon footprint of {len(fp.vertices)} vertices, circumscribed radius "
            f"{fp.radius:.3g} about the reference point (heading: state {fp.heading}); "
            "monte_carlo places it at every draw; gaussian_bound bounds it by the "
            "circumscribed disc (conservative)")
