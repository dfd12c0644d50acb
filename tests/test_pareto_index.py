"""The indexed AppendBelief (per-vertex block summaries + the compiled sequential pass)
decides exactly like the plain all-pairs path: same status for every candidate, same
nodes alive, same pruning moments, same per-vertex lists in the same order -- on random
sets (hypothesis, derandomised; integer factors so that ties, duplicates and dominance
occur), on larger seeded sets that make the index grow, go loose, rebuild and repack, and
on planner runs on env1 / env2 (same propagation counts, costs and tree sizes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bbt.engine import kernels as _kernels
from bbt.engine.belief import _BLOCK, BeliefTree

pytestmark = pytest.mark.skipif(not _kernels.ENABLED, reason="the index needs numba")

ROOT = Path(__file__).resolve().parents[1]


def _state(tree: BeliefTree):
    return ([(nd.id, nd.vertex, nd.parent, nd.alive, nd.pruned_at, nd.cost, nd.edge,
              sorted(nd.children)) for nd in tree.nodes],
            {v: list(ids) for v, ids in tree.at_vertex.items()}, tree.pruned)


def _run_both(n, epsilon, rel, batches, make, root_vertex=0, plain_every=0):
    """Apply the same batches to an indexed and a plain tree; compare after each batch.
    ``make(rng_values, alive_ids, tree)`` -> candidates (vertex, P, Pt, cost, parent).
    ``plain_every = p > 0``: every ``p``-th batch (and the one after it) of the indexed
    tree takes its plain path, which adds and prunes nodes at vertices that have regions."""
    plain = BeliefTree(epsilon=epsilon, rel=rel, index=False)
    fast = BeliefTree(epsilon=epsilon, rel=rel, index=True)
    fast.index_min_pairs = 0        # the indexed pass for every batch, however small
    for t in (plain, fast):
        t.add_root(root_vertex, np.eye(n), 0.5 * np.eye(n))
    used_index = False
    for t, batch in enumerate(batches):
        if plain_every:
            fast.index_min_pairs = 10**9 if t % plain_every in (1, 2) else 0
        all_ids = list(range(len(plain.nodes)))
        cands = make(batch, all_ids, plain)
        if not cands:
            continue
        args = ([c[0] for c in cands], np.stack([c[1] for c in cands]),
                np.stack([c[2] for c in cands]), [c[3] for c in cands],
                [c[4] for c in cands], list(range(len(cands))))
        before = fast.index_counters.sum()
        n_plain, s_plain = plain.append_batch(*args)
        n_fast, s_fast = fast.append_batch(*args)
        used_index |= fast.index_counters.sum() > before or fast._arena is not None
        assert s_fast.tolist() == s_plain.tolist()
        assert [x is None for x in n_fast] == [x is None for x in n_plain]
        assert _state(fast) == _state(plain)
        for a, b in zip(plain.nodes, fast.nodes, strict=True):
            assert np.array_equal(a.P, b.P) and np.array_equal(a.Pt, b.Pt)
    assert used_index
    return plain, fast


def _psd(f, n):
    F = np.array(f, dtype=float).reshape(n, n)
    return F @ F.T


cand = st.tuples(
    st.integers(0, 3),          # vertex
    st.integers(0, 10**6),      # parent (any node so far: dead parents are skipped)
    st.integers(0, 3),          # cost increment (0: zero-cost cycles)
    st.lists(st.integers(-1, 1), min_size=4, max_size=4),
    st.lists(st.integers(-1, 1), min_size=4, max_size=4),
)


@pytest.mark.parametrize("epsilon,rel", [(0.0, 0.0), (0.5, 0.0), (0.0, 0.3), (1e-3, 4e-3)])
@settings(max_examples=60, deadline=None, derandomize=True)
@given(batches=st.lists(st.lists(cand, min_size=1, max_size=40), min_size=1, max_size=8))
def test_indexed_equals_plain_on_random_sets(epsilon, rel, batches):
    def make(batch, ids, tree):
        return [(v, _psd(fP, 2), _psd(fT, 2), tree.nodes[ids[p % len(ids)]].cost + inc,
                 ids[p % len(ids)]) for v, p, inc, fP, fT in batch]

    _run_both(2, epsilon, rel, batches, make)


@pytest.mark.parametrize("n,epsilon,rel,seed", [(2, 0.0, 0.0, 0), (4, 0.0, 0.0, 1),
                                                (4, 0.0, 4e-3, 2), (4, 1e-3, 0.0, 3)])
def test_indexed_equals_plain_on_large_sets(n, epsilon, rel, seed):
    """Thousands of candidates on three vertices, most mutually incomparable (random
    rotations of a few spectra), so that regions grow past their capacity, go loose with
    pruned and unsorted rows, and are rebuilt and repacked."""
    rng = np.random.default_rng(seed)
    spectra = rng.uniform(0.1, 1.0, (6, n))

    def rnd_cov():
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        lam = spectra[rng.integers(6)] * rng.choice([0.9, 1.0, 1.1])
        return (Q * lam) @ Q.T

    def make(batch, ids, tree):
        out = []
        for _ in range(batch):
            p = ids[int(rng.integers(len(ids)))] if rng.random() < 0.9 else ids[-1]
            P = rnd_cov()
            Pt = 0.5 * P if rng.random() < 0.5 else rnd_cov()
            if rng.random() < 0.05 and len(out):       # exact duplicate of a candidate
                out.append(out[-1])
                continue
            out.append((int(rng.integers(3)), P, Pt,
                        tree.nodes[p].cost + float(rng.integers(0, 4)), p))
        return out

    plain, fast = _run_both(n, epsilon, rel, [64] * 40, make, root_vertex=9)
    c = fast.index_counters
    assert c[0] > 0 and c[1] > 0            # some blocks skipped, some scanned
    assert max(len(v) for v in plain.at_vertex.values()) > 4 * _BLOCK
    assert fast.pruned > 0


@pytest.mark.parametrize("n,epsilon,rel,seed,every", [(2, 0.0, 0.0, 4, 3), (4, 1e-3, 0.0, 5, 4),
                                                      (4, 0.0, 4e-3, 6, 5)])
def test_indexed_equals_plain_when_paths_alternate(n, epsilon, rel, seed, every):
    """The indexed tree alternates between its compiled pass and its plain path (as a
    planner does with batches above and below ``index_min_pairs``): the nodes the plain
    path adds and prunes at vertices with regions join those regions later, and every
    decision stays that of the all-pairs tree."""
    rng = np.random.default_rng(seed)

    def make(batch, ids, tree):
        out = []
        for _ in range(batch):
            p = ids[int(rng.integers(len(ids)))] if rng.random() < 0.8 else ids[-1]
            F = rng.integers(-2, 3, (n, n)).astype(float)
            P = F @ F.T + 0.1 * np.eye(n)
            Pt = 0.5 * P if rng.random() < 0.5 else (lambda G: G @ G.T)(
                rng.integers(-1, 2, (n, n)).astype(float))
            out.append((int(rng.integers(3)), P, Pt,
                        tree.nodes[p].cost + float(rng.integers(0, 3)), p))
        return out

    plain, fast = _run_both(n, epsilon, rel, [48] * 30, make, root_vertex=1,
                            plain_every=every)
    assert fast.pruned > 0 and fast.index_counters[1] > 0
    assert max(len(v) for v in plain.at_vertex.values()) > _BLOCK


@pytest.mark.slow
@pytest.mark.parametrize("env,seed,over", [
    ("double_integrator_env1", 3, []),
    ("double_integrator_env2", 1, []),
    ("double_integrator_env1", 0, ["planner.epsilon=0.0", "planner.epsilon_rel=0.0"]),
])
def test_indexed_equals_plain_on_planner_runs(env, seed, over):
    """Same propagations, costs, tree sizes and first-solution counts on env1 / env2
    (the exact order: 25 samples, exhausted)."""
    from bbt.api import load, plan

    problem, method = load(ROOT / "experiments" / f"{env}.toml", over)
    kw = (dict(stop="exhaust", max_samples=25) if over else dict(stop="first"))
    runs = [plan(problem, method, planner="bbt", seed=seed, time_limit=60,
                 pareto_index=flag, **kw) for flag in (False, True)]
    a, b = (r.stats for r in runs)
    for key in ("propagations", "belief_nodes", "belief_nodes_created", "pruned",
                "vertices", "edges"):
        assert a[key] == b[key], key
    assert runs[0].best_cost == runs[1].best_cost
    assert runs[0].first_solution_propagations == runs[1].first_solution_propagations
    assert a["belief_nodes"] > 0 and a["propagations"] > 0
