"""Planners: BBT (Zheng & Tsiotras), RRBT (Bry & Roy) and informed BBT on one belief-search
engine."""

from bbt.engine.search import BeliefPlanner, PlannerSettings, Solution, Status, Termination
from bbt.plugins.planners.bbt import BBT
from bbt.plugins.planners.informed import InformedBBT
from bbt.plugins.planners.rrbt import RRBT

PLANNERS = {"bbt": BBT, "rrbt": RRBT, "informed": InformedBBT}

__all__ = ["BBT", "RRBT", "InformedBBT", "PLANNERS", "BeliefPlanner", "PlannerSettings",
           "Solution", "Status", "Termination", "get_planner"]


def get_planner(name: str):
    """The planner class registered under ``name`` (``bbt``, ``rrbt``, ``informed``)."""
    try:
        return PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(sorted(PLANNERS))}") \
            from None
