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


#: Members per block of a vertex index (one row of summaries per block).
_BLOCK = 16


def _tri(P: np.ndarray, Pt: np.ndarray) -> np.ndarray:
    """Rows of lower triangles, ``P`` then ``P~`` (entry ``(a, b)``, ``b <= a``, at
    ``a (a + 1) / 2 + b``): the layout the compiled AppendBelief pass reads."""
    il = np.tril_indices(P.shape[-1])
    return np.ascontiguousarray(np.concatenate([P[:, il[0], il[1]], Pt[:, il[0], il[1]]],
                                               axis=1))


def _summaries(cost: np.ndarray, tri: np.ndarray, n: int) -> np.ndarray:
    """Per node (cost and the rows of :func:`_tri`): cost, max|diag P|, max|diag P~|, the
    lower triangles (the columns ``SUMMARY_*`` of :mod:`bbt.engine.kernels`), shape
    (len(cost), 3 + n (n + 1))."""
    d = np.arange(n)
    d = d * (d + 1) // 2 + d
    out = np.zeros((cost.shape[0], 3 + tri.shape[1]))
    out[:, _kernels.SUMMARY_COST] = cost
    if cost.shape[0]:
        out[:, _kernels.SUMMARY_SCALE_P] = np.abs(tri[:, d]).max(axis=1)
        out[:, _kernels.SUMMARY_SCALE_T] = np.abs(tri[:, n * (n + 1) // 2 + d]).max(axis=1)
    out[:, _kernels.SUMMARY_TRI:] = tri
    return out


def _kd_order(summ: np.ndarray) -> np.ndarray:
    """An order of the rows of ``summ`` in which consecutive blocks of ``_BLOCK`` are the
    leaves of a k-d tree: each split halves a group (at a multiple of ``_BLOCK``) along the
    column with the widest spread (relative to the column's spread over all rows), so that
    every block's summaries are tight in every column.  Deterministic (stable sorts)."""
    m = summ.shape[0]
    order = np.arange(m)
    if m <= _BLOCK:
        return order
    cols = np.r_[_kernels.SUMMARY_COST, _kernels.SUMMARY_TRI:summ.shape[1]]
    X = summ[:, cols]
    span = X.max(axis=0) - X.min(axis=0)
    X = X / np.where(span > 0, span, 1.0)
    stack = [(0, m)]
    while stack:
        lo, hi = stack.pop()
        if hi - lo <= _BLOCK:
            continue
        idx = order[lo:hi]
        Y = X[idx]
        col = int(np.argmax(Y.max(axis=0) - Y.min(axis=0)))
        order[lo:hi] = idx[np.argsort(Y[:, col], kind="stable")]
        mid = lo + (-(-(hi - lo) // 2 // _BLOCK)) * _BLOCK
        if mid >= hi:
            mid = lo + _BLOCK
        stack.append((mid, hi))
        stack.append((lo, mid))
    return order


class _Arena:
    """The per-vertex indexes of a :class:`BeliefTree`, all in one set of arrays that the
    compiled AppendBelief pass reads in place.

    Vertex ``v`` owns the region ``[off, off + cap)`` (``off`` and ``cap`` multiples of
    ``_BLOCK``), whose first ``n`` rows hold node ids with copies of their cost, ``P`` and
    ``P~`` (contiguous, so that a scan reads memory in order), and the block summaries
    ``bmin`` / ``bmax``: row ``j`` is the smallest and the largest of each summary column
    (:func:`_summaries`) over the rows ``[j B, (j + 1) B)``.  ``P`` and ``P~`` are kept as
    lower triangles (:func:`_tri`), with their scales ``max|diag|`` in ``sP``, ``sT``.  A
    region is built in k-d order (:func:`_kd_order`: tight blocks) and appended to
    unordered; pruned nodes stay in it (the pass reads the alive flags), so the summaries
    bound a superset of the alive members and every skip stays exact.  A region is rebuilt
    (alive ids only) when it is loose -- as many dead or unordered rows as ordered alive
    ones -- or full; the arena is repacked when half of it
    is abandoned regions.  The nodes that the plain (all-pairs) path adds or prunes at a
    vertex with a region are noted (:meth:`note_added`, :meth:`note_pruned`) and join the
    region when it is next used, so switching between the two paths does not rebuild it.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.cap = self.end = self.garbage = 0
        self.ids = np.zeros(0, dtype=np.int64)
        self.cost = np.zeros(0)
        self.tri = np.zeros((0, n * (n + 1)))
        self.sP = np.zeros(0)
        self.sT = np.zeros(0)
        self.bmin = np.zeros((0, 3 + n * (n + 1)))
        self.bmax = np.zeros((0, 3 + n * (n + 1)))
        #: vertex -> [off, cap, used rows, sorted rows, dead rows]
        self.regions: dict[int, list[int]] = {}
        #: vertex -> ids the plain path added to a vertex with a region, not yet written
        self.pending: dict[int, list[int]] = {}
        self.pending_ids: set[int] = set()

    def _resize(self, cap: int) -> None:
        """New arrays of ``cap`` rows with every region packed from 0, in order."""
        old = (self.ids, self.cost, self.tri, self.sP, self.sT)
        oldb = (self.bmin, self.bmax)
        self.ids = np.zeros(cap, dtype=np.int64)
        self.cost = np.zeros(cap)
        self.sP = np.zeros(cap)
        self.sT = np.zeros(cap)
        self.tri = np.zeros((cap, self.n * (self.n + 1)))
        self.bmin = np.zeros((cap // _BLOCK, oldb[0].shape[1]))
        self.bmax = np.zeros((cap // _BLOCK, oldb[0].shape[1]))
        end = 0
        for reg in self.regions.values():
            off, rcap, used = reg[0], reg[1], reg[2]
            for new, src in zip((self.ids, self.cost, self.tri, self.sP, self.sT), old,
                                strict=True):
                new[end:end + used] = src[off:off + used]
            nb = -(-used // _BLOCK)
            for new, src in zip((self.bmin, self.bmax), oldb, strict=True):
                new[end // _BLOCK:end // _BLOCK + nb] = src[off // _BLOCK:off // _BLOCK + nb]
            reg[0] = end
            end += rcap
        self.cap, self.end, self.garbage = cap, end, 0

    def _alloc(self, rows: int) -> int:
        if self.end + rows > self.cap:
            live = self.end - self.garbage
            self._resize(max(2 * _BLOCK, 2 * (live + rows)) // _BLOCK * _BLOCK + _BLOCK)
        off = self.end
        self.end += rows
        return off

    def _summarize(self, off: int, first: int, last: int) -> None:
        """Block summaries of the rows ``[first, last)`` of the region at ``off`` (from the
        block holding row ``first``)."""
        lo = off + first // _BLOCK * _BLOCK
        hi = off + last
        if hi <= lo:
            return
        summ = _summaries(self.cost[lo:hi], self.tri[lo:hi], self.n)
        starts = np.arange(0, hi - lo, _BLOCK)
        b0 = lo // _BLOCK
        self.bmin[b0:b0 + starts.size] = np.minimum.reduceat(summ, starts, axis=0)
        self.bmax[b0:b0 + starts.size] = np.maximum.reduceat(summ, starts, axis=0)

    def build(self, vertex: int, ids: np.ndarray, tree: BeliefTree,
              room: int = 0) -> list[int]:
        """(Re)build ``vertex``'s region from the nodes ``ids`` in k-d order, with room for
        at least ``room`` more."""
        self.drop(vertex)
        ids = ids[_kd_order(_summaries(tree._C[ids], _tri(tree._Pa[ids], tree._Pta[ids]),
                                       self.n))]
        m = ids.size
        rcap = max(2 * _BLOCK, -(-2 * (m + room) // _BLOCK) * _BLOCK)
        off = self._alloc(rcap)
        reg = [off, rcap, m, m, 0]
        self.regions[vertex] = reg
        self._write(reg, 0, ids, tree)
        return reg

    def _write(self, reg: list[int], at: int, ids: np.ndarray, tree: BeliefTree) -> None:
        off = reg[0]
        m = ids.size
        self.ids[off + at:off + at + m] = ids
        self.cost[off + at:off + at + m] = tree._C[ids]
        if m:
            tri = _tri(tree._Pa[ids], tree._Pta[ids])
            self.tri[off + at:off + at + m] = tri
            summ = _summaries(tree._C[ids], tri, self.n)
            self.sP[off + at:off + at + m] = summ[:, _kernels.SUMMARY_SCALE_P]
            self.sT[off + at:off + at + m] = summ[:, _kernels.SUMMARY_SCALE_T]
        self._summarize(off, at, at + m)

    def region(self, vertex: int, tree: BeliefTree, room: int) -> list[int]:
        """``vertex``'s region with room for ``room`` more rows, rebuilt from the vertex's
        alive nodes when missing, loose or short of room; the nodes the plain path added
        meanwhile (:meth:`note_added`) are appended first."""
        reg = self.regions.get(vertex)
        late = self.pending.pop(vertex, None)
        if reg is not None and late:
            self.pending_ids.difference_update(late)
            alive = tree._alive
            late = [i for i in late if alive[i]]
            if reg[1] - reg[2] >= len(late) + room:
                self._write(reg, reg[2], np.array(late, dtype=np.int64), tree)
                reg[2] += len(late)
            else:
                reg = None
        if (reg is None or 2 * reg[4] > reg[2] or reg[2] - reg[3] > max(reg[3], 4 * _BLOCK)
                or reg[1] - reg[2] < room):
            ids = np.array(tree.at_vertex.get(vertex, ()), dtype=np.int64)
            reg = self.build(vertex, ids, tree, room)
        return reg

    def drop(self, vertex: int) -> None:
        """Forget ``vertex``'s region (a change the index did not see: rebuilt on use)."""
        old = self.regions.pop(vertex, None)
        if old is not None:
            self.garbage += old[1]
        late = self.pending.pop(vertex, None)
        if late:
            self.pending_ids.difference_update(late)

    def note_added(self, node: BeliefNode) -> None:
        """A node the plain AppendBelief path added: it joins its vertex's region when the
        region is next used (:meth:`region`), instead of the region being rebuilt."""
        if node.vertex in self.regions:
            self.pending.setdefault(node.vertex, []).append(node.id)
            self.pending_ids.add(node.id)

    def note_pruned(self, node: BeliefNode) -> None:
        """A node the plain path pruned: a dead row of its region (the pass reads the alive
        flags), or one fewer to append."""
        reg = self.regions.get(node.vertex)
        if reg is not None and node.id not in self.pending_ids:
            reg[4] += 1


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
    ablation that shows why the partial order matters.  ``index=True`` (with the compiled
    kernels) runs AppendBelief through per-vertex indexes (:class:`_Arena`) and a compiled
    sequential pass; ``index=False`` runs the plain all-pairs test.  Both decide alike.
    """

    def __init__(self, epsilon: float = 0.0, tol: float = 1e-10, order: str = "partial",
                 rel: float = 0.0, index: bool = True) -> None:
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
        # alive flags and child lists (first child, next sibling) by node id, for the
        # compiled AppendBelief pass, and that pass's work buffers
        self._alive = np.zeros(0, dtype=np.bool_)
        self._first_child = np.zeros(0, dtype=np.int64)
        self._next_sib = np.zeros(0, dtype=np.int64)
        self._buf = np.zeros(0, dtype=np.int64)
        #: Use the per-vertex index and the compiled sequential pass (when the compiled
        #: kernels are selected and ``order="partial"``); False: the plain all-pairs path.
        self.index = bool(index)
        #: Below this many (candidate, node at its vertex) pairs a batch takes the plain
        #: path, whose fixed cost is lower (the decisions are the same either way).
        self.index_min_pairs = 2048
        self._arena: _Arena | None = None
        #: work of the indexed pass (see :func:`bbt.engine.kernels.append_pass`): blocks
        #: skipped, blocks scanned, pairs tested in searches for a dominating node that
        #: found one / found none, pairs tested in searches for dominated nodes, and the
        #: number of dominated candidates
        self.index_counters = np.zeros(6, dtype=np.int64)

    def _reserve(self, size: int, n: int) -> None:
        """Room for node ids below ``size`` in the node arrays (grown by doubling)."""
        old = self._C.shape[0]
        if size <= old:
            return
        cap = max(64, 2 * old, size)
        used = min(len(self.nodes), old)
        C = np.empty(cap)
        Pa = np.empty((cap, n, n))
        Pta = np.empty((cap, n, n))
        alive = np.zeros(cap, dtype=np.bool_)
        first = np.full(cap, -1, dtype=np.int64)
        nxt = np.full(cap, -1, dtype=np.int64)
        if used:
            C[:used], Pa[:used], Pta[:used] = self._C[:used], self._Pa[:used], self._Pta[:used]
            alive[:used] = self._alive[:used]
            first[:used] = self._first_child[:used]
            nxt[:used] = self._next_sib[:used]
        self._C, self._Pa, self._Pta = C, Pa, Pta
        self._alive, self._first_child, self._next_sib = alive, first, nxt
        self._buf = np.empty((3, cap), dtype=np.int64)

    def _store(self, node: BeliefNode) -> None:
        i = node.id
        self._reserve(i + 1, node.P.shape[0])
        self._C[i] = node.cost
        self._Pa[i] = node.P
        self._Pta[i] = node.Pt
        self._alive[i] = True
        self._first_child[i] = -1
        self._next_sib[i] = -1
        if node.parent >= 0:
            self._next_sib[i] = self._first_child[node.parent]
            self._first_child[node.parent] = i
        if self._arena is not None:
            self._arena.note_added(node)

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
        if (k and self.index and self.order == "partial" and _kernels.append_pass_available()
                and sum(len(self.at_vertex.get(v, ())) for v in vertices)
                >= self.index_min_pairs):
            return self._append_indexed(vertices, Ps, Pts, costs, parents, edges, max_probs)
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
            """For each candidate with such pairs, the list of ``second[p]`` over the pairs
            ``p`` with ``mask[p]`` and ``first[p]`` = that candidate (slices of one sorted
            list, in pair order)."""
            hit = np.flatnonzero(mask)
            if hit.size == 0:
                return {}
            f = first[hit]
            o = np.argsort(f, kind="stable")
            fs = f[o]
            vals = second[hit][o].tolist()
            cut = (np.flatnonzero(fs[1:] != fs[:-1]) + 1).tolist()
            starts, ends = [0, *cut], [*cut, len(vals)]
            return {c: vals[a:b] for c, a, b in zip(fs[starts].tolist(), starts, ends,
                                                    strict=True)}

        # relation lists: dominated by members / dominates members / by and over candidates
        dom_by_mem = per_candidate(bm, ci, mem)
        doms_mem = per_candidate(am, ci, mem)
        dom_by_cand = per_candidate(bc_, ai_a, bj_a)
        doms_cand = per_candidate(ac_, ai_a, bj_a)

        nodes = self.nodes
        out: list[BeliefNode | None] = [None] * k
        status = np.zeros(k, dtype=np.int8)
        for i in range(k):
            parent = int(parents[i])
            if not nodes[parent].alive:
                status[i] = SKIPPED
                continue
            if any(nodes[j].alive for j in dom_by_mem.get(i, ())) or any(
                    out[j] is not None and out[j].alive for j in dom_by_cand.get(i, ())):
                status[i] = DOMINATED
                continue
            for j in doms_mem.get(i, ()):
                if nodes[j].alive:
                    self.prune(j)
            for j in doms_cand.get(i, ()):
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

    def _append_indexed(self, vertices, Ps, Pts, costs, parents, edges, max_probs):
        """:meth:`append_batch` by the compiled sequential pass over per-vertex indexes
        (:func:`bbt.engine.kernels.append_pass`): the same decisions, in the same order, as
        the all-pairs path, with most pairs ruled out by block summaries (necessary
        conditions of dominance) and the search for a dominating node stopped at the
        first one."""
        k = len(vertices)
        n = Ps.shape[1]
        n0 = len(self.nodes)
        self._reserve(n0 + k, n)
        if self._arena is None or self._arena.n != n:
            self._arena = _Arena(n)
        arena = self._arena
        slot_of: dict[int, int] = {}
        slot = np.fromiter((slot_of.setdefault(v, len(slot_of)) for v in vertices),
                           dtype=np.int64, count=k)
        room = np.bincount(slot, minlength=len(slot_of)).tolist()
        regs = [arena.region(v, self, r)                  # (may move other regions)
                for v, r in zip(slot_of, room, strict=True)]
        soff = np.array([r[0] for r in regs], dtype=np.int64)
        scount = np.array([r[2] for r in regs], dtype=np.int64)
        status = np.zeros(k, dtype=np.int8)
        buf = self._buf
        added, npruned = _kernels.append_pass(
            slot, np.asarray(parents, dtype=np.int64).reshape(k), costs,
            np.ascontiguousarray(Ps), np.ascontiguousarray(Pts), _tri(Ps, Pts), soff, scount,
            (arena.ids, arena.cost, arena.tri, arena.sP, arena.sT, arena.bmin, arena.bmax),
            _BLOCK,
            (self._C, self._Pa, self._Pta, self._alive, self._first_child, self._next_sib), n0,
            (self.epsilon, self.tol, max(self.tol, self.rel)),
            (status, buf[0], buf[1], buf[2], self.index_counters))
        # the Python side of the tree: node objects, child lists, per-vertex lists
        nodes = self.nodes
        out: list[BeliefNode | None] = [None] * k
        new_at: dict[int, list[int]] = {}
        for i in np.flatnonzero(status == ADDED).tolist():
            v = vertices[i]
            parent = int(parents[i])
            node = BeliefNode(id=len(nodes), vertex=v, P=Ps[i], Pt=Pts[i],
                              cost=float(costs[i]), parent=parent, edge=int(edges[i]),
                              max_prob=float(max_probs[i]))
            nodes.append(node)
            self.at_vertex.setdefault(v, []).append(node.id)
            nodes[parent].children.append(node.id)
            out[i] = node
            new_at.setdefault(v, []).append(node.id)
        if len(nodes) != n0 + added:
            raise RuntimeError("AppendBelief: the compiled pass and the tree disagree")
        for reg, used in zip(regs, scount.tolist(), strict=True):
            reg[2] = used           # the pass appended the new nodes to their regions
        if npruned:
            self.pruned += npruned
            hit: set[int] = set()
            for nid, when in zip(buf[0, :npruned].tolist(), buf[1, :npruned].tolist(),
                                 strict=True):
                node = nodes[nid]
                node.alive = False
                node.pruned_at = when
                hit.add(node.vertex)
                arena.note_pruned(node)
            alive = self._alive
            for v in hit:
                lst = self.at_vertex[v]
                lst[:] = [j for j in lst if alive[j]]
                self._member_arrays.pop(v, None)
        for v in new_at:
            self._member_arrays.pop(v, None)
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
            self._alive[nid] = False
            self.at_vertex[node.vertex].remove(nid)
            self._member_arrays.pop(node.vertex, None)
            if self._arena is not None:
                self._arena.note_pruned(node)
            count += 1
            stack.extend(node.children)
        self.pruned += count
        return count

    # -- queries --------------------------------------------------------------------------
    def covariances(self, ids) -> tuple[np.ndarray, np.ndarray]:
        """``P`` and ``P~`` of the nodes ``ids`` (stacked copies, in that order)."""
        return self._Pa[ids], self._Pta[ids]

    def costs(self, ids) -> np.ndarray:
        """The costs of the nodes ``ids``."""
        return self._C[ids]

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
