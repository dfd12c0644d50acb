"""Building frozen dataclass instances on hot paths."""

from __future__ import annotations

__all__ = ["frozen_new"]


def frozen_new(cls, *fields: dict):
    """The instance of the frozen dataclass ``cls`` (no ``__slots__``, no
    ``__post_init__``) holding the ``fields`` dicts merged in order, which must name every
    field with a valid value: the object ``cls(**merged)`` gives, without the generated
    ``__init__``'s per-field ``object.__setattr__``.  For the graph's per-edge records
    (``Edge``, ``EdgeData``, ``GraphEdge``), where that setattr costs ~1 us an object."""
    obj = object.__new__(cls)
    d = obj.__dict__
    for part in fields:
        d.update(part)
    return obj
