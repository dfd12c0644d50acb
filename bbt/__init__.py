"""bbt: Batch Belief Trees (Zheng & Tsiotras) and RRBT (Bry & Roy) for motion planning under
motion and sensing uncertainty.

The layers (see the README's "Architecture"):

``bbt.base``
    what is planned (:class:`Problem`), how (:class:`Method`), the protocols, declared
    parameters, the plugin registries, termination conditions and the error hierarchy.
``bbt.engine``
    the graph (RRG-D), belief propagation, Pareto sets, environment, the search engine.
``bbt.plugins``
    built-in planners, models and chance evaluators (steering backends: ``steering``).
``bbt.apps``
    problem files, the command line, plan files, plots and the benchmark harness.

Quick start::

    import bbt
    problem, method = bbt.load("experiments/double_integrator_env1.toml")
    result = bbt.plan(problem, method, seed=0)
"""

from bbt.api import load, plan
from bbt.base.errors import BBTError
from bbt.base.method import Method
from bbt.base.problem import Goal, Problem
from bbt.base.protocols import Capability, Status
from bbt.base.registry import CHANCE, MODELS, PLANNERS, STEERING
from bbt.base.termination import (
    CloseToOptimal,
    CostThreshold,
    FirstSolution,
    SampleBudget,
    Timed,
)

__all__ = ["plan", "load", "Problem", "Goal", "Method", "Status", "Capability", "BBTError",
           "PLANNERS", "STEERING", "MODELS", "CHANCE", "Timed", "SampleBudget",
           "FirstSolution", "CostThreshold", "CloseToOptimal"]
