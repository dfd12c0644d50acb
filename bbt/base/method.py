"""*How* a problem is planned, kept apart from *what* is planned (:mod:`bbt.base.problem`).

A :class:`Method` names a registered planner, steering backend and chance evaluator, each
with its parameters (checked against the plugin's declaration), the LQG controller
weights, and the default termination (the problem file's ``planner.stop``,
``planner.time_limit`` and ``planner.max_samples``)::

    from bbt import Method, plan
    method = Method(planner="informed", planner_params={"contour": 0.2},
                    steering="cvxpy", steering_params={"u_max": 2.0})
    result = plan(problem, method, seed=3)

A problem file's ``[planner]``, ``[steering]``, ``[chance]`` (except ``delta``) and
``[controller]`` tables become its :class:`Method`.  ``planner_params`` may hold the
parameters of several planners (one file serves a sweep over planners); each planner takes
the ones it declares, and a key that no registered planner declares is an error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bbt.base.errors import ParameterError
from bbt.base.params import validate
from bbt.base.registry import CHANCE, PLANNERS, STEERING
from bbt.base.termination import STOP_MODES, TerminationCondition, from_stop

__all__ = ["Method"]


@dataclass(frozen=True, eq=False)
class Method:
    """How to plan: planner, steering backend, chance evaluator, controller, budgets.

    Parameters
    ----------
    planner, steering, chance : str
        Registered names (:data:`bbt.base.registry.PLANNERS`, ``STEERING``, ``CHANCE``).
    planner_params, steering_params, chance_params : mapping
        Parameters of those plugins (see ``bbt plugins`` for every declared one).
    Q, R : array or None
        LQG controller weights (state ``n x n``, control ``m x m``); ``None`` is the
        identity.  They shape the feedback gains and the expected cost of the feedback
        term.
    stop, time_limit, max_samples
        The default termination, see :func:`bbt.base.termination.from_stop`; an unset
        ``max_samples`` is derived by the planner (none with a time limit, else
        ``1000 d``, see :mod:`bbt.engine.defaults`).
    """

    planner: str = "bbt"
    planner_params: Mapping[str, Any] = field(default_factory=dict)
    steering: str = "closed_form"
    steering_params: Mapping[str, Any] = field(default_factory=dict)
    chance: str = "monte_carlo"
    chance_params: Mapping[str, Any] = field(default_factory=dict)
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    stop: str = "first"
    time_limit: float | None = None
    max_samples: int | None = None

    def __post_init__(self) -> None:
        for attr, reg in (("planner", PLANNERS), ("steering", STEERING), ("chance", CHANCE)):
            object.__setattr__(self, attr, reg.entry(getattr(self, attr)).name)
        union = PLANNERS.all_params()
        object.__setattr__(self, "planner_params", validate(
            union, dict(self.planner_params), where="planner", fill_defaults=False))
        object.__setattr__(self, "steering_params", STEERING.validate(
            self.steering, dict(self.steering_params), fill_defaults=False))
        object.__setattr__(self, "chance_params", CHANCE.validate(
            self.chance, dict(self.chance_params), fill_defaults=False))
        if self.stop not in STOP_MODES:
            raise ParameterError(f"planner.stop: must be one of {' | '.join(STOP_MODES)}, "
                                 f"got {self.stop!r}")
        self.termination(unlimited=True)    # validates stop / time_limit / max_samples

    def replace(self, **changes) -> Method:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_planner_params(self, **params) -> Method:
        """A copy whose ``planner_params`` are updated with ``params``."""
        return self.replace(planner_params={**self.planner_params, **params})

    def params_for(self, planner_cls) -> dict:
        """The ``planner_params`` the planner class declares (others are for others)."""
        from bbt.base.params import declared

        names = declared(planner_cls)
        return {k: v for k, v in self.planner_params.items() if k in names}

    def termination(self, stop: str | None = None, time_limit: float | None = None,
                    max_samples: int | None = None, *,
                    unlimited: bool = False) -> TerminationCondition:
        """The default termination, with any of its three parts overridden.

        ``unlimited``: without a sample budget, ``stop = "exhaust"`` is allowed (the
        planner supplies its derived budget, see :meth:`BeliefPlanner.default_termination`).
        """
        return from_stop(stop or self.stop,
                         self.time_limit if time_limit is None else time_limit,
                         self.max_samples if max_samples is None else max_samples,
                         require_budget=not unlimited)

    # -- factories ---------------------------------------------------------------------------
    def weights(self, problem) -> tuple[np.ndarray, np.ndarray]:
        """The controller weights ``(Q, R)`` for ``problem`` (identity where unset),
        validated as symmetric PSD / PD matrices of the model's sizes."""
        from bbt.base.problem import check_covariance

        n, m = problem.model.n, problem.model.m
        Q = np.eye(n) if self.Q is None else check_covariance("controller.Q", self.Q, n)
        R = (np.eye(m) if self.R is None
             else check_covariance("controller.R", self.R, m, definite=True))
        return Q, R

    def make_steering(self, problem, **derived):
        """The steering backend for ``problem``'s model, with this method's parameters and
        the planner's ``derived`` ones (:class:`SteeringError` for anything the backend
        refuses)."""
        Q, R = self.weights(problem)
        return STEERING.create(self.steering, context={"model": problem.model, "Q": Q, "R": R},
                               **{**derived, **self.steering_params})

    def make_chance(self, problem, **derived):
        """The chance-constraint evaluator for ``problem``'s environment and ``delta``
        (with the planner's ``derived`` parameters under the method's own)."""
        return CHANCE.get(self.chance)(problem.environment, problem.delta,
                                       **{**derived, **self.chance_params})

    def make_planner(self, problem, *, seed: int = 0, progress=None, **params):
        """The planner, set up for ``problem`` (``params`` override ``planner_params``)."""
        cls = PLANNERS.get(self.planner)
        return cls(problem, self, seed=seed, progress=progress, **params)
