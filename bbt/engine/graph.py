"""RRG-D (Zheng & Tsiotras, Algorithm 2): a graph of nominal trajectories.

Every sample ``x_rand`` is connected from its nearest vertex; if that nominal trajectory is
obstacle-free the sample becomes a vertex, and edges are tried in *both* directions between
it and every vertex within the RRG radius

    r(n) = min(gamma * (log n / n) ** (1 / d), max_radius),

(``d`` the number of sampled dimensions, at most ``max_neighbors`` of the closest, or
``k_RRG(n) = ceil(e (1 + 1/d) log n)`` when that is unset).  Belief
nodes at the vertices that gained an outgoing edge into ``x_rand`` are handed to the
``on_queue`` callback, as the algorithm adds them to ``Q_next``.

The goal enters the graph as an ordinary vertex inserted right after the start (vertex 1):
it has no edges at first, and every later sample near it is connected to and from it like
to any other vertex, so no special goal-biasing is needed and both planners see the same
graph for the same samples.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from itertools import accumulate

import numpy as np

from bbt.base.protocols import Capability
from bbt.base.records import frozen_new
from bbt.engine import instrument as _instr
from bbt.engine.footprint import collision_coords
from bbt.engine.geometry import wrap_angle
from bbt.engine.nearest import NearestNeighbors
from bbt.engine.propagation import EdgeData, make_edge_data

__all__ = ["GraphEdge", "Graph", "GoalReach", "Sampler"]


@dataclass(frozen=True, eq=False)
class GraphEdge:
    id: int
    source: int
    target: int
    edge: object          # steering.base.Edge
    data: EdgeData

    @classmethod
    def make(cls, id: int, source: int, target: int, edge, data: EdgeData) -> GraphEdge:
        """``GraphEdge(...)`` without the frozen dataclass's per-field ``__setattr__`` (the
        graph makes one per edge): the same object."""
        return frozen_new(cls, dict(id=id, source=source, target=target, edge=edge,
                                    data=data))


class Sampler:
    """SampleFree: uniform in the sampling box, rejecting positions in collision, mixed
    with the bridge test for narrow passages.

    With ``bridge = b > 0`` a fraction ``b`` of the samples comes from the *bridge test*
    (Hsu, Jiang, Reif & Sun, ICRA 2003): a position inside an obstacle is paired with a
    second one at a Gaussian offset of standard deviation ``bridge_std`` per axis; when
    that one is inside an obstacle too and the midpoint is free, the midpoint (with the
    other components of a uniform state) is the sample.  Such midpoints lie where free
    space is thin between two obstacles: the wall gaps, doorways and corridors that
    uniform sampling hits in proportion to their tiny area.  (An end outside the bounds
    does not count: the map's border is no passage.)  Candidate pairs are tested
    ``max_bridge_tries`` at a time and the successes kept in a pool that later bridge
    samples draw from; when a refill finds none the sample is a uniform one.  Every draw
    comes from the seeded stream, so a seed still gives every planner the same sequence
    of samples.

    ``position`` lists the state indices the collision test takes: the position, and for a
    robot with a footprint the heading (:func:`bbt.engine.footprint.collision_coords`); the
    bridge places the position.  For a robot with a footprint on a planar map it also turns
    the robot *along* the passage: the bridge's ends lie in the obstacles on the two sides
    of the passage (tested on the workspace map), so the passage runs perpendicular to
    ``b - a``, and the midpoint's heading is that perpendicular, one way or the other at
    random; the midpoint is then tested as that pose.  (At a uniform heading many
    midpoints in a doorway are poses in collision, whose edges all fail; and a door
    narrower than the footprint's circumscribed disc but wide enough for the robot facing
    through it gets samples at all.)  Candidates whose heading falls outside the sampling
    box are dropped; a heading the box does not vary is left alone.  Measured on the
    suite's doorway room, seeds 0-4: first solutions in 0.09-0.7 s, where uniform headings
    took up to 50 s (``experiments/RESULTS_PERFORMANCE.md``, fifth round).
    """

    def __init__(self, low, high, environment, position, seed: int = 0, max_tries: int = 10_000,
                 bridge: float = 0.0, bridge_std: float = 0.0, max_bridge_tries: int = 1024):
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.env = environment
        self.pos = list(position)
        self.rng = np.random.default_rng(seed)
        self.max_tries = max_tries
        if not (0.0 <= bridge < 1.0):
            raise ValueError(f"bridge must be a fraction in [0, 1), got {bridge}")
        if bridge > 0 and not (bridge_std > 0 and np.isfinite(bridge_std)):
            raise ValueError(f"bridge_std must be positive and finite, got {bridge_std}")
        self.bridge = float(bridge)
        self.bridge_std = float(bridge_std)
        self.max_bridge_tries = int(max_bridge_tries)
        self.drawn = 0
        self.rejected = 0
        self.bridged = 0
        self.bridge_fallbacks = 0
        self._pool: list[np.ndarray] = []
        # the bridge moves the position only (the first ``d`` collision coordinates, ``d`` the
        # map's dimension); its tests use bare positions, which a map with a footprint
        # answers for the circumscribed disc, so a free midpoint is free at any heading
        self._bpos = self.pos[: np.asarray(environment.bounds).shape[0]]
        boxes = getattr(environment, "obstacle_boxes", None)
        self._boxes = None if boxes is None else np.asarray(boxes, dtype=float)
        # the heading a footprint's map places it by (its poses: position, then heading)
        fp = getattr(environment, "footprint", None)
        h = None if fp is None else int(fp.heading)
        self.heading = (h if h is not None and len(self._bpos) == 2
                        and self.low[h] < self.high[h] else None)

    def _uniform(self) -> np.ndarray:
        return self.low + (self.high - self.low) * self.rng.random(self.low.shape)

    def _bridge_candidates(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``k`` uniform states and a first bridge end for each: a point drawn uniformly in
        the bounding box of an obstacle picked in proportion to that box's area (so most
        first ends are inside an obstacle, where the test needs them; the collision query
        decides).  Without obstacles: the states' own positions."""
        x = self.low + (self.high - self.low) * self.rng.random((k, self.low.shape[0]))
        boxes = self._boxes
        if boxes is None or len(boxes) == 0:
            return x, x[:, self._bpos]
        w = np.prod(boxes[:, 1] - boxes[:, 0], axis=1)
        if not w.sum() > 0:
            return x, x[:, self._bpos]
        pick = self.rng.choice(len(boxes), size=k, p=w / w.sum())
        a = boxes[pick, 0] + (boxes[pick, 1] - boxes[pick, 0]) * self.rng.random(
            (k, len(self._bpos)))
        return x, a

    def _bridge(self) -> np.ndarray | None:
        """A bridge-test sample from the pool, refilled with ``max_bridge_tries`` candidate
        pairs tested in one collision query; None when a refill finds none.

        The first end of a bridge is drawn inside an obstacle's bounding box (see
        :meth:`_bridge_candidates`), which makes the test as many times cheaper as the
        obstacles are small; an end counts only when it is inside an obstacle, not merely
        outside the bounds: the map's border is no passage."""
        if not self._pool:
            k = self.max_bridge_tries
            x, a = self._bridge_candidates(k)
            b = a + self.bridge_std * self.rng.standard_normal(a.shape)
            m = 0.5 * (a + b)
            self.drawn += k
            blo, bhi = self.env.bounds[:, 0], self.env.bounds[:, 1]
            lo, hi = self.low[self._bpos], self.high[self._bpos]
            inside = np.all((a >= blo) & (a <= bhi), axis=1) & np.all(
                (b >= blo) & (b <= bhi), axis=1)
            ok = inside & np.all((m >= lo) & (m <= hi), axis=1)
            th = None
            if self.heading is not None:
                d = b - a
                th = wrap_angle(np.arctan2(d[:, 1], d[:, 0])
                                + np.pi * (0.5 + self.rng.integers(0, 2, k)))
                h = self.heading
                ok &= (th >= self.low[h]) & (th <= self.high[h])
                # the ends inside the workspace's obstacles (not merely within the disc's
                # radius of one, where the direction a -> b says nothing of the passage)
                hit = self.env.workspace.in_collision(np.concatenate([a, b])).reshape(2, k)
                ok &= hit[0] & hit[1] & ~self.env.in_collision(np.column_stack([m, th]))
            else:
                hit = self.env.in_collision(np.concatenate([a, b, m])).reshape(3, k)
                ok &= hit[0] & hit[1] & ~hit[2]
            for i in np.flatnonzero(ok)[::-1].tolist():
                out = x[i]
                out[self._bpos] = m[i]
                if th is not None:
                    out[self.heading] = th[i]
                self._pool.append(out)
        if not self._pool:
            self.bridge_fallbacks += 1
            return None
        self.bridged += 1
        return self._pool.pop()

    def __call__(self) -> np.ndarray:
        if self.bridge > 0 and self.rng.random() < self.bridge:
            x = self._bridge()
            if x is not None:
                return x
        for _ in range(self.max_tries):
            x = self._uniform()
            self.drawn += 1
            if not self.env.in_collision(x[self.pos][None, :])[0]:
                return x
            self.rejected += 1
        raise RuntimeError(
            f"SampleFree found no free state in {self.max_tries} draws: the sampling box is "
            "(almost) entirely inside obstacles"
        )

    @property
    def dim(self) -> int:
        return int(np.count_nonzero(self.high > self.low))


class Graph:
    """Vertices, directed edges (nominal trajectories) and RRG-D."""

    def __init__(
        self, steering, environment, model, sampler: Sampler, *,
        gamma: float = 10.0, max_radius: float = 3.0, max_neighbors: int | None = 20,
        metric_weights=None, sensor=None,
    ) -> None:
        from bbt.engine.sensing import is_environment_sensor

        # a sensor other than gps_regions (bbt.engine.sensing): evaluated along every edge
        self.sensor = None if is_environment_sensor(sensor) else sensor
        self.steering = steering
        self.env = environment
        self.model = model
        self.sampler = sampler
        self.pos = list(model.position)
        # what ObstacleFree and the chance constraint see: the position, and the heading
        # of a robot with a footprint (bbt.engine.footprint)
        self.marg = collision_coords(model, environment)
        self.gamma = float(gamma)
        self.max_radius = float(max_radius)
        self.max_neighbors = None if max_neighbors is None else int(max_neighbors)
        self.nn = NearestNeighbors(model.n, metric_weights,
                                   angles=model.angle_indices)
        self.states: list[np.ndarray] = []
        self.out: list[list[int]] = []
        self.edges: list[GraphEdge] = []
        self.failures: Counter[str] = Counter()
        self.connect_calls = 0
        self.samples = 0
        self._gain_pool: dict = {}
        self._gain_of: dict = {}

    # -- basic operations -----------------------------------------------------------------
    def add_vertex(self, x: np.ndarray) -> int:
        self.states.append(np.asarray(x, dtype=float).copy())
        self.out.append([])
        self.nn.add(x)
        return len(self.states) - 1

    def steer(self, xa: np.ndarray, xb: np.ndarray):
        """Connect + ObstacleFree; returns (Edge, EdgeData) or None (failure counted)."""
        return self.steer_many([(xa, xb)])[0]

    @_instr.timed("steering")
    def steer_many(self, pairs):
        """:meth:`steer` for several (x_a, x_b) pairs: Connect runs pair by pair (or through
        the backend's ``connect_many`` when it has one), the environment queries
        (ObstacleFree, clearance, sensing noise) once over all the nominal paths.  Returns one
        (Edge, EdgeData) or None per pair."""
        group = self._connect_group(pairs)
        self._obstacle_free([group])
        self._count(group)
        return self._edge_data([group])[0]

    def _connect_group(self, pairs) -> _Group:
        """Connect for ``pairs`` (one ``connect_many`` call when the backend has it and there
        are several pairs, else pair by pair), the failures recorded on the group, not yet
        counted."""
        g = _Group(len(pairs))
        batched = None
        many = (self.steering.connect_many
                if Capability.BATCHED in self.steering.capabilities else None)
        if many is not None and len(pairs) > 1:
            try:
                batched = many(pairs)
            except Exception:  # fall back to pair-by-pair calls, which count the error
                batched = None
        marg = self.marg
        for i, (xa, xb) in enumerate(pairs):
            self.connect_calls += 1
            try:
                edge = batched[i] if batched is not None else self.steering.connect(xa, xb)
            except Exception as exc:  # a backend bug must not crash planning; count it
                g.fails.append(f"steering_error:{type(exc).__name__}")
                continue
            if not edge:
                g.fails.append(f"connect:{edge.reason}")
                continue
            g.edges.append(edge)
            g.idx.append(i)
        if not g.edges:
            return g
        S = (g.edges[0].states if len(g.edges) == 1
             else np.concatenate([e.states for e in g.edges]))
        # (a finite sum has finite terms: the per-edge test only when the sum is not)
        if not math.isfinite(S.sum()):
            keep = [j for j, e in enumerate(g.edges) if np.isfinite(e.states).all()]
            g.fails += ["connect:non_finite"] * (len(g.edges) - len(keep))
            g.edges = [g.edges[j] for j in keep]
            g.idx = [g.idx[j] for j in keep]
            if not g.edges:
                return g
            S = np.concatenate([e.states for e in g.edges])
        if len(g.edges) == 1:
            g.pos = [S[:, marg]]
        else:
            # the collision coordinates of every edge: one gather, then row slices
            lens = [e.states.shape[0] for e in g.edges]
            X = S[:, marg]
            g.pos = [X[a - k:a] for a, k in zip(accumulate(lens), lens, strict=True)]
        return g

    def _obstacle_free(self, groups) -> None:
        """ObstacleFree for the connected edges of ``groups`` in one query: the blocked ones
        leave their group (and are recorded as its failures)."""
        todo = [g for g in groups if g.edges and not g.checked]
        if not todo:
            return
        free = self.env.paths_free([p for g in todo for p in g.pos]).tolist()
        at = 0
        for g in todo:
            f = free[at:at + len(g.edges)]
            at += len(g.edges)
            g.checked = True
            blocked = f.count(False)
            if blocked:
                g.blocked = blocked
                keep = [j for j, ok in enumerate(f) if ok]
                g.edges = [g.edges[j] for j in keep]
                g.idx = [g.idx[j] for j in keep]
                g.pos = [g.pos[j] for j in keep]

    def _count(self, group: _Group) -> None:
        """Count a group's failures in the order steering met them (Connect, then
        ObstacleFree)."""
        for key in group.fails:
            self.failures[key] += 1
        if group.blocked:
            self.failures["obstacle"] += group.blocked

    def _edge_data(self, groups) -> list[list]:
        """The :class:`EdgeData` of the obstacle-free edges of ``groups``, the environment
        queries (clearance, sensing) in one call each over all of their paths.  Returns, per
        group, one (Edge, EdgeData) or None per pair."""
        outs = [[None] * g.n for g in groups]
        edges = [e for g in groups for e in g.edges]
        if not edges:
            return outs
        pos = [p for g in groups for p in g.pos]
        P = np.concatenate(pos)
        if P.shape[1] != len(self.pos):
            P = np.ascontiguousarray(P[:, :len(self.pos)])
        lens = [p.shape[0] for p in pos]
        ends = list(accumulate(lens))
        starts = [0, *ends[:-1]]
        cl = self.env.clearance(P)
        clear = [cl[a:b] for a, b in zip(starts, ends, strict=True)]
        sensed = None
        if self.sensor is None:
            sd = self.env.sensing_std(P)
            dp = self.env.sensing_depth(P)
            sv = sd * sd
            var = [sv[a:b] for a, b in zip(starts, ends, strict=True)]
            depth = [dp[a:b] for a, b in zip(starts, ends, strict=True)]
            out_var = float(self.env.default_noise_std) ** 2
        else:
            sensed = self._sense([e.states for e in edges], ends[:-1])
        ti_cap = Capability.TIME_INVARIANT_GAINS in self.steering.capabilities
        pooled = self._gain_of
        j = 0
        for g, out in zip(groups, outs, strict=True):
            for i, edge in zip(g.idx, g.edges, strict=True):
                ti = edge.A is None and edge.B is None and edge.dts is None and ti_cap
                hit = pooled.get(id(edge.gains)) if ti else None
                if hit is not None and hit[0] is edge.gains:
                    gains, K = hit[1], hit[2]
                else:
                    gains = np.asarray(edge.gains)
                    if ti:
                        # one array object per distinct constant gain, so that the
                        # propagation can recognise a batch with a single gain by identity
                        K = gains[0]
                        K = self._gain_pool.setdefault((K.shape, K.tobytes()), K)
                        # (a backend that returns the same gains object again, as the
                        # closed form does per horizon, is looked up by identity next time)
                        pooled[id(edge.gains)] = (edge.gains, gains, K)
                if sensed is None:
                    sensing = dict(noise_var=var[j], depth=depth[j], out_var=out_var)
                else:
                    sensing = sensed[j]
                data = make_edge_data(
                    T=edge.steps, pos=pos[j], clearance=clear[j],
                    cost=float(edge.cost), K=K if ti else gains,
                    A=edge.A, B=edge.B, G=edge.G, dts=edge.dts, time_invariant=ti,
                    **sensing,
                )
                out[i] = (edge, data)
                j += 1
        return outs

    def _sense(self, states: list[np.ndarray], splits) -> list[dict]:
        """The sensor along the nominal paths: per path, the EdgeData fields (a constant
        sensor: its one noise variance; otherwise C_k, R_k and the availability)."""
        const = self.sensor.constant()
        if const is not None:
            var = float(const[1]) ** 2
            return [dict(noise_var=np.full(x.shape[0], var)) for x in states]
        from bbt.engine.sensing import track

        tr = track(self.sensor, np.concatenate(states))
        H = np.split(tr.H, splits)
        V = np.split(tr.var, splits)
        g = np.split(tr.g, splits) if tr.g is not None else [None] * len(states)
        dg = np.split(tr.dg, splits) if tr.dg is not None else [None] * len(states)
        return [dict(noise_var=V[j].min(axis=1), H=H[j], Rvar=V[j], avail_g=g[j],
                     avail_dg=dg[j]) for j in range(len(states))]

    def add_edge(self, a: int, b: int, steered) -> int:
        edge, data = steered
        ge = GraphEdge.make(len(self.edges), a, b, edge, data)
        self.edges.append(ge)
        self.out[a].append(ge.id)
        return ge.id

    def neighbor_cap(self) -> int:
        """``max_neighbors``, or ``k_RRG(n)`` of the current graph when it is unset."""
        if self.max_neighbors is not None:
            return self.max_neighbors
        from bbt.engine.defaults import k_rrg

        return k_rrg(len(self.states), max(self.sampler.dim, 1))

    def near_radius(self) -> float:
        n = max(len(self.states), 2)
        d = max(self.sampler.dim, 1)
        return min(self.gamma * (math.log(n) / n) ** (1.0 / d), self.max_radius)

    # -- RRG-D ---------------------------------------------------------------------------
    def extend(self, x_rand: np.ndarray, on_queue: Callable[[int], None]) -> int | None:
        """One iteration of Algorithm 2's loop for the sample ``x_rand``.

        Returns the new vertex id, or None when the sample was not connected.
        """
        pending = self._extend_vertex(x_rand)
        self._extend_edges([pending], on_queue)
        return None if pending.near is None else pending.v_new

    def _extend_vertex(self, x_rand: np.ndarray) -> _Pending:
        """The part of :meth:`extend` that decides whether ``x_rand`` becomes a vertex
        (Connect and ObstacleFree from its nearest vertex) and adds it; the other edges and
        the environment data of all of them are left to :meth:`_extend_edges`."""
        with _instr.timer("steering"):
            v_nearest, _ = self.nn.nearest(x_rand)
            first = self._connect_group([(self.states[v_nearest], x_rand)])
            self._obstacle_free([first])
        pend = _Pending(first)
        if not first.edges:
            return pend
        radius = self.near_radius()
        near = [int(v) for v in self.nn.within(x_rand, radius) if v != v_nearest]
        pend.near = near[: max(self.neighbor_cap() - 1, 0)]
        pend.v_nearest = v_nearest
        pend.v_new = self.add_vertex(x_rand)
        return pend

    def _extend_edges(self, pendings: list[_Pending], on_queue: Callable[[int], None]) -> None:
        """Finish :meth:`_extend_vertex` for a sequence of samples: Connect the other pairs of
        each sample (one group per sample, as :meth:`extend` would), ObstacleFree and the
        environment data over all of them at once, then add the edges, count the failures
        and queue the vertices in the order :meth:`extend` sample by sample does."""
        with _instr.timer("steering"):
            groups = []
            for p in pendings:
                if p.near is None:
                    continue
                x_rand = self.states[p.v_new]
                pairs = [(x_rand, self.states[p.v_nearest])]
                for v in p.near:
                    pairs.append((self.states[v], x_rand))
                    pairs.append((x_rand, self.states[v]))
                p.rest = self._connect_group(pairs)
                groups += [p.first, p.rest]
            self._obstacle_free(groups)
            data = iter(self._edge_data(groups))
        for p in pendings:
            self._count(p.first)
            if p.near is None:
                continue
            e_nearest, steered = next(data)[0], next(data)
            self._count(p.rest)
            on_queue(p.v_nearest)
            v_new, v_nearest = p.v_new, p.v_nearest
            self.add_edge(v_nearest, v_new, e_nearest)
            if steered[0] is not None:
                self.add_edge(v_new, v_nearest, steered[0])
            for i, v in enumerate(p.near):
                e = steered[1 + 2 * i]
                if e is not None:
                    self.add_edge(v, v_new, e)
                    on_queue(v)
                e = steered[2 + 2 * i]
                if e is not None:
                    self.add_edge(v_new, v, e)

    def batch(self, m: int, on_queue: Callable[[int], None], budget: int | None = None) -> int:
        """Draw ``m`` samples (fewer if the sample budget runs out); returns samples drawn.

        The same graph, edge ids, failure counts and ``on_queue`` calls as :meth:`extend` for
        every sample in turn: a sample's vertex is decided (and added) at once, since the
        next sample's nearest and near vertices depend on it, while the edges of all the
        batch's samples are built and added at the end (nothing in between reads them), so
        that the environment is queried once per batch instead of twice per sample."""
        drawn = 0
        _instr.event("batch_start", self, m=m)
        pendings = []
        for _ in range(m):
            if budget is not None and self.samples >= budget:
                break
            with _instr.timer("sampling"):
                x = self.sampler()
            self.samples += 1
            drawn += 1
            pendings.append(self._extend_vertex(x))
        self._extend_edges(pendings, on_queue)
        _instr.event("batch_end", self, drawn=drawn)
        return drawn


class _Group:
    """The edges of one Connect group (:meth:`Graph._connect_group`) on their way to the
    graph: the connected edges with their pair index and collision coordinates, and the
    failures met so far."""

    __slots__ = ("n", "edges", "idx", "pos", "fails", "blocked", "checked")

    def __init__(self, n: int) -> None:
        self.n = n
        self.edges: list = []
        self.idx: list[int] = []
        self.pos: list[np.ndarray] = []
        self.fails: list[str] = []
        self.blocked = 0
        self.checked = False


class _Pending:
    """A sample between :meth:`Graph._extend_vertex` and :meth:`Graph._extend_edges`
    (``near`` is None when it did not become a vertex)."""

    __slots__ = ("first", "rest", "near", "v_nearest", "v_new")

    def __init__(self, first: _Group) -> None:
        self.first = first
        self.rest: _Group | None = None
        self.near: list[int] | None = None
        self.v_nearest = -1
        self.v_new = -1


class GoalReach:
    """The vertices from which a path of edges leads to ``goal``, kept up to date.

    RRG-D only adds vertices and edges, so the set only grows: :meth:`update` takes in the
    edges added since the previous call (a new edge ``u -> v`` with ``v`` in the set brings
    ``u`` in) and extends the set backwards along in-edges; it returns the vertices that
    joined.
    """

    def __init__(self, graph: Graph, goal: int) -> None:
        self.graph = graph
        self.goal = int(goal)
        self.reach: list[bool] = []
        self.into: list[list[int]] = []
        self.seen_edges = 0
        self.update()

    def __contains__(self, v: int) -> bool:
        return self.reach[v]

    def update(self) -> list[int]:
        g = self.graph
        while len(self.reach) < len(g.states):
            self.reach.append(len(self.reach) == self.goal)
            self.into.append([])
        reach, stack = self.reach, []
        for eid in range(self.seen_edges, len(g.edges)):
            e = g.edges[eid]
            self.into[e.target].append(e.source)
            if reach[e.target] and not reach[e.source]:
                reach[e.source] = True
                stack.append(e.source)
        self.seen_edges = len(g.edges)
        joined = list(stack)
        while stack:
            v = stack.pop()
            for u in self.into[v]:
                if not reach[u]:
                    reach[u] = True
                    stack.append(u)
                    joined.append(u)
        return joined
