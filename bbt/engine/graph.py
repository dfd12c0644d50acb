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

import numpy as np

from bbt.base.protocols import Capability
from bbt.engine import instrument as _instr
from bbt.engine.footprint import collision_coords
from bbt.engine.nearest import NearestNeighbors
from bbt.engine.propagation import EdgeData

__all__ = ["GraphEdge", "Graph", "Sampler"]


@dataclass(frozen=True, eq=False)
class GraphEdge:
    id: int
    source: int
    target: int
    edge: object          # steering.base.Edge
    data: EdgeData


class Sampler:
    """SampleFree: uniform in the sampling box, rejecting positions in collision.

    Its random stream depends only on the seed, so every planner given the same seed sees
    the same sequence of samples.  ``position`` lists the state indices the collision test
    takes: the position, and for a robot with a footprint the heading
    (:func:`bbt.engine.footprint.collision_coords`).
    """

    def __init__(self, low, high, environment, position, seed: int = 0, max_tries: int = 10_000):
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.env = environment
        self.pos = list(position)
        self.rng = np.random.default_rng(seed)
        self.max_tries = max_tries
        self.drawn = 0
        self.rejected = 0

    def __call__(self) -> np.ndarray:
        for _ in range(self.max_tries):
            x = self.low + (self.high - self.low) * self.rng.random(self.low.shape)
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
        metric_weights=None,
    ) -> None:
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
        out = [None] * len(pairs)
        edges, idx = [], []
        batched = None
        many = (self.steering.connect_many
                if Capability.BATCHED in self.steering.capabilities else None)
        if many is not None and len(pairs) > 1:
            try:
                batched = many(pairs)
            except Exception:  # fall back to pair-by-pair calls, which count the error
                batched = None
        for i, (xa, xb) in enumerate(pairs):
            self.connect_calls += 1
            try:
                edge = batched[i] if batched is not None else self.steering.connect(xa, xb)
            except Exception as exc:  # a backend bug must not crash planning; count it
                self.failures[f"steering_error:{type(exc).__name__}"] += 1
                continue
            if not edge:
                self.failures[f"connect:{edge.reason}"] += 1
                continue
            if not np.isfinite(edge.states).all():
                self.failures["connect:non_finite"] += 1
                continue
            edges.append(edge)
            idx.append(i)
        if not edges:
            return out
        pos = [np.ascontiguousarray(e.states[:, self.marg]) for e in edges]
        free = self.env.paths_free(pos)
        blocked = int(np.count_nonzero(~free))
        if blocked:
            self.failures["obstacle"] += blocked
        keep = np.flatnonzero(free).tolist()
        if not keep:
            return out
        P = np.concatenate([pos[k] for k in keep])
        if P.shape[1] != len(self.pos):
            P = np.ascontiguousarray(P[:, :len(self.pos)])
        splits = np.cumsum([pos[k].shape[0] for k in keep])[:-1]
        clear = np.split(self.env.clearance(P), splits)
        std = np.split(self.env.sensing_std(P), splits)
        depth = np.split(self.env.sensing_depth(P), splits)
        ti_cap = Capability.TIME_INVARIANT_GAINS in self.steering.capabilities
        out_var = float(self.env.default_noise_std) ** 2
        for j, k in enumerate(keep):
            edge = edges[k]
            gains = np.asarray(edge.gains)
            ti = edge.A is None and edge.B is None and edge.dts is None and ti_cap
            if ti:
                # one array object per distinct constant gain, so that the propagation can
                # recognise a batch with a single gain by identity
                K = gains[0]
                K = self._gain_pool.setdefault((K.shape, K.tobytes()), K)
            data = EdgeData(
                T=edge.steps, pos=pos[k], clearance=clear[j], noise_var=std[j] * std[j],
                cost=float(edge.cost), K=K if ti else gains,
                A=edge.A, B=edge.B, G=edge.G, dts=edge.dts, time_invariant=ti,
                depth=depth[j], out_var=out_var,
            )
            out[idx[k]] = (edge, data)
        return out

    def add_edge(self, a: int, b: int, steered) -> int:
        edge, data = steered
        ge = GraphEdge(id=len(self.edges), source=a, target=b, edge=edge, data=data)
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
        v_nearest, _ = self.nn.nearest(x_rand)
        e_nearest = self.steer(self.states[v_nearest], x_rand)
        if e_nearest is None:
            return None
        on_queue(v_nearest)
        radius = self.near_radius()
        near = [int(v) for v in self.nn.within(x_rand, radius) if v != v_nearest]
        near = near[: max(self.neighbor_cap() - 1, 0)]
        v_new = self.add_vertex(x_rand)
        self.add_edge(v_nearest, v_new, e_nearest)
        pairs = [(x_rand, self.states[v_nearest])]
        for v in near:
            pairs.append((self.states[v], x_rand))
            pairs.append((x_rand, self.states[v]))
        steered = self.steer_many(pairs)
        if steered[0] is not None:
            self.add_edge(v_new, v_nearest, steered[0])
        for i, v in enumerate(near):
            e = steered[1 + 2 * i]
            if e is not None:
                self.add_edge(v, v_new, e)
                on_queue(v)
            e = steered[2 + 2 * i]
            if e is not None:
                self.add_edge(v_new, v, e)
        return v_new

    def batch(self, m: int, on_queue: Callable[[int], None], budget: int | None = None) -> int:
        """Draw ``m`` samples (fewer if the sample budget runs out); returns samples drawn."""
        drawn = 0
        _instr.event("batch_start", self, m=m)
        for _ in range(m):
            if budget is not None and self.samples >= budget:
                break
            with _instr.timer("sampling"):
                x = self.sampler()
            self.samples += 1
            drawn += 1
            self.extend(x, on_queue)
        _instr.event("batch_end", self, drawn=drawn)
        return drawn
