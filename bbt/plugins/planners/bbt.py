"""Batch Belief Trees (Zheng & Tsiotras, Algorithm 1).

Exploration adds batches of ``m`` samples with RRG-D; exploitation propagates *every* node
of ``Q_current`` once along all outgoing edges (least cost first), collecting the new
non-dominated nodes in ``Q_next`` for the next round instead of searching exhaustively.

``NewBatch`` holds after ``rounds_per_batch`` rounds of the inner loop, or at once when
``Q_next`` is empty (and samples remain); ``Terminate`` is the :class:`Termination`.  When
``Q_next`` is empty and a batch brings no node into it (no new edge leaves a vertex that
has beliefs), further batches are drawn until one does or the sample budget is spent.
"""

from __future__ import annotations

from bbt.base.params import Param
from bbt.engine.search import BeliefPlanner

__all__ = ["BBT", "BATCH_PARAMS"]

#: The batch schedule of Algorithm 1 (BBT and the informed planner).
BATCH_PARAMS = (
    Param("batch_size", "int", 20, "m: samples per RRG-D batch", ge=1),
    Param("rounds_per_batch", "int", 4, "inner-loop rounds before NewBatch", ge=1),
)


class BBT(BeliefPlanner):
    """The Batch Belief Tree planner."""

    name = "bbt"
    params = BATCH_PARAMS

    def _new_batch(self, q_next: dict) -> None:
        self.stats.batches += 1
        self.graph.batch(self.settings.batch_size, lambda v: self.queue_vertex(q_next, v),
                         budget=self.sample_budget)
        self.report()

    def _fill(self, q_next: dict) -> bool:
        """Draw batches while ``q_next`` has no alive node and samples remain.

        Returns False when ``Terminate`` holds before such a batch (the caller stops)."""
        while not any(self.tree.nodes[i].alive for i in q_next) and self.samples_left():
            if self.should_stop():
                return False
            self._new_batch(q_next)
        return True

    def _run(self) -> None:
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
            for nd in self.expand(nodes):
                q_next[nd.id] = None
            rounds += 1
            if self.should_stop():
                return
            if self.samples_left() and (rounds >= self.settings.rounds_per_batch or not q_next):
                self._new_batch(q_next)
                rounds = 0
            if not self._fill(q_next):
                return
            q_current, q_next = q_next, {}
