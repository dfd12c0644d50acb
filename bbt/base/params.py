"""Declared parameters: every plugin states its settings once, with type, range, default
and doc, and the problem-file schema, ``--set``, the command line, the docs table and the
benchmark harness all read that declaration.

This is OMPL's ``declareParam<double>("range", this, &RRT::setRange, &RRT::getRange,
"0.:1.:10000.")`` and scikit-learn's ``_parameter_constraints`` in one small class::

    class MyPlanner(BeliefPlanner):
        params = (Param("fanout", "int", 4, "children expanded per round", ge=1),)

A plugin class lists its :class:`Param` objects in a ``params`` tuple; subclasses add to
(or override by name) the parameters of their bases, see :func:`declared`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bbt.base.errors import ParameterError

__all__ = ["Param", "declared", "validate", "KINDS"]

#: The kinds a parameter can have, with the TOML syntax shown in docs and errors.
KINDS = {
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "str": "a string",
    "vector": "a list of numbers, e.g. [1.0, 2.0]",
    "matrix": "a list of numbers (a diagonal) or a list of rows, e.g. [[1, 0], [0, 1]]",
    "dict": "a table, e.g. {key = 1}",
    "strings": 'a list of strings, e.g. ["x", "y"]',
    "numbers": "a table of numbers, e.g. {L = 2.5}",
}


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    Parameters
    ----------
    name : str
        The key in the problem file's table and in ``--set table.name=value``.
    kind : str or tuple of str
        One of :data:`KINDS`, or several (e.g. ``("int", "str")`` for ``horizon`` that is
        a step count or ``"optimal"``).
    default : object
        The value used when the file does not set it (``None`` allowed with ``nullable``).
    doc : str
        One line: what it does, in the user's terms, with units.
    gt, ge, lt, le : float, optional
        Range of a number (or of every entry of a vector).
    choices : tuple, optional
        The allowed values of a string.
    nullable : bool
        Whether ``None`` (not set) is allowed; ``default=None`` implies it.
    derived : str, optional
        How the default is derived from the problem when ``default`` is ``None`` (shown in
        the docs table), e.g. ``"from the sampling box"``.
    required : bool
        Whether the key must be given (then ``default`` is ``None``).
    """

    name: str
    kind: str | tuple[str, ...]
    default: Any
    doc: str
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple | None = None
    nullable: bool = False
    derived: str | None = None
    required: bool = False

    def __post_init__(self) -> None:
        for k in self.kinds:
            if k not in KINDS:
                raise ValueError(f"Param {self.name!r}: unknown kind {k!r}")
        if self.default is None:
            object.__setattr__(self, "nullable", True)
        else:
            self.check(self.default)        # a declaration must accept its own default

    @property
    def kinds(self) -> tuple[str, ...]:
        return (self.kind,) if isinstance(self.kind, str) else tuple(self.kind)

    # -- description ---------------------------------------------------------------------
    def range_text(self) -> str:
        """The allowed values in words, e.g. ``"> 0"``, ``"[1, 100]"``, ``"partial | cost"``."""
        if self.choices:
            return " | ".join(str(c) for c in self.choices)
        parts = []
        for op, v in ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le)):
            if v is not None:
                parts.append(f"{op} {v:g}")
        return ", ".join(parts)

    def type_text(self) -> str:
        return " or ".join(self.kinds) + (" or unset" if self.nullable else "")

    def default_text(self) -> str:
        if self.required:
            return "required"
        if self.default is None:
            return self.derived or "unset"
        if isinstance(self.default, bool):
            return "true" if self.default else "false"
        return repr(self.default) if isinstance(self.default, str) else str(self.default)

    # -- validation ----------------------------------------------------------------------
    def check(self, value: Any, where: str | None = None) -> Any:
        """Return ``value`` converted to the declared kind; raise :class:`ParameterError`."""
        where = where or self.name
        if value is None:
            if self.nullable:
                return None
            raise ParameterError(f"{where}: must be set ({self._expected()})")
        errors = []
        for kind in self.kinds:
            try:
                return self._check_kind(kind, value, where)
            except ParameterError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ParameterError(f"{where}: expected {self._expected()}, got {value!r}")

    def _expected(self) -> str:
        text = " or ".join(KINDS[k] for k in self.kinds)
        rng = self.range_text()
        return f"{text} ({rng})" if rng else text

    def _number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"{where}: expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"{where}: must be finite, got {value!r}")
        for ok, op, bound in ((self.gt is None or v > self.gt, ">", self.gt),
                              (self.ge is None or v >= self.ge, ">=", self.ge),
                              (self.lt is None or v < self.lt, "<", self.lt),
                              (self.le is None or v <= self.le, "<=", self.le)):
            if not ok:
                raise ParameterError(f"{where}: must be {op} {bound:g}, got {value!r}")
        return v

    def _check_kind(self, kind: str, value: Any, where: str) -> Any:
        if kind == "bool":
            if not isinstance(value, bool):
                raise ParameterError(f"{where}: expected true or false, got {value!r}")
            return value
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f"{where}: expected an integer, got {value!r}")
            self._number(value, where)
            return int(value)
        if kind == "float":
            return self._number(value, where)
        if kind == "str":
            if not isinstance(value, str):
                raise ParameterError(f"{where}: expected a string, got {value!r}")
            if self.choices and value not in self.choices:
                from difflib import get_close_matches

                near = get_close_matches(value, [str(c) for c in self.choices], n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                raise ParameterError(f"{where}: must be one of {self.range_text()}, got "
                                     f"{value!r}{hint}")
            return value
        if kind == "vector":
            if not isinstance(value, list | tuple):
                raise ParameterError(f"{where}: expected {KINDS['vector']}, got {value!r}")
            return [self._number(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if kind == "matrix":
            if not isinstance(value, list | tuple) or not value:
                raise ParameterError(f"{where}: expected {KINDS['matrix']}, got {value!r}")
            if all(isinstance(r, list | tuple) for r in value):
                return [[self._number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)]
                        for i, r in enumerate(value)]
            return [self._number(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if kind == "strings":
            if not isinstance(value, list | tuple):
                raise ParameterError(f"{where}: expected {KINDS['strings']}, got {value!r}")
            for i, v in enumerate(value):
                if not isinstance(v, str):
                    raise ParameterError(f"{where}[{i}]: expected a string, got {v!r}")
            return list(value)
        if kind == "numbers":
            if not isinstance(value, Mapping):
                raise ParameterError(f"{where}: expected {KINDS['numbers']}, got {value!r}")
            return {str(k): self._number(v, f"{where}.{k}") for k, v in value.items()}
        if kind == "dict":
            if not isinstance(value, Mapping):
                raise ParameterError(f"{where}: expected {KINDS['dict']}, got {value!r}")
            return dict(value)
        raise AssertionError(kind)  # pragma: no cover - kinds are checked at declaration


def declared(cls_or_obj) -> dict[str, Param]:
    """The parameters a plugin class declares, its bases' first (subclasses override)."""
    if not isinstance(cls_or_obj, type) and callable(cls_or_obj) and hasattr(
            cls_or_obj, "__code__"):            # a factory function with a params attribute
        return {p.name: p for p in getattr(cls_or_obj, "params", ())}
    cls = cls_or_obj if isinstance(cls_or_obj, type) else type(cls_or_obj)
    out: dict[str, Param] = {}
    for klass in reversed(cls.__mro__):
        for p in klass.__dict__.get("params", ()) or ():
            if not isinstance(p, Param):
                raise TypeError(f"{klass.__name__}.params must hold Param objects, got {p!r}")
            out[p.name] = p
    return out


def validate(params: Mapping[str, Param] | Iterable[Param], values: Mapping[str, Any], *,
             where: str, fill_defaults: bool = True, suggest: Sequence[str] = ()) -> dict:
    """Check ``values`` against the declared ``params``.

    Unknown keys are errors that name the closest declared key.  Returns the checked
    values, with the defaults of the keys not given when ``fill_defaults``.  ``where``
    prefixes every message (e.g. ``"planner"`` gives ``"planner.gamma: must be > 0"``).
    """
    table = params if isinstance(params, Mapping) else {p.name: p for p in params}
    out = {}
    for key, value in values.items():
        if key not in table:
            from difflib import get_close_matches

            near = get_close_matches(key, list(table) + list(suggest), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            known = ", ".join(sorted(table)) or "none"
            raise ParameterError(f"{where}.{key}: unknown key {key!r}{hint} (known: {known})")
        out[key] = table[key].check(value, f"{where}.{key}")
    for key, p in table.items():
        if p.required and key not in out:
            raise ParameterError(f"{where}.{key}: required key is missing")
        if fill_defaults:
            out.setdefault(key, p.default)
    return out
