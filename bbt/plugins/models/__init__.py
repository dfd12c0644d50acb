"""Motion and sensing models.

``SymbolicModel`` (CasADi) is imported lazily: ``from bbt.plugins.models import SymbolicModel``.
"""

from bbt.plugins.models.linear import LinearModel, double_integrator, single_integrator

__all__ = ["LinearModel", "double_integrator", "single_integrator", "DubinsModel",
           "SymbolicModel", "ModelError"]


def __getattr__(name):
    if name == "DubinsModel":
        from bbt.plugins.models.dubins import DubinsModel

        return DubinsModel
    if name in ("SymbolicModel", "ModelError"):
        from bbt.plugins.models import symbolic

        return getattr(symbolic, name)
    raise AttributeError(f"module 'bbt.plugins.models' has no attribute {name!r}")
