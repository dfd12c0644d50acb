"""The Connect protocol: what every steering backend returns.

A steering backend solves the nominal boundary-value problem between two states and
attaches a feedback policy to it, as the paper's ``Connect(x_a, x_b)``:

    (X_bar, U_bar, K) = Connect(x_a, x_b)

``X_bar`` are the nominal states (``T + 1`` of them, the first equal to ``x_a`` and the
last to ``x_b``), ``U_bar`` the ``T`` nominal controls and ``K`` the ``T`` feedback gains of
the policy ``u_k = u_bar_k + K_k x_hat_k`` (``x_hat_k`` the Kalman estimate of
``x_k - x_bar_k``).  Nonlinear backends also return the linearisation of the dynamics
along the nominal, ``A_k = df/dx``, ``B_k = df/du``, ``G_k = df/dw``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bbt.base.errors import SteeringError
from bbt.base.protocols import Capability
from bbt.base.records import frozen_new

__all__ = ["Edge", "ConnectFailure", "SteeringError", "Capability", "weight_matrix"]


@dataclass(frozen=True, eq=False)
class Edge:
    """A nominal trajectory with its feedback policy, from ``states[0]`` to ``states[-1]``.

    Attributes
    ----------
    states : (T + 1, n) array
        Nominal states; ``states[0]`` is the start, ``states[-1]`` the target.
    controls : (T, m) array
        Nominal controls; ``controls[k]`` moves ``states[k]`` to ``states[k + 1]``.
    gains : (T, m, n) array
        Feedback gains ``K_k`` of ``u_k = u_bar_k + K_k x_hat_k``.
    cost : float
        The backend's nominal cost of the edge (see the backend for its definition; for the
        linear closed form ``sum u_k' R u_k + time_weight * T * dt``, for Dubins the path
        length).  The expected cost of the feedback term is added by the belief layer.
    A, B, G : (T, n, n), (T, n, m), (T, n, n_w) arrays or None
        Linearisation of the dynamics along the nominal (step ``k`` maps ``k`` to ``k + 1``).
        ``None`` means the model's constant matrices apply (linear time-invariant model).
    dts : (T,) array or None
        Duration of each step when it is not the model's ``dt`` (the last step of a Dubins
        edge is shorter, so that the edge ends exactly at its target).
    """

    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    cost: float
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    G: np.ndarray | None = None
    dts: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def lti(cls, states: np.ndarray, controls: np.ndarray, gains: np.ndarray, cost: float,
            info: dict) -> Edge:
        """``Edge(states, controls, gains, cost, info=info)`` of a model whose constant
        matrices apply (``A = B = G = dts = None``), without the frozen dataclass's
        per-field ``__setattr__`` (backends make one per Connect): the same object."""
        return frozen_new(cls, dict(states=states, controls=controls, gains=gains, cost=cost,
                                    A=None, B=None, G=None, dts=None, info=info))

    @property
    def steps(self) -> int:
        """Number of time steps ``T``."""
        return int(self.controls.shape[0])

    def __bool__(self) -> bool:
        return True


@dataclass(frozen=True)
class ConnectFailure:
    """A Connect call that produced no edge; falsy, and carries the reason.

    ``reason`` is a short machine-friendly key (counted by reason in the plan's stats),
    ``detail`` a human-readable explanation.
    """

    reason: str
    detail: str = ""

    def __bool__(self) -> bool:
        return False


def weight_matrix(value, size: int, name: str, *, definite: bool) -> np.ndarray:
    """Validate a symmetric cost weight for the backends' ``Q``, ``R``, ``Qf`` options.

    ``None`` gives the identity, a scalar ``s`` gives ``s I``, a length-``size`` vector a
    diagonal matrix; a matrix must be ``size x size``, finite, symmetric and positive
    semidefinite (positive definite with ``definite=True``).  Returns a read-only array;
    raises :class:`SteeringError` naming ``name``.
    """
    if value is None:
        return np.eye(size)
    try:
        W = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise SteeringError(f"{name} must be numeric") from None
    if W.ndim == 0:
        W = float(W) * np.eye(size)
    elif W.ndim == 1 and W.shape == (size,):
        W = np.diag(W)
    if W.shape != (size, size):
        raise SteeringError(f"{name} must be a scalar, a ({size},) diagonal or a "
                            f"({size}, {size}) matrix, got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise SteeringError(f"{name} must be finite")
    if not np.allclose(W, W.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(W).max()))):
        raise SteeringError(f"{name} must be symmetric")
    W = 0.5 * (W + W.T)
    eig = np.linalg.eigvalsh(W)
    scale = max(1.0, float(np.abs(eig).max()))
    if definite and not eig.min() > 1e-12 * scale:
        raise SteeringError(f"{name} must be positive definite (smallest eigenvalue "
                            f"{eig.min():g})")
    if eig.min() < -1e-12 * scale:
        raise SteeringError(f"{name} must be positive semidefinite (smallest eigenvalue "
                            f"{eig.min():g})")
    W.setflags(write=False)
    return W
