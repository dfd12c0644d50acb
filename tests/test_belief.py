"""Tests of bbt.engine.belief: the Loewner partial order and AppendBelief with pruning.

Dominance is re-implemented here by brute force (eigenvalues of the differences), and the
tree is shadowed by an independent record of every node's parent, so the expected outcome
of each append (rejected, or which nodes it prunes) is computed before the append.
Matrices are built from small integer factors so that dominance relations, ties and exact
duplicates actually occur (and no eigenvalue sits within round-off of a decision boundary).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bbt.engine.belief import BeliefTree, dominates, loewner_leq, loewner_leq_batch

N = 2
EPS_BRUTE = 1e-9


# ----------------------------------------------------------------------------- brute force


def leq_brute(X, Y, epsilon=0.0) -> bool:
    """X <= Y + epsilon I: the smallest eigenvalue of Y - X is >= -epsilon."""
    D = np.asarray(Y, float) - np.asarray(X, float)
    return bool(np.linalg.eigvalsh(0.5 * (D + D.T))[0] >= -epsilon - EPS_BRUTE)


def dom_brute(a, b, epsilon=0.0) -> bool:
    """(cost, P, Pt) ``a`` dominates ``b``."""
    return a[0] <= b[0] and leq_brute(a[1], b[1], epsilon) and leq_brute(a[2], b[2], epsilon)


# ----------------------------------------------------------------------------- strategies

factor = st.lists(st.integers(-1, 1), min_size=N * N, max_size=N * N)


def psd_from(f) -> np.ndarray:
    F = np.array(f, dtype=float).reshape(N, N)
    return F @ F.T


op = st.tuples(
    st.sampled_from(["new", "new", "new", "dup"]),
    st.integers(0, 2),          # vertex
    st.integers(0, 10**6),      # parent choice (among alive nodes)
    st.integers(1, 3),          # cost increment over the parent (edges cost > 0)
    factor,                     # P = F F'
    factor,                     # Pt = F F'
    st.integers(0, 10**6),      # which alive node to duplicate
)


# ----------------------------------------------------------------------------- the tree


@pytest.mark.parametrize("epsilon", [0.0, 0.5])
@settings(max_examples=100, deadline=None, derandomize=True)
@given(ops=st.lists(op, min_size=5, max_size=40))
def test_append_belief_against_brute_force(epsilon, ops):
    tree = BeliefTree(epsilon=epsilon)
    root = tree.add_root(0, np.eye(N), np.eye(N))
    parent_of = {root.id: -1}          # independent record of the tree's structure
    data = {root.id: (0.0, np.eye(N), np.eye(N), 0)}   # id -> (cost, P, Pt, vertex)
    dead: set[int] = set()
    rejected_dups = 0

    def alive_ids():
        return [i for i in parent_of if i not in dead]

    def descendants(roots):
        out, stack = set(), list(roots)
        while stack:
            i = stack.pop()
            if i in out:
                continue
            out.add(i)
            stack.extend(j for j, p in parent_of.items() if p == i)
        return out

    for kind, v, pchoice, inc, fP, fPt, dchoice in ops:
        alive = alive_ids()
        if kind == "dup":
            src = alive[dchoice % len(alive)]
            cost, P, Pt, v = data[src]
            P, Pt = P.copy(), Pt.copy()
            parent = alive[pchoice % len(alive)]
        else:
            parent = alive[pchoice % len(alive)]
            cost = data[parent][0] + inc
            P, Pt = psd_from(fP), psd_from(fPt)
        cand = (cost, P, Pt)
        members = [i for i in alive if data[i][3] == v]
        expect_reject = any(dom_brute(data[i][:3], cand, epsilon) for i in members)
        beaten = [i for i in members if dom_brute(cand, data[i][:3], epsilon)]
        expect_pruned = descendants(beaten) - dead
        n_before, pruned_before = len(tree.nodes), tree.pruned

        node = tree.append(v, P, Pt, cost, parent=parent, edge=7)

        if kind == "dup":
            assert node is None, "an exact duplicate of an alive node must be rejected"
            rejected_dups += 1
        if expect_reject:
            assert node is None
            assert len(tree.nodes) == n_before and tree.pruned == pruned_before
            assert {nd.id for nd in tree.nodes if not nd.alive} == dead
        else:
            assert node is not None
            assert node.id == n_before and node.alive
            assert node.vertex == v and node.parent == parent and node.edge == 7
            assert node.cost == cost
            assert np.array_equal(node.P, P) and np.array_equal(node.Pt, Pt)
            now_dead = {nd.id for nd in tree.nodes if not nd.alive}
            assert now_dead - dead == expect_pruned
            assert dead <= now_dead
            assert tree.pruned - pruned_before == len(expect_pruned)
            dead |= expect_pruned
            parent_of[node.id] = parent
            data[node.id] = (cost, P, Pt, v)

        # invariants after every append
        alive = alive_ids()
        assert tree.alive_count() == len(alive)
        for vert in range(3):
            at = sorted(nd.id for nd in tree.alive_at(vert))
            assert at == sorted(i for i in alive if data[i][3] == vert)
            for a in at:
                for b in at:
                    if a != b:
                        assert not dom_brute(data[a][:3], data[b][:3], epsilon), (a, b)
        for i in alive:         # no alive node below a pruned one
            j = parent_of[i]
            while j >= 0:
                assert j not in dead
                j = parent_of[j]
        for i in dead:
            assert not tree.nodes[i].alive
    assert tree.pruned == len(dead)


def test_duplicates_rejected_and_path():
    tree = BeliefTree()
    root = tree.add_root(0, np.eye(2), np.eye(2))
    a = tree.append(1, 2 * np.eye(2), np.eye(2), 1.0, parent=root.id, edge=0)
    assert a is not None
    assert tree.append(1, 2 * np.eye(2), np.eye(2), 1.0, parent=root.id, edge=3) is None
    # same covariances, lower cost: dominates and replaces
    b = tree.append(1, 2 * np.eye(2), np.eye(2), 0.5, parent=root.id, edge=1)
    assert b is not None and not a.alive and [n.id for n in tree.alive_at(1)] == [b.id]
    c = tree.append(2, np.eye(2), np.eye(2), 3.0, parent=b.id, edge=2)
    assert [n.id for n in tree.path_to(c.id)] == [root.id, b.id, c.id]
    # an incomparable node (lower cost, larger P) coexists
    d = tree.append(1, 3 * np.eye(2), np.eye(2), 0.1, parent=root.id, edge=4)
    assert d is not None and b.alive and c.alive
    # a node dominating b prunes b and its child c, but not d
    e = tree.append(1, np.eye(2), np.eye(2), 0.2, parent=root.id, edge=5)
    assert e is not None and not b.alive and not c.alive and d.alive
    assert tree.pruned == 3
    assert tree.alive_at(2) == []


def test_epsilon_validation():
    for bad in (-1e-3, np.nan, np.inf):
        with pytest.raises(ValueError):
            BeliefTree(epsilon=bad)


# ----------------------------------------------------------------------------- epsilon


def test_epsilon_relaxes_dominance_concrete():
    Pbig = np.diag([1.05, 1.0])
    for eps, expect_prune in ((0.0, False), (0.1, True)):
        tree = BeliefTree(epsilon=eps)
        root = tree.add_root(0, np.eye(2), np.eye(2))
        a = tree.append(1, np.eye(2), np.eye(2), 2.0, parent=root.id, edge=0)
        # cheaper, P slightly larger in one direction: dominates only within epsilon
        c = tree.append(1, Pbig, np.eye(2), 1.0, parent=root.id, edge=1)
        assert c is not None
        assert a.alive == (not expect_prune)
    for eps, expect_reject in ((0.0, False), (0.1, True)):
        tree = BeliefTree(epsilon=eps)
        root = tree.add_root(0, np.eye(2), np.eye(2))
        tree.append(1, Pbig, np.eye(2), 1.0, parent=root.id, edge=0)
        c = tree.append(1, np.eye(2), np.eye(2), 2.0, parent=root.id, edge=1)
        assert (c is None) == expect_reject


def random_psd(rng, n, k):
    F = rng.normal(size=(n, k))
    return F @ F.T


@settings(max_examples=100, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), e1=st.floats(0, 2), e2=st.floats(0, 2),
       n=st.integers(1, 4))
def test_loewner_leq_monotone_in_epsilon_and_matches_brute(seed, e1, e2, n):
    lo, hi = min(e1, e2), max(e1, e2)
    rng = np.random.default_rng(seed)
    k = 6
    X = np.stack([random_psd(rng, n, rng.integers(1, n + 1)) for _ in range(k)])
    Y = np.stack([X[i] + 0.3 * random_psd(rng, n, 1) - 0.3 * random_psd(rng, n, 1)
                  for i in range(k)])
    r_lo = loewner_leq_batch(X, Y, lo)
    r_hi = loewner_leq_batch(X, Y, hi)
    assert np.all(r_hi[r_lo]), "relaxing epsilon must keep every X <= Y + eps I"
    for i in range(k):
        for eps, r in ((lo, r_lo[i]), (hi, r_hi[i])):
            assert loewner_leq(X[i], Y[i], eps) == r
            m = np.linalg.eigvalsh(Y[i] - X[i])[0]
            if abs(m + eps) > 1e-7:              # away from the decision boundary
                assert r == (m >= -eps)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(fP=factor, fPt=factor, gP=factor, gPt=factor, c1=st.integers(0, 3),
       c2=st.integers(0, 3), eps=st.sampled_from([0.25, 0.5, 1.0, 2.0]))
def test_tree_epsilon_is_monotone(fP, fPt, gP, gPt, c1, c2, eps):
    """Whatever exact dominance rejects or prunes, epsilon dominance does too."""
    existing = (float(c1), psd_from(fP), psd_from(fPt))
    cand = (float(c2), psd_from(gP), psd_from(gPt))
    outcome = {}
    for e in (0.0, eps):
        tree = BeliefTree(epsilon=e)
        root = tree.add_root(0, np.zeros((N, N)), np.zeros((N, N)))
        m = tree.append(1, existing[1], existing[2], existing[0], parent=root.id, edge=0)
        c = tree.append(1, cand[1], cand[2], cand[0], parent=root.id, edge=1)
        outcome[e] = (c is None, not m.alive)
        assert (c is None) == dom_brute(existing, cand, e)
        assert (c is not None and not m.alive) == (
            not dom_brute(existing, cand, e) and dom_brute(cand, existing, e))
        nb = tree.nodes[m.id]
        cn = type(nb)(id=-1, vertex=1, P=cand[1], Pt=cand[2], cost=cand[0])
        assert dominates(nb, cn, e) == dom_brute(existing, cand, e)
    rej0, pr0 = outcome[0.0]
    rej1, pr1 = outcome[eps]
    assert rej1 or not rej0
    assert pr1 or rej1 or not pr0


def test_node_dominating_its_own_ancestor_leaves_no_alive_orphan():
    tree = BeliefTree()
    root = tree.add_root(0, np.eye(2), np.eye(2))
    a = tree.append(1, 2 * np.eye(2), np.eye(2), 1.0, parent=root.id, edge=0)
    b = tree.append(2, 2 * np.eye(2), np.eye(2), 1.0, parent=a.id, edge=1)   # zero-cost edge
    c = tree.append(1, np.eye(2), np.eye(2), 1.0, parent=b.id, edge=2)       # back at vertex 1
    assert not a.alive and not b.alive
    # c dominated its own ancestor a, pruning the branch it hangs from: it goes with it
    assert c is None
    alive = [n for n in tree.nodes if n.alive]
    assert [n.id for n in alive] == [root.id]
    assert all(p.alive for n in alive for p in tree.path_to(n.id))


batch_op = st.tuples(
    st.integers(0, 2),          # vertex
    st.integers(0, 10**6),      # parent choice (among nodes alive when the batch starts)
    st.integers(0, 3),          # cost increment (0: zero-cost edges make cycles bite)
    factor,
    factor,
)


@pytest.mark.parametrize("epsilon", [0.0, 0.5])
@pytest.mark.parametrize("order", ["partial", "cost"])
@settings(max_examples=80, deadline=None, derandomize=True)
@given(batches=st.lists(st.lists(batch_op, min_size=1, max_size=12), min_size=1, max_size=6))
def test_append_batch_equals_appending_one_by_one(epsilon, order, batches):
    """append_batch decides every candidate exactly as sequential appends would (a
    candidate whose parent died earlier in the batch is skipped), whatever the batch split."""
    from bbt.engine.belief import ADDED, DOMINATED, SKIPPED

    seq = BeliefTree(epsilon=epsilon, order=order)
    bat = BeliefTree(epsilon=epsilon, order=order)
    for t in (seq, bat):
        t.add_root(0, np.eye(N), np.eye(N))
    for batch in batches:
        alive = [nd.id for nd in seq.nodes if nd.alive]
        assert alive == [nd.id for nd in bat.nodes if nd.alive]
        if not alive:       # a zero-cost candidate dominated the root away
            break
        cands = []
        for v, pchoice, inc, fP, fPt in batch:
            parent = alive[pchoice % len(alive)]
            cands.append((v, psd_from(fP), psd_from(fPt), seq.nodes[parent].cost + inc, parent))
        expected = []
        for v, P, Pt, c, parent in cands:
            if not seq.nodes[parent].alive:
                expected.append(SKIPPED)
                continue
            node = seq.append(v, P, Pt, c, parent=parent, edge=3)
            expected.append(ADDED if node is not None else DOMINATED)
        nodes, status = bat.append_batch(
            [c[0] for c in cands], np.stack([c[1] for c in cands]),
            np.stack([c[2] for c in cands]), [c[3] for c in cands], [c[4] for c in cands],
            [3] * len(cands))
        assert status.tolist() == expected
        assert [n is not None for n in nodes] == [s == ADDED for s in expected]
        assert len(seq.nodes) == len(bat.nodes)
        for a, b in zip(seq.nodes, bat.nodes, strict=True):
            assert (a.id, a.vertex, a.parent, a.alive, a.cost) == (b.id, b.vertex, b.parent,
                                                                  b.alive, b.cost)
            assert np.array_equal(a.P, b.P) and np.array_equal(a.Pt, b.Pt)
        assert seq.pruned == bat.pruned


@pytest.mark.skipif(not __import__("bbt.engine.kernels", fromlist=["ENABLED"]).ENABLED,
                    reason="numba not available")
@pytest.mark.parametrize("epsilon", [0.0, 1e-3, 0.5])
def test_compiled_relations_equal_eigenvalue_relations(epsilon):
    """The compiled Cholesky-based Loewner tests decide like the eigenvalue tests, on
    random pairs, exact duplicates, scaled copies and small integer matrices with ties."""
    from bbt.engine import kernels as _kernels
    from bbt.engine.belief import pairwise_relations

    rng = np.random.default_rng(2)
    K, n = 4000, 4
    F = rng.standard_normal((K, n, n))
    P = F @ np.swapaxes(F, 1, 2)
    Pt = 0.5 * P
    G = rng.standard_normal((K, n, n)) * rng.choice([0.01, 0.3, 1.0], (K, 1, 1))
    Pb = P + rng.choice([-1.0, 1.0], (K, 1, 1)) * (G @ np.swapaxes(G, 1, 2))
    Ptb = 0.5 * Pb
    Pb[:300], Ptb[:300] = P[:300], Pt[:300]                  # duplicates
    Pb[300:600] = 1.5 * P[300:600]                           # scaled: a dominates b
    Ptb[300:600] = 1.5 * Pt[300:600]
    I = rng.integers(-1, 2, (500, n, n)).astype(float)       # integer matrices with ties
    P[600:1100] = I @ np.swapaxes(I, 1, 2)
    J = rng.integers(-1, 2, (500, n, n)).astype(float)
    Pb[600:1100] = J @ np.swapaxes(J, 1, 2)
    Pt[600:1100], Ptb[600:1100] = P[600:1100], Pb[600:1100]
    c = rng.uniform(0, 10, K)
    cb = np.where(rng.random(K) < 0.5, c, c + rng.normal(0, 1, K))
    fast = _kernels.pairwise_relations(c, P, Pt, cb, Pb, Ptb, epsilon, 1e-10)
    slow = pairwise_relations(c, P, Pt, cb, Pb, Ptb, epsilon, 1e-10)
    for f, s_ in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(f, s_)
    assert fast[0].sum() > 200 and fast[1].sum() > 200
