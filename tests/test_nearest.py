"""Tests of bbt.engine.nearest.NearestNeighbors against brute-force weighted distances."""

from __future__ import annotations

import numpy as np
import pytest

from bbt.engine.nearest import NearestNeighbors

MARGIN = 1e-9   # points this close to a query radius are not judged (round-off)


def brute_dist(points: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.sqrt((((points - q) * w) ** 2).sum(axis=1))


def check_nearest(nn: NearestNeighbors, pts: np.ndarray, q: np.ndarray, w: np.ndarray):
    d = brute_dist(pts, q, w)
    i, di = nn.nearest(q)
    assert 0 <= i < len(pts)
    assert di == pytest.approx(d.min(), rel=1e-12, abs=1e-12)
    assert d[i] == pytest.approx(d.min(), rel=1e-12, abs=1e-12)


def check_within(nn: NearestNeighbors, pts: np.ndarray, q: np.ndarray, w: np.ndarray, r):
    d = brute_dist(pts, q, w)
    got = nn.within(q, r)
    assert got.dtype.kind == "i"
    assert len(set(got.tolist())) == len(got), "no index twice"
    sure_in = set(np.flatnonzero(d <= r - MARGIN * max(r, 1.0)).tolist())
    maybe = set(np.flatnonzero(d <= r + MARGIN * max(r, 1.0)).tolist())
    assert sure_in <= set(got.tolist()) <= maybe
    # sorted by distance, then index
    dg = d[got]
    assert np.all(np.diff(dg) >= -1e-12 * max(r, 1.0))
    for a, b in zip(got[:-1], got[1:], strict=True):
        if np.array_equal(pts[a], pts[b]):
            assert a < b


@pytest.mark.parametrize("rebuild_every", [1, 4, 16, 64])
@pytest.mark.parametrize("dim,weighted", [(2, False), (4, True), (3, True)])
def test_queries_match_brute_force_while_inserting(rebuild_every, dim, weighted):
    rng = np.random.default_rng(100 * rebuild_every + dim)
    w = rng.uniform(0.1, 3.0, dim) if weighted else np.ones(dim)
    if weighted and dim == 3:
        w[1] = 0.0            # a zero weight ignores that coordinate
    nn = NearestNeighbors(dim, weights=w if weighted else None, rebuild_every=rebuild_every)
    pts = rng.uniform(-5, 5, (500, dim))
    pts[250:260] = pts[10]    # some exact duplicates, inserted later
    rebuilt_at = set()
    for k in range(500):
        assert nn.add(pts[k]) == k
        assert len(nn) == k + 1
        rebuilt_at.add(nn._tree_n)
        if k % 7 == 0 or k < 20 or k == 499:
            P = pts[: k + 1]
            for q in (rng.uniform(-6, 6, dim), pts[rng.integers(k + 1)]):
                check_nearest(nn, P, q, w)
                for r in (0.0, 0.5, 2.0, 20.0):
                    check_within(nn, P, q, w, r)
    # the structure went through several rebuilds and tails
    assert len(rebuilt_at) > 3


def test_exact_boundary_is_inclusive_in_tree_and_tail():
    # distances 5 exactly (3-4-5 triangles), representable without round-off
    ring = np.array([(3, 4), (4, 3), (-3, 4), (0, 5), (5, 0), (-4, -3), (0, -5)], float)
    inside = np.array([(1, 1), (0, 0), (2, -2)], float)
    outside = np.array([(5, 1), (4, 4), (6, 0)], float)
    pts = np.concatenate([ring, inside, outside])
    for rebuild_every in (1, 4, 100):
        nn = NearestNeighbors(2, rebuild_every=rebuild_every)
        for p in pts:
            nn.add(p)
        got = nn.within(np.zeros(2), 5.0)
        assert set(got.tolist()) == set(range(len(ring) + len(inside)))
        # order: distance, then index
        d = np.linalg.norm(pts[got], axis=1)
        assert np.all(np.diff(d) >= 0)
        assert list(got[-len(ring):]) == list(range(len(ring)))
        assert nn.within(np.zeros(2), 0.0).tolist() == [8]     # the point at the origin
        assert nn.nearest(np.zeros(2)) == (8, 0.0)


def test_weights_scale_distances():
    nn = NearestNeighbors(2, weights=np.array([2.0, 0.5]))
    nn.add(np.array([1.0, 0.0]))       # weighted distance 2 from the origin
    nn.add(np.array([0.0, 3.0]))       # weighted distance 1.5
    i, d = nn.nearest(np.zeros(2))
    assert (i, d) == (1, 1.5)
    assert nn.within(np.zeros(2), 1.5).tolist() == [1]
    assert nn.within(np.zeros(2), 2.0).tolist() == [1, 0]


def test_ties_between_tree_and_tail_go_to_lowest_index():
    for rebuild_every in (1, 2, 3, 64):
        nn = NearestNeighbors(2, rebuild_every=rebuild_every)
        for p in [(1, 0), (0, 1), (5, 5), (1, 0), (-1, 0), (1, 0)]:
            nn.add(np.array(p, float))
        assert nn.nearest(np.zeros(2)) == (0, 1.0)
        assert nn.nearest(np.array([1.0, 0.0])) == (0, 0.0)
        assert nn.within(np.array([1.0, 0.0]), 0.0).tolist() == [0, 3, 5]


def test_ties_inside_tree_go_to_lowest_index():
    rng = np.random.default_rng(0)
    for _ in range(300):
        nn = NearestNeighbors(2, rebuild_every=2)
        pts = rng.integers(-2, 3, (30, 2)).astype(float)
        for p in pts:
            nn.add(p)
        q = rng.integers(-2, 3, 2).astype(float) + 0.5 * rng.integers(0, 2, 2)
        d = np.linalg.norm(pts - q, axis=1)
        assert nn.nearest(q)[0] == int(np.flatnonzero(d == d.min())[0])


def test_empty_structure_and_bad_weights():
    nn = NearestNeighbors(3)
    assert len(nn) == 0
    with pytest.raises(ValueError):
        nn.nearest(np.zeros(3))
    out = nn.within(np.zeros(3), 10.0)
    assert out.shape == (0,) and out.dtype.kind == "i"
    with pytest.raises(ValueError):
        NearestNeighbors(3, weights=np.ones(2))
    with pytest.raises(ValueError):
        NearestNeighbors(2, weights=np.array([1.0, -1.0]))
    nn.add(np.array([1.0, 2.0, 3.0]))
    assert nn.nearest(np.zeros(3)) == (0, pytest.approx(np.sqrt(14.0)))
    assert nn.within(np.zeros(3), 1.0).tolist() == []


def test_angles_wrap_on_the_circle():
    nn = NearestNeighbors(3, np.array([1.0, 1.0, 0.5]), rebuild_every=4, angles=(2,))
    pts = [np.array([0.0, 0.0, 3.1]), np.array([0.0, 0.0, 0.0]), np.array([5.0, 5.0, -3.1])]
    for _ in range(3):          # enough inserts to put some of them in the KD-tree
        for p in pts:
            nn.add(p)
    i, d = nn.nearest(np.array([0.0, 0.0, -3.1]))
    assert i % 3 == 0                               # 3.1 is next to -3.1, not 0.0
    assert d == pytest.approx(0.5 * 2 * np.sin((2 * np.pi - 6.2) / 2), rel=1e-9)  # chord
    with pytest.raises(ValueError):
        NearestNeighbors(3, angles=(3,))
