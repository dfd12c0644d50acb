r"""Sensors: the measurement ``y = h(x) + D(x) v`` the belief propagation linearises.

A sensor (a plugin of :data:`bbt.base.registry.SENSORS`, built for the problem's model) is
any object with these members, all vectorised over ``M`` states ``X`` (an ``(M, n)``
array):

``name``, ``ny``
    Its name and the number of measurement rows.
``angle_rows``
    The rows that are angles (their innovations are wrapped to ``[-pi, pi)``).
``measure(X) -> (M, ny)``, ``jacobian(X) -> (M, ny, n)``
    ``h(x)`` and ``C = dh/dx``.
``noise_std(X) -> (M, ny)``
    The standard deviation of every row's noise at ``x`` (``D = diag(noise_std)``).
``availability(X) -> (g, dg)`` or ``None``
    ``q`` conditions per row, ``g`` ``(M, ny, q)`` and their gradients ``dg = dg/dx``
    ``(M, ny, q, n)``: row ``i`` is measured where every ``g_iq(x) <= 0`` (within a maximum
    range, inside a field of view); ``None`` when every row is always measured.
``constant() -> (C, std)`` or ``None``
    For a linear, always available sensor with one noise level: the constant ``C`` and the
    noise standard deviation, so that the constant-``C`` propagation (and its compiled
    kernels) serves it.
``uses_environment``
    True only for ``gps_regions``: the sensing is today's, the full state (``model.C``)
    with the noise of the environment's information regions, handled as before.

**Planning with a sensor (EKF along the nominal).**  Along an edge the propagation uses, at
every step ``k``, ``C_k = dh/dx(x_bar_k)`` and ``D_k = diag(noise_std(x_bar_k))`` in the
Kalman recursion of :mod:`bbt.engine.propagation` (what an extended Kalman filter
linearised on the nominal trajectory predicts).  A row that is not available contributes
nothing, exactly: its row of ``C_k`` is zeroed and its variance set to 1, so ``S`` is
block-diagonal with a unit block for it and its Kalman gain column is zero.

**Availability with a margin** (the ``margin_sigma`` rule of the regions, carried over).  A
row is trusted at step ``k`` only where the nominal lies ``c = margin_sigma`` standard
deviations inside each of its conditions: ``g(x_bar_k) + c sqrt(dg P_k dg') <= 0``, with
``P_k`` the state covariance before the update at that step (as for the regions: it does
not depend on the measurement at step ``k``), and ``sqrt(dg_i P_k dg_i')`` the standard
deviation of ``g(x_k)`` to first order.  For a maximum range, ``g = r - max_range`` and
that is the spread of the range along the line of sight (the regions' rule uses the
largest position standard deviation instead, because a polygon's nearest face can lie in
any direction).  ``c = 0`` trusts the nominal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SensorTrack", "track", "available_rows", "is_environment_sensor",
           "measurement_matrix_rows"]


def is_environment_sensor(sensor) -> bool:
    """True when ``sensor`` is absent or is ``gps_regions`` (today's region sensing)."""
    return sensor is None or bool(getattr(sensor, "uses_environment", False))


def measurement_matrix_rows(model, sensor) -> int:
    """The number of measurement rows ``ny`` the plan's Kalman gains have."""
    if is_environment_sensor(sensor):
        return int(np.asarray(model.C).shape[0])
    const = sensor.constant()
    return int(np.asarray(const[0]).shape[0]) if const is not None else int(sensor.ny)


@dataclass(frozen=True, eq=False)
class SensorTrack:
    """A sensor evaluated along a nominal trajectory of ``T + 1`` states."""

    H: np.ndarray                    # (T+1, ny, n) C_k = dh/dx at the nominal
    var: np.ndarray                  # (T+1, ny) noise variance of every row at the nominal
    g: np.ndarray | None = None      # (T+1, ny, q) availability (row measured if all <= 0)
    dg: np.ndarray | None = None     # (T+1, ny, q, n) their gradients


def track(sensor, X: np.ndarray) -> SensorTrack:
    """Evaluate ``sensor`` at the states ``X`` (M, n) (one nominal trajectory, or several
    concatenated; split the arrays afterwards)."""
    X = np.ascontiguousarray(X, dtype=float)
    H = np.asarray(sensor.jacobian(X), dtype=float)
    std = np.asarray(sensor.noise_std(X), dtype=float)
    av = sensor.availability(X)
    g = dg = None
    if av is not None:
        g, dg = (np.asarray(a, dtype=float) for a in av)
    return SensorTrack(H=H, var=std * std, g=g, dg=dg)


def available_rows(g: np.ndarray, dg: np.ndarray, P: np.ndarray, margin_sigma: float
                   ) -> np.ndarray:
    """Rows trusted given the state covariance: ``g + c sqrt(dg P dg') <= 0`` for every
    condition of the row.

    ``g`` (..., ny, q), ``dg`` (..., ny, q, n), ``P`` (..., n, n); returns a bool
    (..., ny)."""
    if margin_sigma <= 0:
        return (g <= 0.0).all(axis=-1)
    s2 = np.einsum("...rqi,...ij,...rqj->...rq", dg, P, dg)
    return (g + margin_sigma * np.sqrt(np.maximum(s2, 0.0)) <= 0.0).all(axis=-1)


def masked(H: np.ndarray, var: np.ndarray, avail: np.ndarray | None):
    """``C`` and variances with the unavailable rows removed exactly (zero row, unit
    variance)."""
    if avail is None:
        return H, var
    return np.where(avail[..., None], H, 0.0), np.where(avail, var, 1.0)
