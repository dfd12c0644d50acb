"""Checking the nominal trajectory a nonlinear model is linearised along."""

from __future__ import annotations

import numpy as np

__all__ = ["check_nominal"]


def check_nominal(states, controls, dts, n: int, m: int):
    """Validate the arguments of a model's ``linearize(states, controls, dts)``.

    Parameters
    ----------
    states : (T, n) or (T + 1, n) array_like
        Row ``k`` is the state step ``k`` starts from (a trailing final state is allowed).
    controls : (T, m) array_like, or (T,) when ``m == 1``
    dts : (T,) array_like or None
        Step durations, finite and non-negative.
    n, m : int
        The model's state and control dimensions.

    Returns
    -------
    states : (T or T + 1, n) float ndarray
    controls : (T, m) float ndarray
    dts : (T,) float ndarray, or None when ``dts`` is None

    Raises ``ValueError`` naming the argument and the expected shape.
    """
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float)
    if controls.ndim == 1 and m == 1:
        controls = controls[:, None]
    if controls.ndim != 2 or controls.shape[1] != m:
        also = " or (T,)" if m == 1 else ""
        raise ValueError(f"controls must have shape (T, {m}){also}, got {controls.shape}")
    T = controls.shape[0]
    if states.ndim != 2 or states.shape[1] != n or states.shape[0] not in (T, T + 1):
        raise ValueError(f"states must have shape ({T}, {n}) or ({T + 1}, {n}) for {T} "
                         f"controls, got {states.shape}")
    if dts is None:
        return states, controls, None
    h = np.asarray(dts, dtype=float)
    if h.shape != (T,):
        raise ValueError(f"dts must have shape ({T},), got {h.shape}")
    if not np.all(np.isfinite(h)) or np.any(h < 0):
        raise ValueError("dts must be finite and non-negative")
    return states, controls, h
