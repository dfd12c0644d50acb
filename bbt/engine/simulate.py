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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bbt.engine.geometry import wrap_angle

__all__ = ["SimulationResult", "simulate_plan"]


@dataclass
class SimulationResult:
    runs: int
    states: np.ndarray            # (runs, N+1, n) true states
    collided: np.ndarray          # (runs, N+1) bool
    collision_rate_per_step: np.ndarray   # (N+1,)
    empirical_cov: np.ndarray     # (N+1, n, n) covariance of x_k - x_bar_k over runs
    empirical_est_err_cov: np.ndarray     # (N+1, n, n) covariance of the estimation error

    @property
    def collision_rate_max_step(self) -> float:
        return float(self.collision_rate_per_step.max())

    @property
    def collision_rate_any(self) -> float:
        return float(self.collided.any(axis=1).mean())

    def summary(self) -> dict:
        return {"runs": self.runs, "collision_rate_max_step": self.collision_rate_max_step,
                "collision_rate_any": self.collision_rate_any}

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


def _wrap_errors(model, err: np.ndarray) -> np.ndarray:
    ang = getattr(model, "angle_indices", None)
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
    rng = np.random.default_rng(seed)
    n = model.n
    C = np.asarray(model.C, float)
    ny = C.shape[0]
    pos = list(model.position)
    xs = path.states
    N = len(path.controls)
    Ph0 = problem.P0 - problem.Pt0
    xhat = rng.multivariate_normal(np.zeros(n), Ph0, size=runs, method="eigh")
    xerr = xhat + rng.multivariate_normal(np.zeros(n), problem.Pt0, size=runs, method="eigh")
    x = xs[0] + xerr
    Pf = np.broadcast_to(problem.Pt0, (runs, n, n)).copy()
    traj = np.empty((runs, N + 1, n))
    traj[:, 0] = x
    est_err = np.empty((runs, N + 1, n))
    est_err[:, 0] = xerr - xhat
    linear = getattr(model, "is_linear", True)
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
        if noise_at == "true":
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
    collided = env.in_collision(np.ascontiguousarray(traj[:, :, pos]))
    err = _wrap_errors(model, traj - xs[None])
    emp = np.einsum("rki,rkj->kij", err - err.mean(0), err - err.mean(0)) / max(runs - 1, 1)
    ee = est_err - est_err.mean(0)
    emp_t = np.einsum("rki,rkj->kij", ee, ee) / max(runs - 1, 1)
    return SimulationResult(runs=runs, states=traj, collided=collided,
                            collision_rate_per_step=collided.mean(axis=0), empirical_cov=emp,
                            empirical_est_err_cov=emp_t)


def _takes_dt(model) -> bool:
    import inspect

    try:
        return "dt" in inspect.signature(model.step).parameters
    except (TypeError, ValueError):
        return False
