"""The Dubins vehicle of Zheng & Tsiotras, Sec. V-C: unit speed, control = turning rate.

    x_{k+1}     = x_k + cos(theta_k) dt
    y_{k+1}     = y_k + sin(theta_k) dt
    theta_{k+1} = theta_k + u_k dt                      (+ G w_k,  w_k ~ N(0, I_3))

with ``G = sqrt(dt) diag(process_std)`` and full-state measurements ``C = I_3``.  A step of
another duration ``dt_k`` (the shorter last step of a Dubins edge) has the noise input
``G_k = sqrt(dt_k) diag(process_std)`` (:meth:`DubinsModel.noise_input`): the process noise
covariance scales with the step's duration.

The model is nonlinear; the belief layer works with its linearisation along a nominal
trajectory (:meth:`DubinsModel.linearize`), where the state *error* ``x - x_bar`` has a
heading component that is an angle difference: it must be wrapped to ``[-pi, pi)``
(:meth:`DubinsModel.state_error`) before it is fed to the linear error dynamics.
:meth:`DubinsModel.step` itself does not wrap the heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bbt.base.params import Param
from bbt.engine.geometry import wrap_angle
from bbt.plugins.models.nominal import check_nominal

__all__ = ["DubinsModel", "wrap_angle"]

@dataclass(frozen=True, eq=False)
class DubinsModel:
    """Discrete-time unit-speed Dubins car (Euler discretisation), state (x, y, theta).

    Parameters
    ----------
    dt : float
        Time step in seconds (at unit speed also the nominal step length).
    turning_radius : float
        Minimum turning radius ``r``; the turning rate is bounded by ``1 / r`` (used by the
        Dubins steering backend, not enforced by :meth:`step`).
    process_std : tuple of 3 floats
        Standard deviations per unit time of the process noise; ``G = sqrt(dt) diag(.)``.
    """

    dt: float = 0.1
    turning_radius: float = 1.0
    process_std: tuple[float, float, float] = (0.02, 0.02, 0.02)
    name: str = "dubins"
    position: tuple[int, int] = (0, 1)
    state_names: tuple[str, ...] = ("x", "y", "theta")
    control_names: tuple[str, ...] = ("omega",)
    G: np.ndarray = field(init=False, repr=False)
    C: np.ndarray = field(init=False, repr=False)

    params = (
        Param("dt", "float", 0.1, "time step in seconds (at unit speed the step length)",
              gt=0),
        Param("turning_radius", "float", 1.0, "minimum turning radius", gt=0),
        Param("process_std", "vector", [0.02, 0.02, 0.02], "process noise standard "
              "deviations of x, y, theta per sqrt(second)", ge=0),
    )

    is_linear = False
    n = 3
    m = 1
    ny = 3
    heading_index = 2
    angle_indices = (2,)

    def __post_init__(self) -> None:
        for attr in ("dt", "turning_radius"):
            value = getattr(self, attr)
            try:
                fval = float(value)
            except (TypeError, ValueError):
                raise ValueError(
                    f"{attr} must be a positive finite number, got {value!r}") from None
            if not (math.isfinite(fval) and fval > 0):
                raise ValueError(f"{attr} must be a positive finite number, got {value!r}")
            object.__setattr__(self, attr, fval)
        std = np.asarray(self.process_std, dtype=float)
        if std.shape != (3,):
            raise ValueError(f"process_std must have 3 entries, got shape {std.shape}")
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"process_std must be finite and non-negative, got {std}")
        object.__setattr__(self, "process_std", tuple(float(s) for s in std))
        G = math.sqrt(self.dt) * np.diag(std)
        C = np.eye(3)
        for arr in (G, C):
            arr.setflags(write=False)
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "C", C)

    @property
    def max_turn_rate(self) -> float:
        """The largest turning rate ``1 / turning_radius`` at unit speed."""
        return 1.0 / self.turning_radius

    def step(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None,
             dt: float | np.ndarray | None = None) -> np.ndarray:
        """One Euler step of the dynamics (noise-free when ``w`` is None); batched over rows.

        Parameters
        ----------
        x : (..., 3) array
        u : (..., 1) array (a trailing axis of length 1; a scalar is accepted)
        w : (..., 3) array, optional
            Standard-normal process noise, entering as ``G w`` (``G_k w`` for a step of
            duration ``dt_k``, see :meth:`noise_input`).
        dt : float or (...,) array, optional
            Step duration(s) overriding the model's ``dt`` (e.g. the shorter last step of a
            Dubins edge); the noise is scaled to the step's duration.

        The heading of the result is not wrapped.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.ndim == 0 or x.shape[-1] != 3:
            raise ValueError(f"x must have a trailing axis of length 3, got shape {x.shape}")
        if u.ndim == 0:
            u = u.reshape(1)
        if u.shape[-1] != 1:
            raise ValueError(f"u must have a trailing axis of length 1, got shape {u.shape}")
        if dt is None:
            h = self.dt
        else:
            h = np.asarray(dt, dtype=float)
            if not np.all(np.isfinite(h)) or np.any(h < 0):
                raise ValueError("dt must be finite and non-negative")
            if h.ndim > 0:
                h = h[..., None]
        theta = x[..., 2]
        omega = u[..., 0]
        shape = np.broadcast_shapes(theta.shape, omega.shape)
        delta = np.stack([np.broadcast_to(np.cos(theta), shape),
                          np.broadcast_to(np.sin(theta), shape),
                          np.broadcast_to(omega, shape)], axis=-1)
        x_next = x + h * delta
        if w is not None:
            w = np.asarray(w, dtype=float)
            if w.ndim == 0 or w.shape[-1] != 3:
                raise ValueError(f"w must have a trailing axis of length 3, got shape {w.shape}")
            noise = w @ self.G.T
            if dt is not None:          # G_k = sqrt(dt_k / dt) G = sqrt(dt_k) diag(std)
                noise = np.sqrt(h / self.dt) * noise
            x_next = x_next + noise
        return x_next

    def noise_input(self, dts) -> np.ndarray:
        """Per-step noise inputs ``G_k = sqrt(dt_k) diag(process_std)``, shape (T, 3, 3)."""
        h = np.asarray(dts, dtype=float).reshape(-1)
        if not np.all(np.isfinite(h)) or np.any(h < 0):
            raise ValueError("dts must be finite and non-negative")
        return np.sqrt(h)[:, None, None] * np.diag(self.process_std)[None]

    def state_error(self, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """``x - x_ref`` with the heading difference wrapped to ``[-pi, pi)``; batched."""
        e = np.asarray(x, dtype=float) - np.asarray(x_ref, dtype=float)
        if e.ndim == 0 or e.shape[-1] != 3:
            raise ValueError(f"states must have a trailing axis of length 3, got {e.shape}")
        e = np.array(e, dtype=float)
        e[..., 2] = wrap_angle(e[..., 2])
        return e

    def linearize(self, states: np.ndarray, controls: np.ndarray,
                  dts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of :meth:`step` along a nominal trajectory (paper, Sec. V-C).

        Parameters
        ----------
        states : (T, 3) or (T + 1, 3) array
            Nominal states; row ``k`` is the state the step ``k`` starts from (a trailing
            final state is ignored).
        controls : (T, 1) or (T,) array
            Nominal controls (the Jacobians do not depend on them; used for the shape).
        dts : (T,) array, optional
            Step durations; default the model's ``dt`` for every step.

        Returns
        -------
        A_seq : (T, 3, 3) array
            ``[[1, 0, -sin(theta_k) dt_k], [0, 1, cos(theta_k) dt_k], [0, 0, 1]]``.
        B_seq : (T, 3, 1) array
            ``[0, 0, dt_k]'``.

        The error state's heading component is an angle difference (wrap it, see
        :meth:`state_error`).
        """
        states, controls, h = check_nominal(states, controls, dts, 3, 1)
        T = controls.shape[0]
        if h is None:
            h = np.full(T, self.dt)
        if not np.all(np.isfinite(states[:T])):
            raise ValueError("states must be finite")
        theta = states[:T, 2]
        A = np.zeros((T, 3, 3))
        A[:, 0, 0] = A[:, 1, 1] = A[:, 2, 2] = 1.0
        A[:, 0, 2] = -np.sin(theta) * h
        A[:, 1, 2] = np.cos(theta) * h
        B = np.zeros((T, 3, 1))
        B[:, 2, 0] = h
        return A, B
