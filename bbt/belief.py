"""Belief nodes, the partial order of Bry & Roy, and per-vertex Pareto sets.

A belief node ``n`` at a graph vertex carries the state covariance ``n.P``, the estimation
error covariance ``n.Pt`` (the paper's ``P~``), the cost-to-come ``n.cost`` and its parent.
``n_a`` *dominates* ``n_b`` (``n_a < n_b`` in the paper) when

    n_a.cost <= n_b.cost  and  n_a.P <= n_b.P  and  n_a.Pt <= n_b.Pt

in the Loewner order (``X <= Y`` iff ``Y - X`` is positive semidefinite).  The paper writes
strict inequalities; we use non-strict ones so that a node equal to an existing one (the same
path re-propagated, as RRG-D re-queues the nodes of every vertex it connects) is recognised
as redundant instead of accumulating duplicates.  ``epsilon`` relaxes the covariance tests
as in RRBT (``P_a <= P_b + epsilon I``), which prunes more aggressively; ``epsilon = 0`` is
the exact order.  A small numerical tolerance ``tol`` (relative to the matrices' scale) makes
the test robust to round-off between the batched and the reference propagation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["BeliefNode", "BeliefTree", "loewner_leq", "loewner_leq_batch", "dominates",
           "dominance_relations"]


def loewner_leq(X: np.ndarray, Y: np.ndarray, epsilon: float = 0.0, tol: float = 1e-10) -> bool:
    """True when ``X <= Y + epsilon I`` in the Loewner order (up to ``tol`` relative)."""
    return bool(loewner_leq_batch(X[None], Y[None], epsilon, tol)[0])


def loewner_leq_batch(X: np.ndarray, Y: np.ndarray, epsilon: float = 0.0,
                      tol: float = 1e-10) -> np.ndarray:
    """``X[i] <= Y[i] + epsilon I`` for stacks of matrices (k, n, n) -> (k,) bool.

    The diagonal (a necessary condition) is tested first; eigenvalues only where it passes.
    """
    D = Y - X
    dX = np.abs(np.diagonal(X, axis1=1, axis2=2)).max(axis=1)
    dY = np.abs(np.diagonal(Y, axis1=1, axis2=2)).max(axis=1)
    slack = epsilon + tol * np.maximum(np.maximum(dX, dY), 1e-300)
    ok = (np.diagonal(D, axis1=1, axis2=2) >= -slack[:, None]).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size:
        ok[idx] = np.linalg.eigvalsh(D[idx])[:, 0] >= -slack[idx]
    return ok


def dominates(a: BeliefNode, b: BeliefNode, epsilon: float = 0.0, tol: float = 1e-10) -> bool:
    """True when node ``a`` dominates node ``b`` (cost, P and P~ all no larger)."""
    if a.cost > b.cost + tol * max(abs(b.cost), 1.0):
        return False
    return loewner_leq(a.P, b.P, epsilon, tol) and loewner_leq(a.Pt, b.Pt, epsilon, tol)


def dominance_relations(costs, Ps, Pts, c, P, Pt, epsilon=0.0, tol=1e-10):
    """Both dominance relations between one node ``(c, P, Pt)`` and stacked nodes at once.

    Returns ``(theirs, ours)``: ``theirs[i]`` when stacked node ``i`` dominates the single
    node, ``ours[i]`` when the single node dominates node ``i``.  With ``D = P - Ps[i]``,
    node ``i`` dominates iff ``lambda_min(D) >= -slack`` and is dominated iff
    ``lambda_max(D) <= slack`` (likewise for ``Pt``), so one batched eigenvalue call on the
    pairs that pass the cost and diagonal tests decides both.
    """
    ctol_t = tol * max(abs(c), 1.0)
    theirs = costs <= c + ctol_t
    ours = c <= costs + tol * np.maximum(np.abs(costs), 1.0)
    DP = P - Ps
    DT = Pt - Pts
    dP = np.diagonal(DP, axis1=1, axis2=2)
    dT = np.diagonal(DT, axis1=1, axis2=2)
    sP = epsilon + tol * np.maximum(
        np.maximum(np.abs(np.diagonal(Ps, axis1=1, axis2=2)).max(1), np.abs(np.diag(P)).max()),
        1e-300)
    sT = epsilon + tol * np.maximum(
        np.maximum(np.abs(np.diagonal(Pts, axis1=1, axis2=2)).max(1), np.abs(np.diag(Pt)).max()),
        1e-300)
    theirs &= (dP >= -sP[:, None]).all(1) & (dT >= -sT[:, None]).all(1)
    ours &= (dP <= sP[:, None]).all(1) & (dT <= sT[:, None]).all(1)
    idx = np.flatnonzero(theirs | ours)
    if idx.size:
        ev = np.linalg.eigvalsh(np.concatenate([DP[idx], DT[idx]]))
        m = idx.size
        lo_ok = (ev[:m, 0] >= -sP[idx]) & (ev[m:, 0] >= -sT[idx])
        hi_ok = (ev[:m, -1] <= sP[idx]) & (ev[m:, -1] <= sT[idx])
        theirs[idx] &= lo_ok
        ours[idx] &= hi_ok
    return theirs, ours


@dataclass(eq=False)
class BeliefNode:
    """One node of the belief tree.

    ``edge`` is the id of the graph edge from the parent's vertex to this node's vertex
    (-1 for the root); ``max_prob`` the largest collision probability along that edge.
    """

    id: int
    vertex: int
    P: np.ndarray
    Pt: np.ndarray
    cost: float
    parent: int = -1
    edge: int = -1
    max_prob: float = 0.0
    alive: bool = True
    children: list[int] = field(default_factory=list)
    expanded: int = 0     # how many of its vertex's out-edges it was propagated along
    pruned_at: int = -1   # number of nodes created when it was pruned (-1: alive)


class BeliefTree:
    """All belief nodes, the Pareto set of each vertex, and AppendBelief with pruning.

    ``order="cost"`` replaces the partial order by cost alone (one node per vertex): the
    ablation that shows why the partial order matters.
    """

    def __init__(self, epsilon: float = 0.0, tol: float = 1e-10, order: str = "partial") -> None:
        if epsilon < 0 or not np.isfinite(epsilon):
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon}")
        if order not in ("partial", "cost"):
            raise ValueError(f"order must be 'partial' or 'cost', got {order!r}")
        self.order = order
        self.epsilon = float(epsilon)
        self.tol = float(tol)
        self.nodes: list[BeliefNode] = []
        self.at_vertex: dict[int, list[int]] = {}
        self._stacks: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.pruned = 0

    def _stack(self, vertex: int):
        """(costs, Ps, Pts) of the alive nodes at ``vertex``, cached until membership changes."""
        st = self._stacks.get(vertex)
        if st is None:
            nodes = [self.nodes[i] for i in self.at_vertex[vertex]]
            st = (np.array([nd.cost for nd in nodes]), np.stack([nd.P for nd in nodes]),
                  np.stack([nd.Pt for nd in nodes]))
            self._stacks[vertex] = st
        return st

    # -- construction -------------------------------------------------------------------
    def add_root(self, vertex: int, P: np.ndarray, Pt: np.ndarray) -> BeliefNode:
        node = BeliefNode(id=len(self.nodes), vertex=vertex, P=P, Pt=Pt, cost=0.0)
        self.nodes.append(node)
        self.at_vertex.setdefault(vertex, []).append(node.id)
        return node

    def append(
        self, vertex: int, P: np.ndarray, Pt: np.ndarray, cost: float,
        parent: int, edge: int, max_prob: float = 0.0,
    ) -> BeliefNode | None:
        """AppendBelief: add the node unless an existing one at ``vertex`` dominates it.

        Every existing node the new one dominates is pruned with all its descendants.
        Returns the new node, or None when it was dominated.
        """
        candidate = BeliefNode(id=-1, vertex=vertex, P=P, Pt=Pt, cost=cost,
                               parent=parent, edge=edge, max_prob=max_prob)
        members = self.at_vertex.setdefault(vertex, [])
        eps, tol = self.epsilon, self.tol
        if members:
            costs, Ps, Pts = self._stack(vertex)
            if self.order == "cost":
                # Ablation: a total order on cost alone, one node per vertex (what planners
                # without the partial order of beliefs do).
                theirs = costs <= cost + tol * max(abs(cost), 1.0)
                ours = ~theirs
            else:
                theirs, ours = dominance_relations(costs, Ps, Pts, cost, P, Pt, eps, tol)
            if theirs.any():
                return None
            for nid in [members[j] for j in np.flatnonzero(ours)]:
                if self.nodes[nid].alive:
                    self.prune(nid)
            if not self.nodes[parent].alive:
                # The new node dominated one of its own ancestors (possible on a zero-cost
                # cycle) and so pruned the branch it hangs from: it goes with it.
                return None
        candidate.id = len(self.nodes)
        self.nodes.append(candidate)
        members.append(candidate.id)
        self._stacks.pop(vertex, None)
        self.nodes[parent].children.append(candidate.id)
        return candidate

    def prune(self, node_id: int) -> int:
        """Remove a node and all its descendants from the tree; returns how many."""
        count = 0
        stack = [node_id]
        while stack:
            nid = stack.pop()
            node = self.nodes[nid]
            if not node.alive:
                continue
            node.alive = False
            node.pruned_at = len(self.nodes)
            self.at_vertex[node.vertex].remove(nid)
            self._stacks.pop(node.vertex, None)
            count += 1
            stack.extend(node.children)
        self.pruned += count
        return count

    # -- queries --------------------------------------------------------------------------
    def alive_at(self, vertex: int) -> list[BeliefNode]:
        return [self.nodes[i] for i in self.at_vertex.get(vertex, [])]

    def alive_count(self) -> int:
        return sum(len(v) for v in self.at_vertex.values())

    def path_to(self, node_id: int) -> list[BeliefNode]:
        """Nodes from the root to ``node_id``."""
        out = []
        nid = node_id
        while nid >= 0:
            node = self.nodes[nid]
            out.append(node)
            nid = node.parent
        return out[::-1]
