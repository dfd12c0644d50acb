"""Planners: BBT (Zheng & Tsiotras) and RRBT (Bry & Roy) on one belief-search engine."""

from bbt.planners.base import BeliefPlanner, PlannerSettings, Solution, Status, Termination
from bbt.planners.bbt import BBT
from bbt.planners.rrbt import RRBT

PLANNERS = {"bbt": BBT, "rrbt": RRBT}

__all__ = ["BBT", "RRBT", "PLANNERS", "BeliefPlanner", "PlannerSettings", "Solution", "Status",
           "Termination", "get_planner"]


def get_planner(name: str):
    """The planner class registered under ``name`` (``bbt``, ``rrbt``)."""
    try:
        return PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(sorted(PLANNERS))}") \
            from None
