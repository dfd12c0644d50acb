"""Minimum-energy steering of a linear model as a convex QP, with optional box bounds.

For ``x_{k+1} = A x_k + B u_k`` and a horizon of ``T`` steps, :class:`ConvexLinear` solves

    minimise    sum_k u_k' R u_k
    subject to  x_0 = x_a,   x_T = x_b,   x_{k+1} = A x_k + B u_k   (k = 0..T-1)
                u_min <= u_k <= u_max                               (k = 0..T-1)
                x_min <= x_k <= x_max                               (k = 1..T-1)

with cvxpy and (by default) Clarabel.  Without bounds this is exactly the problem that
:class:`steering.linear.ClosedFormLinear` solves analytically, and the two backends return
the same edges (to solver tolerance); the bounds are what this backend adds.

Parameterized problems.  One cvxpy problem is built per horizon ``T`` on first use, with
``x_a`` and ``x_b`` as :class:`cvxpy.Parameter` objects, and cached (``programs``, keyed by
``T``); every later ``connect`` with that horizon only sets the two parameter values and
re-solves.  The problems are DPP (checked when built), so cvxpy reuses its canonicalisation
and only re-applies the parameters.  They are solved with ``warm_start=True``, which for
Clarabel means that the solver object of the previous solve is updated in place with the
new data instead of being re-created (Clarabel is an interior-point method: there is no
warm start of the iterates).

Horizon.
  * ``horizon=T`` fixes the horizon (one QP solve per ``connect``).
  * ``horizon="optimal"`` without any bounds: the closed form's horizon, i.e. the ``T`` in
    ``[min_steps, max_steps]`` minimising ``dt * energy_T + time_weight * T * dt``.  Without
    bounds the QP's optimal energy for each ``T`` *is* the closed-form energy
    ``d' W_T^{-1} d``, so instead of solving one QP per candidate ``T`` the rule is evaluated
    by an internal :class:`~steering.linear.ClosedFormLinear` (the attribute
    ``closed_form``, a few microseconds for every ``T`` at once) and a single QP is solved.
  * ``horizon="optimal"`` with bounds: the closed-form horizon ``T0`` is the starting point.
    If the bounded QP is feasible at ``T0`` it is used (bounds only raise the energy, so no
    shorter horizon is tried).  Otherwise the horizon is increased, and the result is the
    smallest feasible ``T`` in ``(T0, max_steps]``:

      - when ``x_a`` is an equilibrium of the zero input (``A x_a = x_a``, e.g. a rest state
        of the double integrator) and ``u = 0`` satisfies the input bounds, feasibility is
        monotone in ``T`` (prepend a zero control to a feasible ``T``-step solution), so the
        smallest feasible horizon is found by a galloping search ``T0 + 1, T0 + 2, T0 + 4,
        ..., max_steps`` followed by bisection: ``O(log max_steps)`` QP solves;
      - otherwise every ``T = T0 + 1, ..., max_steps`` is tried in turn.

    Note that with active bounds this is the smallest feasible horizon from ``T0`` upwards,
    not the minimiser of the bounded ``dt * energy + time_weight * T * dt`` over ``T``.

Edges.  ``states[0] = x_a`` exactly; the states are the forward simulation of the
controls (which are first clipped onto the input bounds, so those hold exactly), the solver
must meet ``x_b`` to within ``1e-7 * (1 + |x|_max)`` and agree with the simulation to
within ``1e-6 * (1 + |x|_max)``, and then ``states[-1]`` is set to ``x_b`` exactly.  The
cost is ``dt * sum_k u_k' R u_k + time_weight * T * dt`` and the gains the steady-state
LQR gain broadcast over the edge, both exactly as in ``ClosedFormLinear``, so that plans of
the two backends are comparable.  ``connect`` never raises for numerical trouble: an
infeasible QP gives ``ConnectFailure("infeasible", status)``, a failed or inaccurate solve
``ConnectFailure("solver_failed", status)``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from bbt.base.params import Param

from .base import Capability, ConnectFailure, Edge, SteeringError
from .linear import ClosedFormLinear

__all__ = ["ConvexLinear"]

# |x_T(u) - x_b| allowed before the end of the edge is snapped to x_b (times 1 + |x|_max).
_REACH_TOL = 1e-7
# Allowed disagreement of the solver's states with the simulation of its controls, and
# violation of the state bounds by the simulated states (times 1 + |x|_max).
_SIM_TOL = 1e-6
# Clarabel settings: tighter than the defaults (1e-8), so that unbounded edges agree with
# the closed form to ~1e-10 and x_T meets x_b to ~1e-12.
_CLARABEL_OPTIONS = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
    "max_iter": 200,
}
_INFEASIBLE = ("infeasible", "infeasible_inaccurate")
_SOLVED = ("optimal", "optimal_inaccurate")


@dataclass(frozen=True, eq=False)
class _Program:
    """The cached parameterized QP of one horizon."""

    T: int
    problem: object  # cvxpy.Problem
    x_a: object  # cvxpy.Parameter (n,)
    x_b: object  # cvxpy.Parameter (n,)
    states: object  # cvxpy.Variable (T + 1, n)
    controls: object  # cvxpy.Variable (T, m)


def _bound(value, size: int, what: str, side: str) -> np.ndarray:
    """None -> all infinite; scalar -> repeated; else a (size,) vector. NaN is an error."""
    fill = -np.inf if side == "min" else np.inf
    if value is None:
        return np.full(size, fill)
    if isinstance(value, bool | np.bool_) or isinstance(value, str):
        raise SteeringError(f"{what} must be a number or a list of {size} numbers, got {value!r}")
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SteeringError(f"{what} must be a number or a list of {size} numbers") from exc
    if v.dtype == bool:
        raise SteeringError(f"{what} must be numeric, got booleans")
    if v.ndim == 0:
        v = np.full(size, float(v))
    if v.shape != (size,):
        raise SteeringError(f"{what} must be a number or have shape ({size},), got {v.shape}")
    if np.isnan(v).any():
        raise SteeringError(f"{what} must not contain NaN")
    if side == "min" and (v == np.inf).any():
        raise SteeringError(f"{what} must not contain +inf (a lower bound)")
    if side == "max" and (v == -np.inf).any():
        raise SteeringError(f"{what} must not contain -inf (an upper bound)")
    return v


class ConvexLinear:
    """Minimum-energy steering by a convex QP (cvxpy), with optional input and state boxes.

    ``connect(x_a, x_b)`` returns the least-energy controls that reach ``x_b`` in ``T``
    steps subject to the box bounds, the forward-simulated nominal states and the
    steady-state LQR gain ``K`` (``u = u_bar + K x``, the convention of
    :func:`steering.gains.lqr_gain`) repeated over the edge.  See the module docstring for
    the QP, the horizon rule and the tolerances.

    Parameters
    ----------
    model : LinearModel
        Anything with ``A`` (n, n), ``B`` (n, m) and ``dt`` attributes.
    R : (m, m) array or float, optional
        Positive-definite control-cost matrix (scalar means ``R * I``); default identity.
        Used for the energy and the LQR gain.
    Q : (n, n) array or float, optional
        Positive-semidefinite LQR state weight of the feedback gain; default identity.
    time_weight : float, optional
        Weight (>= 0) of the duration ``T * dt`` in the cost; default 1.
    horizon : "optimal" or int, optional
        ``"optimal"`` (default): the closed-form horizon, increased when the bounded QP is
        infeasible (module docstring).  A positive int fixes the horizon (at least the
        controllability index; ``min_steps``/``max_steps`` are then unused).
    min_steps, max_steps : int, optional
        Range of horizons, as for :class:`~steering.linear.ClosedFormLinear` (defaults: the
        controllability index and 100).  ``max_steps`` also caps the search with bounds.
    u_min, u_max : float or (m,) array, optional
        Lower and upper bounds on every control ``u_k``; a scalar applies to every input,
        ``None`` (default) means no bound on that side, and ``-inf``/``+inf`` entries leave
        an input unbounded on that side.
    x_min, x_max : float or (n,) array, optional
        Bounds on the intermediate states ``x_1 .. x_{T-1}`` (same conventions); an ``x_a``
        or ``x_b`` outside them makes ``connect`` fail with ``"infeasible"``.
    solver : str, optional
        cvxpy solver name, default ``"CLARABEL"`` (with tightened tolerances).  Any
        installed QP-capable solver is accepted, with its default settings; a solver that
        is not accurate enough makes ``connect`` fail with ``"solver_failed"``.

    Raises
    ------
    SteeringError
        For every configuration error of ``ClosedFormLinear`` (model, ``R``, ``Q``,
        ``time_weight``, ``horizon``, ``min_steps``, ``max_steps``), malformed bounds (wrong
        shape, NaN, ``+inf`` lower / ``-inf`` upper bound, ``min > max``) and an unknown or
        uninstalled solver.

    Attributes
    ----------
    name : str
        ``"cvxpy"``.
    capabilities : frozenset of str
        ``{"linear", "time_invariant_gains", "bounds"}``.
    closed_form : ClosedFormLinear
        The internal closed-form backend that chooses the (starting) horizon.
    K : (m, n) array
        Steady-state LQR gain used on every step.
    u_min, u_max, x_min, x_max : arrays
        The validated bounds (infinite entries where unbounded), read-only.
    has_bounds : bool
        Whether any bound is finite.
    programs : mapping int -> program
        The cached parameterized problems by horizon (read-only view); each entry has
        ``problem`` (the :class:`cvxpy.Problem`), the parameters ``x_a``, ``x_b`` and the
        variables ``states``, ``controls``.
    builds : int
        Number of problems built so far (equals ``len(programs)``: nothing is rebuilt).
    solves : int
        Number of QP solves so far.
    """

    name = "cvxpy"
    capabilities = frozenset({Capability.LINEAR, Capability.TIME_INVARIANT_GAINS,
                              Capability.BOUNDS})
    derive_defaults = ClosedFormLinear.derive_defaults   # the same horizon rule
    params = ClosedFormLinear.params + (        # the closed form's, plus the bounds
        Param("u_min", ("float", "vector"), None, "lower control bound (scalar or per input)"),
        Param("u_max", ("float", "vector"), None, "upper control bound (scalar or per input)"),
        Param("x_min", ("float", "vector"), None, "lower state bound (scalar or per state)"),
        Param("x_max", ("float", "vector"), None, "upper state bound (scalar or per state)"),
        Param("solver", "str", "CLARABEL", "cvxpy solver name"),
    )

    def __init__(
        self,
        model,
        R=None,
        Q=None,
        time_weight: float = 1.0,
        horizon: str | int = "optimal",
        min_steps: int | None = None,
        max_steps: int = 100,
        u_min=None,
        u_max=None,
        x_min=None,
        x_max=None,
        solver: str = "CLARABEL",
    ) -> None:
        # validates model, R, Q, time_weight, horizon, min/max_steps and computes K
        cf = ClosedFormLinear(
            model, R=R, Q=Q, time_weight=time_weight, horizon=horizon,
            min_steps=min_steps, max_steps=max_steps,
        )
        self.closed_form = cf
        self.model = model
        self.n, self.m, self.dt = cf.n, cf.m, cf.dt
        self.A = np.array(model.A, dtype=float)
        self.B = np.array(model.B, dtype=float)
        self.R, self.Q, self.K = cf.R, cf.Q, cf.K
        self.time_weight = cf.time_weight
        self.horizon = cf.horizon
        self.min_steps, self.max_steps = cf.min_steps, cf.max_steps

        n, m = self.n, self.m
        self.u_min = _bound(u_min, m, "u_min", "min")
        self.u_max = _bound(u_max, m, "u_max", "max")
        self.x_min = _bound(x_min, n, "x_min", "min")
        self.x_max = _bound(x_max, n, "x_max", "max")
        for lo, hi, what in ((self.u_min, self.u_max, "u"), (self.x_min, self.x_max, "x")):
            if (lo > hi).any():
                i = int(np.flatnonzero(lo > hi)[0])
                raise SteeringError(
                    f"{what}_min[{i}] = {lo[i]:g} is greater than {what}_max[{i}] = {hi[i]:g}"
                )
        for arr in (self.u_min, self.u_max, self.x_min, self.x_max):
            arr.setflags(write=False)
        self._u_bounded = bool(np.isfinite(self.u_min).any() or np.isfinite(self.u_max).any())
        self._x_bounded = bool(np.isfinite(self.x_min).any() or np.isfinite(self.x_max).any())
        self.has_bounds = self._u_bounded or self._x_bounded
        # u = 0 admissible: with an equilibrium x_a, feasibility is then monotone in T
        self._zero_admissible = bool((self.u_min <= 0).all() and (self.u_max >= 0).all())

        if not isinstance(solver, str) or not solver.strip():
            raise SteeringError(f"solver must be a cvxpy solver name, got {solver!r}")
        import cvxpy as cp

        solver = solver.strip().upper()
        installed = cp.installed_solvers()
        if solver not in installed:
            raise SteeringError(
                f"solver {solver!r} is not an installed cvxpy solver; installed: "
                + ", ".join(installed)
            )
        self.solver = solver
        self._solve_options = dict(_CLARABEL_OPTIONS) if solver == "CLARABEL" else {}

        # u' R u = |L' u|^2 with R = L L'; for the row-stacked controls U, rows of U @ L.
        self._L = np.linalg.cholesky(self.R)
        self._programs: dict[int, _Program] = {}
        self.builds = 0
        self.solves = 0

    # ------------------------------------------------------------------ programs

    @property
    def programs(self):
        """Read-only view of the cached parameterized problems, keyed by horizon."""
        return MappingProxyType(self._programs)

    def program(self, T: int) -> _Program:
        """The parameterized problem of horizon ``T`` (built on first use, then cached)."""
        prog = self._programs.get(T)
        if prog is None:
            prog = self._build(T)
            self._programs[T] = prog
        return prog

    def _build(self, T: int) -> _Program:
        import cvxpy as cp

        n, m = self.n, self.m
        x_a = cp.Parameter(n, name="x_a")
        x_b = cp.Parameter(n, name="x_b")
        X = cp.Variable((T + 1, n), name="x")
        U = cp.Variable((T, m), name="u")
        constraints = [
            X[0] == x_a,
            X[T] == x_b,
            X[1:] == X[:-1] @ self.A.T + U @ self.B.T,
        ]
        constraints += self._box(U, self.u_min, self.u_max)
        if T >= 2:
            constraints += self._box(X[1:T], self.x_min, self.x_max)
        problem = cp.Problem(cp.Minimize(cp.sum_squares(U @ self._L)), constraints)
        if not problem.is_dpp():  # pragma: no cover - the formulation above is DPP
            raise SteeringError(f"internal error: the horizon-{T} problem is not DPP")
        self.builds += 1
        return _Program(T=T, problem=problem, x_a=x_a, x_b=x_b, states=X, controls=U)

    @staticmethod
    def _box(expr, lo: np.ndarray, hi: np.ndarray) -> list:
        out = []
        for bound, lower in ((lo, True), (hi, False)):
            finite = np.isfinite(bound)
            if not finite.any():
                continue
            if finite.all():
                sub, val = expr, bound
            else:
                idx = np.flatnonzero(finite)
                sub, val = expr[:, idx], bound[idx]
            out.append(sub >= val if lower else sub <= val)
        return out

    def __getstate__(self):
        # cvxpy problems (and Clarabel solver objects) are rebuilt on demand after unpickling
        state = self.__dict__.copy()
        state["_programs"] = {}
        state["builds"] = 0
        return state

    # ------------------------------------------------------------------ connect

    def connect(self, x_a, x_b) -> Edge | ConnectFailure:
        """Minimum-energy edge from ``x_a`` to ``x_b`` under the bounds.

        Parameters
        ----------
        x_a, x_b : (n,) array_like
            Start and target states.

        Returns
        -------
        Edge or ConnectFailure
            The edge (``states`` (T+1, n), ``controls`` (T, m), ``gains`` (T, m, n)
            read-only broadcast of ``K``, ``cost = dt * energy + time_weight * T * dt``,
            ``A = B = G = None``, ``info = {"horizon": T, "solver_status": status,
            "energy": energy, "solves": QP solves of this call}``), or a falsy
            ``ConnectFailure``: ``"infeasible"`` (no horizon tried admits the bounds, or an
            endpoint violates the state bounds), ``"solver_failed"`` (the solver failed or
            its solution is not accurate enough), or the closed form's ``"non_finite"`` /
            ``"singular_gramian"`` (non-finite input, no usable starting horizon).

        Raises
        ------
        SteeringError
            Only for states of the wrong shape (a programming error).
        """
        start = self.closed_form.connect(x_a, x_b)  # validates shapes, picks T0
        if not start:
            return start
        x_a = np.asarray(x_a, dtype=float)
        x_b = np.asarray(x_b, dtype=float)
        T0 = start.steps
        if self._x_bounded:
            for x, what in ((x_a, "x_a"), (x_b, "x_b")):
                if (x < self.x_min).any() or (x > self.x_max).any():
                    return ConnectFailure("infeasible", f"{what} violates the state bounds")

        failures: list[ConnectFailure] = []
        solves = 0

        def attempt(T: int) -> Edge | None:
            nonlocal solves
            solves += 1
            result = self._solve(T, x_a, x_b)
            if result:
                return result
            failures.append(result)
            return None

        edge = attempt(T0)
        if edge is None and self.has_bounds and self.horizon == "optimal":
            equilibrium = self._zero_admissible and bool(
                np.all(np.abs(self.A @ x_a - x_a) <= 1e-12 * (1.0 + np.abs(x_a).max()))
            )
            if equilibrium:
                edge = self._gallop(attempt, T0)
            else:
                for T in range(T0 + 1, self.max_steps + 1):
                    edge = attempt(T)
                    if edge is not None:
                        break
        if edge is None:
            last = failures[-1]
            if len(failures) == 1:
                return last
            reason = (
                "infeasible" if all(f.reason == "infeasible" for f in failures)
                else "solver_failed"
            )
            return ConnectFailure(
                reason,
                f"no feasible horizon in [{T0}, {self.max_steps}] ({len(failures)} QP "
                f"solves, last: {last.detail})",
            )
        edge.info["solves"] = solves
        return edge

    def _gallop(self, attempt, T0: int) -> Edge | None:
        """Smallest feasible T in (T0, max_steps], feasibility being monotone in T."""
        lo, step, hi_edge = T0, 1, None
        while lo < self.max_steps:
            T = min(T0 + step, self.max_steps)
            hi_edge = attempt(T)
            if hi_edge is not None:
                break
            lo, step = T, 2 * step
        if hi_edge is None:
            return None
        hi = hi_edge.steps
        while hi - lo > 1:
            mid = (lo + hi) // 2
            edge = attempt(mid)
            if edge is not None:
                hi, hi_edge = mid, edge
            else:
                lo = mid
        return hi_edge

    def _solve(self, T: int, x_a: np.ndarray, x_b: np.ndarray) -> Edge | ConnectFailure:
        """One QP solve at horizon ``T``, checked and turned into an edge."""
        prog = self.program(T)
        prog.x_a.value = x_a
        prog.x_b.value = x_b
        self.solves += 1
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": checked below
                prog.problem.solve(
                    solver=self.solver, warm_start=True, verbose=False, **self._solve_options
                )
        except Exception as exc:  # cvxpy.SolverError and anything a solver may raise
            return ConnectFailure("solver_failed", f"T={T}: {type(exc).__name__}: {exc}")
        status = str(prog.problem.status)
        if status in _INFEASIBLE:
            return ConnectFailure("infeasible", f"T={T}: {status}")
        u = prog.controls.value
        x = prog.states.value
        if status not in _SOLVED or u is None or x is None:
            return ConnectFailure("solver_failed", f"T={T}: {status}")

        n = self.n
        with np.errstate(all="ignore"):
            controls = np.clip(np.array(u, dtype=float), self.u_min, self.u_max)
            Bu = controls @ self.B.T
            states = np.empty((T + 1, n))
            states[0] = x_a
            xk = x_a
            for k in range(T):
                xk = self.A @ xk + Bu[k]
                states[k + 1] = xk
            scale = 1.0 + max(float(np.abs(x_a).max()), float(np.abs(x_b).max()))
            miss = float(np.abs(states[T] - x_b).max())
            drift = float(np.abs(states - x).max())
            excess = 0.0
            if self._x_bounded and T >= 2:
                inner = states[1:T]
                excess = float(max(np.max(self.x_min - inner), np.max(inner - self.x_max)))
            energy = float(np.einsum("ti,ij,tj->", controls, self.R, controls))
        if not (math.isfinite(miss) and math.isfinite(drift) and math.isfinite(energy)):
            return ConnectFailure("solver_failed", f"T={T}: {status}, non-finite solution")
        if miss > _REACH_TOL * scale:
            return ConnectFailure(
                "solver_failed", f"T={T}: {status}, the controls miss x_b by {miss:.3g}"
            )
        if drift > _SIM_TOL * scale:
            return ConnectFailure(
                "solver_failed",
                f"T={T}: {status}, solver states differ from the simulation by {drift:.3g}",
            )
        if excess > _SIM_TOL * scale:
            return ConnectFailure(
                "solver_failed", f"T={T}: {status}, state bounds violated by {excess:.3g}"
            )
        states[T] = x_b
        return self.closed_form._edge(
            T, states, controls, energy, {"horizon": T, "solver_status": status, "energy": energy}
        )

    def __repr__(self) -> str:
        bounds = ", ".join(
            f"{k}={v.tolist()}"
            for k, v in (("u_min", self.u_min), ("u_max", self.u_max),
                         ("x_min", self.x_min), ("x_max", self.x_max))
            if np.isfinite(v).any()
        )
        return (
            f"ConvexLinear(model={getattr(self.model, 'name', type(self.model).__name__)!r}, "
            f"horizon={self.horizon!r}, min_steps={self.min_steps}, "
            f"max_steps={self.max_steps}, time_weight={self.time_weight}, "
            f"solver={self.solver!r}{', ' + bounds if bounds else ''})"
        )
