"""Closed-loop Monte-Carlo execution of a plan.

Each run draws a true initial state ``x_0 ~ N(x0, P0)`` (split into the estimate
``x_hat_0 ~ N(0, P0 - P~0)`` and the estimation error ``~ N(0, P~0)``), then at every step

* applies ``u_k = u_bar_k + K_k x_hat_k``,
* moves the true state with the model's dynamics and process noise ``G w`` (for a model
  whose ``step`` takes the step's duration, e.g. Dubins, ``G_k w`` for that duration:
  ``G_k G_k' = (dt_k / dt) G G'``; the filter assumes the same),
* measures ``y = C x + D v`` with ``D = sigma(p) I``, ``sigma`` the environment's sensing
  noise at the *true* position ``p`` (``noise_at="nominal"`` uses the noise the planner's
  prediction assumed at each step, ``path.noise_std``),
* runs a Kalman filter on the error ``x - x_bar`` with its own covariance recursion (so the
  gain reacts to the noise actually met),

and records whether the true position is in collision.  The per-step collision rate is the
quantity the chance constraint bounds.

Validation (:meth:`SimulationResult.validation`, also in ``summary()``): every rate gets a
two-sided **Clopper-Pearson** (exact binomial) interval from ``scipy.stats.beta``.

* *Chance constraint.*  The worst step's rate is the maximum of ``N + 1`` estimates, so it
  is biased upward (with 100 steps all at exactly ``delta``, one of them lands well above
  ``delta`` by chance).  Its interval is therefore a **Bonferroni** one: each step's
  interval at confidence ``1 - alpha / (N + 1)``, so that all of them hold together with
  confidence ``1 - alpha`` (default ``alpha = 0.05``).  The verdict is ``violated`` when the
  lower bound of the worst step exceeds ``delta`` (then some step exceeds ``delta`` with
  family-wise error at most ``alpha / 2``), else ``consistent``.  Bonferroni ignores the
  strong correlation between neighbouring steps, so it is conservative: a ``consistent``
  verdict is not a proof that the constraint holds.  Step 0 (the start distribution, which
  the planner cannot change) is included.
* *Goal region.*  ``goal_rate`` is the fraction of runs whose final true position is in
  ``goal.region`` (boundary included, as in :mod:`bbt.engine.goal`), with a plain interval
  at ``1 - alpha``; ``violated`` when its upper bound is below ``goal.probability``.
* *Final covariance.*  With ``goal.max_cov``, ``final_cov_ratio`` is the largest
  generalised eigenvalue ``lambda`` of the empirical final covariance ``S_N`` (of
  ``x_N - x_bar_N``) against ``max_cov`` (``<= 1`` means ``S_N <= max_cov``); its interval
  is the chi-square one of a Gaussian variance along the eigenvector
  (``(runs - 1) v'S_N v / v'P v ~ chi2(runs - 1)``, a direction chosen from the data, so
  again biased upward); ``violated`` when the lower bound exceeds 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import beta, chi2

from bbt.engine.footprint import collision_coords
from bbt.engine.geometry import wrap_angle

__all__ = ["SimulationResult", "simulate_plan", "clopper_pearson", "ALPHA"]

ALPHA = 0.05          # 1 - confidence of every interval (family-wise for the steps)


def clopper_pearson(k: int, n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Two-sided exact binomial interval for ``k`` successes in ``n`` trials, confidence
    ``1 - alpha`` (each tail ``alpha / 2``)."""
    k, n = int(k), int(n)
    lo = float(beta.ppf(alpha / 2, k, n - k + 1)) if k > 0 else 0.0
    hi = float(beta.ppf(1 - alpha / 2, k + 1, n - k)) if k < n else 1.0
    return lo, hi


@dataclass
class SimulationResult:
    runs: int
    states: np.ndarray            # (runs, N+1, n) true states
    collided: np.ndarray          # (runs, N+1) bool
    collision_rate_per_step: np.ndarray   # (N+1,)
    empirical_cov: np.ndarray     # (N+1, n, n) covariance of x_k - x_bar_k over runs
    empirical_est_err_cov: np.ndarray     # (N+1, n, n) covariance of the estimation error
    delta: float | None = None            # the problem's chance-constraint bound
    goal_inside: np.ndarray | None = None  # (runs,) bool: final position in goal.region
    goal_probability: float | None = None
    goal_max_cov: np.ndarray | None = None
    alpha: float = ALPHA

    @property
    def collision_rate_max_step(self) -> float:
        return float(self.collision_rate_per_step.max())

    @property
    def collision_rate_any(self) -> float:
        return float(self.collided.any(axis=1).mean())

    @property
    def goal_rate(self) -> float | None:
        return None if self.goal_inside is None else float(self.goal_inside.mean())

    def validation(self) -> dict:
        """Intervals and verdicts of the chance constraint and the goal conditions (see
        the module docstring); ``verdict`` is ``violated`` if any of them is."""
        a = self.alpha
        steps = len(self.collision_rate_per_step)
        counts = self.collided.sum(axis=0)
        worst = int(np.argmax(counts))
        out: dict = {"interval": "clopper-pearson", "confidence": 1 - a,
                     "correction": f"bonferroni over {steps} steps",
                     "collision_rate_max_step": self.collision_rate_max_step,
                     "worst_step": worst,
                     "ci": list(clopper_pearson(counts[worst], self.runs, a / steps)),
                     "delta": self.delta, "chance_verdict": None}
        if self.delta is not None:
            out["chance_verdict"] = "violated" if out["ci"][0] > self.delta else "consistent"
        out.update(goal_rate=None, goal_ci=None, goal_probability=self.goal_probability,
                   goal_verdict=None)
        if self.goal_inside is not None:
            out["goal_rate"] = self.goal_rate
            out["goal_ci"] = list(clopper_pearson(self.goal_inside.sum(), self.runs, a))
            if self.goal_probability is not None:
                out["goal_verdict"] = ("violated" if out["goal_ci"][1] < self.goal_probability
                                       else "consistent")
        out.update(final_cov_ratio=None, final_cov_ratio_ci=None, max_cov_verdict=None)
        if self.goal_max_cov is not None:
            lam, ci = _cov_ratio(self.empirical_cov[-1], self.goal_max_cov, self.runs, a)
            out.update(final_cov_ratio=lam, final_cov_ratio_ci=ci,
                       max_cov_verdict="violated" if ci[0] > 1.0 else "consistent")
        verdicts = [out[k] for k in ("chance_verdict", "goal_verdict", "max_cov_verdict")]
        out["verdict"] = ("violated" if "violated" in verdicts else
                          "consistent" if any(verdicts) else None)
        return out

    @property
    def violated(self) -> bool:
        return self.validation()["verdict"] == "violated"

    def summary(self) -> dict:
        return {"runs": self.runs, "collision_rate_max_step": self.collision_rate_max_step,
                "collision_rate_any": self.collision_rate_any, **self.validation()}

    def lines(self) -> list[str]:
        """The validation as text lines (for the command line)."""
        v = self.validation()
        lo, hi = v["ci"]
        conf = f"{100 * v['confidence']:.0f}%"
        out = [f"per-step collision rate max {v['collision_rate_max_step']:.4f} at step "
               f"{v['worst_step']} ({conf} CI [{lo:.4f}, {hi:.4f}], Clopper-Pearson, "
               f"{v['correction']}), delta {v['delta']}: {v['chance_verdict']}"]
        if v["goal_rate"] is not None:
            lo, hi = v["goal_ci"]
            req = ("" if v["goal_probability"] is None else
                   f", required {v['goal_probability']}: {v['goal_verdict']}")
            out.append(f"goal-region rate {v['goal_rate']:.4f} ({conf} CI [{lo:.4f}, "
                       f"{hi:.4f}]){req}")
        if v["final_cov_ratio"] is not None:
            lo, hi = v["final_cov_ratio_ci"]
            out.append(f"final covariance / goal.max_cov: largest ratio "
                       f"{v['final_cov_ratio']:.3f} ({conf} CI [{lo:.3f}, {hi:.3f}]; <= 1 "
                       f"meets the bound): {v['max_cov_verdict']}")
        if v["verdict"] == "violated":
            which = [name for key, name in (("chance_verdict", "chance constraint"),
                                            ("goal_verdict", "goal probability"),
                                            ("max_cov_verdict", "goal covariance"))
                     if v[key] == "violated"]
            out.append(f"VIOLATED: {', '.join(which)} (exit code 3)")
        return out

    def report(self, path, position=(0, 1)) -> dict:
        """Summary plus per-step predicted versus empirical covariances and collision rates.

        ``position_cov_rel_error[k] = ||S_k - P_k||_F / ||P_k||_F`` on the position block,
        with ``S_k`` the empirical and ``P_k`` the predicted covariance.
        """
        ix = np.ix_(list(position), list(position))
        pred = np.array([Pk[ix] for Pk in path.P])
        emp = np.array([Sk[ix] for Sk in self.empirical_cov])
        rel = np.linalg.norm(emp - pred, axis=(1, 2)) / np.maximum(
            np.linalg.norm(pred, axis=(1, 2)), 1e-300)
        return {
            **self.summary(),
            "predicted_max_collision_probability": float(np.max(path.probs)),
            "position_cov_rel_error_max": float(rel.max()),
            "position_cov_rel_error_final": float(rel[-1]),
            "per_step": {
                "collision_rate": self.collision_rate_per_step.tolist(),
                "predicted_collision_probability": np.asarray(path.probs).tolist(),
                "predicted_position_cov": pred.tolist(),
                "empirical_position_cov": emp.tolist(),
                "position_cov_rel_error": rel.tolist(),
            },
        }


def _cov_ratio(S: np.ndarray, M: np.ndarray, runs: int, alpha: float):
    """Largest ``lambda`` with ``S v = lambda M v`` and its chi-square interval."""
    from scipy.linalg import eigh

    S = 0.5 * (S + S.T)
    M = 0.5 * (M + M.T)
    w, V = np.linalg.eigh(M)
    if w[0] <= 1e-12 * max(w[-1], 1e-300):
        # singular bound: directions M does not allow must have no spread at all
        null = V[:, w <= 1e-12 * max(w[-1], 1e-300)]
        if np.abs(null.T @ S @ null).max() > 1e-12 * max(np.abs(S).max(), 1e-300):
            return float("inf"), [float("inf"), float("inf")]
        keep = V[:, w > 1e-12 * max(w[-1], 1e-300)]
        S, M = keep.T @ S @ keep, keep.T @ M @ keep
    lam = float(eigh(S, M, eigvals_only=True)[-1])
    dof = max(runs - 1, 1)
    lo = lam * dof / float(chi2.ppf(1 - alpha / 2, dof))
    hi = lam * dof / float(chi2.ppf(alpha / 2, dof))
    return lam, [lo, hi]


def _wrap_errors(model, err: np.ndarray) -> np.ndarray:
    ang = model.angle_indices
    if ang:
        err = err.copy()
        for i in ang:
            err[..., i] = wrap_angle(err[..., i])
    return err


def simulate_plan(path, problem, runs: int = 500, seed: int = 0,
                  noise_at: str = "true") -> SimulationResult:
    """Simulate ``runs`` closed-loop executions of ``path`` (a
    :class:`bbt.engine.result.PlanPath`)."""
    if runs < 1:
        raise ValueError("runs must be >= 1")
    if noise_at not in ("true", "nominal"):
        raise ValueError("noise_at must be 'true' or 'nominal'")
    model, env = problem.model, problem.environment
    from bbt.engine.sensing import is_environment_sensor

    sensor = getattr(problem, "sensor", None)
    if not is_environment_sensor(sensor):
        const = sensor.constant()
        if const is None:
            return _simulate_ekf(path, problem, sensor, runs, seed, noise_at)
    rng = np.random.default_rng(seed)
    C = np.asarray(model.C, float)
    const_std = None
    if not is_environment_sensor(sensor):       # a constant sensor (full_state)
        C, const_std = np.asarray(const[0], float), float(const[1])
    ny = C.shape[0]
    pos = list(model.position)
    xs = path.states
    N = len(path.controls)
    xhat, xerr, x, Pf, traj, est_err = _initial_runs(problem, xs, N, runs, rng)
    linear = model.is_linear
    step_dt = not linear and _takes_dt(model)   # per-step durations (short last Dubins step)
    GG = model.G @ model.G.T
    eye = np.eye(ny)
    for k in range(N):
        K = path.gains[k]
        u = path.controls[k] + xhat @ K.T
        A = model.A if linear else path.A[k]
        B = model.B if linear else path.B[k]
        w = rng.standard_normal((runs, model.G.shape[1]))
        if linear:
            x = model.step(x, u, w)
        else:
            x = model.step(x, u, w, dt=path.dts[k]) if step_dt else model.step(x, u, w)
        # Kalman filter on the error e = x - x_bar.
        xhat_m = xhat @ A.T + (u - path.controls[k]) @ B.T
        Pm = A @ Pf @ A.T + (GG * (path.dts[k] / model.dt) if step_dt else GG)
        if const_std is not None:
            sig = np.full(runs, const_std)
        elif noise_at == "true":
            sig = env.sensing_std(np.ascontiguousarray(x[:, pos]))
        else:  # exactly what the prediction assumed at this step
            sig = np.full(runs, float(path.noise_std[k + 1]))
        v = rng.standard_normal((runs, ny)) * sig[:, None]
        e_true = _wrap_errors(model, x - xs[k + 1])
        y_err = e_true @ C.T + v
        S = C @ Pm @ C.T + (sig ** 2)[:, None, None] * eye
        CPm = C @ Pm
        LT = np.linalg.solve(S, CPm)
        L = np.swapaxes(LT, -1, -2)
        innov = y_err - xhat_m @ C.T
        xhat = xhat_m + np.einsum("rij,rj->ri", L, innov)
        Pf = Pm - L @ CPm
        Pf = 0.5 * (Pf + np.swapaxes(Pf, -1, -2))
        traj[:, k + 1] = x
        est_err[:, k + 1] = e_true - xhat
    return _result(problem, path, traj, est_err, runs)


def _result(problem, path, traj, est_err, runs) -> SimulationResult:
    model, env = problem.model, problem.environment
    pos = list(model.position)
    xs = path.states
    # a robot with a footprint: each run's pose (position and heading) places it
    collided = env.in_collision(np.ascontiguousarray(traj[:, :, collision_coords(model, env)]))
    err = _wrap_errors(model, traj - xs[None])
    emp = np.einsum("rki,rkj->kij", err - err.mean(0), err - err.mean(0)) / max(runs - 1, 1)
    ee = est_err - est_err.mean(0)
    emp_t = np.einsum("rki,rkj->kij", ee, ee) / max(runs - 1, 1)
    goal = problem.goal
    inside = None
    if goal.region is not None and len(pos) == 3:      # a 3-D Polyhedron (closed)
        inside = goal.region.contains(traj[:, -1, pos], env.tolerance)
    elif goal.region is not None:
        import shapely

        px, py = traj[:, -1, pos[0]], traj[:, -1, pos[1]]
        inside = (shapely.contains_xy(goal.region, px, py)
                  | shapely.intersects_xy(goal.region.boundary, px, py))
    return SimulationResult(runs=runs, states=traj, collided=collided,
                            collision_rate_per_step=collided.mean(axis=0), empirical_cov=emp,
                            empirical_est_err_cov=emp_t, delta=float(problem.delta),
                            goal_inside=inside, goal_probability=goal.probability,
                            goal_max_cov=goal.max_cov)


def _initial_runs(problem, xs, N: int, runs: int, rng):
    """The runs' start: the estimate's deviation ``xhat ~ N(0, P0 - P~0)`` and the true
    deviation ``xerr = xhat + N(0, P~0)`` (drawn in this order from ``rng``), the true
    states, the filters' covariances ``P~0``, and the trajectory and estimation-error
    arrays with their first step filled."""
    n = problem.model.n
    Ph0 = problem.P0 - problem.Pt0
    xhat = rng.multivariate_normal(np.zeros(n), Ph0, size=runs, method="eigh")
    xerr = xhat + rng.multivariate_normal(np.zeros(n), problem.Pt0, size=runs, method="eigh")
    x = xs[0] + xerr
    Pf = np.broadcast_to(problem.Pt0, (runs, n, n)).copy()
    traj = np.empty((runs, N + 1, n))
    traj[:, 0] = x
    est_err = np.empty((runs, N + 1, n))
    est_err[:, 0] = xerr - xhat
    return xhat, xerr, x, Pf, traj, est_err


def _takes_dt(model) -> bool:
    import inspect

    try:
        return "dt" in inspect.signature(model.step).parameters
    except (TypeError, ValueError):
        return False


def _simulate_ekf(path, problem, sensor, runs: int, seed: int, noise_at: str
                  ) -> SimulationResult:
    """Closed loop with a nonlinear sensor and an extended Kalman filter.

    The true state moves with the model's nonlinear dynamics; the sensor returns
    ``y = h(x) + D(x) v`` for the rows available at the *true* state (``g(x) <= 0``: a
    landmark out of range gives no reading); ``D`` at the true state, or at the nominal with
    ``noise_at="nominal"`` (then also the rows the prediction used, ``path.sensor_rows``,
    or those available at the nominal for a plan read from a file).  The filter is a real
    EKF on the full estimate ``x_est``: it predicts with ``f(x_est, u)`` and
    ``A(x_est, u)`` (the model's ``linearize``; a linear model's ``A``), and updates with
    ``C = dh/dx(x_est-)``, ``R = D(x_est-)^2`` and the innovation ``y - h(x_est-)`` (angle
    rows wrapped) on the rows that were measured.  The policy applies
    ``u = u_bar + K (x_est - x_bar)``.
    """
    model = problem.model
    rng = np.random.default_rng(seed)
    n, ny = model.n, int(sensor.ny)
    xs = path.states
    N = len(path.controls)
    xhat, xerr, x, Pf, traj, est_err = _initial_runs(problem, xs, N, runs, rng)
    x_est = xs[0] + xhat
    linear = model.is_linear
    step_dt = not linear and _takes_dt(model)
    lin = getattr(model, "linearize", None)
    GG = model.G @ model.G.T
    eye = np.eye(ny)
    ang = list(sensor.angle_rows)
    w0 = np.zeros((runs, model.G.shape[1]))
    for k in range(N):
        K = path.gains[k]
        u = path.controls[k] + xhat @ K.T
        w = rng.standard_normal((runs, model.G.shape[1]))
        kw = {"dt": path.dts[k]} if step_dt else {}
        x = model.step(x, u, w, **kw)
        # EKF prediction at the estimate
        if linear:
            A = np.broadcast_to(model.A, (runs, n, n))
        elif lin is not None:
            A = lin(x_est, u, None if not step_dt else np.full(runs, path.dts[k]))[0]
        else:
            A = np.broadcast_to(path.A[k], (runs, n, n))
        x_est = model.step(x_est, u, w0, **kw)
        Pm = A @ Pf @ np.swapaxes(A, -1, -2) + (GG * (path.dts[k] / model.dt)
                                                 if step_dt else GG)
        # the measurement, at the true state
        if noise_at == "true":
            sd = sensor.noise_std(x)
            av = sensor.availability(x)
            avail = (np.ones((runs, ny), bool) if av is None
                     else (np.asarray(av[0]) <= 0).all(axis=-1))
        else:
            xb = xs[k + 1][None]
            sd = np.broadcast_to(sensor.noise_std(xb), (runs, ny))
            if path.sensor_rows is not None:
                rows = path.sensor_rows[k + 1]
            else:
                av = sensor.availability(xb)
                rows = (np.ones(ny, bool) if av is None
                        else (np.asarray(av[0][0]) <= 0).all(axis=-1))
            avail = np.broadcast_to(rows, (runs, ny))
        y = sensor.measure(x) + rng.standard_normal((runs, ny)) * sd
        # EKF update at the predicted estimate, on the rows measured
        H = np.where(avail[..., None], sensor.jacobian(x_est), 0.0)
        var = np.where(avail, sensor.noise_std(x_est) ** 2, 1.0)
        innov = y - sensor.measure(x_est)
        if ang:
            innov[:, ang] = wrap_angle(innov[:, ang])
        innov = np.where(avail, innov, 0.0)
        HPm = H @ Pm
        S = HPm @ np.swapaxes(H, -1, -2) + var[:, :, None] * eye
        LT = np.linalg.solve(S, HPm)
        x_est = x_est + np.einsum("rji,rj->ri", LT, innov)
        Pf = Pm - np.swapaxes(LT, -1, -2) @ HPm
        Pf = 0.5 * (Pf + np.swapaxes(Pf, -1, -2))
        xhat = _wrap_errors(model, x_est - xs[k + 1])
        traj[:, k + 1] = x
        est_err[:, k + 1] = _wrap_errors(model, x - xs[k + 1]) - xhat
    return _result(problem, path, traj, est_err, runs)
