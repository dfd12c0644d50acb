"""Rapidly-exploring Random Belief Trees (Bry & Roy, ICRA 2011), on the BBT engine.

One sample at a time is added with RRG-D (the same graph code as BBT, so the same samples
give the same graph); after every sample the belief queue is searched *exhaustively*: the
least-cost node is popped, propagated along all outgoing edges, and every new
non-dominated node goes back into the same queue, until the queue is empty.
"""

from __future__ import annotations

import heapq

from bbt.engine.search import BeliefPlanner

__all__ = ["RRBT"]


class RRBT(BeliefPlanner):
    """The RRBT baseline: sample, then search until the queue is empty."""

    name = "rrbt"

    def _run(self) -> None:
        heap: list[tuple[float, int]] = []
        pending: dict[int, None] = {}

        def push(vertex: int) -> None:
            self.queue_vertex(pending, vertex)

        while True:
            if self.should_stop() or not self.samples_left():
                return
            self.stats.batches += 1
            self.graph.batch(1, push, budget=self.sample_budget)
            self.report()
            for nid in pending:
                heapq.heappush(heap, (self.tree.nodes[nid].cost, nid))
            pending.clear()
            while heap:
                _, nid = heapq.heappop(heap)
                node = self.tree.nodes[nid]
                if not node.alive:
                    continue
                for new in self.expand([node]):
                    heapq.heappush(heap, (new.cost, new.id))
                if self.should_stop():
                    return
