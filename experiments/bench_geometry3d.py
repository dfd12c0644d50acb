"""Which 3-D collision backend: plain NumPy half-spaces (bbt.engine.environment3d) against
python-fcl and coal, on the three queries the planner makes, in one process so that the
figures compare as ratios on a shared machine.

* point in obstacle -- the Monte Carlo chance constraint tests ~10^5-10^6 points per batch;
* segment against obstacles -- ObstacleFree on the nominal edges' polylines;
* clearance -- the distance from each nominal state to the nearest obstacle.

The map is the quadrotor room (experiments/quadrotor_3d.toml: a wall of four boxes) plus
``--extra`` random boxes.  fcl/coal are driven the way one would from Python: one
collision object per obstacle in a dynamic AABB-tree broad phase, a tiny sphere per query
point and a thin capsule per segment; each is checked against the NumPy answer.

    python experiments/bench_geometry3d.py [--points 20000] [--extra 20]

fcl and coal are optional (``pip install python-fcl coal``); without them only the NumPy
figures are printed.  Results are recorded in experiments/results/QUADROTOR_3D.md.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bbt.engine.environment3d import Environment3D, box3

ROOM = [[0.0, 8.0], [0.0, 6.0], [0.0, 3.0]]
WALL = [(3.5, 0.0, 0.0, 4.0, 6.0, 0.9), (3.5, 0.0, 2.1, 4.0, 6.0, 3.0),
        (3.5, 0.0, 0.9, 4.0, 2.4, 2.1), (3.5, 3.6, 0.9, 4.0, 6.0, 2.1)]


def _map(extra: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    boxes = list(WALL)
    for _ in range(extra):
        c = rng.uniform([0.5, 0.5, 0.3], [7.5, 5.5, 2.7])
        h = rng.uniform(0.05, 0.3, 3)
        boxes.append(tuple(np.concatenate([c - h, c + h])))
    return boxes


def _timed(fn, repeat: int = 3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


class _Lib:
    """python-fcl or coal behind one small interface."""

    def __init__(self, name: str, boxes):
        self.name = name
        if name == "fcl":
            import fcl

            self.m = fcl
            tf = fcl.Transform
        else:
            import coal

            self.m = coal
            tf = None
        self.objs = []
        for b in boxes:
            b = np.asarray(b, float)
            size, centre = b[3:] - b[:3], 0.5 * (b[:3] + b[3:])
            if name == "fcl":
                self.objs.append(self.m.CollisionObject(self.m.Box(*size), tf(centre)))
            else:
                T = self.m.Transform3s()
                T.setTranslation(centre)
                self.objs.append(self.m.CollisionObject(self.m.Box(*size), T))
        self.manager = self.m.DynamicAABBTreeCollisionManager()
        if name == "fcl":
            self.manager.registerObjects(self.objs)
        else:
            for o in self.objs:
                self.manager.registerObject(o)
        self.manager.setup()

    def _obj(self, geom, R=None, t=(0.0, 0.0, 0.0)):
        t = np.asarray(t, float)
        if self.name == "fcl":
            tf = self.m.Transform(t) if R is None else self.m.Transform(R, t)
            return self.m.CollisionObject(geom, tf)
        T = self.m.Transform3s()
        if R is not None:
            T.setRotation(R)
        T.setTranslation(t)
        return self.m.CollisionObject(geom, T)

    def _collides(self, obj) -> bool:
        if self.name == "fcl":
            data = self.m.CollisionData()
            self.manager.collide(obj, data, self.m.defaultCollisionCallback)
            return bool(data.result.is_collision)
        cb = self.m.CollisionCallBackDefault()
        self.manager.collide(obj, cb)
        return bool(cb.data.result.isCollision())

    def points_in(self, pts):
        sphere = self.m.Sphere(1e-9)
        return np.array([self._collides(self._obj(sphere, t=p)) for p in pts])

    def segments_hit(self, p0, p1):
        out = []
        for a, b in zip(p0, p1, strict=True):
            d = b - a
            L = float(np.linalg.norm(d))
            z = np.array([0.0, 0.0, 1.0])
            u = d / L if L > 0 else z
            v = np.cross(z, u)
            s, c = np.linalg.norm(v), float(z @ u)
            if s < 1e-12:
                R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
            else:
                K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
                R = np.eye(3) + K + K @ K * ((1 - c) / s ** 2)
            cap = self.m.Capsule(1e-9, max(L, 1e-9))
            out.append(self._collides(self._obj(cap, R, 0.5 * (a + b))))
        return np.array(out)

    def distances(self, pts):
        sphere = self.m.Sphere(1e-9)
        out = np.empty(len(pts))
        for i, p in enumerate(pts):
            q = self._obj(sphere, t=p)
            best = np.inf
            for o in self.objs:
                res = self.m.DistanceResult()
                d = self.m.distance(q, o, self.m.DistanceRequest(), res)
                best = min(best, float(d))
            out[i] = best
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--extra", type=int, default=20)
    ap.add_argument("--lib-points", type=int, default=2000,
                    help="queries given to fcl/coal (per-query cost is extrapolated)")
    args = ap.parse_args()
    boxes = _map(args.extra)
    env = Environment3D(ROOM, [box3(*b) for b in boxes])
    rng = np.random.default_rng(1)
    pts = rng.uniform([0.05] * 3, [7.95, 5.95, 2.95], (args.points, 3))
    p0 = rng.uniform([0.05] * 3, [7.95, 5.95, 2.95], (args.points, 3))
    p1 = np.clip(p0 + rng.normal(0, 0.15, p0.shape), 0.05, [7.95, 5.95, 2.95])
    polylines = [np.array([a, b]) for a, b in zip(p0, p1, strict=True)]
    obstacles_only = Environment3D([[-1e3, 1e3]] * 3, [box3(*b) for b in boxes])

    t_pt, hit = _timed(lambda: env.in_collision(pts))
    t_seg, free = _timed(lambda: env.paths_free(polylines))
    t_clr, _ = _timed(lambda: obstacles_only.clearance(pts))
    per = {"point in obstacle": t_pt / len(pts), "segment": t_seg / len(pts),
           "clearance": t_clr / len(pts)}
    print(f"map: {len(boxes)} boxes; {len(pts)} queries of each kind")
    print(f"{'backend':<8} {'query':<18} {'us/query':>10} {'ratio to numpy':>15}  agrees")
    for q, t in per.items():
        print(f"{'numpy':<8} {q:<18} {1e6 * t:>10.3f} {1.0:>15.1f}  -")
    n = min(args.lib_points, len(pts))
    obst_hit = obstacles_only.in_collision(pts[:n])
    obst_seg = ~obstacles_only.paths_free(polylines[:n])
    clr_np = obstacles_only.clearance(pts[:n])
    for name in ("fcl", "coal"):
        try:
            lib = _Lib(name, boxes)
        except ImportError:
            print(f"{name:<8} (not installed)")
            continue
        t, h = _timed(lambda lib=lib: lib.points_in(pts[:n]), repeat=1)
        print(f"{name:<8} {'point in obstacle':<18} {1e6 * t / n:>10.3f} "
              f"{t / n / per['point in obstacle']:>15.1f}  {np.mean(h == obst_hit):.4f}")
        t, h = _timed(lambda lib=lib: lib.segments_hit(p0[:n], p1[:n]), repeat=1)
        print(f"{name:<8} {'segment':<18} {1e6 * t / n:>10.3f} "
              f"{t / n / per['segment']:>15.1f}  {np.mean(h == obst_seg):.4f}")
        m = max(n // 10, 1)
        t, d = _timed(lambda lib=lib, m=m: lib.distances(pts[:m]), repeat=1)
        ok = np.mean(np.abs(np.maximum(d, 0) - clr_np[:m]) < 1e-6)
        print(f"{name:<8} {'clearance':<18} {1e6 * t / m:>10.3f} "
              f"{t / m / per['clearance']:>15.1f}  {ok:.4f}")
    del hit, free


if __name__ == "__main__":
    main()
