"""Steering backends: the ``Connect(x_a, x_b)`` of the belief-tree planners.

Backends are looked up by name in a small registry and imported lazily, so that asking
for one backend never imports the (possibly heavy, possibly unfinished) others::

    >>> from steering import get_backend
    >>> steer = get_backend("closed_form", model=model)   # doctest: +SKIP
    >>> edge = steer.connect(x_a, x_b)                     # doctest: +SKIP

Built-in names:

``"closed_form"``
    :class:`steering.linear.ClosedFormLinear`, analytic minimum-energy steering for linear
    time-invariant models.
``"dubins"``
    :class:`steering.dubins.DubinsSteering`, Dubins paths for unicycle models.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from typing import Any

from .base import ConnectFailure, Edge, SteeringError

__all__ = [
    "ConnectFailure",
    "Edge",
    "SteeringError",
    "available_backends",
    "get_backend",
    "register_backend",
]

_REGISTRY: dict[str, str | Callable[..., Any]] = {
    "closed_form": "steering.linear:ClosedFormLinear",
    "casadi": "steering.casadi_backend:CasadiSteering",
    "cvxpy": "steering.convex:ConvexLinear",
    "dubins": "steering.dubins:DubinsSteering",
}


def _normalise(name: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise SteeringError(f"a backend name must be a non-empty string, got {name!r}")
    return name.strip().lower().replace("-", "_")


def available_backends() -> list[str]:
    """Names of the registered steering backends.

    Returns
    -------
    list of str
        Sorted backend names (registered, not necessarily importable).
    """
    return sorted(_REGISTRY)


def register_backend(
    name: str, factory: str | Callable[..., Any], *, replace: bool = False
) -> None:
    """Register a steering backend under ``name``.

    Parameters
    ----------
    name : str
        Backend name (case-insensitive; ``-`` and ``_`` are equivalent).
    factory : str or callable
        Either a dotted path ``"package.module:Attribute"`` (or ``"package.module.Attribute"``)
        imported lazily on first use, or a callable (usually a class) returning the backend
        when called with the options of :func:`get_backend`.
    replace : bool, optional
        Allow overwriting an existing registration (default False).

    Raises
    ------
    SteeringError
        If ``name`` is already registered and ``replace`` is false, or if ``factory`` is
        neither a dotted path nor a callable.
    """
    key = _normalise(name)
    if isinstance(factory, str):
        module, _, attr = _split_path(factory)
        if not module or not attr:
            raise SteeringError(
                f"backend path must look like 'package.module:Attribute', got {factory!r}"
            )
    elif not callable(factory):
        raise SteeringError(f"backend factory must be a dotted path or callable, got {factory!r}")
    if key in _REGISTRY and not replace:
        raise SteeringError(
            f"steering backend {key!r} is already registered; pass replace=True to override"
        )
    _REGISTRY[key] = factory


def _split_path(path: str) -> tuple[str, str, str]:
    if ":" in path:
        return path.partition(":")
    return path.rpartition(".")


def _resolve(key: str) -> Callable[..., Any]:
    target = _REGISTRY[key]
    if not isinstance(target, str):
        return target
    module_name, _, attr = _split_path(target)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise SteeringError(
            f"steering backend {key!r} could not be imported from {target!r}: {exc}"
        ) from exc
    try:
        factory = getattr(module, attr)
    except AttributeError as exc:
        raise SteeringError(
            f"steering backend {key!r}: module {module_name!r} has no attribute {attr!r}"
        ) from exc
    return factory


def get_backend(name: str, **options: Any) -> Any:
    """Instantiate the steering backend ``name`` with ``options``.

    Parameters
    ----------
    name : str
        A registered backend name, see :func:`available_backends`.
    **options
        Keyword arguments of the backend's constructor (for example ``model=...``).

    Returns
    -------
    object
        The backend instance, which has a ``connect(x_a, x_b)`` method returning an
        :class:`Edge` or a :class:`ConnectFailure`.

    Raises
    ------
    SteeringError
        For an unknown name (the message lists the available backends), a backend that
        cannot be imported, options the backend does not accept, or option values the
        backend rejects.
    """
    key = _normalise(name)
    if key not in _REGISTRY:
        raise SteeringError(
            f"unknown steering backend {name!r}; available backends: "
            + ", ".join(available_backends())
        )
    factory = _resolve(key)
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # some builtins have no signature
        signature = None
    if signature is not None:
        try:
            signature.bind(**options)
        except TypeError as exc:
            accepted = [
                p.name for p in signature.parameters.values()
                if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
            ]
            raise SteeringError(
                f"bad options for steering backend {key!r}: {exc}; "
                f"accepted options: {', '.join(accepted)}"
            ) from exc
    return factory(**options)
