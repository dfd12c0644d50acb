"""Batch Belief Trees (Zheng & Tsiotras, Algorithm 1).

Exploration adds batches of ``m`` samples with RRG-D; exploitation propagates *every* node
of ``Q_current`` once along all outgoing edges (least cost first), collecting the new
non-dominated nodes in ``Q_next`` for the next round instead of searching exhaustively.

``NewBatch`` holds after ``rounds_per_batch`` rounds of the inner loop (when it is set), or
at once when ``Q_next`` is empty (and samples remain); ``Terminate`` is the
:class:`Termination`.  When ``Q_next`` is empty and a batch brings no node into it (no new
edge leaves a vertex that has beliefs), further batches are drawn until one does or the
sample budget is spent.

By default ``rounds_per_batch`` is unset: a batch's search runs until ``Q_next`` is empty,
over the vertices that can reach the goal (see ``park``), before the next batch comes.
Four rounds per batch, the setting of the published runs (which the paper files pin),
adds batches while the search is still under way; on env1 and env2 that cost 17-22 % more
propagations and 1.4-2x the time to the first solution, because four rounds do not carry
the search through a detour (``experiments/RESULTS_PERFORMANCE.md``, fourth round).  The
schedule does not change the exhausted tree (Proposition 1).

Postponing the nodes that cannot reach the goal (``park``, default on)
-----------------------------------------------------------------------
A node at a vertex from which no path of graph edges leads to the goal cannot be part of
a solution in the current graph, and neither can any node it would produce (every vertex
reachable from it lacks such a path too).  With ``park = True`` a round expands only the
nodes at vertices that reach the goal (:class:`bbt.engine.graph.GoalReach`); the others
are *parked* at their vertex and return to ``Q_next`` as soon as a batch gives their
vertex a path to the goal.  Before the first path from the start exists, this draws
batches without searching at all.  When the sample budget is spent every parked node
returns, so an exhaustive run ends with the same tree (Proposition 1); in between, the
search meets each vertex's edges later and on a denser graph, where many of the nodes an
early search would build are dominated on arrival.  ``park = False`` is Algorithm 1 as
published.
"""

from __future__ import annotations

from bbt.base.params import Param
from bbt.engine.graph import GoalReach
from bbt.engine.search import BeliefPlanner

__all__ = ["BBT", "BATCH_PARAMS"]

#: The batch schedule of Algorithm 1 (BBT and the informed planner).
BATCH_PARAMS = (
    Param("batch_size", "int", 20, "m: samples per RRG-D batch", ge=1),
    Param("rounds_per_batch", "int", 4, "inner-loop rounds before NewBatch (unset: "
          "NewBatch only when nothing is left to expand)", ge=1, nullable=True),
)

#: BBT's rounds between batches: unset by default, so that ``NewBatch`` holds when
#: ``Q_next`` is empty (the paper's other example of the condition).  Measured on env1 and
#: env2 over seeds 0-49 (``experiments/bench_schedules.py``): 22 % and 17 % fewer
#: propagations to the first solution than 4 rounds, and first solutions 1.4x and 2x
#: sooner, because the search reaches the depth of a detour before more samples come;
#: ``experiments/results/SUITE.md`` solves the same seeds.
ROUNDS = Param("rounds_per_batch", "int", None, "inner-loop rounds before NewBatch (unset: "
               "NewBatch when Q_next is empty, i.e. each batch is searched to the end)",
               ge=1, nullable=True)

#: BBT's own schedule switch (the informed planner parks by its cost-to-go instead).
PARK = Param("park", "bool", True,
             "postpone the nodes at vertices with no graph path to the goal (until one "
             "appears or the samples are spent)")


class BBT(BeliefPlanner):
    """The Batch Belief Tree planner."""

    name = "bbt"
    params = (BATCH_PARAMS[0], ROUNDS, PARK)

    def _new_batch(self, q_next: dict) -> None:
        self.stats.batches += 1
        self.graph.batch(self.settings.batch_size, lambda v: self.queue_vertex(q_next, v),
                         budget=self.sample_budget)
        if self._reach is not None:
            for v in self._reach.update():
                for nid in self._parked.pop(v, {}):
                    q_next[nid] = None
            if not self.samples_left():
                self._release(q_next)
        self.report()

    def _release(self, q_next: dict) -> None:
        """The sample budget is spent: every parked node returns and parking ends."""
        for parked in self._parked.values():
            for nid in parked:
                q_next[nid] = None
        self._parked.clear()
        self._reach = None

    def _split(self, nodes: list) -> list:
        """The nodes to expand now; the others are parked (see the module docstring)."""
        if self._reach is None:
            return nodes
        keep = []
        for nd in nodes:
            if nd.vertex in self._reach:
                keep.append(nd)
            else:
                self._parked.setdefault(nd.vertex, {})[nd.id] = None
                self.stats.parked += 1
        return keep

    def _fill(self, q_next: dict) -> bool:
        """Draw batches while ``q_next`` has no alive node and samples remain.

        Returns False when ``Terminate`` holds before such a batch (the caller stops)."""
        while not any(self.tree.nodes[i].alive for i in q_next) and self.samples_left():
            if self.should_stop():
                return False
            self._new_batch(q_next)
        return True

    def _run(self) -> None:
        self._parked: dict[int, dict[int, None]] = {}
        self._reach = GoalReach(self.graph, self.v_goal) if self.settings.park else None
        q_next: dict[int, None] = {}
        self._new_batch(q_next)
        # The first batch may give the start vertex no out-edge: keep drawing batches, as
        # after any round that leaves Q_next empty.
        if not self._fill(q_next):
            return
        q_current, q_next = q_next, {}
        rounds = 0
        while q_current:
            nodes = [self.tree.nodes[i] for i in q_current if self.tree.nodes[i].alive]
            nodes.sort(key=lambda nd: nd.cost)            # Pop: least cost first
            for nd in self.expand(self._split(nodes)):
                q_next[nd.id] = None
            rounds += 1
            if self.should_stop():
                return
            limit = self.settings.rounds_per_batch
            if self.samples_left() and ((limit is not None and rounds >= limit) or not q_next):
                self._new_batch(q_next)
                rounds = 0
            if not self._fill(q_next):
                return
            q_current, q_next = q_next, {}
