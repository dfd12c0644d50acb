"""Steering backends: the ``Connect(x_a, x_b)`` of the belief-tree planners.

Every backend registers itself in bbt's one plugin registry
(:data:`bbt.base.registry.STEERING`) with its declared parameters, and is imported only
when asked for, so that asking for one backend never imports the (possibly heavy) others::

    >>> from steering import get_backend
    >>> steer = get_backend("closed_form", model=model)   # doctest: +SKIP
    >>> edge = steer.connect(x_a, x_b)                     # doctest: +SKIP

Built-in names:

``"closed_form"``
    :class:`steering.linear.ClosedFormLinear`, analytic minimum-energy steering for linear
    time-invariant models.
``"cvxpy"``
    :class:`steering.convex.ConvexLinear`, the same problem as a parameterized QP with
    input and state bounds (cvxpy + Clarabel).
``"casadi"``
    :class:`steering.casadi_backend.CasadiSteering`, the nominal boundary-value problem
    of a symbolic nonlinear model with CasADi/Ipopt, and time-varying LQR gains.
``"dubins"``
    :class:`steering.dubins.DubinsSteering`, Dubins paths for unicycle models.

To add one, write a class with the :class:`bbt.base.protocols.SteeringBackend` members
(``name``, ``capabilities``, ``connect``) and a ``params`` tuple, and register it::

    from bbt.base.registry import STEERING
    STEERING.register("my_backend", MyBackend)
"""

from __future__ import annotations

from typing import Any

from bbt.base.registry import STEERING

from .base import Capability, ConnectFailure, Edge, SteeringError

__all__ = [
    "Capability",
    "ConnectFailure",
    "Edge",
    "SteeringError",
    "available_backends",
    "get_backend",
    "register_backend",
]

#: The context every backend receives from the planner (not user parameters).
CONTEXT = ("model", "Q", "R")

for _name, _path in (("closed_form", "steering.linear:ClosedFormLinear"),
                     ("casadi", "steering.casadi_backend:CasadiSteering"),
                     ("cvxpy", "steering.convex:ConvexLinear"),
                     ("dubins", "steering.dubins:DubinsSteering")):
    STEERING.register(_name, _path, replace=True)


def available_backends() -> list[str]:
    """Names of the registered steering backends (sorted)."""
    return STEERING.names()


def register_backend(name: str, factory, *, replace: bool = False) -> None:
    """Register a steering backend (a class or ``"package.module:Class"``) under ``name``.

    The same as ``bbt.base.registry.STEERING.register(name, factory)``; raises
    :class:`SteeringError` for a taken name (without ``replace``) or a bad factory.
    """
    try:
        STEERING.register(name, factory, replace=replace)
    except (ValueError, TypeError) as exc:
        raise SteeringError(str(exc)) from None


def get_backend(name: str, **options: Any) -> Any:
    """Instantiate the steering backend ``name``.

    ``options`` are the backend's declared parameters (checked against their type and
    range) plus the planner's context ``model``, ``Q`` and ``R``.  Raises
    :class:`SteeringError` for an unknown name (listing the available ones), a backend
    that cannot be imported, an undeclared option or a value out of range, and whatever
    the backend itself rejects.
    """
    context = {k: options.pop(k) for k in CONTEXT if k in options}
    return STEERING.create(name, context=context, **options)
