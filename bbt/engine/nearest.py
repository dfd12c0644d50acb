"""Nearest-neighbour structure over the graph's vertices (weighted Euclidean metric).

A KD-tree (``scipy.spatial.cKDTree``) over the vertices present at the last rebuild plus a
brute-force scan of the vertices added since; the tree is rebuilt when that tail grows past
a fraction of the whole, so inserts are amortised O(log n) and queries stay exact.

Angle coordinates (``angles``, e.g. a heading) are embedded as ``w (cos t, sin t)`` so that
headings near ``pi`` and ``-pi`` are close (chordal distance on the circle).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from bbt.engine import instrument as _instr

__all__ = ["NearestNeighbors"]


class NearestNeighbors:
    """Exact nearest / radius queries under ``d(a, b) = ||w * (a - b)||``."""

    def __init__(self, dim: int, weights: np.ndarray | None = None, rebuild_every: int = 64,
                 angles=()):
        self.dim = dim
        self.w = np.ones(dim) if weights is None else np.asarray(weights, dtype=float)
        if self.w.shape != (dim,) or np.any(self.w < 0):
            raise ValueError(f"metric weights must be {dim} non-negative numbers")
        self.angles = tuple(int(i) for i in angles)
        if any(not 0 <= i < dim for i in self.angles):
            raise ValueError(f"angle indices must lie in [0, {dim})")
        self._lin = [i for i in range(dim) if i not in self.angles]
        self._pts = np.empty((max(16, rebuild_every), dim + len(self.angles)))
        self._n = 0
        self._tree: cKDTree | None = None
        self._tree_n = 0
        self.rebuild_every = rebuild_every

    def __len__(self) -> int:
        return self._n

    def _embed(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if not self.angles:
            return self.w * x
        a = list(self.angles)
        return np.concatenate([self.w[self._lin] * x[self._lin],
                               self.w[a] * np.cos(x[a]), self.w[a] * np.sin(x[a])])

    @_instr.timed("nearest")
    def add(self, x: np.ndarray) -> int:
        if self._n == len(self._pts):
            self._pts = np.concatenate([self._pts, np.empty_like(self._pts)])
        self._pts[self._n] = self._embed(x)
        self._n += 1
        tail = self._n - self._tree_n
        if tail >= max(self.rebuild_every, self._tree_n // 4):
            self._tree = cKDTree(self._pts[: self._n])
            self._tree_n = self._n
        return self._n - 1

    @_instr.timed("nearest")
    def nearest(self, x: np.ndarray) -> tuple[int, float]:
        """Index and distance of the nearest vertex (ties: lowest index)."""
        if self._n == 0:
            raise ValueError("no vertices")
        q = self._embed(x)
        best_i, best_d = -1, np.inf
        if self._tree is not None:
            d, i = self._tree.query(q)
            best_i, best_d = int(i), float(d)
            # exact ties inside the tree: the lowest index, as documented
            tied = self._tree.query_ball_point(q, best_d)
            if len(tied) > 1:
                pts = self._pts[tied]
                dd = np.sqrt(((pts - q) ** 2).sum(axis=1))
                best_i = min(int(t) for t, dt in zip(tied, dd, strict=True) if dt <= best_d)
        tail = self._pts[self._tree_n : self._n]
        if len(tail):
            dd = np.sqrt(((tail - q) ** 2).sum(axis=1))
            j = int(np.argmin(dd))
            if dd[j] < best_d:
                best_i, best_d = self._tree_n + j, float(dd[j])
        return best_i, best_d

    @_instr.timed("nearest")
    def within(self, x: np.ndarray, radius: float) -> np.ndarray:
        """Indices of vertices within ``radius`` (inclusive), sorted by distance then index."""
        q = self._embed(x)
        idx = []
        if self._tree is not None:
            idx.extend(self._tree.query_ball_point(q, radius))
        tail = self._pts[self._tree_n : self._n]
        if len(tail):
            dd = np.sqrt(((tail - q) ** 2).sum(axis=1))
            idx.extend((self._tree_n + np.flatnonzero(dd <= radius)).tolist())
        idx = np.array(sorted(idx), dtype=int)
        if len(idx) == 0:
            return idx
        d = np.sqrt(((self._pts[idx] - q) ** 2).sum(axis=1))
        return idx[np.lexsort((idx, d))]
