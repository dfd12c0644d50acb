"""Feedback gains for the LQG policy ``u_k = u_bar_k + K_k x_hat_k``.

Sign convention: the gains returned here are applied with a plus sign (the paper's
``u = u_bar + K x_hat``), i.e. they are the negatives of python-control's ``dlqr`` gain,
which is meant for ``u = -K x``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lqr_gain", "tv_lqr"]


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Steady-state discrete LQR gain ``K`` (m, n) for ``u = K x`` (python-control ``dlqr``).

    Minimises ``sum x' Q x + u' R u`` subject to ``x+ = A x + B u``.
    """
    import control  # heavy import (~1 s), kept lazy

    K, _, _ = control.dlqr(np.asarray(A, float), np.asarray(B, float),
                           np.asarray(Q, float), np.asarray(R, float))
    return -np.asarray(K, dtype=float)


def tv_lqr(
    A_seq: np.ndarray,
    B_seq: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    Qf: np.ndarray | None = None,
) -> np.ndarray:
    """Finite-horizon time-varying LQR gains by the backward Riccati recursion.

    Minimises ``x_T' Qf x_T + sum_{k<T} (x_k' Q x_k + u_k' R u_k)`` for
    ``x_{k+1} = A_k x_k + B_k u_k``::

        S_T = Qf
        K_k = -(R + B_k' S_{k+1} B_k)^{-1} B_k' S_{k+1} A_k
        S_k = Q + A_k' S_{k+1} (A_k + B_k K_k)

    Parameters
    ----------
    A_seq : (T, n, n) array
    B_seq : (T, n, m) array
    Q : (n, n) array
    R : (m, m) array
    Qf : (n, n) array, optional
        Terminal weight; defaults to ``Q``.

    Returns
    -------
    K_seq : (T, m, n) array, for ``u_k = K_k x_k``.

    The recursion runs compiled (:func:`bbt.engine.kernels.tv_lqr_gains`) unless the NumPy
    kernels are selected; both give the same gains to rounding.
    """
    from bbt.engine.kernels import tv_lqr_gains

    A_seq = np.asarray(A_seq, dtype=float)
    B_seq = np.asarray(B_seq, dtype=float)
    T, n, _ = A_seq.shape
    m = B_seq.shape[2]
    S = np.array(Q if Qf is None else Qf, dtype=float)
    K_seq = tv_lqr_gains(A_seq, B_seq, Q, R, S)    # compiled, when available
    if K_seq is not None:
        return K_seq
    K_seq = np.empty((T, m, n))
    for k in range(T - 1, -1, -1):
        A, B = A_seq[k], B_seq[k]
        SB = S @ B
        K = -np.linalg.solve(R + B.T @ SB, SB.T @ A)
        K_seq[k] = K
        S = Q + A.T @ S @ (A + B @ K)
        S = 0.5 * (S + S.T)
    return K_seq
