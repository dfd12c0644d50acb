r"""CasADi/Ipopt steering: the nominal boundary-value problem for any symbolic model.

For a :class:`bbt.plugins.models.symbolic.SymbolicModel` ``x+ = f(x, u)``, ``connect(x_a, x_b)``
solves, for a horizon of ``T`` steps,

.. math::

    \min_{u_0..u_{T-1},\, x_1..x_{T-1}} \; dt \sum_{k=0}^{T-1} u_k^T R u_k
    \quad \text{s.t.} \quad x_{k+1} = f(x_k, u_k),\; x_0 = x_a,\; x_T = x_b,
    \; u_{\min} \le u_k \le u_{\max}

(multiple shooting: the intermediate states are decision variables, the dynamics equality
constraints), then attaches time-varying LQR gains computed on the linearisation along the
solution.

Horizon
-------
The horizon is fixed per call (no free final time): ``horizon = N`` fixes it, otherwise

    T = clip(ceil((duration_per_unit * |p_b - p_a| + duration_per_radian * sum_i |wrap(
        x_b[i] - x_a[i])|) / dt), min_steps, max_steps)

with ``p`` the position states and ``i`` over the model's angle states, i.e. the time a
vehicle moving at ``1 / duration_per_unit`` distance units per second (and turning at
``1 / duration_per_radian`` rad/s) needs.  The defaults (``1.25`` s per unit, ``0.5`` s per
radian) suit models whose nominal speed is about 1; for a fixed-speed model such as the
unit-speed unicycle ``duration_per_unit`` must exceed ``1 / speed`` (a path of ``T`` steps has
length exactly ``T dt speed``).

Angles
------
The target's angle states are first shifted by multiples of ``2 pi`` towards the start
(``SymbolicModel.unwrap_towards``), so the car turns the short way.  The nominal is
continuous in the angles: ``states[0] == x_a`` and ``states[-1]`` equals ``x_b`` up to
multiples of ``2 pi`` in the angle states (the errors used by the belief layer and the
simulator are wrapped through ``model.angle_indices``).

Solution
--------
With ``solver = "newton"`` (the default) the NLP is first solved by Newton's method on its
KKT conditions (``grad_w (J + lambda' g) = 0``, ``g = 0``; CasADi's ``rootfinder``, a sparse
direct solve per iteration, multipliers started at 0): without inequality constraints that
is the Newton step Ipopt takes too, minus the interior-point and line-search machinery,
which costs most of Ipopt's time on these small problems.  When Newton does not converge,
or its controls leave the bounds ``u_min``/``u_max``, or its rollout misses the target,
Ipopt solves the NLP from the same initial guess.  Measured on the symbolic suite files'
recorded Connect calls: Newton converges in 81-98 % of the calls, 0.35-0.8 ms each against
Ipopt's 3.3-4.3 ms, and where both converge it returns Ipopt's solution to ~1e-13 in all
but 1-7 % of the calls, where it found another local minimum (energy 0.73-2.0 x Ipopt's).
``solver = "ipopt"`` always uses Ipopt.

One ``nlpsol`` (and one ``rootfinder``) is built per horizon length and cached, with ``x_a``,
``x_b`` as parameters.  The initial guess interpolates the states linearly between ``x_a``
and the (unwrapped) ``x_b``, and the controls are the least-squares fit
``u_k = B_k^+ (x_{k+1} - f(x_k, 0))`` (``B_k = df/du`` at ``(x_k, 0)``; clipped to the
bounds).  A zero initial guess fails on
unicycle models (the dynamics Jacobian is degenerate there); the state interpolation is what
matters.  Ipopt runs silently.  The returned states are the *rollout* of the optimal controls
from ``x_a`` (so ``states[k + 1] = f(states[k], controls[k])`` to rounding), with the last
state replaced by the target once the rollout is verified to reach it within
``reach_tol``.

Failures never raise: an Ipopt status other than ``Solve_Succeeded`` /
``Solved_To_Acceptable_Level``, an exception inside the solver, a non-finite result or a
rollout missing the target by more than ``reach_tol`` give
``ConnectFailure("nlp_failed", <Ipopt status and detail>)``.

Cost
----
``Edge.cost = dt * sum_k u_k' R u_k + time_weight * T * dt`` (``time_weight`` default 0, so
by default the cost is the control effort, the NLP objective).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from bbt.base.params import Param
from bbt.engine.geometry import wrap_angle
from steering.base import Capability, ConnectFailure, Edge, SteeringError, weight_matrix
from steering.gains import tv_lqr

__all__ = ["CasadiSteering"]

_OK_STATUS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})



def _int(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SteeringError(f"{name} must be an integer, got {value!r}")
    if int(value) < low:
        raise SteeringError(f"{name} must be >= {low}, got {value}")
    return int(value)


def _real(value, name: str, *, low: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SteeringError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < low or (strict and v == low):
        raise SteeringError(f"{name} must be finite and {'>' if strict else '>='} {low}, "
                            f"got {value!r}")
    return v


def _bound(value, m: int, name: str, default: float) -> np.ndarray:
    if value is None:
        return np.full(m, default)
    try:
        b = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SteeringError(f"{name} must be a number or {m} numbers") from None
    if b.ndim == 0:
        b = np.full(m, float(b))
    if b.shape != (m,):
        raise SteeringError(f"{name} must be a number or {m} numbers, got shape {b.shape}")
    if np.any(np.isnan(b)):
        raise SteeringError(f"{name} must not be NaN")
    return b


def _dynamics(model):
    """``(f(x, u, dt) casadi Function, linearize(states, controls))`` of the model.

    Symbolic models provide both; a linear model with constant ``A``, ``B`` (e.g.
    :func:`bbt.plugins.models.double_integrator`) is wrapped, so ``steering.backend = "casadi"``
    also works for the linear examples.
    """
    for attr in ("n", "m", "dt", "position"):
        if not hasattr(model, attr):
            raise SteeringError(f"the casadi backend needs a model with n, m, dt, position; "
                                f"{type(model).__name__} has no {attr!r}")
    f = getattr(model, "casadi_f", None)
    lin = getattr(model, "linearize", None)
    if f is not None and lin is not None:
        return f, lin
    A, B = getattr(model, "A", None), getattr(model, "B", None)
    if A is None or B is None or not model.is_linear:
        raise SteeringError(
            "the casadi backend needs a symbolic model (bbt.plugins.models.symbolic.SymbolicModel, "
            f"with casadi_f and linearize) or a linear model with A, B; got "
            f"{type(model).__name__}")
    import casadi as ca

    A = np.array(A, dtype=float)
    B = np.array(B, dtype=float)
    x = ca.SX.sym("x", A.shape[0])
    u = ca.SX.sym("u", B.shape[1])
    h = ca.SX.sym("dt")  # A and B already hold the model's dt
    f = ca.Function("f", [x, u, h], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)])

    def linearize(states, controls, dts=None):
        T = np.asarray(controls).shape[0]
        return (np.ascontiguousarray(np.broadcast_to(A, (T, *A.shape))),
                np.ascontiguousarray(np.broadcast_to(B, (T, *B.shape))))

    return f, linearize


class CasadiSteering:
    """Connect backend for symbolic models: a boundary-value solve (Newton, Ipopt) + TV-LQR.

    Parameters
    ----------
    model : SymbolicModel
        Anything with ``casadi_f`` (``f(x, u, dt)``), ``n``, ``m``, ``dt``, ``position``,
        ``linearize`` (and optionally ``angle_indices``); a linear model with constant
        ``A``, ``B`` (``LinearModel``) is accepted too and wrapped.
    Q, R : weights, optional
        A scalar, a diagonal or a matrix; default identity.  ``R`` (positive definite) is the
        control weight of the NLP objective and of the LQR gains, ``Q`` (PSD) the LQR state
        weight.
    horizon : int, optional
        Fix the number of steps ``T`` (``min_steps``/``max_steps`` unused); default: chosen
        per call from the distance, see the module docstring.
    T : int, optional
        Alias of ``horizon``.
    duration_per_unit : float
        Seconds per unit of position distance in the horizon rule (default 1.25).
    duration_per_radian : float
        Seconds per radian of angle change in the horizon rule (default 0.5).
    min_steps, max_steps : int
        Clip of the horizon rule (defaults 5 and 100).
    u_min, u_max : float or (m,) array, optional
        Bounds on the controls (``-inf``/``inf`` entries mean unbounded).
    time_weight : float
        Weight of the duration ``T * dt`` added to the cost (default 0).
    Qf : terminal weight of the TV-LQR, default ``Q``.
    ipopt_options : dict, optional
        Extra Ipopt options (keys without the ``ipopt.`` prefix), e.g. ``{"tol": 1e-9}``.
    max_iter : int
        Ipopt iteration limit (default 200).
    reach_tol : float
        Largest accepted miss of the target by the rollout (default 1e-6, infinity norm).
    gains : {"auto", "lqr", "tvlqr"}
        See the attribute below.
    solver : {"newton", "ipopt"}
        Newton's method on the KKT conditions first, Ipopt where it fails (default), or
        Ipopt only (see the module docstring).

    Attributes
    ----------
    name : str
        ``"casadi"``.
    gains : {"auto", "lqr", "tvlqr"}
        Feedback policy: steady-state LQR (linear models; the horizon then follows the closed
        form's optimal rule too, so edges equal ``closed_form``'s) or time-varying LQR along
        the nominal; ``"auto"`` picks ``"lqr"`` for linear and ``"tvlqr"`` for nonlinear models.
    capabilities : frozenset of str
        ``{"nonlinear", "time_varying_gains", "bounds"}``.
    """

    name = "casadi"
    capabilities = frozenset({Capability.NONLINEAR, Capability.TIME_VARYING_GAINS,
                              Capability.BOUNDS})
    params = (
        Param("horizon", "int", None, "fixed steps per edge (alias T)", ge=1,
              derived="duration_per_unit, duration_per_radian"),
        Param("T", "int", None, "fixed steps per edge (alias of horizon)", ge=1),
        Param("duration_per_unit", "float", None, "seconds per unit of position distance "
              "in the horizon rule (Python default 1.25)", gt=0,
              derived="an edge across the near radius takes 20 steps"),
        Param("duration_per_radian", "float", 0.5, "seconds per radian of angle change in "
              "the horizon rule", ge=0),
        Param("min_steps", "int", 5, "shortest horizon", ge=1),
        Param("max_steps", "int", None, "longest horizon (Python default 100)", ge=1,
              derived="3 x 20 steps"),
        Param("u_min", ("float", "vector"), None, "lower control bound (scalar or per input)"),
        Param("u_max", ("float", "vector"), None, "upper control bound (scalar or per input)"),
        Param("time_weight", "float", 0.0, "weight of the duration T*dt in the cost", ge=0),
        Param("Qf", "matrix", None, "terminal weight of the TV-LQR", derived="Q"),
        Param("ipopt_options", "dict", None, "extra Ipopt options, e.g. {tol = 1e-9}"),
        Param("max_iter", "int", 200, "Ipopt iteration limit", ge=1),
        Param("reach_tol", "float", 1e-6, "largest accepted miss of the target (inf-norm)",
              gt=0),
        Param("gains", "str", "auto", "feedback: steady-state LQR, time-varying LQR, or auto "
              "(lqr for linear models)", choices=("auto", "lqr", "tvlqr")),
        Param("solver", "str", "newton", "NLP solver: Newton's method on the KKT conditions "
              "with Ipopt where it fails, or Ipopt only", choices=("newton", "ipopt")),
    )

    @classmethod
    def derive_defaults(cls, scale, context) -> dict:
        """``duration_per_unit`` such that an edge across the near radius lasts
        ``scale.steps_per_edge`` steps, and ``max_steps = 3 scale.steps_per_edge``."""
        K = scale.steps_per_edge
        out = {"max_steps": (3 * K, f"3 x {K} steps per edge")}
        r = scale.near_radius
        if r and r > 0:
            out["duration_per_unit"] = (K * scale.dt / r, f"{K} steps of dt = {scale.dt:g} "
                                                          f"across the near radius {r:.4g}")
        return out

    def __init__(self, model, Q=None, R=None, horizon: int | None = None, T: int | None = None,
                 duration_per_unit: float = 1.25, duration_per_radian: float = 0.5,
                 min_steps: int = 5, max_steps: int = 100, u_min=None, u_max=None,
                 time_weight: float = 0.0, Qf=None, ipopt_options: dict | None = None,
                 max_iter: int = 200, reach_tol: float = 1e-6, gains: str = "auto",
                 solver: str = "newton") -> None:
        self._f, self._linearize = _dynamics(model)
        self.model = model
        n, m = int(model.n), int(model.m)
        self.n, self.m, self.dt = n, m, float(model.dt)
        self.Q = weight_matrix(Q, n, "Q", definite=False)
        self.R = weight_matrix(R, m, "R", definite=True)
        self.Qf = None if Qf is None else weight_matrix(Qf, n, "Qf", definite=False)
        if horizon is not None and T is not None and horizon != T:
            raise SteeringError(f"horizon={horizon!r} and T={T!r} disagree (T is an alias)")
        fixed = horizon if horizon is not None else T
        self.horizon = None if fixed is None else _int(fixed, "horizon", 1)
        self.min_steps = _int(min_steps, "min_steps", 1)
        self.max_steps = _int(max_steps, "max_steps", self.min_steps)
        self.duration_per_unit = _real(duration_per_unit, "duration_per_unit")
        self.duration_per_radian = _real(duration_per_radian, "duration_per_radian")
        self.time_weight = _real(time_weight, "time_weight")
        self.u_min = _bound(u_min, m, "u_min", -np.inf)
        self.u_max = _bound(u_max, m, "u_max", np.inf)
        if np.any(self.u_min > self.u_max):
            raise SteeringError(f"u_min {self.u_min.tolist()} exceeds u_max "
                                f"{self.u_max.tolist()}")
        self.max_iter = _int(max_iter, "max_iter", 1)
        self.reach_tol = _real(reach_tol, "reach_tol", strict=True)
        if ipopt_options is not None and not isinstance(ipopt_options, dict):
            raise SteeringError(f"ipopt_options must be a table/dict, got {ipopt_options!r}")
        self.ipopt_options = dict(ipopt_options or {})
        self._pos = list(model.position)
        self._angles = list(model.angle_indices)
        self._cache: dict[int, tuple] = {}
        self._newton_cache: dict[int, tuple] = {}
        self._rollouts: dict[int, object] = {}
        if solver not in ("newton", "ipopt"):
            raise SteeringError(f"solver must be 'newton' or 'ipopt', got {solver!r}")
        self.solver = solver
        self.newton_fallbacks = 0       # Connect calls Newton left to Ipopt
        # Linear models: the horizon comes from the closed form's optimal rule and the policy
        # is the steady-state LQR gain, so that the same problem gives the same edges (and
        # plans) with this backend as with "closed_form"; nonlinear models use the horizon
        # rule above and time-varying LQR along the nominal.
        if gains not in ("auto", "lqr", "tvlqr"):
            raise SteeringError(f"gains must be 'auto', 'lqr' or 'tvlqr', got {gains!r}")
        linear = bool(model.is_linear) and hasattr(model, "A")
        if gains == "lqr" and not linear:
            raise SteeringError("gains = 'lqr' needs a linear model")
        self.gains = ("lqr" if linear else "tvlqr") if gains == "auto" else gains
        self._closed_form = None
        if linear:
            from steering.linear import ClosedFormLinear

            self._closed_form = ClosedFormLinear(model, R=self.R, Q=self.Q,
                                                 time_weight=self.time_weight,
                                                 max_steps=self.max_steps)
        self.capabilities = (self.capabilities | {Capability.TIME_INVARIANT_GAINS}
                             if self.gains == "lqr" else self.capabilities)
        if self.horizon is not None and m * self.horizon >= n:  # build (validate options) now
            try:
                self._solver(self.horizon)
            except SteeringError:
                raise
            except Exception as exc:
                raise SteeringError(f"cannot build the Ipopt solver: {exc}") from None

    def __repr__(self) -> str:
        return (f"CasadiSteering(model={getattr(self.model, 'name', '?')!r}, "
                f"horizon={self.horizon!r}, min_steps={self.min_steps}, "
                f"max_steps={self.max_steps})")

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = {}  # solvers are rebuilt on demand
        state["_newton_cache"] = {}
        state["_rollouts"] = {}
        del state["_f"], state["_linearize"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._f, self._linearize = _dynamics(self.model)

    # ------------------------------------------------------------------ horizon
    def steps_for(self, x_a, x_b) -> int:
        """The horizon ``T`` used for the pair (see the module docstring)."""
        if self.horizon is not None:
            return self.horizon
        x_a = np.asarray(x_a, dtype=float)
        x_b = np.asarray(x_b, dtype=float)
        if self._closed_form is not None:
            edge = self._closed_form.connect(x_a, x_b)
            if edge:
                return int(edge.steps)
        d = float(np.hypot(*(x_b[self._pos] - x_a[self._pos])))
        secs = self.duration_per_unit * d
        if self._angles:
            da = x_b[self._angles] - x_a[self._angles]
            da = wrap_angle(da)
            secs += self.duration_per_radian * float(np.abs(da).sum())
        T = math.ceil(secs / self.dt - 1e-9)
        return int(min(max(T, self.min_steps), self.max_steps))

    # ------------------------------------------------------------------ NLP
    def _nlp(self, T: int):
        """The NLP of horizon ``T``: decision variables ``w``, parameters ``(x_a, x_b)``,
        objective ``J`` and dynamics constraints ``g`` (CasADi SX)."""
        import casadi as ca

        n, m, dt = self.n, self.m, self.dt
        f = self._f
        U = ca.SX.sym("U", m, T)
        Xmid = ca.SX.sym("X", n, T - 1)
        P = ca.SX.sym("P", 2 * n)
        xa, xb = P[:n], P[n:]
        Xfull = ca.horzcat(xa, Xmid, xb)
        g = []
        J = 0
        R = ca.DM(np.asarray(self.R))
        for k in range(T):
            uk = U[:, k]
            g.append(Xfull[:, k + 1] - f(Xfull[:, k], uk, dt))
            J += ca.mtimes([uk.T, R, uk])
        return ca.vertcat(ca.vec(U), ca.vec(Xmid)), P, dt * J, ca.vertcat(*g)

    def _newton(self, T: int):
        """The cached ``rootfinder`` on the KKT conditions of horizon ``T`` and the number of
        constraints (the multipliers' size)."""
        entry = self._newton_cache.get(T)
        if entry is not None:
            return entry
        import casadi as ca

        w, P, J, g = self._nlp(T)
        lam = ca.SX.sym("lam", g.shape[0])
        kkt = ca.Function("kkt", [ca.vertcat(w, lam), P],
                          [ca.vertcat(ca.gradient(J + ca.dot(lam, g), w), g)])
        rf = ca.rootfinder(f"kkt_T{T}", "newton", kkt,
                           {"abstol": 1e-12, "max_iter": 30, "error_on_fail": False})
        entry = (rf, int(g.shape[0]))
        self._newton_cache[T] = entry
        return entry

    def _solver(self, T: int):
        entry = self._cache.get(T)
        if entry is not None:
            return entry
        import casadi as ca

        n = self.n
        w, P, J, g = self._nlp(T)
        opts = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": 1e-10,
            "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-7,
            "ipopt.acceptable_constr_viol_tol": 1e-9,
        }
        for key, value in self.ipopt_options.items():
            opts[key if key.startswith("ipopt.") else f"ipopt.{key}"] = value
        solver = ca.nlpsol(f"bvp_T{T}", "ipopt", {"x": w, "p": P, "f": J, "g": g}, opts)
        lbw = np.concatenate([np.tile(self.u_min, T), np.full(n * (T - 1), -np.inf)])
        ubw = np.concatenate([np.tile(self.u_max, T), np.full(n * (T - 1), np.inf)])
        entry = (solver, lbw, ubw)
        self._cache[T] = entry
        return entry

    def _rollout(self, T: int):
        """The cached ``T``-step rollout ``f.mapaccum``."""
        r = self._rollouts.get(T)
        if r is None:
            r = self._rollouts[T] = self._f.mapaccum("rollout", T)
        return r

    def _initial_guess(self, x_a: np.ndarray, x_b: np.ndarray, T: int) -> np.ndarray:
        n, m = self.n, self.m
        s = np.linspace(0.0, 1.0, T + 1)[:, None]
        X = x_a + s * (x_b - x_a)                       # (T+1, n), angles already unwrapped
        f = self._f
        zero = np.zeros((m, T))
        with np.errstate(all="ignore"):
            try:
                f0 = np.array(f(X[:-1].T, zero, self.dt), dtype=float).reshape(n, T).T
                _, B = self._linearize(X[:-1], zero.T)
                U = np.einsum("kij,kj->ki", np.linalg.pinv(B), X[1:] - f0)
            except Exception:  # a singular point of the model: fall back to zeros
                U = zero.T.copy()
        U = np.where(np.isfinite(U), U, 0.0)
        U = np.clip(U, self.u_min, self.u_max)
        return np.concatenate([U.reshape(-1), X[1:-1].reshape(-1)])

    # ------------------------------------------------------------------ connect
    def connect(self, x_a, x_b) -> Edge | ConnectFailure:
        """Nominal edge from ``x_a`` to ``x_b`` with TV-LQR gains, or a failure (see module).

        Raises
        ------
        SteeringError
            Only for states of the wrong shape (a programming error).
        """
        n, m = self.n, self.m
        x_a = np.asarray(x_a, dtype=float)
        x_b = np.asarray(x_b, dtype=float)
        if x_a.shape != (n,) or x_b.shape != (n,):
            raise SteeringError(f"x_a and x_b must have shape ({n},), got {x_a.shape} and "
                                f"{x_b.shape}")
        if not (np.all(np.isfinite(x_a)) and np.all(np.isfinite(x_b))):
            return ConnectFailure("non_finite", "x_a or x_b has a non-finite entry")
        x_a = x_a.copy()
        if self._angles:
            x_b = x_b.copy()
            ia = self._angles
            x_b[ia] = x_a[ia] + wrap_angle(x_b[ia] - x_a[ia])
        T = self.steps_for(x_a, x_b)
        if m * T < n:  # fewer controls than end constraints: Ipopt would refuse it anyway
            return ConnectFailure("nlp_failed", f"Not_Enough_Degrees_Of_Freedom: {T} steps of "
                                                f"{m} controls cannot reach {n} target states")
        p = np.concatenate([x_a, x_b])
        try:
            w0 = self._initial_guess(x_a, x_b, T)
        except Exception as exc:  # a model that cannot be evaluated must not crash planning
            return ConnectFailure("nlp_failed", f"solver error: {exc}")
        if self.solver == "newton":
            edge = self._newton_edge(x_a, x_b, T, w0, p)
            if edge:
                return edge
            self.newton_fallbacks += 1
        try:
            solver, lbw, ubw = self._solver(T)
            sol = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
            stats = solver.stats()
        except Exception as exc:  # Ipopt/CasADi trouble must not crash the planner
            return ConnectFailure("nlp_failed", f"solver error: {exc}")
        status = str(stats.get("return_status", "unknown"))
        if status not in _OK_STATUS:
            return ConnectFailure("nlp_failed", status)
        return self._edge(x_a, x_b, T, np.array(sol["x"], dtype=float).ravel(), status,
                          int(stats.get("iter_count", -1)))

    def _newton_edge(self, x_a, x_b, T: int, w0: np.ndarray, p: np.ndarray) -> Edge | None:
        """The edge from Newton's method on the KKT conditions, or None where Ipopt must
        solve instead (no convergence, controls outside the bounds, a failed edge)."""
        try:
            rf, ng = self._newton(T)
            z = rf(np.concatenate([w0, np.zeros(ng)]), p)
            stats = rf.stats()
        except Exception:
            return None
        if not stats.get("success"):
            return None
        w = np.array(z, dtype=float).ravel()[: w0.size]
        u = w[: self.m * T].reshape(T, self.m)
        if not np.all(np.isfinite(w)) or np.any(u < self.u_min) or np.any(u > self.u_max):
            return None
        edge = self._edge(x_a, x_b, T, w, "Newton_Converged", int(stats.get("iter_count", -1)))
        return edge if edge else None

    def _edge(self, x_a, x_b, T: int, wopt: np.ndarray, status: str, iterations: int
              ) -> Edge | ConnectFailure:
        """The edge of the NLP solution ``wopt``: the rollout of its controls (checked to
        reach ``x_b``), the linearisation along it and the gains."""
        n, m, dt = self.n, self.m, self.dt
        rollout = self._rollout(T)
        controls = wopt[: m * T].reshape(T, m)
        with np.errstate(all="ignore"):
            try:
                X = np.array(rollout(x_a, controls.T, np.full((1, T), dt)), dtype=float)
            except Exception as exc:
                return ConnectFailure("nlp_failed", f"{status}; rollout failed: {exc}")
            states = np.vstack([x_a, X.reshape(n, T).T])
            miss = float(np.max(np.abs(states[-1] - x_b)))
        if not (np.all(np.isfinite(states)) and np.all(np.isfinite(controls))):
            return ConnectFailure("nlp_failed", f"{status}; non-finite solution")
        if not miss <= self.reach_tol:
            return ConnectFailure("nlp_failed", f"{status}; the rollout misses x_b by "
                                                f"{miss:.3g} > reach_tol={self.reach_tol:g}")
        states[0] = x_a
        states[-1] = x_b
        try:
            A, B = self._linearize(states[:-1], controls)
            if self.gains == "lqr":
                K = np.broadcast_to(self._closed_form.K, (T, m, n))
            else:
                K = tv_lqr(A, B, self.Q, self.R, self.Qf)
        except Exception as exc:
            return ConnectFailure("nlp_failed", f"{status}; linearisation/LQR failed: {exc}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(K))):
            return ConnectFailure("nlp_failed", f"{status}; non-finite linearisation or gains")
        energy = float(np.einsum("ki,ij,kj->", controls, self.R, controls))
        if self.gains == "lqr":
            A = B = None          # the model's constant matrices apply (LTI propagation)
        return Edge(states=states, controls=controls, gains=K,
                    cost=dt * energy + self.time_weight * T * dt, A=A, B=B, G=None, dts=None,
                    info={"horizon": T, "energy": energy, "status": status,
                          "iterations": iterations, "miss": miss})
