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
from functools import lru_cache

import numpy as np

from bbt.engine import instrument as _instr
from bbt.engine import kernels as _kernels

__all__ = ["BeliefNode", "BeliefTree", "loewner_leq", "loewner_leq_batch", "dominates",
           "pairwise_relations", "ADDED", "DOMINATED", "SKIPPED"]

# status of a candidate in BeliefTree.append_batch
SKIPPED, DOMINATED, ADDED = 0, 1, 2


def loewner_leq(X: np.ndarray, Y: np.ndarray, epsilon: float = 0.0, tol: float = 1e-10,
                rel: float = 0.0) -> bool:
    """True when ``X <= Y + (epsilon + rel s) I`` in the Loewner order (up to ``tol``
    relative; ``s`` the largest diagonal entry of the pair)."""
    return bool(loewner_leq_batch(X[None], Y[None], epsilon, tol, rel)[0])


def loewner_leq_batch(X: np.ndarray, Y: np.ndarray, epsilon: float = 0.0,
                      tol: float = 1e-10, rel: float = 0.0) -> np.ndarray:
    """``X[i] <= Y[i] + (epsilon + rel s_i) I`` for stacks of matrices (k, n, n) -> (k,) bool,
    ``s_i`` the largest absolute diagonal entry of ``X[i]`` and ``Y[i]``.

    The diagonal (a necessary condition) is tested first; eigenvalues only where it passes.
    """
    D = Y - X
    dX = np.abs(np.diagonal(X, axis1=1, axis2=2)).max(axis=1)
    dY = np.abs(np.diagonal(Y, axis1=1, axis2=2)).max(axis=1)
    slack = epsilon + max(tol, rel) * np.maximum(np.maximum(dX, dY), 1e-300)
    ok = (np.diagonal(D, axis1=1, axis2=2) >= -slack[:, None]).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size:
        ok[idx] = np.linalg.eigvalsh(D[idx])[:, 0] >= -slack[idx]
    return ok


def dominates(a: BeliefNode, b: BeliefNode, epsilon: float = 0.0, tol: float = 1e-10,
              rel: float = 0.0) -> bool:
    """True when node ``a`` dominates node ``b`` (cost, P and P~ all no larger)."""
    if a.cost > b.cost + tol * max(abs(b.cost), 1.0):
        return False
    return (loewner_leq(a.P, b.P, epsilon, tol, rel)
            and loewner_leq(a.Pt, b.Pt, epsilon, tol, rel))


def pairwise_relations(c, P, Pt, costs, Ps, Pts, epsilon=0.0, tol=1e-10, rel=0.0):
    """Both dominance relations for aligned stacks of node pairs ``(a_k, b_k)``.

    ``c, P, Pt`` describe the nodes ``a_k`` ((k,), (k, n, n), (k, n, n), or broadcastable),
    ``costs, Ps, Pts`` the nodes ``b_k``.  Returns ``(b_dom_a, a_dom_b)``.  With
    ``D = P - Ps``, ``b`` dominates ``a`` iff ``lambda_min(D) >= -slack`` and ``a`` dominates
    ``b`` iff ``lambda_max(D) <= slack`` (likewise for ``Pt``), so one batched eigenvalue call
    on the pairs that pass the cost and diagonal tests decides both.  The slack is
    ``epsilon + max(tol, rel) * max|diag|`` of the pair (``rel``: the relative tolerance,
    the same on a 1 m and a 100 m map), the cost tolerance ``tol * max(|cost|, 1)``.
    """
    c = np.asarray(c, dtype=float)
    costs = np.asarray(costs, dtype=float)
    theirs = costs <= c + tol * np.maximum(np.abs(c), 1.0)
    ours = c <= costs + tol * np.maximum(np.abs(costs), 1.0)
    theirs, ours = np.broadcast_arrays(theirs, ours)
    theirs, ours = theirs.copy(), ours.copy()
    DP = P - Ps
    DT = Pt - Pts
    dP = np.diagonal(DP, axis1=-2, axis2=-1)
    dT = np.diagonal(DT, axis1=-2, axis2=-1)

    def scale(X):
        return np.abs(np.diagonal(X, axis1=-2, axis2=-1)).max(-1)

    ctol = max(tol, rel)
    sP = epsilon + ctol * np.maximum(np.maximum(scale(Ps), scale(P)), 1e-300)
    sT = epsilon + ctol * np.maximum(np.maximum(scale(Pts), scale(Pt)), 1e-300)
    sP = np.broadcast_to(sP, theirs.shape)
    sT = np.broadcast_to(sT, theirs.shape)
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


@lru_cache(maxsize=512)
def _pairs_below(g: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (j, i) with j < i < g (read-only, cached per size)."""
    jj, ii = np.triu_indices(g, 1)
    jj.setflags(write=False)
    ii.setflags(write=False)
    return jj, ii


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

    def __init__(self, epsilon: float = 0.0, tol: float = 1e-10, order: str = "partial",
                 rel: float = 0.0) -> None:
        if epsilon < 0 or not np.isfinite(epsilon):
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon}")
        if rel < 0 or not np.isfinite(rel):
            raise ValueError(f"rel must be a finite number >= 0, got {rel}")
        self.rel = float(rel)
        if order not in ("partial", "cost"):
            raise ValueError(f"order must be 'partial' or 'cost', got {order!r}")
        self.order = order
        self.epsilon = float(epsilon)
        self.tol = float(tol)
        self.nodes: list[BeliefNode] = []
        self.at_vertex: dict[int, list[int]] = {}
        self.pruned = 0
        self._member_arrays: dict[int, np.ndarray] = {}
        # cost, P and P~ of every node ever created, indexed by node id (grown by doubling)
        self._C = np.empty(0)
        self._Pa = np.empty((0, 0, 0))
        self._Pta = np.empty((0, 0, 0))

    def _store(self, node: BeliefNode) -> None:
        i = node.id
        if i >= self._C.shape[0]:
            cap = max(64, 2 * self._C.shape[0])
            n = node.P.shape[0]
            C = np.empty(cap)
            Pa = np.empty((cap, n, n))
            Pta = np.empty((cap, n, n))
            if i:
                C[:i], Pa[:i], Pta[:i] = self._C[:i], self._Pa[:i], self._Pta[:i]
            self._C, self._Pa, self._Pta = C, Pa, Pta
        self._C[i] = node.cost
        self._Pa[i] = node.P
        self._Pta[i] = node.Pt

    def _members(self, vertex: int) -> np.ndarray:
        """Ids of the alive nodes at ``vertex`` as an array, cached until membership changes."""
        arr = self._member_arrays.get(vertex)
        if arr is None:
            arr = np.array(self.at_vertex.get(vertex, ()), dtype=np.intp)
            self._member_arrays[vertex] = arr
        return arr

    # -- construction -------------------------------------------------------------------
    def add_root(self, vertex: int, P: np.ndarray, Pt: np.ndarray) -> BeliefNode:
        node = BeliefNode(id=len(self.nodes), vertex=vertex, P=P, Pt=Pt, cost=0.0)
        self.nodes.append(node)
        self._store(node)
        self.at_vertex.setdefault(vertex, []).append(node.id)
        self._member_arrays.pop(vertex, None)
        return node

    def append(
        self, vertex: int, P: np.ndarray, Pt: np.ndarray, cost: float,
        parent: int, edge: int, max_prob: float = 0.0,
    ) -> BeliefNode | None:
        """AppendBelief: add the node unless an existing one at ``vertex`` dominates it.

        Every existing node the new one dominates is pruned with all its descendants.
        Returns the new node, or None when it was dominated.
        """
        nodes, _ = self.append_batch([vertex], np.asarray(P)[None], np.asarray(Pt)[None],
                                     [cost], [parent], [edge], [max_prob])
        return nodes[0]

    @_instr.timed("append_belief")
    def append_batch(self, vertices, Ps, Pts, costs, parents, edges, max_probs=None):
        """AppendBelief for a sequence of candidates, exactly as if appended one by one.

        Candidate ``i`` is skipped (``status[i] = SKIPPED``) when its parent is no longer
        alive when its turn comes, rejected (``DOMINATED``) when a node alive at that moment
        at its vertex dominates it (or when it dominates its own parent's branch away), and
        added (``ADDED``) otherwise, pruning every node it dominates with its descendants.
        All dominance tests -- candidates against the nodes already at their vertex, and
        candidates against earlier candidates at the same vertex -- are evaluated in one
        vectorised call before the sequential pass, which then only reads booleans (with
        Numba, by the compiled Cholesky tests of :mod:`bbt.engine.kernels`, which decide like the
        eigenvalue tests of :func:`pairwise_relations` except within round-off of the
        boundary).

        Returns ``(nodes, status)``: the new node or None per candidate, and an int array.
        """
        k = len(vertices)
        vertices = [int(v) for v in vertices]
        costs = np.asarray(costs, dtype=float).reshape(k)
        Ps = np.asarray(Ps, dtype=float)
        Pts = np.asarray(Pts, dtype=float)
        max_probs = np.zeros(k) if max_probs is None else np.asarray(max_probs, dtype=float)
        eps, tol = self.epsilon, self.tol
        # candidate vs the nodes at its vertex now
        members = [self._members(v) for v in vertices]
        lens = np.fromiter((m.size for m in members), dtype=np.intp, count=k)
        mem = np.concatenate(members) if k else np.zeros(0, dtype=np.intp)
        ci = np.repeat(np.arange(k), lens)
        # candidate vs earlier candidates at the same vertex
        va = np.asarray(vertices, dtype=np.intp)
        order = np.argsort(va, kind="stable")
        bounds = np.flatnonzero(np.diff(va[order])) + 1
        ai_parts, bj_parts = [], []
        for grp in np.split(order, bounds):
            if grp.size > 1:
                jj, ii = _pairs_below(grp.size)           # jj < ii: earlier, later
                ai_parts.append(grp[ii])
                bj_parts.append(grp[jj])
        ai_a = np.concatenate(ai_parts) if ai_parts else np.zeros(0, dtype=np.intp)
        bj_a = np.concatenate(bj_parts) if bj_parts else np.zeros(0, dtype=np.intp)
        # (b dominates a, a dominates b) for the pairs (candidate, member) and (candidate,
        # earlier candidate)
        rels = []
        for ia, ib, cb, Pb, Ptb in ((ci, mem, self._C, self._Pa, self._Pta),
                                    (ai_a, bj_a, costs, Ps, Pts)):
            if ia.size == 0:
                rels.append((np.zeros(0, dtype=bool), np.zeros(0, dtype=bool)))
            elif self.order == "cost":
                # Ablation: a total order on cost alone, one node per vertex (what planners
                # without the partial order of beliefs do).
                b_dom = cb[ib] <= costs[ia] + tol * np.maximum(np.abs(costs[ia]), 1.0)
                rels.append((b_dom, ~b_dom))
            else:
                rel = _kernels.pairwise_relations(costs, Ps, Pts, cb, Pb, Ptb, eps, tol,
                                                  ia=ia, ib=ib, rel=self.rel)
                if rel is None:
                    rel = pairwise_relations(costs[ia], Ps[ia], Pts[ia], cb[ib], Pb[ib],
                                             Ptb[ib], eps, tol, self.rel)
                rels.append(rel)
        (bm, am), (bc_, ac_) = rels

        def per_candidate(mask, first, second):
            """For each candidate the list of ``second[p]`` over the pairs ``p`` with
            ``mask[p]`` and ``first[p]`` = that candidate (slices of one sorted list)."""
            hit = np.flatnonzero(mask)
            if hit.size == 0:
                return None
            f = first[hit]
            o = np.argsort(f, kind="stable")
            vals = second[hit][o].tolist()
            cut = np.searchsorted(f[o], np.arange(k + 1)).tolist()
            return [vals[cut[i]:cut[i + 1]] for i in range(k)]

        # relation lists: dominated by members / dominates members / by and over candidates
        none: list = [()] * k
        dom_by_mem = per_candidate(bm, ci, mem) or none
        doms_mem = per_candidate(am, ci, mem) or none
        dom_by_cand = per_candidate(bc_, ai_a, bj_a) or none
        doms_cand = per_candidate(ac_, ai_a, bj_a) or none

        nodes = self.nodes
        out: list[BeliefNode | None] = [None] * k
        status = np.zeros(k, dtype=np.int8)
        for i in range(k):
            parent = int(parents[i])
            if not nodes[parent].alive:
                status[i] = SKIPPED
                continue
            if any(nodes[j].alive for j in dom_by_mem[i]) or any(
                    out[j] is not None and out[j].alive for j in dom_by_cand[i]):
                status[i] = DOMINATED
                continue
            for j in doms_mem[i]:
                if nodes[j].alive:
                    self.prune(j)
            for j in doms_cand[i]:
                if out[j] is not None and out[j].alive:
                    self.prune(out[j].id)
            if not nodes[parent].alive:
                # The new node dominated one of its own ancestors (possible on a zero-cost
                # cycle) and so pruned the branch it hangs from: it goes with it.
                status[i] = DOMINATED
                continue
            v = vertices[i]
            node = BeliefNode(id=len(nodes), vertex=v, P=Ps[i], Pt=Pts[i],
                              cost=float(costs[i]), parent=parent, edge=int(edges[i]),
                              max_prob=float(max_probs[i]))
            nodes.append(node)
            self._store(node)
            self.at_vertex.setdefault(v, []).append(node.id)
            self._member_arrays.pop(v, None)
            nodes[parent].children.append(node.id)
            out[i] = node
            status[i] = ADDED
        return out, status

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
            self._member_arrays.pop(node.vertex, None)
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
