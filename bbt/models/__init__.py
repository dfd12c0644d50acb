"""Motion and sensing models."""

from bbt.models.linear import LinearModel, double_integrator, single_integrator

__all__ = ["LinearModel", "double_integrator", "single_integrator"]
