"""Closed-form minimum-energy steering for discrete linear time-invariant models.

For ``x_{k+1} = A x_k + B u_k`` and a horizon of ``T`` steps, the controls of least
energy ``sum_k u_k' R u_k`` that move ``x_a`` to ``x_b`` are, with the weighted
reachability Gramian

    W_T = sum_{k=0}^{T-1} A^{T-1-k} B R^{-1} B' (A')^{T-1-k}

and ``d = x_b - A^T x_a`` (the offset the controls must produce),

    lambda = W_T^{-1} d,    u_k = R^{-1} B' (A')^{T-1-k} lambda,    energy = d' W_T^{-1} d.

Numerics.  Writing ``R = L L'``, ``S = L'^{-1}`` and ``C_T = [A^{T-1} B S, ..., A B S, B S]``
(so that ``W_T = C_T C_T'``) with the SVD ``C_T = U diag(sigma) V'``,

    c = diag(1/sigma) U' d,    energy = |c|^2,    u = (I_T kron S) V c,

the least-norm solution of ``C_T w = d`` mapped back to ``u``.  Its error grows at most
like ``cond(C_T) = sqrt(cond(W_T))``, whereas going through ``W_T^{-1}`` costs a factor
``cond(W_T)``, and the Gramian of an unstable ``A`` becomes ill-conditioned as ``T`` grows.

The nominal states have the closed form ``x_k = A^k x_a + sum_{j<k} A^{k-1-j} B u_j``, one
product with the block lower-triangular Toeplitz matrix ``Gamma[k, j] = A^{k-1-j} B``
(horizon-independent: a horizon-``T`` edge uses its leading block).  The equivalent
``x_k = A^k x_a + W_k (A')^{T-k} lambda`` (from ``(A')^{T-1-j} = (A')^{k-1-j} (A')^{T-k}``)
is not used: for unstable ``A`` its two terms are huge and cancel (an error of order
``eps |W_k| |lambda|``), whereas ``Gamma u`` reproduces a forward simulation of the
controls to rounding.

Everything that does not depend on ``x_a, x_b`` (matrix powers, ``Gamma``, the SVD
factors of every ``C_T``) is computed once in ``__init__``, so choosing the horizon is a
single vectorised evaluation over every candidate ``T`` and ``connect`` costs a handful of
matrix-vector products.  With Numba, ``connect`` and ``connect_many`` run the horizon search
and the edge in one compiled call (:func:`bbt.engine.kernels.closed_form_edges`, which also
skips the zero blocks of ``Gamma``); its sums run in index order where BLAS blocks them, so
the two paths agree to rounding (``kernels.use("numpy")`` selects the BLAS one).  Memory is
``O(max_steps^2 n m)`` floats (about 1 MB for the double integrator with 100 steps).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from bbt.base.params import Param
from bbt.engine.kernels import closed_form_edges

from .base import Capability, ConnectFailure, Edge, SteeringError, weight_matrix
from .gains import lqr_gain

__all__ = ["ClosedFormCostBound", "ClosedFormLinear", "controllability_index"]

# A Gramian whose condition number exceeds this is treated as numerically singular.
_MAX_GRAMIAN_COND = 1e13
# Relative tolerance on the end of the simulated edge == x_b before it is snapped.
_REACH_RTOL = 1e-8


def controllability_index(A: np.ndarray, B: np.ndarray) -> int | None:
    """Smallest ``T`` with ``rank [B, A B, ..., A^{T-1} B] = n``; ``None`` if uncontrollable.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array

    Returns
    -------
    int or None
        The controllability index (``1 <= T <= n``), or ``None`` when ``(A, B)`` is not
        controllable (by Cayley-Hamilton, rank deficiency at ``T = n`` is final).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    blocks = []
    AkB = B
    for T in range(1, n + 1):
        blocks.append(AkB)
        if np.linalg.matrix_rank(np.hstack(blocks)) == n:
            return T
        AkB = A @ AkB
    return None


def _as_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SteeringError(f"{what} must be an int, got {value!r}")
    return int(value)



class ClosedFormLinear:
    """Analytic minimum-energy steering with a steady-state LQR policy (linear LTI models).

    ``connect(x_a, x_b)`` returns the least-energy controls that reach ``x_b`` exactly in
    ``T`` steps, the nominal states and the steady-state LQR gain ``K`` (``u = u_bar + K x``,
    the sign convention of :func:`steering.gains.lqr_gain`) repeated over the edge.

    The edge cost is ``Edge.cost = dt * energy + time_weight * T * dt`` with
    ``energy = sum_k u_k' R u_k = d' W_T^{-1} d`` (``dt * energy`` approximates the
    continuous-time effort ``int u' R u dt``, so costs do not change with the step size).
    With ``horizon="optimal"`` the horizon is the ``T`` in ``[min_steps, max_steps]``
    minimising that cost (ties go to the smallest ``T``), the minimum-energy-plus-time rule
    of kinodynamic RRT*: pure minimum energy would keep favouring longer horizons, while
    adding time makes costs of concatenated edges comparable.

    Parameters
    ----------
    model : LinearModel
        Anything with ``A`` (n, n), ``B`` (n, m) and ``dt`` attributes.
    R : (m, m) array or float, optional
        Positive-definite control-cost matrix (a scalar means ``R * I``); default identity.
        Used both for the energy and for the LQR gain.
    Q : (n, n) array or float, optional
        Positive-semidefinite LQR state weight of the feedback gain; default identity.
    time_weight : float, optional
        Weight (>= 0) of the duration ``T * dt`` in the cost; default 1.
    horizon : "optimal" or int, optional
        ``"optimal"`` (default) picks ``T`` by the rule above; a positive int fixes it (it must
        be at least the controllability index, ``min_steps``/``max_steps`` are then unused).
    min_steps : int, optional
        Shortest horizon considered; default (and minimum allowed) is the controllability
        index, the smallest ``T`` for which ``W_T`` is nonsingular.
    max_steps : int, optional
        Longest horizon considered; default 100.

    Raises
    ------
    SteeringError
        For a model without linear matrices, wrong shapes, non-finite entries, a ``R`` that
        is not positive definite, a negative ``time_weight``, an uncontrollable ``(A, B)``,
        a bad ``horizon``, ``min_steps`` below the controllability index or
        ``max_steps < min_steps``.

    Attributes
    ----------
    name : str
        ``"closed_form"``.
    capabilities : frozenset of str
        ``{"linear", "exact", "time_invariant_gains"}``.
    model, R, Q, time_weight, horizon, min_steps, max_steps
        The (validated) configuration.
    K : (m, n) array
        Steady-state LQR gain used on every step.
    controllability_index : int
        Smallest ``T`` with a nonsingular Gramian.
    """

    name = "closed_form"
    capabilities = frozenset({Capability.LINEAR, Capability.EXACT,
                              Capability.TIME_INVARIANT_GAINS, Capability.BATCHED})
    params = (
        Param("time_weight", "float", None, "weight of the duration T*dt in the edge cost "
              "(Python default 1.0; rest to rest over a distance D with R = r I: single "
              "integrator, constant speed sqrt(time_weight / r); double integrator, "
              "duration sqrt(6 D) (r / time_weight)^(1/4), so no fixed speed; see README)",
              ge=0, derived="a rest-to-rest edge across the near radius takes 20 steps"),
        Param("horizon", ("int", "str"), "optimal", "steps per edge, or 'optimal' (the "
              "cost-minimising T in [min_steps, max_steps])", ge=1, choices=("optimal",)),
        Param("min_steps", "int", None, "shortest horizon", ge=1,
              derived="the controllability index"),
        Param("max_steps", "int", None, "longest horizon (Python default 100)", ge=1,
              derived="3 x 20 steps"),
    )

    @classmethod
    def derive_defaults(cls, scale, context) -> dict:
        """``time_weight`` such that the optimal rest-to-rest edge across the near radius
        (along the first position axis) takes ``scale.steps_per_edge`` steps (bisection on the
        closed form's own horizon rule; the optimal horizon falls as the weight grows), and
        ``max_steps = 3 scale.steps_per_edge``."""
        K = scale.steps_per_edge
        out = {"max_steps": (3 * K, f"3 x {K} steps per edge")}
        r = scale.near_radius
        model = context["model"]
        if not r or not r > 0:
            return out
        x_b = np.zeros(model.n)
        x_b[model.position[0]] = r
        zero = np.zeros(model.n)
        # The horizon rule's energies E_T do not depend on the weight, only the penalty
        # w T dt does: one instance, and per weight the same sums and argmin as connect().
        st = cls(model, R=context["R"], Q=context["Q"], time_weight=1.0, max_steps=3 * K)
        with np.errstate(all="ignore"):
            Z = (st._Zmap @ np.concatenate((x_b, zero))).reshape(-1, model.n)
            E = st.dt * np.einsum("ti,ti->t", Z, Z)
        Tf = st._Ts.astype(float)
        invalid = ~np.isfinite(st._penalty)
        edges: dict[int, int] = {}

        def steps(log_w: float) -> int:
            if not st._any_valid:
                return 3 * K
            if st._Ts.size == 1:
                i = 0
            else:
                penalty = 10.0 ** log_w * st.dt * Tf
                penalty[invalid] = np.inf
                with np.errstate(all="ignore"):
                    J = E + penalty
                i = int(np.argmin(J))
                if not math.isfinite(J[i]):
                    return 3 * K
            if i not in edges:
                e = st._edge_for(zero, x_b, i)
                edges[i] = e.steps if e else 3 * K
            return edges[i]

        lo, hi = -8.0, 12.0
        if steps(hi) > K or steps(lo) < K:
            return out
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if steps(mid) > K:
                lo = mid
            else:
                hi = mid
        w = float(10.0 ** hi)
        out["time_weight"] = (w, f"a rest-to-rest edge of the near radius {r:.4g} takes "
                                 f"{K} steps of dt = {scale.dt:g}")
        return out

    def __init__(
        self,
        model,
        R=None,
        Q=None,
        time_weight: float = 1.0,
        horizon: str | int = "optimal",
        min_steps: int | None = None,
        max_steps: int = 100,
    ) -> None:
        A, B, dt = self._check_model(model)
        n, m = B.shape
        self.model = model
        self.n, self.m, self.dt = n, m, dt
        self.R = weight_matrix(R, m, "R", definite=True)
        self.Q = weight_matrix(Q, n, "Q", definite=False)

        if isinstance(time_weight, bool) or not isinstance(time_weight, numbers.Real):
            raise SteeringError(f"time_weight must be a real number, got {time_weight!r}")
        if not (np.isfinite(time_weight) and time_weight >= 0):
            raise SteeringError(f"time_weight must be finite and >= 0, got {time_weight!r}")
        self.time_weight = float(time_weight)
        if self.time_weight > 0:
            self.capabilities = type(self).capabilities | {Capability.COST_BOUND}

        index = controllability_index(A, B)
        if index is None:
            raise SteeringError(
                "the pair (A, B) is not controllable: the reachability Gramian is singular "
                "for every horizon"
            )
        self.controllability_index = index

        if min_steps is None:
            min_steps = index
        min_steps = _as_int(min_steps, "min_steps")
        if min_steps < index:
            raise SteeringError(
                f"min_steps={min_steps} is below the controllability index {index}: "
                f"W_T is singular for T < {index}"
            )
        max_steps = _as_int(max_steps, "max_steps")
        if max_steps < min_steps:
            raise SteeringError(f"max_steps={max_steps} must be >= min_steps={min_steps}")
        self.min_steps, self.max_steps = min_steps, max_steps

        if isinstance(horizon, str):
            if horizon != "optimal":
                raise SteeringError(
                    f"horizon must be 'optimal' or a positive int, got {horizon!r}"
                )
            self.horizon: str | int = "optimal"
            T_lo, T_hi = min_steps, max_steps
        else:
            T = _as_int(horizon, "horizon")
            if T < 1:
                raise SteeringError(f"horizon must be a positive int, got {T}")
            if T < index:
                raise SteeringError(
                    f"horizon={T} is below the controllability index {index}: "
                    "the target cannot be reached in so few steps"
                )
            self.horizon = T
            T_lo = T_hi = T

        try:
            K = lqr_gain(A, B, self.Q, self.R)
        except Exception as exc:  # python-control raises several types for no solution
            raise SteeringError(f"no stabilising LQR gain for (A, B, Q, R): {exc}") from exc
        self.K = np.array(K, dtype=float)
        self.K.setflags(write=False)

        self._precompute(A, B, T_lo, T_hi)

    # ------------------------------------------------------------------ setup

    @staticmethod
    def _check_model(model) -> tuple[np.ndarray, np.ndarray, float]:
        try:
            A = np.asarray(model.A, dtype=float)
            B = np.asarray(model.B, dtype=float)
            dt = float(model.dt)
        except AttributeError as exc:
            raise SteeringError(
                "ClosedFormLinear needs a linear model with A, B and dt attributes, "
                f"got {type(model).__name__}"
            ) from exc
        except (TypeError, ValueError) as exc:
            raise SteeringError(f"model A, B, dt must be numeric: {exc}") from exc
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise SteeringError(f"model.A must be a square (n, n) matrix, got shape {A.shape}")
        n = A.shape[0]
        if B.ndim != 2 or B.shape[0] != n or B.shape[1] == 0:
            raise SteeringError(f"model.B must have shape ({n}, m), got {B.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise SteeringError("model.A and model.B must be finite")
        if not (np.isfinite(dt) and dt > 0):
            raise SteeringError(f"model.dt must be positive and finite, got {dt}")
        return A, B, dt

    def _precompute(self, A: np.ndarray, B: np.ndarray, T_lo: int, T_hi: int) -> None:
        n, m = self.n, self.m
        N = T_hi
        S = np.linalg.inv(np.linalg.cholesky(self.R).T)  # u = S w, u' R u = |w|^2

        Apow = np.empty((N + 1, n, n))  # A^k
        Apow[0] = np.eye(n)
        for k in range(N):
            Apow[k + 1] = A @ Apow[k]
        AB = Apow[:N] @ B  # A^j B, (N, n, m)
        ABS = AB @ S  # A^j B S

        # Gamma[k, j] = A^{k-1-j} B for j < k: states = Apow x_a + Gamma u.
        Gamma = np.zeros((N + 1, n, N, m))
        for k in range(1, N + 1):
            Gamma[k, :, :k, :] = np.transpose(AB[k - 1::-1], (1, 0, 2))
        self._Gamma = Gamma.reshape((N + 1) * n, N * m)
        self._Apow = Apow
        self._Apow_flat = Apow.reshape((N + 1) * n, n)

        # Candidate horizons T_lo..T_hi, from the SVD C_T = U diag(sigma) V':
        #   c = diag(1/sigma) U' d,   energy = |c|^2 = d' W_T^-1 d,   u = (I kron S) V c.
        # Keeping the 1/sigma scaling on the small (n, n) factor, applied before V, keeps the
        # solve backward stable (an explicit pinv(C_T) @ d loses ~cond(C_T) more digits).
        Ts = np.arange(T_lo, T_hi + 1)
        Umap = np.zeros((Ts.size, n, n))
        penalty = self.time_weight * self.dt * Ts.astype(float)
        offsets = np.zeros(Ts.size + 1, dtype=np.intp)
        offsets[1:] = np.cumsum(Ts * m)
        SV = np.zeros((int(offsets[-1]), n))
        for i, T in enumerate(Ts):
            C_T = np.transpose(ABS[T - 1::-1], (1, 0, 2)).reshape(n, T * m)
            try:
                U, sigma, Vt = np.linalg.svd(C_T, full_matrices=False)
            except np.linalg.LinAlgError:
                penalty[i] = np.inf
                continue
            # cond(W_T) = cond(C_T)^2
            if not (sigma[-1] > 0 and sigma[0] ** 2 <= _MAX_GRAMIAN_COND * sigma[-1] ** 2):
                penalty[i] = np.inf
                continue
            Umap[i] = U.T / sigma[:, None]
            SV[offsets[i]:offsets[i + 1]] = (S @ Vt.T.reshape(T, m, n)).reshape(T * m, n)
        self._Ts = Ts
        self._offsets = offsets
        self._SV = SV
        self._Umap = Umap
        self._penalty = penalty
        self._any_valid = bool(np.isfinite(penalty).any())
        # c(T) for all T at once: [M_T | -M_T A^T] @ [x_b; x_a] with M_T = diag(1/sigma) U'.
        UmapA = np.matmul(Umap, Apow[T_lo:T_hi + 1])
        self._Zmap = np.ascontiguousarray(
            np.concatenate((Umap, -UmapA), axis=2).reshape(Ts.size * n, 2 * n)
        )
        self._gains_cache: dict[int, np.ndarray] = {}
        # per horizon index i (T = Ts[i]): the views _edge_at multiplies with (the same
        # slices of the same arrays, made once)
        self._at = []
        for i, T in enumerate(Ts.tolist()):
            rows = (T + 1) * n
            self._at.append((T, bool(math.isfinite(penalty[i])), Apow[T], Umap[i],
                             SV[offsets[i]:offsets[i + 1]], self._Apow_flat[:rows],
                             self._Gamma[:rows, :T * m]))

    # ------------------------------------------------------------------ connect

    def connect(self, x_a, x_b) -> Edge | ConnectFailure:
        """Minimum-energy edge from ``x_a`` to ``x_b``.

        Parameters
        ----------
        x_a, x_b : (n,) array_like
            Start and target states.

        Returns
        -------
        Edge or ConnectFailure
            The edge (``states`` (T+1, n), ``controls`` (T, m), ``gains`` (T, m, n) read-only
            broadcast of ``K``, ``cost = dt * energy + time_weight * T * dt``,
            ``info = {"horizon": T, "energy": energy}``), or a falsy ``ConnectFailure`` with
            reason ``"non_finite"`` (non-finite input or result) or ``"singular_gramian"``
            (no numerically invertible Gramian, or the controls would miss ``x_b``).

        Raises
        ------
        SteeringError
            Only for states of the wrong shape (a programming error, not numerical trouble).
        """
        n = self.n
        x_a = np.asarray(x_a, dtype=float)
        x_b = np.asarray(x_b, dtype=float)
        if x_a.shape != (n,) or x_b.shape != (n,):
            raise SteeringError(
                f"x_a and x_b must have shape ({n},), got {x_a.shape} and {x_b.shape}"
            )
        if not (np.isfinite(x_a).all() and np.isfinite(x_b).all()):
            return ConnectFailure("non_finite", "x_a or x_b has non-finite entries")
        if not self._any_valid:
            return ConnectFailure(
                "singular_gramian",
                f"W_T is numerically singular for every T in "
                f"[{self._Ts[0]}, {self._Ts[-1]}]",
            )

        if self._Ts.size > 1:
            out = self._compiled(x_a[None, :], x_b[None, :])
            if out is not None:
                return out[0]
        with np.errstate(all="ignore"):
            if self._Ts.size == 1:
                i = 0
            else:
                # J(T) = dt d(T)' W_T^-1 d(T) + time_weight T dt for every T at once
                Z = (self._Zmap @ np.concatenate((x_b, x_a))).reshape(-1, n)
                J = self.dt * np.einsum("ti,ti->t", Z, Z) + self._penalty
                i = int(np.argmin(J))  # first minimum: ties go to the smallest T
                if not math.isfinite(J[i]):
                    return ConnectFailure("non_finite", "the cost is not finite for any T")
        return self._edge_for(x_a, x_b, i)

    def cost_bound(self, c_star: float, max_cap: int = 5000) -> ClosedFormCostBound | None:
        """A lower bound on the nominal cost of edge paths cheaper than ``c_star``
        (:class:`ClosedFormCostBound`); ``None`` without a positive time weight."""
        if not self.time_weight > 0 or not math.isfinite(c_star):
            return None
        w, dt = self.time_weight, self.dt
        T_cap = min(max(int(math.ceil(c_star / (w * dt))), self.controllability_index),
                    max_cap)
        return ClosedFormCostBound(self.model.A, self.model.B, self.R, dt, w,
                                   self.controllability_index, T_cap)

    def connect_many(self, pairs) -> list:
        """:meth:`connect` for a sequence of ``(x_a, x_b)`` pairs; the horizon search runs
        for all pairs in one matrix product (same results up to round-off)."""
        n = self.n
        pairs = list(pairs)
        if not pairs:
            return []
        try:
            XA = np.array([p[0] for p in pairs], dtype=float)
            XB = np.array([p[1] for p in pairs], dtype=float)
        except ValueError:
            return [self.connect(a, b) for a, b in pairs]
        if (XA.shape != (len(pairs), n) or XB.shape != (len(pairs), n) or self._Ts.size == 1
                or not self._any_valid or not (np.isfinite(XA).all() and np.isfinite(XB).all())):
            return [self.connect(a, b) for a, b in pairs]
        out = self._compiled(XA, XB)
        if out is not None:
            return out
        with np.errstate(all="ignore"):
            Z = (np.concatenate((XB, XA), axis=1) @ self._Zmap.T).reshape(len(pairs), -1, n)
            J = self.dt * np.einsum("pti,pti->pt", Z, Z) + self._penalty
            best = np.argmin(J, axis=1)
            out = []
            Jb = J[np.arange(len(pairs)), best].tolist()
            for p, i in enumerate(best.tolist()):
                if not math.isfinite(Jb[p]):
                    out.append(ConnectFailure("non_finite",
                                              "the cost is not finite for any T"))
                else:
                    out.append(self._edge_at(XA[p], XB[p], i))
        return out

    def _compiled(self, XA: np.ndarray, XB: np.ndarray) -> list | None:
        """:meth:`connect_many` for the finite (k, n) starts and targets by the compiled
        kernel (:func:`bbt.engine.kernels.closed_form_edges`: the same horizon rule and
        edge, its sums taken in index order instead of by BLAS, so results agree with the
        NumPy path to round-off), or None where it does not serve (no Numba, the NumPy
        kernels selected)."""
        res = closed_form_edges(
            np.ascontiguousarray(XA), np.ascontiguousarray(XB), self._Zmap, self.dt,
            self._penalty, self._Ts, self._Umap, self._Apow, self._SV, self._offsets,
            self._Gamma, self.m, _REACH_RTOL**2)
        if res is None:
            return None
        _, steps, energy, status, miss, offs, S, C = res
        n, m = self.n, self.m
        steps, energy, status = steps.tolist(), energy.tolist(), status.tolist()
        offs = offs.tolist()
        out = []
        c0 = 0
        for p, T in enumerate(steps):
            st = status[p]
            c1 = c0 + T * m
            if st == 0:
                e = energy[p]
                out.append(self._edge(T, S[offs[p]:offs[p + 1]].reshape(T + 1, n),
                                      C[c0:c1].reshape(T, m), e,
                                      {"horizon": T, "energy": e}))
            elif st == 1:
                out.append(ConnectFailure("non_finite", "the cost is not finite for any T"))
            elif st == 2:
                out.append(ConnectFailure("non_finite", f"non-finite result for T={T}"))
            else:
                out.append(ConnectFailure(
                    "singular_gramian",
                    f"W_T too ill-conditioned for T={T}: the controls miss x_b by "
                    f"{math.sqrt(float(miss[p])):.3g}"))
            c0 = c1
        return out

    def _edge_for(self, x_a, x_b, i: int) -> Edge | ConnectFailure:
        """The edge of horizon ``self._Ts[i]`` from ``x_a`` to ``x_b``."""
        with np.errstate(all="ignore"):
            return self._edge_at(x_a, x_b, i)

    def _edge_at(self, x_a, x_b, i: int) -> Edge | ConnectFailure:
        """:meth:`_edge_for` (the caller silences floating-point warnings)."""
        T, valid, AT, Um, SVi, Ap, Ga = self._at[i]
        if not valid:
            return ConnectFailure(
                "singular_gramian", f"W_T is numerically singular for T={T}"
            )
        AT_xa = AT @ x_a
        c = Um @ (x_b - AT_xa)
        energy = float(c @ c)
        u = SVi @ c
        controls = u.reshape(T, self.m)
        states = Ap @ x_a
        states += Ga @ u
        states = states.reshape(T + 1, self.n)

        finite = math.isfinite(energy) and math.isfinite(states.sum())
        if finite:
            r = states[T] - x_b
            miss2 = float(r @ r)
            scale2 = float(x_b @ x_b + AT_xa @ AT_xa)
        if not finite:
            return ConnectFailure("non_finite", f"non-finite result for T={T}")
        if miss2 > _REACH_RTOL**2 * scale2 and miss2 > 0.0:
            return ConnectFailure(
                "singular_gramian",
                f"W_T too ill-conditioned for T={T}: the controls miss x_b by "
                f"{math.sqrt(miss2):.3g}",
            )
        states[0] = x_a
        states[T] = x_b
        return self._edge(T, states, controls, energy, {"horizon": T, "energy": energy})

    def _edge(self, T: int, states: np.ndarray, controls: np.ndarray, energy: float,
              info: dict) -> Edge:
        """The :class:`Edge` of ``T`` steps: the steady-state gain ``K`` on every step (one
        read-only array per horizon, cached) and cost ``dt * energy + time_weight * T * dt``.
        Also used by :class:`steering.convex.ConvexLinear`, which has the same ``K``."""
        gains = self._gains_cache.get(T)
        if gains is None:
            gains = np.broadcast_to(self.K, (T, self.m, self.n))
            self._gains_cache[T] = gains
        return Edge.lti(states, controls, gains,
                        self.dt * energy + self.time_weight * T * self.dt, info)

    def __repr__(self) -> str:
        return (
            f"ClosedFormLinear(model={getattr(self.model, 'name', type(self.model).__name__)!r}, "
            f"horizon={self.horizon!r}, min_steps={self.min_steps}, max_steps={self.max_steps}, "
            f"time_weight={self.time_weight})"
        )


class ClosedFormCostBound:
    """Lower bound on the nominal cost of any closed-form edge path between two states.

    A path of closed-form edges is a feasible control sequence of the same minimum-energy
    problem, so its cost is at least ``min_T [E_T(a, b) dt + w T dt]`` over the horizons a
    path could use; with cost below ``c*`` the duration is below ``c* / w``, so horizons
    ``T_min..T_cap`` (``T_cap = ceil(c* / (w dt))``) are tabulated, and longer ones cost
    at least ``w (T_cap + 1) dt``.  ``A``, ``B``, ``R``, ``dt``, ``time_weight`` and ``T_min``
    are those of :class:`ClosedFormLinear` (see :meth:`ClosedFormLinear.cost_bound`).
    """

    def __init__(self, A, B, R, dt: float, time_weight: float, T_min: int, T_cap: int,
                 max_cond: float = 1e13, safety: float = 1e-6) -> None:
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        n = A.shape[0]
        self.dt, self.w = float(dt), float(time_weight)
        self.T_min, self.T_cap = int(T_min), int(max(T_cap, T_min))
        self.safety = float(safety)
        BRB = B @ np.linalg.solve(np.asarray(R, dtype=float), B.T)
        BRB = 0.5 * (BRB + BRB.T)
        Ts = np.arange(self.T_min, self.T_cap + 1)
        M = np.zeros((Ts.size, n, n))           # E_T(a, b) = |M_T (b - A^T a)|^2
        AT = np.zeros((Ts.size, n, n))
        valid = np.zeros(Ts.size, dtype=bool)
        W = np.zeros((n, n))
        Ak = np.eye(n)
        for T in range(1, self.T_cap + 1):      # W_T = A W_{T-1} A' + B R^-1 B'
            W = A @ W @ A.T + BRB
            W = 0.5 * (W + W.T)
            Ak = A @ Ak
            if T < self.T_min:
                continue
            i = T - self.T_min
            AT[i] = Ak
            lam, V = np.linalg.eigh(W)
            if lam[0] > 0 and lam[-1] <= max_cond * lam[0] and np.isfinite(lam).all():
                M[i] = V.T / np.sqrt(lam)[:, None]
                valid[i] = True
        self.Ts, self.M, self.AT, self.valid = Ts, M, AT, valid
        self.penalty = self.w * self.dt * Ts.astype(float)
        self.tail = self.w * self.dt * (self.T_cap + 1)

    def __call__(self, Xa, Xb) -> np.ndarray:
        """Lower bounds for the pairs ``(Xa[i], Xb[i])`` (broadcast, (k, n) -> (k,))."""
        Xa, Xb = np.broadcast_arrays(np.atleast_2d(np.asarray(Xa, float)),
                                     np.atleast_2d(np.asarray(Xb, float)))
        d = Xb[:, None, :] - np.einsum("tij,kj->kti", self.AT, Xa)
        z = np.einsum("tij,ktj->kti", self.M, d)
        E = np.where(self.valid[None, :], np.einsum("kti,kti->kt", z, z), 0.0)
        J = self.dt * E + self.penalty[None, :]
        lb = np.minimum(J.min(axis=1), self.tail)
        return lb * (1.0 - self.safety)
