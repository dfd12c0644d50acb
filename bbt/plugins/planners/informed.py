r"""Informed BBT: Batch Belief Trees with a cost-to-go heuristic and informed sampling.

The extensions the paper names as future work (Zheng & Tsiotras, conclusion): heuristics for
ordering the belief nodes of ``Q_current``, and informed state-space sampling.  Everything
else -- RRG-D, batched propagation, the partial order, chance and goal constraints,
:class:`~bbt.engine.search.Termination`, statistics and progress -- is the engine of
:class:`~bbt.engine.search.BeliefPlanner`, run in BBT's scheme (Algorithm 1: rounds over
``Q_current``/``Q_next``, ``NewBatch`` after ``rounds_per_batch`` rounds or when
``Q_next`` has nothing worth expanding).

Cost-to-go heuristic
--------------------
``h(v)`` is the least *nominal* cost of a path of graph edges from vertex ``v`` to the goal
vertex (a backward Dijkstra over the reversed edges, weights ``edge.data.cost``); ``inf``
when the goal cannot be reached from ``v`` in the current graph.  It is kept up to date
incrementally (:class:`CostToGo`): RRG-D only ever *adds* vertices and edges, and a new edge
``u -> v`` of cost ``c`` can only lower ``h(u)`` to ``c + h(v)``; the decreases are then
propagated backwards with a priority queue, as in LPA* / dynamic shortest paths for edge
insertions.  The result equals a from-scratch Dijkstra (:func:`dijkstra_cost_to_go`).

*Admissibility.*  A belief node ``n`` at ``v`` reaches the goal along a path of edges
``e_1..e_k``; the cost it adds is the sum of the *belief* edge costs, each of which is the
nominal edge cost plus ``dt sum_k tr(K_k' R K_k P^_k) >= 0`` (a trace of a product of
positive semidefinite matrices, :mod:`bbt.engine.propagation`).  Hence the cost of any solution
through ``n`` is at least ``n.c + sum_i cost(e_i) >= n.c + h(v)``.  Chance constraints,
the partial order and the goal constraints (:mod:`bbt.engine.goal`) only *remove* candidate
solutions, so they cannot make a solution cheaper: ``f(n) = n.c + h(v(n))`` never
overestimates the cost of the best solution through ``n`` in the current graph.  (The edge
costs must be non-negative, as they are for every backend here: energy plus time, or path
length.)

Ordering and pruning
--------------------
Within a round, the nodes of ``Q_current`` are popped in increasing ``f`` (ties by cost,
then id) instead of increasing ``c``, and expanded in groups of about ``chunk``
(node, edge) pairs; ``Terminate`` is checked after every group, so with ``stop="first"`` the
search ends at the group that found the first solution.  A new node that is expandable at
once (``f`` below the contour and ``c_best``) joins the round's priority queue instead of
waiting in ``Q_next`` (``best_first = True``): a round is then a batched best-first search
of its contour, not one breadth-first layer.  Measured to the first solution (10 seeds,
median propagations, BBT / informed): env1 3.01x -> 3.56x, env2 1.37x -> 2.37x, wall map
0.30x -> 0.53x; the first solutions found this way cost slightly more (env2 median 200.9
against 192.2), later batches improve them.  A node with
``f(n) >= c_best`` (the best solution cost, ``inf`` before the first solution) cannot lead
to a better solution *in the current graph*: it is not expanded, it leaves the queues and
is *parked* at its vertex.  Because the round pops in increasing ``f``, the first such node
ends the round ("``Q_current`` exhausted"): no node after it can improve ``c_best``.
Before the first solution this parks exactly the nodes at vertices that cannot reach the
goal yet (``h = inf``).

Parked nodes must be able to come back.  ``c_best`` only decreases, which only makes a
parked node more useless, but ``h`` also only decreases -- as RRG-D adds edges, a vertex
can get a new, cheaper way to the goal (or its first one) -- and that can bring
``n.c + h(v)`` below ``c_best`` again.  So after every batch the vertices whose ``h``
decreased (reported by :meth:`CostToGo.update`) have their parked nodes re-tested, and those
with ``f < c_best`` go back into ``Q_next`` (RRG-D also re-queues the nodes of every vertex
that gains an out-edge, as in BBT; with f-contours, raising ``L`` revives nodes too).
Thus, when the search ends, every alive node is either expanded along all of its vertex's
out-edges or parked with ``f >= c_best`` for the final graph, where ``h`` is exact: no
parked node could have improved the returned solution, and on the same samples an
exhaustive run finds the same best cost as BBT and RRBT (up to the order dependence of the
relaxed partial order, see ``tests/test_prop1.py``).

f-contours (``contour``, default 0.1)
-------------------------------------
Before the first solution ``c_best = inf`` prunes nothing, and BBT's rounds expand every
node of ``Q_current`` -- in BBT's env1/env2 runs 67-97% of the (node, edge) pairs it
propagates before its first solution belong to nodes with ``f`` above that solution's cost
(which an f-ordered search of the same graph would not need to expand).  So the
planner also keeps a contour ``L`` and expands only nodes with ``f < min(L, c_best)``; the
others are parked exactly as above.  When no node below the limit is left, ``L`` is raised
to ``(1 + contour) * max(L, f_min)`` (``f_min`` the least ``f`` of the parked nodes with
``f < c_best``, kept in a lazily cleaned heap) and the parked nodes below it come back; only
when none is left is a new batch drawn early (BBT's ``NewBatch`` when ``Q_next`` is empty).
``NewBatch`` after ``rounds_per_batch`` rounds is unchanged, and until the first solution
every batch also raises ``L`` once: ``h`` ignores the chance and goal constraints, and where
the feasible route costs far more than the nominal one (the wall map's detour to the
sensing strip) the nodes below ``L`` would otherwise keep the search busy batch after batch
(measured there: 4.8x fewer propagations to the first solution with the per-batch raise;
BBT / informed without it, layered rounds: env1 2.05x, env2 1.20x, wall 0.06x).
Within and across contours the search is best-first in ``f`` in batched groups, a batched
form of A*'s f-contours.  Completeness and the exhaustive result are unchanged: ``L`` only
postpones nodes, and a run ends only when nothing with ``f < c_best`` is parked.
``contour=None`` switches contours off (``L = inf``: plain f-ordered BBT).

Informed sampling
-----------------
Once a solution of cost ``c*`` exists, a sample ``x`` is useful only if a path through it
could cost less than ``c*``: ``lb(x_start, x) + lb(x, x_goal) < c*`` for any lower bound
``lb`` on the nominal cost of graph paths between two states.  Samples are drawn from the
usual collision-free uniform :class:`~bbt.engine.graph.Sampler` and rejected until one satisfies
this, at most ``max_tries`` draws; if none does (the informed set is tiny), the last uniform
sample is used and counted (``heuristic_stats["informed_fallback"]``).  All draws come from
the seeded sampler stream, so a seed still gives a deterministic run.

For the closed-form linear backend (:class:`steering.linear.ClosedFormLinear`, edge cost
``dt E_T(a, b) + w T dt`` with ``E_T`` the least energy ``sum u' R u`` reaching ``b`` from
``a`` in ``T`` steps), :class:`steering.linear.ClosedFormCostBound` is

    lb(a, b) = min( min_{T_min <= T <= T_cap} dt E_T(a, b) + w T dt,  w (T_cap + 1) dt ).

It is a lower bound of the cost of *every* path of closed-form edges from ``a`` to ``b``:
the edges' controls, concatenated, are one control sequence of ``T = T_1 + ... + T_k`` steps
that moves ``a`` to ``b`` (each edge reaches its target exactly), so their total energy is
at least ``E_T(a, b)`` and the path costs at least ``dt E_T(a, b) + w T dt`` with
``T >= T_min`` (the controllability index).  Horizons above ``T_cap`` cost at least
``w (T_cap + 1) dt`` from the time term alone, and ``T_cap = ceil(c* / (w dt))`` is chosen
at the first solution so that this term is at least ``c*``.  Horizons whose Gramian is
numerically singular are bounded by their time term alone (``E_T >= 0``).  The bound is
scaled by ``1 - 1e-6`` against round-off.  Unlike the per-edge cost (horizons up to the
backend's ``max_steps``), the bound minimises over all horizons, because a path's total
horizon is unbounded.  With ``w = 0`` the bound tends to 0 (the energy of a slow enough
motion vanishes for the double integrator), and for any other backend (Dubins, CasADi,
CVXPY) no bound is derived here: those planners sample uniformly, as BBT does
(``informed_sampling`` is reported as ``False`` by the planner).
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from bbt.base.params import Param
from bbt.base.protocols import Capability
from bbt.engine.belief import BeliefNode
from bbt.engine.graph import Graph, Sampler
from bbt.engine.search import BeliefPlanner
from bbt.plugins.planners.bbt import BATCH_PARAMS

__all__ = ["InformedBBT", "CostToGo", "dijkstra_cost_to_go",
           "InformedSampler", "make_cost_bound", "supports_informed_sampling",
           "DEFAULT_CONTOUR"]

# f is compared with c_best as c + h * (1 - _H_SLACK): h is a sum of edge costs in another
# order than the solution's cost, so it may exceed the true value by a few ulps.
_H_SLACK = 1e-12
# f-contour growth factor (InformedBBT(contour=...)); None disables contours.
DEFAULT_CONTOUR = 0.1


# ------------------------------------------------------------------------------------------
# the cost-to-go heuristic
def dijkstra_cost_to_go(graph: Graph, goal: int) -> np.ndarray:
    """From-scratch backward Dijkstra: least nominal cost from every vertex to ``goal``."""
    n = len(graph.states)
    into: list[list[int]] = [[] for _ in range(n)]
    for e in graph.edges:
        into[e.target].append(e.id)
    h = np.full(n, np.inf)
    h[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > h[u]:
            continue
        for eid in into[u]:
            e = graph.edges[eid]
            cand = e.data.cost + d
            if cand < h[e.source]:
                h[e.source] = cand
                heapq.heappush(heap, (cand, e.source))
    return h


class CostToGo:
    """``h(v)``: least nominal cost from ``v`` to the goal, updated as edges are added.

    :meth:`update` takes the edges added to the graph since the previous call: each new edge
    ``u -> v`` may lower ``h(u)`` to ``cost + h(v)``; every lowered vertex is pushed on a
    priority queue and the decreases are propagated backwards along in-edges (Dijkstra
    restricted to the affected vertices).  Edges are never removed, so values only decrease.
    """

    def __init__(self, graph: Graph, goal: int) -> None:
        self.graph = graph
        self.goal = int(goal)
        self.h: list[float] = []
        self.into: list[list[int]] = []
        self.seen_edges = 0
        self.relaxations = 0
        self.update()

    def __getitem__(self, v: int) -> float:
        return self.h[v]

    def values(self) -> np.ndarray:
        return np.array(self.h, dtype=float)

    def update(self) -> list[int]:
        """Take in the new vertices and edges; returns the vertices whose ``h`` decreased."""
        g = self.graph
        while len(self.h) < len(g.states):
            self.h.append(0.0 if len(self.h) == self.goal else math.inf)
            self.into.append([])
        h, heap = self.h, []
        for eid in range(self.seen_edges, len(g.edges)):
            e = g.edges[eid]
            c = e.data.cost
            if not c >= 0:
                raise ValueError(f"edge {eid} has cost {c}: the cost-to-go heuristic needs "
                                 "non-negative edge costs")
            self.into[e.target].append(eid)
            cand = c + h[e.target]
            if cand < h[e.source]:
                h[e.source] = cand
                heapq.heappush(heap, (cand, e.source))
        self.seen_edges = len(g.edges)
        changed: set[int] = set()
        while heap:
            d, u = heapq.heappop(heap)
            if d > h[u]:
                continue
            changed.add(u)
            for eid in self.into[u]:
                e = g.edges[eid]
                self.relaxations += 1
                cand = e.data.cost + d
                if cand < h[e.source]:
                    h[e.source] = cand
                    heapq.heappush(heap, (cand, e.source))
        return sorted(changed)


# ------------------------------------------------------------------------------------------
# informed sampling
def make_cost_bound(steering, c_star: float):
    """The steering backend's lower bound on path costs below ``c_star``, or ``None``.

    Backends with :attr:`~bbt.base.protocols.Capability.COST_BOUND` provide one (the
    closed-form linear steering with a positive time weight, see
    :class:`steering.linear.ClosedFormCostBound`).
    """
    if Capability.COST_BOUND not in steering.capabilities or not math.isfinite(c_star):
        return None
    return steering.cost_bound(c_star)


def supports_informed_sampling(steering) -> bool:
    """Whether the backend bounds path costs (:attr:`Capability.COST_BOUND`)."""
    return Capability.COST_BOUND in steering.capabilities


class InformedSampler:
    """SampleFree restricted to ``lb(x_start, x) + lb(x, x_goal) < c*`` once ``c*`` exists.

    Wraps the planner's uniform :class:`~bbt.engine.graph.Sampler` (same seeded stream); before the
    first solution it is that sampler.  ``stats`` counts ``informed_samples`` (accepted),
    ``informed_rejected`` (draws outside the informed set) and ``informed_fallback``
    (``max_tries`` draws without an informed one: the last uniform sample is returned).
    """

    def __init__(self, base: Sampler, steering, x_start, x_goal,
                 best_cost: Callable[[], float], stats: Counter, max_tries: int = 100) -> None:
        self.base = base
        self.steering = steering
        self.x_start = np.asarray(x_start, float)
        self.x_goal = np.asarray(x_goal, float)
        self.best_cost = best_cost
        self.stats = stats
        self.max_tries = int(max_tries)
        self.bound = None

    @property
    def dim(self) -> int:
        return self.base.dim

    def informed(self, X) -> np.ndarray:
        """Which states of ``X`` (k, n) lie in the informed set of the current ``c*``."""
        c = self.best_cost()
        X = np.atleast_2d(np.asarray(X, float))
        if not math.isfinite(c):
            return np.ones(len(X), dtype=bool)
        if self.bound is None:
            self.bound = make_cost_bound(self.steering, c)
        return self.bound(self.x_start, X) + self.bound(X, self.x_goal) < c

    def __call__(self) -> np.ndarray:
        x = self.base()
        if not math.isfinite(self.best_cost()):
            return x
        for i in range(self.max_tries):
            if i:
                x = self.base()
            if self.informed(x[None])[0]:
                self.stats["informed_samples"] += 1
                return x
            self.stats["informed_rejected"] += 1
        self.stats["informed_fallback"] += 1
        return x


# ------------------------------------------------------------------------------------------
# the planner
class InformedBBT(BeliefPlanner):
    """BBT with cost-to-go ordering and pruning, and informed sampling (module docstring).

    ``informed_sampling`` (default: ``settings.informed_sampling``) switches the informed
    sampler on or off; it is on only for backends with a cost bound
    (:func:`supports_informed_sampling`), see :attr:`informed_sampling`.  ``contour``
    (``alpha >= 0`` or ``None``) turns on f-contours: only nodes with ``f < L`` are expanded,
    and ``L`` is raised to ``(1 + alpha) * max(L, min f)`` when nothing below it is left.

    ``heuristic_stats`` counts ``parked`` (park events, a node may be parked repeatedly),
    ``revived``, ``contours`` (raises of ``L``) and the informed sampler's
    ``informed_samples``, ``informed_rejected`` and ``informed_fallback``.
    """

    name = "informed"
    best_first = True
    params = BATCH_PARAMS + (
        Param("informed_sampling", "bool", True, "after the first solution, sample only "
              "where a path could beat it (backends with a cost bound)"),
        Param("contour", "float", DEFAULT_CONTOUR, "f-contour growth factor alpha (unset: "
              "no contours, plain f-ordered BBT)", ge=0, nullable=True),
    )

    def _setup_search(self) -> None:
        self.h = CostToGo(self.graph, self.v_goal)
        self.heuristic_stats: Counter = Counter()
        self._parked: dict[int, dict[int, None]] = {}
        self._heap: list[tuple[float, int]] = []
        contour = self.settings.contour
        self.contour = contour
        self.limit_L = 0.0 if contour is not None else math.inf
        self.informed_sampling = (bool(self.settings.informed_sampling)
                                  and supports_informed_sampling(self.steering))
        if self.informed_sampling:
            self.graph.sampler = InformedSampler(
                self.sampler, self.steering, self.problem.x0, self.problem.goal.state,
                self._c_best, self.heuristic_stats)

    # -- the heuristic ---------------------------------------------------------------------
    def _c_best(self) -> float:
        return math.inf if self.best is None else self.best.cost

    def f(self, node: BeliefNode) -> float:
        """``n.c + h(v(n))``: a lower bound on the cost of any solution through ``node``."""
        return node.cost + self.h[node.vertex]

    def _f_test(self, node: BeliefNode) -> float:
        # h is a sum of edge costs in another order than the solution's cost: a few ulps off
        return node.cost + self.h[node.vertex] * (1.0 - _H_SLACK)

    def useless(self, node: BeliefNode) -> bool:
        """True when ``node`` cannot lead to a solution cheaper than the best one."""
        return self._f_test(node) >= self._c_best()

    def _expandable(self, node: BeliefNode) -> bool:
        return self._f_test(node) < min(self._c_best(), self.limit_L)

    def _park(self, node: BeliefNode) -> None:
        self._parked.setdefault(node.vertex, {})[node.id] = None
        heapq.heappush(self._heap, (self.f(node), node.id))
        self.heuristic_stats["parked"] += 1

    def _unpark(self, node: BeliefNode) -> None:
        parked = self._parked.get(node.vertex)
        if parked:
            parked.pop(node.id, None)

    def _is_parked(self, node: BeliefNode) -> bool:
        return node.alive and node.id in self._parked.get(node.vertex, ())

    def _revive(self, vertices, queue: dict) -> None:
        """Re-test the parked nodes of ``vertices`` (whose ``h`` decreased)."""
        for v in vertices:
            parked = self._parked.get(v)
            if not parked:
                continue
            for nid in list(parked):
                nd = self.tree.nodes[nid]
                if not nd.alive:
                    del parked[nid]
                elif self._expandable(nd):
                    del parked[nid]
                    queue[nid] = None
                    self.heuristic_stats["revived"] += 1
                else:                     # keep the contour heap's key = the current f
                    heapq.heappush(self._heap, (self.f(nd), nid))

    def _park_queued(self, queue: dict) -> None:
        """Park the alive nodes of ``queue`` (none of them expandable), so that
        :meth:`_raise_limit` sees them: a node created above the contour waits in
        ``Q_next``, not among the parked, and a raise of ``L`` that only they could use
        would otherwise be missed and a batch drawn instead."""
        nodes = self.tree.nodes
        for nid in list(queue):
            nd = nodes[nid]
            if nd.alive and not self._is_parked(nd):
                self._park(nd)
        queue.clear()

    def _raise_limit(self, queue: dict) -> bool:
        """f-contours: raise ``L`` past the least parked ``f < c_best``; False if none."""
        if self.contour is None:
            return False
        heap, nodes = self._heap, self.tree.nodes
        # drop entries of nodes no longer parked, or that cannot beat c_best (they stay
        # parked; _revive pushes them again if their h drops)
        while heap and (not self._is_parked(nodes[heap[0][1]])
                        or self.useless(nodes[heap[0][1]])):
            heapq.heappop(heap)
        if not heap:
            return False
        f_min = heap[0][0]
        self.limit_L = max(self.limit_L * (1.0 + self.contour),
                           f_min * (1.0 + self.contour), math.nextafter(f_min, math.inf))
        self.heuristic_stats["contours"] += 1
        while heap and heap[0][0] < self.limit_L:
            _, nid = heapq.heappop(heap)
            nd = nodes[nid]
            if self._is_parked(nd) and self._expandable(nd):
                self._unpark(nd)
                queue[nid] = None
                self.heuristic_stats["revived"] += 1
        return True

    def parked_count(self) -> int:
        return sum(1 for p in self._parked.values() for nid in p if self.tree.nodes[nid].alive)

    # -- Algorithm 1 with f-ordering ---------------------------------------------------------
    def _new_batch(self, q_next: dict) -> None:
        self.stats.batches += 1
        self.graph.batch(self.settings.batch_size, lambda v: self.queue_vertex(q_next, v),
                         budget=self.sample_budget)
        self._revive(self.h.update(), q_next)
        if self.best is None:
            # Before the first solution the contour also widens with every batch: h ignores
            # the chance and goal constraints, so when the feasible route runs far above
            # the nominal one (a detour to localise), the nodes below L would otherwise keep
            # the search busy batch after batch while L never reaches that route.
            self._raise_limit(q_next)
        self.report()

    def _live(self, queue: dict) -> bool:
        nodes = self.tree.nodes
        return any(nodes[i].alive and self._expandable(nodes[i]) for i in queue)

    def _round(self, q_current: dict, q_next: dict) -> bool:
        """Pop ``Q_current`` in increasing ``f``; returns True when ``Terminate`` holds.

        With ``best_first``, nodes created during the round that are expandable (``f`` below
        the contour and ``c_best``) join the round's priority queue at once instead of
        waiting for the next round, so a round is a best-first search of its contour.
        """
        nodes = self.tree.nodes
        heap = [(self.f(nd), nd.cost, nd.id) for nd in (nodes[i] for i in q_current)
                if nd.alive]
        heapq.heapify(heap)
        out, chunk, reexpand = self.graph.out, self.settings.chunk, self.settings.reexpand
        while heap:
            group: list[BeliefNode] = []
            pairs = 0
            while heap and pairs < chunk:
                nd = nodes[heap[0][2]]
                if not nd.alive:
                    heapq.heappop(heap)
                    continue
                if not self._expandable(nd):
                    break
                heapq.heappop(heap)
                group.append(nd)
                pairs += len(out[nd.vertex]) - (0 if reexpand else nd.expanded)
            if not group:
                break
            for nd in group:
                self._unpark(nd)
            for new in self.expand(group):
                if self.best_first and self._expandable(new):
                    heapq.heappush(heap, (self.f(new), new.cost, new.id))
                else:
                    q_next[new.id] = None
            if self.should_stop():
                for _, _, nid in heap:       # keep the unexpanded nodes queued
                    q_next[nid] = None
                return True
        # The rest cannot beat c_best (or lies beyond the contour) in the current graph:
        # "Q_current exhausted".
        for _, _, nid in heap:
            if nodes[nid].alive:
                self._park(nodes[nid])
        return False

    def _run(self) -> None:
        q_next: dict[int, None] = {}
        self._new_batch(q_next)
        # The first batch may give the start vertex no out-edge: draw batches until the
        # root is queued.  (Not until _live: the root's f is above the initial contour, so
        # it must go through a round, which parks it, before _raise_limit can see it.)
        while not any(self.tree.nodes[i].alive for i in q_next) and self.samples_left():
            if self.should_stop():
                return
            self._new_batch(q_next)
        q_current, q_next = q_next, {}
        rounds = 0
        while True:
            if q_current:
                if self._round(q_current, q_next):
                    return
                rounds += 1
            if self.should_stop():
                return
            limit = self.settings.rounds_per_batch
            if self.samples_left() and limit is not None and rounds >= limit:
                self._new_batch(q_next)
                rounds = 0
            while not self._live(q_next):
                self._park_queued(q_next)
                if self._raise_limit(q_next):
                    break
                if not self.samples_left() or self.should_stop():
                    return
                self._new_batch(q_next)
                rounds = 0
            q_current, q_next = q_next, {}
