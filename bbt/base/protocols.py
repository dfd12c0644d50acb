"""The interfaces the engine relies on: models, steering backends, chance evaluators,
planners, and the status of a run.

They are :class:`typing.Protocol` classes: a plugin satisfies one by having the attributes
and methods listed, with no base class to inherit (though the built-ins do inherit from
the engine's classes).  :func:`check_protocol` tells a user which member is missing,
instead of an ``AttributeError`` deep inside a planning run.  Every attribute is required
(no ``getattr(obj, name, default)`` guessing in the engine); the documented meaning of
each is the contract.
"""

from __future__ import annotations

import enum
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bbt.base.errors import ArgumentError

__all__ = ["Status", "Capability", "Model", "SteeringBackend", "ChanceConstraint", "Planner",
           "check_protocol"]


class Status(enum.Enum):
    """Outcome of a planning run; truthy only when a solution was found."""

    SOLVED = "solved"
    NO_SOLUTION = "no_solution"

    def __bool__(self) -> bool:
        return self is Status.SOLVED


class Capability(enum.StrEnum):
    """What a steering backend can do (its ``capabilities`` frozenset holds these).

    Members compare equal to their string values, so ``"linear" in backend.capabilities``
    works too.
    """

    #: Linear time-invariant models only (``x+ = A x + B u``); the planner refuses a
    #: nonlinear model with such a backend.
    LINEAR = "linear"
    #: Nonlinear models: edges carry their linearisation ``A_k, B_k, G_k``.
    NONLINEAR = "nonlinear"
    #: The nominal edge ends exactly at the target (no numerical tolerance).
    EXACT = "exact"
    #: One constant feedback gain along every edge (steady-state LQR), so the belief
    #: recursion may use the fast constant-matrix path.
    TIME_INVARIANT_GAINS = "time_invariant_gains"
    #: Feedback gains vary along the edge (finite-horizon time-varying LQR).
    TIME_VARYING_GAINS = "time_varying_gains"
    #: Input and/or state bounds are enforced on the nominal.
    BOUNDS = "bounds"
    #: ``connect_many(pairs)`` steers many ``(x_a, x_b)`` pairs in one call.
    BATCHED = "batched"
    #: ``cost_bound(c_star)`` returns a callable ``lb(Xa, Xb)`` bounding from below the
    #: nominal cost of any edge path between two states that costs less than ``c_star``
    #: (informed sampling, the informed planner's heuristic, ``CloseToOptimal``).
    COST_BOUND = "cost_bound"


@runtime_checkable
class Model(Protocol):
    """A discrete-time motion and sensing model ``x+ = f(x, u) + G w``, ``y = C x + v``.

    Attributes
    ----------
    name : str
    n, m, ny : int
        State, control and measurement dimensions.
    dt : float
        Time step in seconds.
    position : tuple of int
        Indices of the workspace coordinates in the state (what obstacles constrain).
    angle_indices : tuple of int
        Indices of angles (wrapped to ``[-pi, pi)``; empty for none).
    is_linear : bool
        True only for ``x+ = A x + B u`` with constant ``A``, ``B`` (then ``A`` and ``B``
        are attributes); nonlinear models are linearised along each edge by the steering.
    G : (n, n_w) array
        Process-noise input of a step of duration ``dt``, ``w ~ N(0, I)``.
    C : (ny, n) array
        Measurement matrix.
    """

    name: str
    n: int
    m: int
    ny: int
    dt: float
    position: tuple
    angle_indices: tuple
    is_linear: bool
    G: np.ndarray
    C: np.ndarray

    def step(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """One step of the dynamics, batched over rows; noise-free when ``w`` is None."""
        ...


@runtime_checkable
class SteeringBackend(Protocol):
    """The paper's ``Connect(x_a, x_b)``: a nominal trajectory with its feedback policy.

    ``connect`` returns a :class:`steering.base.Edge` (states, controls, gains, cost, and
    the linearisation for nonlinear models) or a falsy :class:`steering.base.ConnectFailure`
    with a reason.  ``capabilities`` is a frozenset of :class:`Capability`.
    """

    name: str
    capabilities: frozenset

    def connect(self, x_a: np.ndarray, x_b: np.ndarray) -> Any: ...


@runtime_checkable
class ChanceConstraint(Protocol):
    """Evaluates ``P(x_k in X_obs)`` for Gaussian beliefs against the bound ``delta``.

    ``probabilities(means, covs, clearance, decide=False)`` takes ``(S, d)`` position means,
    ``(S, d, d)`` position covariances and the ``(S,)`` distances of the means to the
    nearest obstacle, and returns ``(S,)`` probabilities; with ``decide=True`` an
    evaluator may return any value ``>= delta`` for a step it has proved to violate the
    bound (so it can stop counting early).
    """

    delta: float

    def probabilities(self, means: np.ndarray, covs: np.ndarray, clearance: np.ndarray,
                      decide: bool = False) -> np.ndarray: ...


@runtime_checkable
class Planner(Protocol):
    """A belief-space planner (OMPL's ``Planner``): set up, solve, clear.

    ``solve(termination)`` plans until the :mod:`termination condition
    <bbt.base.termination>` holds (or the search is exhausted) and returns a
    :class:`bbt.engine.result.PlanResult`, truthy only when solved; a second ``solve``
    continues the same search; ``clear()`` forgets it.
    """

    name: str

    def setup(self) -> None: ...

    def solve(self, termination: Any = None) -> Any: ...

    def clear(self) -> None: ...


def check_protocol(obj: Any, protocol: type, what: str) -> None:
    """Raise :class:`ArgumentError` naming the members of ``protocol`` that ``obj`` lacks."""
    members = [m for m in getattr(protocol, "__annotations__", {})]
    members += [m for m, v in vars(protocol).items()
                if callable(v) and not m.startswith("_")]
    missing = [m for m in dict.fromkeys(members) if not hasattr(obj, m)]
    if missing:
        raise ArgumentError(f"{what} ({type(obj).__name__}) does not satisfy the "
                            f"{protocol.__name__} protocol: missing {', '.join(missing)}")
