r"""Covariance propagation along edges (Zheng & Tsiotras, Sec. IV), batched.

Along an edge with nominal ``(x_bar_k, u_bar_k)`` and error dynamics
``x_{k+1} = A_k x_k + B_k u_k + G_k w_k``, ``y_k = C_k x_k + D_k v_k``, the Kalman filter and
the feedback ``u_k = u_bar_k + K_k x_hat_k`` give, for ``k = 1..T``:

.. math::

    \tilde P_{k^-} &= A_{k-1} \tilde P_{k-1} A_{k-1}^T + G_{k-1} G_{k-1}^T \\
    L_k &= \tilde P_{k^-} C_k^T (C_k \tilde P_{k^-} C_k^T + D_k D_k^T)^{-1} \\
    \tilde P_k &= (I - L_k C_k) \tilde P_{k^-} \\
    \hat P_k &= (A_{k-1} + B_{k-1} K_{k-1}) \hat P_{k-1} (A_{k-1} + B_{k-1} K_{k-1})^T
               + L_k C_k \tilde P_{k^-} \\
    P_k &= \hat P_k + \tilde P_k

with ``P^_0 = P_0 - P~_0`` at the edge's start.  ``D_k = sigma_k I``: the paper takes
``sigma_k`` as the sensing noise of the environment at the nominal state.  That is
optimistic where the robot's spread straddles the edge of an information region (the runs
that are actually outside it do not get the precise measurement).  With ``margin_sigma = c
> 0`` (default 1, ``[sensing] margin_sigma``) the region's precise noise is assumed only
when the nominal lies at least ``c sqrt(lambda_max(P_k[pos, pos]))`` inside the region, and
the outside noise otherwise; ``P_k = (A+BK) P^_{k-1} (A+BK)' + P~_{k^-}`` does not depend on
the measurement at step ``k``, so the choice is made before the update.  ``c = 0`` is the
paper's model.

With a sensor (:mod:`bbt.engine.sensing`: landmarks, symbolic measurements) the recursion
is the extended Kalman filter's linearised on the nominal: ``C_k = dh/dx(x_bar_k)`` and
``D_k = diag(noise_std(x_bar_k))`` per step (``EdgeData.H``, ``EdgeData.Rvar``), the rows
not available at step ``k`` (out of range, with the same margin rule on ``P_k``) removed
exactly.  Batches of such edges run the NumPy loop below with stacked ``C_k``; a sensor
with a constant ``C`` and one noise level (``full_state``) keeps the constant-``C`` paths
and their compiled kernels.

Edge cost of a belief: ``E[sum_k u_k' R u_k]`` under the policy.  Since ``E[x_hat_k] = 0``,

.. math::  E[u_k^T R u_k] = \bar u_k^T R \bar u_k + \mathrm{tr}(K_k^T R K_k \hat P_k),

so the cost added to a node is the steering backend's nominal cost (which already holds
``dt sum u_bar' R u_bar``, plus its time term) plus ``sum_{k=0}^{T-1} dt_k tr(K_k' R K_k P^_k)``
(both sums scaled by the step durations, approximating ``E int u' R u dt``; ``dt_k = dt``
except where an edge has its own step durations ``dts``, e.g. the shorter last step of a
Dubins edge, whose noise input ``G_k`` is then also the backend's, for that duration).

The chance constraint is checked at every step ``k = 1..T`` on the position marginal of
``N(x_bar_k, P_k)``.  :func:`propagate_batch` runs the recursion for many (belief, edge)
pairs at once as stacked arrays; :func:`propagate_reference` is the plain per-pair loop
(kept for tests, and used to record the full belief sequence of the returned plan).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bbt.base.records import frozen_new
from bbt.engine import instrument as _instr
from bbt.engine import kernels as _kernels
from bbt.engine.sensing import available_rows, masked

__all__ = ["EdgeData", "BatchResult", "PathBeliefs", "propagate_batch", "propagate_reference"]

# Reasons an edge propagation is rejected (counted in the plan's stats).
OK, CHANCE, NON_FINITE = 0, 1, 2
REASONS = {OK: "ok", CHANCE: "chance_constraint", NON_FINITE: "non_finite_covariance"}
_BLOWUP = 1e12


@dataclass(frozen=True, eq=False)
class EdgeData:
    """Everything the belief layer needs about one graph edge, precomputed once.

    ``A``, ``B``, ``G``, ``K`` are (T, ...) sequences, or None for the model's constants
    (``K_const`` then holds the constant gain).  ``dts`` (T,) are the step durations when
    they are not all the model's ``dt``; they weight the feedback cost of each step.
    ``noise_var[k]`` is the sensing variance at nominal state ``k`` and ``clearance[k]`` its
    distance to the nearest obstacle.
    """

    T: int
    pos: np.ndarray
    clearance: np.ndarray
    noise_var: np.ndarray
    cost: float
    K: np.ndarray
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    G: np.ndarray | None = None
    dts: np.ndarray | None = None
    time_invariant: bool = True
    depth: np.ndarray | None = None      # (T+1,) depth of the nominal inside its region
    out_var: float | None = None         # sensing variance outside every region
    # A nonlinear sensor (bbt.engine.sensing), linearised on the nominal: C_k (T+1, ny, n),
    # the variance of every row (T+1, ny) and q availability conditions g (T+1, ny, q) with
    # their gradients (T+1, ny, q, n) (row measured where all g <= 0).  None: constant C.
    H: np.ndarray | None = None
    Rvar: np.ndarray | None = None
    avail_g: np.ndarray | None = None
    avail_dg: np.ndarray | None = None


def _edge_data_defaults() -> dict:
    import dataclasses

    return {f.name: f.default for f in dataclasses.fields(EdgeData)
            if f.default is not dataclasses.MISSING}


_EDGE_DEFAULTS = _edge_data_defaults()
_EDGE_FIELDS = frozenset(f for f in EdgeData.__dataclass_fields__)
_EDGE_KEYS_OK: set[tuple] = set()        # key sets make_edge_data has validated


def make_edge_data(**fields) -> EdgeData:
    """``EdgeData(**fields)`` without the frozen dataclass's per-field ``__setattr__``
    (the graph makes one per edge): the same object, the unset fields at their defaults."""
    keys = tuple(fields)
    if keys not in _EDGE_KEYS_OK:           # (callers pass the same few key sets)
        missing = _EDGE_FIELDS.difference(fields).difference(_EDGE_DEFAULTS)
        if missing or not _EDGE_FIELDS.issuperset(fields):
            return EdgeData(**fields)       # let the dataclass report the error
        _EDGE_KEYS_OK.add(keys)
    return frozen_new(EdgeData, _EDGE_DEFAULTS, fields)


@dataclass
class BatchResult:
    """Result of :func:`propagate_batch` for N pairs (in the input order)."""

    ok: np.ndarray          # (N,) bool
    P: np.ndarray           # (N, n, n) final state covariance
    Pt: np.ndarray          # (N, n, n) final estimation-error covariance
    cost: np.ndarray        # (N,) cost added along the edge (nominal + feedback)
    max_prob: np.ndarray    # (N,) largest collision probability (or an upper bound of it
    #                         below delta, see Propagator.chance_probabilities) over the steps
    reason: np.ndarray      # (N,) int reason code (OK, CHANCE, NON_FINITE)
    steps: int              # total covariance steps computed
    worst_step: np.ndarray | None = None   # (N,) step of max_prob (for diagnosis/plots)


@dataclass
class PathBeliefs:
    """The belief sequence along one edge (or a concatenated path) from the reference."""

    P: np.ndarray       # (T+1, n, n)
    Pt: np.ndarray      # (T+1, n, n)
    Phat: np.ndarray    # (T+1, n, n)
    L: np.ndarray       # (T, n, ny) Kalman gains of steps 1..T
    probs: np.ndarray   # (T+1,) collision probability at each step (probs[0] = 0, not checked)
    cost: float         # cost added along the edge
    noise_var: np.ndarray | None = None   # (T+1,) sensing variance the prediction assumed
    #                                       (with a sensor: the smallest over the rows used)
    avail: np.ndarray | None = None       # (T+1, ny) rows the prediction used (a sensor)


class Propagator:
    """Batched belief propagation for one problem (model, controller R, chance constraint)."""

    def __init__(self, model, R: np.ndarray, chance, margin_sigma: float = 0.0,
                 sensor=None, marg=None) -> None:
        from bbt.engine.sensing import is_environment_sensor

        if not (margin_sigma >= 0 and np.isfinite(margin_sigma)):
            raise ValueError(f"margin_sigma must be a finite number >= 0, got {margin_sigma}")
        self.margin_sigma = float(margin_sigma)
        self.model = model
        self.R = np.asarray(R, dtype=float)
        self.dtR = model.dt * self.R        # the feedback-cost weight, see module docstring
        self.chance = chance
        self.pos = list(model.position)
        #: the state indices of the chance constraint's marginal: the position, then (for a
        #: robot with a footprint) the heading; the sensing-margin rule uses ``pos`` only
        self.marg = list(model.position) if marg is None else [int(i) for i in marg]
        if self.marg[:len(self.pos)] != self.pos:
            raise ValueError(f"marg must start with the position indices {self.pos}, "
                             f"got {self.marg}")
        self.GG = model.G @ model.G.T
        self.C = np.asarray(model.C, dtype=float)
        self.n = model.n
        # ekf: the edges carry C_k and R_k of a sensor (EdgeData.H); otherwise one constant C
        self.sensor = None if is_environment_sensor(sensor) else sensor
        self.ekf = False
        if self.sensor is not None:
            const = self.sensor.constant()
            if const is not None:
                self.C = np.asarray(const[0], dtype=float)
            else:
                self.ekf = True
        self.ny = int(self.sensor.ny) if self.ekf else self.C.shape[0]
        self.c_is_identity = ((not self.ekf) and self.C.shape == (self.n, self.n)
                              and bool(np.array_equal(self.C, np.eye(self.n))))
        self._tv_cache: dict[int, tuple] = {}
        self._gain_cache: dict[int, tuple] = {}
        self.store = _EdgeStore(len(self.marg), self.n)

    @_instr.timed("chance")
    def chance_pairs(self, T, skip, pos, covs, clearance):
        """Per pair ``(max_prob, worst_step, violated)`` over the steps ``1..T[i]`` of the
        padded arrays, from the evaluator's fused check where it has one (see
        :meth:`bbt.plugins.chance.MonteCarloChance.pair_decisions`), else None."""
        fused = getattr(self.chance, "pair_decisions", None)
        return None if fused is None else fused(T, skip, pos, covs, clearance)

    @_instr.timed("chance")
    def chance_probabilities(self, means, covs, clearance):
        """Collision probabilities for the accept/reject decision (may be upper bounds where
        the evaluator can prove the estimate is below delta; see MonteCarloChance)."""
        return self.chance.probabilities(means, covs, clearance, decide=True)

    # ------------------------------------------------------------------------------------
    @_instr.timed("propagation")
    def batch(self, P0: np.ndarray, Pt0: np.ndarray, edges: list[EdgeData]) -> BatchResult:
        _instr.event("propagate", self, P0=P0, Pt0=Pt0, edges=edges)
        res = propagate_batch(self, P0, Pt0, edges)
        _instr.count("propagations", len(edges))
        _instr.count("propagated_steps", res.steps)
        return res

    def tv_arrays(self, edge: EdgeData):
        """``(A, A + B K, G G', w K' (dt R) K)`` per step of ``edge`` (each (T, n, n); ``w``
        the step durations over ``dt``), computed once per edge and kept: the batched
        time-varying recursion stacks them instead of recomputing the products for every
        (node, edge) pair."""
        key = id(edge)
        hit = self._tv_cache.get(key)
        if hit is not None and hit[0] is edge:
            return hit[1]
        model, T, n = self.model, edge.T, self.n
        A = np.broadcast_to(model.A, (T, n, n)) if edge.A is None else np.asarray(edge.A)
        B = (np.broadcast_to(model.B, (T, *model.B.shape)) if edge.B is None
             else np.asarray(edge.B))
        K = np.asarray(edge.K)
        K = np.broadcast_to(K, (T, *K.shape)) if K.ndim == 2 else K[:T]
        Acl = A + B @ K
        KRK = np.swapaxes(K, -1, -2) @ self.dtR @ K
        if edge.dts is not None:
            KRK = KRK * (np.asarray(edge.dts, dtype=float) / model.dt)[:, None, None]
        GG = (np.broadcast_to(self.GG, (T, n, n)) if edge.G is None
              else edge.G @ np.swapaxes(edge.G, -1, -2))
        arrays = (A, Acl, GG, KRK)
        self._tv_cache[key] = (edge, arrays)
        return arrays

    def gain_arrays(self, K: np.ndarray):
        """``(A + B K, K' (dt R) K)`` of a constant gain, computed once per gain object."""
        hit = self._gain_cache.get(id(K))
        if hit is not None and hit[0] is K:
            return hit[1]
        arrays = (self.model.A + self.model.B @ K, K.T @ self.dtR @ K)
        self._gain_cache[id(K)] = (K, arrays)
        return arrays

    def reference(self, P0: np.ndarray, Pt0: np.ndarray, edge: EdgeData) -> PathBeliefs:
        return propagate_reference(self, P0, Pt0, edge)


class _EdgeStore:
    """The per-step data of every edge a :class:`Propagator` has propagated along, in
    concatenated arrays, and its scalars by row: a batch gathers its padded ``(N, Tmax +
    1)`` arrays with one fancy index each instead of concatenating every edge's arrays.

    Row 0 of the step arrays is the padding beyond an edge's end (noise variance 0,
    position 0, clearance and depth ``inf``).  Edges are registered on first use (by
    identity; the store keeps them, so identities stay unique) and their arrays are read
    then: an :class:`EdgeData` is not to be modified after it has been propagated along
    (as for :meth:`Propagator.tv_arrays`)."""

    def __init__(self, nm: int, n: int) -> None:
        self.nm, self.n = nm, n
        self.row_of: dict[int, int] = {}
        self.edges: list[EdgeData] = []
        self.rows = 0
        self.T = np.zeros(0, dtype=np.int64)
        self.start = np.zeros(0, dtype=np.int64)
        self.cost = np.zeros(0)
        self.out_var = np.zeros(0)
        self.has_depth = np.zeros(0, dtype=bool)
        self.gid = np.zeros(0, dtype=np.int64)      # constant-gain group, -1: time-varying
        self._gains: list[np.ndarray] = []
        self.steps = 1
        self.noise_var = np.zeros(1)
        self.pos = np.zeros((1, nm))
        self.clear = np.full(1, np.inf)
        self.depth = np.full(1, np.inf)
        # the time-varying per-step matrices (A, A + B K, G G', w K' R K) of the rows that
        # were propagated along in a time-varying batch; row 0 is zero padding
        self.tv_start = np.zeros(0, dtype=np.int64)     # 0: not stored yet
        self.tv_steps = 1
        self.tv = np.zeros((4, 1, n, n))

    def tv_stack(self, prop, urow: np.ndarray, uniq: list, Tmax: int) -> tuple:
        """``(A, Acl, GG, KRK)``, each ``(U, Tmax, n, n)``, of the rows ``urow`` (edges
        ``uniq``) padded with zeros beyond each edge's end (:meth:`Propagator.tv_arrays`,
        gathered from the store)."""
        if self.tv_start.shape[0] < self.rows:
            self.tv_start = self._grow(self.tv_start, self.rows, 0)
        starts = self.tv_start[urow]
        missing = np.flatnonzero(starts == 0).tolist()
        if missing:
            new = [uniq[j] for j in missing]
            lens = [int(e.T) for e in new]
            s0, total = self.tv_steps, sum(lens)
            if s0 + total > self.tv.shape[1]:
                grown = np.zeros((4, max(s0 + total, 2 * self.tv.shape[1]), self.n, self.n))
                grown[:, :s0] = self.tv[:, :s0]
                self.tv = grown
            at = s0
            for j, e, T in zip(missing, new, lens, strict=True):
                for q, X in enumerate(prop.tv_arrays(e)):
                    self.tv[q, at:at + T] = X
                self.tv_start[urow[j]] = at
                at += T
            self.tv_steps = at
            starts = self.tv_start[urow]
        ks = np.arange(Tmax)
        tidx = np.where(ks[None, :] < self.T[urow][:, None], starts[:, None] + ks[None, :], 0)
        return tuple(self.tv[q][tidx] for q in range(4))

    def _gain_id(self, e: EdgeData) -> int:
        if not e.time_invariant:
            return -1
        K = e.K
        for j, G in enumerate(self._gains):
            if G is K:
                return j
        for j, G in enumerate(self._gains):
            if np.array_equal(K, G):
                return j
        self._gains.append(K)
        return len(self._gains) - 1

    @staticmethod
    def _grow(a: np.ndarray, size: int, fill) -> np.ndarray:
        if size <= a.shape[0]:
            return a
        out = np.full((max(size, 2 * a.shape[0]), *a.shape[1:]), fill, dtype=a.dtype)
        out[:a.shape[0]] = a
        return out

    def lookup(self, edges) -> np.ndarray:
        """The rows of ``edges`` (registering the new ones)."""
        get = self.row_of.get
        rows = [get(id(e), -1) for e in edges]
        if -1 in rows:
            new = {}
            for e, r in zip(edges, rows, strict=True):
                if r < 0:
                    new.setdefault(id(e), e)
            self._register(list(new.values()))
            rows = [get(id(e)) for e in edges]
        return np.array(rows, dtype=np.int64)

    def _register(self, new: list[EdgeData]) -> None:
        k = len(new)
        r0, s0 = self.rows, self.steps
        lens = [int(e.T) + 1 for e in new]
        total = sum(lens)
        for name, fill in (("T", 0), ("start", 0), ("cost", 0.0), ("out_var", np.nan),
                           ("has_depth", False), ("gid", -1)):
            setattr(self, name, self._grow(getattr(self, name), r0 + k, fill))
        self.T[r0:r0 + k] = [e.T for e in new]
        self.start[r0:r0 + k] = s0 + np.cumsum([0, *lens[:-1]])
        self.cost[r0:r0 + k] = [e.cost for e in new]
        self.out_var[r0:r0 + k] = np.array([e.out_var for e in new], dtype=float)
        self.has_depth[r0:r0 + k] = [e.depth is not None for e in new]
        self.gid[r0:r0 + k] = [self._gain_id(e) for e in new]
        for name, fill in (("noise_var", 0.0), ("pos", 0.0), ("clear", np.inf),
                           ("depth", np.inf)):
            setattr(self, name, self._grow(getattr(self, name), s0 + total, fill))
        self.noise_var[s0:s0 + total] = np.concatenate([e.noise_var for e in new])
        self.pos[s0:s0 + total] = np.concatenate([e.pos for e in new])
        self.clear[s0:s0 + total] = np.concatenate([e.clearance for e in new])
        if any(e.depth is not None for e in new):
            self.depth[s0:s0 + total] = np.concatenate(
                [e.depth if e.depth is not None else np.full(n, np.inf)
                 for e, n in zip(new, lens, strict=True)])
        for j, e in enumerate(new):
            self.row_of[id(e)] = r0 + j
        self.edges += new
        self.rows, self.steps = r0 + k, s0 + total


def _sym(X: np.ndarray) -> np.ndarray:
    return 0.5 * (X + np.swapaxes(X, -1, -2))


def _lam_max2(S: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of stacked symmetric 2x2 matrices, in closed form."""
    a, b, c = S[..., 0, 0], 0.5 * (S[..., 0, 1] + S[..., 1, 0]), S[..., 1, 1]
    return 0.5 * (a + c) + np.sqrt((0.5 * (a - c)) ** 2 + b * b)


def _lam_max(S: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of stacked symmetric d x d matrices: closed form for d = 2
    (:func:`_lam_max2`), ``eigvalsh`` otherwise."""
    if S.shape[-1] == 2:
        return _lam_max2(S)
    if S.shape[-1] == 3:    # the compiled 3-D kernel's closed form, element by element
        flat = S.reshape(-1, 3, 3)
        out = np.array([_kernels._lam_max3(X) for X in flat], dtype=float)
        return out.reshape(S.shape[:-2])
    return np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, -1, -2)))[..., -1]


def sensing_variance(prop, edge: EdgeData, k: int, P_prior: np.ndarray) -> float:
    """Sensing variance assumed at step ``k`` of ``edge`` given the state covariance."""
    if prop.margin_sigma > 0 and edge.depth is not None:
        ix = np.ix_(prop.pos, prop.pos)
        lam = float(_lam_max(P_prior[ix]))
        if edge.depth[k] < prop.margin_sigma * np.sqrt(max(lam, 0.0)):
            return float(edge.out_var)
    return float(edge.noise_var[k])


def _stack_sensor(sorted_edges, rows, cols, N, Tmax, n, ny):
    """The sensor's C_k, variances and availability of ``N`` edges, padded to Tmax (unit
    variance, zero C beyond an edge's end, where the pair is no longer active)."""
    for e in sorted_edges:
        if e.H is None:
            raise ValueError("an edge without the sensor's C_k in a batch propagated with a "
                             "sensor (EdgeData.H is None)")
    Hs = np.zeros((N, Tmax + 1, ny, n))
    Vs = np.ones((N, Tmax + 1, ny))
    Hs[rows, cols] = np.concatenate([e.H for e in sorted_edges])
    Vs[rows, cols] = np.concatenate([e.Rvar for e in sorted_edges])
    has_g = sorted_edges[0].avail_g is not None
    Gs = DGs = None
    if has_g:
        q = sorted_edges[0].avail_g.shape[-1]
        Gs = np.full((N, Tmax + 1, ny, q), np.inf)
        DGs = np.zeros((N, Tmax + 1, ny, q, n))
        Gs[rows, cols] = np.concatenate([e.avail_g for e in sorted_edges])
        DGs[rows, cols] = np.concatenate([e.avail_dg for e in sorted_edges])
    return Hs, Vs, Gs, DGs, has_g


def propagate_batch(
    prop: Propagator, P0: np.ndarray, Pt0: np.ndarray, edges: list[EdgeData]
) -> BatchResult:
    """Propagate N beliefs ``(P0[i], Pt0[i])`` along ``edges[i]`` at once.

    Pairs are ordered by edge length so that the pairs still active at step ``k`` form a
    prefix of the stacked arrays; every step is a handful of batched matrix products.
    """
    N = len(edges)
    n, ny = prop.n, prop.ny
    if N == 0:
        return BatchResult(np.zeros(0, bool), np.empty((0, n, n)), np.empty((0, n, n)),
                           np.zeros(0), np.zeros(0), np.zeros(0, int), 0, np.zeros(0, int))
    # the edges' per-step data and scalars, from the propagator's store (row per edge)
    store = prop.store
    erow = store.lookup(edges)
    cost = store.cost[erow]
    Ts = store.T[erow]
    order = np.argsort(-Ts, kind="stable")
    Ts_sorted = Ts[order]
    Tmax = int(Ts_sorted[0])
    Pt = np.array(Pt0, dtype=float)[order]
    Ph = np.array(P0, dtype=float)[order] - Pt
    srow = erow[order]
    # padded to Tmax: step k of pair i is row start + k of the store while k <= T_i, the
    # padding row 0 beyond
    ks = np.arange(Tmax + 1)
    within = ks[None, :] <= Ts_sorted[:, None]
    sidx = np.where(within, store.start[srow][:, None] + ks[None, :], 0)
    noise_var = np.take(store.noise_var, sidx)
    pos = np.take(store.pos, sidx, axis=0)
    clear = np.take(store.clear, sidx)
    margin = prop.margin_sigma > 0 and bool(store.has_depth[srow].all())
    if margin:
        depth = np.take(store.depth, sidx)
        out_var = store.out_var[srow][:, None, None]
    # The constant-gain fast path needs one gain for the whole batch.
    gid = store.gid[srow]
    tv = not (gid[0] >= 0 and bool((gid == gid[0]).all()))
    ekf = prop.ekf
    if tv or ekf:
        # once per distinct edge of the batch (the nodes of a vertex share its out-edges),
        # in the order of first appearance; pair i uses row eidx[i]
        urow, first, eidx = np.unique(srow, return_index=True, return_inverse=True)
        rank = np.argsort(first, kind="stable")
        urow = urow[rank]
        eidx = np.argsort(rank)[eidx.reshape(-1)].astype(np.int64)
        uniq = [store.edges[r] for r in urow.tolist()]
        U = len(uniq)
        lens = store.T[urow] + 1
        rows = np.repeat(np.arange(U), lens)
        cols = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
    if tv:
        # per-edge A, A + B K, G G' and the weighted K' R K (cached on the propagator),
        # stacked once per distinct edge
        A, Acl, GG, KRK = store.tv_stack(prop, urow, uniq, Tmax)
    else:
        Kc = edges[int(order[0])].K
        A_c = prop.model.A
        Acl_c, KRK_c = prop.gain_arrays(Kc)
    C = prop.C
    c_is_identity = prop.c_is_identity
    if ekf:
        Hs, Vs, Gs, DGs, has_g = _stack_sensor(uniq, rows, cols, U, Tmax, n, ny)

    # Keep every step's position-marginal covariance for one vectorised chance check.
    compiled = None
    marg = prop.marg
    d = len(marg)
    plain = len(prop.pos) == 2 and marg == prop.pos    # the compiled 2-D kernels' case
    if ekf:
        pass                    # the EKF recursion runs in the NumPy loop below
    elif not tv and c_is_identity and plain:
        compiled = _kernels.propagate_time_invariant(
            Ph + Pt, Pt, Ts_sorted, noise_var, depth if margin else None,
            out_var if margin else None, prop.margin_sigma, prop.pos,
            A_c, Acl_c, prop.GG, KRK_c)
    elif tv and c_is_identity and plain:
        compiled = _kernels.propagate_time_varying(
            Ph + Pt, Pt, Ts_sorted, noise_var, depth if margin else None,
            out_var if margin else None, prop.margin_sigma, prop.pos, A, Acl, GG, KRK,
            eidx=eidx)
    elif c_is_identity and d == 3 and list(marg[:len(prop.pos)]) == list(prop.pos):
        # a 3-D position, or a planar position and the footprint's heading
        compiled = _kernels.propagate_marginal3(
            Ph + Pt, Pt, Ts_sorted, noise_var, depth if margin else None,
            out_var if margin else None, prop.margin_sigma, marg,
            A if tv else A_c, Acl if tv else Acl_c, GG if tv else prop.GG,
            KRK if tv else KRK_c, tv, eidx=eidx if tv else None, dpos=len(prop.pos))
    bad = np.zeros(N, dtype=bool)
    if compiled is not None:
        P_end, Pt, fb_cost, pcov = compiled
        steps = int(Ts_sorted.sum())
        Tmax_loop = 0
    else:
        pcov = np.zeros((N, Tmax + 1, d, d))
        fb_cost = np.zeros(N)
        steps = 0
        Tmax_loop = Tmax
        ix = np.ix_(prop.pos, prop.pos)
        ixm = np.ix_(marg, marg)
        eye_ny = np.eye(ny)
        if not tv:
            # Constant matrices: X -> M X M' is the linear map kron(M, M) on flattened X,
            # one (a, n^2) x (n^2, n^2) product instead of two broadcast batched products.
            KA_T = np.kron(A_c, A_c).T
            KAcl_T = np.kron(Acl_c, Acl_c).T
            KRK_flat = KRK_c.T.reshape(-1)
            GG_flat = prop.GG.reshape(-1)
    active = N
    for k in range(Tmax_loop):
        while active > 0 and Ts_sorted[active - 1] <= k:
            active -= 1
        a = active
        steps += a
        Pt_a, Ph_a = Pt[:a], Ph[:a]
        if tv:
            ea = eidx[:a]
            Ak, Aclk, GGk = A[ea, k], Acl[ea, k], GG[ea, k]
            fb_cost[:a] += np.einsum("bij,bji->b", KRK[ea, k], Ph_a)
            Pm = Ak @ Pt_a @ np.swapaxes(Ak, -1, -2) + GGk
        else:
            fb_cost[:a] += Ph_a.reshape(a, -1) @ KRK_flat
            Pm = (Pt_a.reshape(a, -1) @ KA_T + GG_flat).reshape(a, n, n)
        if tv:
            AclPhAcl = Aclk @ Ph_a @ np.swapaxes(Aclk, -1, -2)
        else:
            AclPhAcl = (Ph_a.reshape(a, -1) @ KAcl_T).reshape(a, n, n)
        var = noise_var[:a, k + 1, None, None]
        if margin:
            # P_{k+1} = Acl P^ Acl' + Pm is known before the update: trust the region only
            # where the nominal is margin_sigma standard deviations inside it.
            lam = _lam_max((AclPhAcl + Pm)[(slice(None), *ix)])
            trust = depth[:a, k + 1] >= prop.margin_sigma * np.sqrt(lam)
            var = np.where(trust[:, None, None], var, out_var[:a])
        if ekf:
            # C_k, R_k of the sensor at the nominal; unavailable rows removed exactly
            ea = eidx[:a]
            Ck, vk = Hs[ea, k + 1], Vs[ea, k + 1]
            if has_g:
                av = available_rows(Gs[ea, k + 1], DGs[ea, k + 1], AclPhAcl + Pm,
                                    prop.margin_sigma)
                Ck, vk = masked(Ck, vk, av)
            CPm = Ck @ Pm
            S = CPm @ np.swapaxes(Ck, -1, -2) + vk[:, :, None] * eye_ny
            LT = np.linalg.solve(S, CPm)               # (a, ny, n) = L'
            LCPm = np.swapaxes(LT, -1, -2) @ CPm       # L C Pm
            Pt_new = _sym(Pm - LCPm)
        elif c_is_identity:
            # S = Pm + v I,  P~+ = (I - L) Pm = v S^-1 Pm,  L C Pm = Pm - P~+
            Pt_new = _sym(var * np.linalg.solve(Pm + var * eye_ny, Pm))
            LCPm = Pm - Pt_new
        else:
            CPm = C @ Pm
            S = CPm @ C.T + var * eye_ny
            LT = np.linalg.solve(S, CPm)               # (a, ny, n) = L'
            LCPm = np.swapaxes(LT, -1, -2) @ CPm       # L C Pm
            Pt_new = _sym(Pm - LCPm)
        Pt[:a] = Pt_new
        Ph[:a] = _sym(AclPhAcl + LCPm)
        pcov[:a, k + 1] = (Ph[:a] + Pt[:a])[(slice(None), *ixm)]
    if compiled is None:
        P_end = Ph + Pt
    finite = np.isfinite(P_end).all(axis=(1, 2)) & np.isfinite(Pt).all(axis=(1, 2))
    finite &= np.abs(P_end).max(axis=(1, 2), initial=0.0) < _BLOWUP
    finite &= np.isfinite(pos).all(axis=(1, 2))
    bad |= ~finite

    # Chance constraint at steps 1..T of every pair: read in place where the evaluator
    # can, else gathered for one call.
    fused = prop.chance_pairs(Ts_sorted, bad, pos, pcov, clear) if d == 2 else None
    if fused is not None:
        max_prob, worst_step, viol = fused
    else:
        mask = within
        mask[:, 0] = False
        mask &= ~bad[:, None]
        # the steps in row-major order, as a boolean mask would gather them (np.take on a
        # flat index is ~3x faster than the mask on the (N, T, ...) arrays)
        at = np.flatnonzero(mask)
        vals = np.zeros(0)
        if at.size:
            vals = prop.chance_probabilities(
                np.take(pos.reshape(-1, pos.shape[-1]), at, axis=0),
                np.take(pcov.reshape(-1, d * d), at, axis=0).reshape(-1, d, d),
                np.take(clear.reshape(-1), at))
        reduced = _kernels.pair_reduce(at, vals, Tmax + 1, N, prop.chance.delta)
        if reduced is not None:
            max_prob, worst_step, viol = reduced
        else:
            probs = np.zeros(N * (Tmax + 1))
            probs[at] = vals
            probs = probs.reshape(N, Tmax + 1)
            max_prob = probs.max(axis=1)
            worst_step = probs.argmax(axis=1)
            viol = (probs >= prop.chance.delta).any(axis=1)
    reason = np.where(bad, NON_FINITE, np.where(viol, CHANCE, OK))

    inv = np.empty(N, dtype=int)
    inv[order] = np.arange(N)
    out_P = P_end[inv]
    out_Pt = Pt[inv]
    reason = reason[inv]
    return BatchResult(
        ok=reason == OK, P=out_P, Pt=out_Pt, cost=cost + fb_cost[inv],
        max_prob=max_prob[inv], reason=reason, steps=int(steps), worst_step=worst_step[inv],
    )


def propagate_reference(
    prop: Propagator, P0: np.ndarray, Pt0: np.ndarray, edge: EdgeData
) -> PathBeliefs:
    """Plain per-pair loop of the recursion above, step by step (reference/recording)."""
    model = prop.model
    T, n = edge.T, prop.n
    C = prop.C
    ny = prop.ny
    ekf = prop.ekf
    avail = np.zeros((T + 1, ny), dtype=bool) if ekf else None
    P = np.zeros((T + 1, n, n))
    Pt = np.zeros((T + 1, n, n))
    Ph = np.zeros((T + 1, n, n))
    L = np.zeros((T, n, ny))
    used_var = np.zeros(T + 1)
    used_var[0] = edge.noise_var[0]
    Pt[0] = Pt0
    Ph[0] = P0 - Pt0
    P[0] = P0
    cost = float(edge.cost)
    for k in range(T):
        A = model.A if edge.A is None else edge.A[k]
        B = model.B if edge.B is None else edge.B[k]
        K = edge.K if edge.time_invariant else edge.K[k]
        G = model.G if edge.G is None else edge.G[k]
        w = 1.0 if edge.dts is None else float(edge.dts[k]) / model.dt
        cost += w * float(np.trace(K.T @ prop.dtR @ K @ Ph[k]))
        Pm = A @ Pt[k] @ A.T + G @ G.T
        Acl = A + B @ K
        if ekf:
            C, var = edge.H[k + 1], edge.Rvar[k + 1]
            if edge.avail_g is not None:
                av = available_rows(edge.avail_g[k + 1], edge.avail_dg[k + 1],
                                    Acl @ Ph[k] @ Acl.T + Pm, prop.margin_sigma)
                C, var = masked(C, var, av)
                avail[k + 1] = av
            else:
                avail[k + 1] = True
            used = var[avail[k + 1]]
            used_var[k + 1] = used.min() if used.size else np.inf
            S = C @ Pm @ C.T + np.diag(var)
        else:
            var = sensing_variance(prop, edge, k + 1, Acl @ Ph[k] @ Acl.T + Pm)
            used_var[k + 1] = var
            S = C @ Pm @ C.T + var * np.eye(ny)
        Lk = Pm @ C.T @ np.linalg.inv(S)
        L[k] = Lk
        Pt[k + 1] = (np.eye(n) - Lk @ C) @ Pm
        Ph[k + 1] = Acl @ Ph[k] @ Acl.T + Lk @ C @ Pm
        P[k + 1] = Ph[k + 1] + Pt[k + 1]
    ix = np.ix_(prop.marg, prop.marg)
    probs = np.zeros(T + 1)
    if T > 0:
        probs[1:] = prop.chance.probabilities(
            edge.pos[1:], np.array([Pk[ix] for Pk in P[1:]]), edge.clearance[1:]
        )
    return PathBeliefs(P=P, Pt=Pt, Phat=Ph, L=L, probs=probs, cost=cost, noise_var=used_var,
                       avail=avail)
