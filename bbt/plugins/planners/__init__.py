"""Planners: BBT (Zheng & Tsiotras), RRBT (Bry & Roy) and informed BBT on one belief-search
engine (:class:`bbt.engine.search.BeliefPlanner`).

They are registered by name in :data:`bbt.base.registry.PLANNERS` (see
:mod:`bbt.plugins`); ``PLANNERS.get("rrbt")`` returns the class.
"""

from bbt.plugins.planners.bbt import BBT
from bbt.plugins.planners.informed import InformedBBT
from bbt.plugins.planners.rrbt import RRBT

__all__ = ["BBT", "RRBT", "InformedBBT"]
