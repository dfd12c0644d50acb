"""One plugin mechanism for planners, steering backends, models and chance evaluators.

Each kind has a :class:`Registry`; a plugin registers a class (or a lazily imported
``"package.module:Class"`` path) under a name, and its parameters are the ones the class
declares (:mod:`bbt.base.params`).  The problem-file schema, ``--set``, the command line's
choices, the docs table (``bbt plugins``) and the benchmark harness are all generated
from these registries, so adding a planner is one file plus one registration::

    from bbt.base.registry import PLANNERS
    PLANNERS.register("greedy", GreedyPlanner)        # or @PLANNERS.register("greedy")

Built-in plugins are registered when their packages are imported; the registries import
them on first use.  Packages outside bbt add themselves through the entry-point group
``bbt.plugins`` (each entry names a module that registers its plugins on import)::

    [project.entry-points."bbt.plugins"]
    mypkg = "mypkg.bbt_plugins"
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bbt.base.errors import BBTError, SteeringError, UnknownPluginError
from bbt.base.params import Param, declared, validate

__all__ = ["Registry", "Entry", "PLANNERS", "STEERING", "MODELS", "CHANCE", "SENSORS",
           "REGISTRIES",
           "load_plugins"]

#: Modules that register the built-in plugins (imported on the first registry lookup).
BUILTIN_PLUGIN_MODULES = ("bbt.plugins", "steering")

_loaded = False
_loading = False


def load_plugins() -> None:
    """Import the built-in plugin modules and those of the ``bbt.plugins`` entry points."""
    global _loaded, _loading
    if _loaded or _loading:
        return
    _loading = True
    try:
        for mod in BUILTIN_PLUGIN_MODULES:
            importlib.import_module(mod)
        from importlib.metadata import entry_points

        for ep in entry_points(group="bbt.plugins"):
            if ep.value in BUILTIN_PLUGIN_MODULES:
                continue
            ep.load()
        _loaded = True
    finally:
        _loading = False


def _split(path: str) -> tuple[str, str]:
    module, sep, attr = path.partition(":")
    if not sep:
        module, _, attr = path.rpartition(".")
    return module, attr


@dataclass
class Entry:
    """One registered plugin."""

    name: str
    target: Any                         # the class, or "package.module:Class"
    doc: str = ""
    aliases: tuple[str, ...] = ()
    _cls: Any = field(default=None, repr=False)

    def load(self):
        """The plugin class (importing it on first use)."""
        if self._cls is None:
            if isinstance(self.target, str):
                module, attr = _split(self.target)
                try:
                    self._cls = getattr(importlib.import_module(module), attr)
                except (ImportError, AttributeError) as exc:
                    raise UnknownPluginError(f"{self.name!r} is registered as {self.target!r}, "
                                             f"which cannot be imported: {exc}") from exc
            else:
                self._cls = self.target
        return self._cls

    @property
    def params(self) -> dict[str, Param]:
        return declared(self.load())

    @property
    def summary(self) -> str:
        if self.doc:
            return self.doc
        text = (self.load().__doc__ or "").strip()
        return text.splitlines()[0] if text else ""


class Registry:
    """Named plugins of one kind (``"planner"``, ``"steering backend"``, ...)."""

    def __init__(self, kind: str, table: str, error: type[BBTError] | None = None) -> None:
        self.kind = kind
        self.table = table              # the problem-file table that selects one
        self.error = error              # what create() raises for any input error
        self._entries: dict[str, Entry] = {}

    @staticmethod
    def normalise(name: str) -> str:
        if not isinstance(name, str) or not name.strip():
            raise UnknownPluginError(f"a plugin name must be a non-empty string, got {name!r}")
        return name.strip().lower().replace("-", "_")

    def register(self, name: str, target: Any = None, *, doc: str = "", replace: bool = False,
                 aliases: tuple[str, ...] = ()):
        """Register ``target`` (a class or ``"module:Class"``) under ``name``.

        Without ``target`` it returns a class decorator.  Registering a taken name raises
        :class:`ValueError` unless ``replace=True``.
        """
        if target is None:
            def deco(cls):
                self.register(name, cls, doc=doc, replace=replace, aliases=aliases)
                return cls
            return deco
        key = self.normalise(name)
        if isinstance(target, str):
            module, attr = _split(target)
            if not module or not attr:
                raise ValueError(f"a plugin path must look like 'package.module:Class', "
                                 f"got {target!r}")
        elif not callable(target):
            raise TypeError(f"a {self.kind} must be a class or a dotted path, got {target!r}")
        for k in (key, *map(self.normalise, aliases)):
            if k in self._entries and not replace:
                raise ValueError(f"{self.kind} {k!r} is already registered; pass "
                                 "replace=True to override")
        entry = Entry(key, target, doc=doc, aliases=tuple(aliases))
        self._entries[key] = entry
        for a in aliases:
            self._entries[self.normalise(a)] = entry
        return target

    def unregister(self, name: str) -> None:
        entry = self._entries.pop(self.normalise(name), None)
        if entry is not None:
            for a in entry.aliases:
                self._entries.pop(self.normalise(a), None)

    def names(self) -> list[str]:
        """Registered names (sorted, aliases excluded)."""
        load_plugins()
        return sorted(k for k, e in self._entries.items() if e.name == k)

    def __contains__(self, name: str) -> bool:
        load_plugins()
        try:
            return self.normalise(name) in self._entries
        except UnknownPluginError:
            return False

    def entry(self, name: str) -> Entry:
        load_plugins()
        key = self.normalise(name)
        if key not in self._entries:
            from difflib import get_close_matches

            near = get_close_matches(key, self.names(), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise UnknownPluginError(f"unknown {self.kind} {name!r}{hint} (available: "
                                     f"{', '.join(self.names())})")
        return self._entries[key]

    def get(self, name: str):
        """The class registered under ``name``; :class:`UnknownPluginError` if none."""
        return self.entry(name).load()

    def params(self, name: str) -> dict[str, Param]:
        """The parameters the plugin ``name`` declares."""
        return self.entry(name).params

    def all_params(self) -> dict[str, Param]:
        """The union of every registered plugin's parameters (first declaration wins)."""
        out: dict[str, Param] = {}
        for n in self.names():
            for k, p in self.params(n).items():
                out.setdefault(k, p)
        return out

    def validate(self, name: str, values: Mapping[str, Any], *, where: str | None = None,
                 fill_defaults: bool = True) -> dict:
        """Check ``values`` against the parameters of ``name`` (see :func:`validate`)."""
        return validate(self.params(name), values, where=where or self.table,
                        fill_defaults=fill_defaults)

    def create(self, name: str, *args, context: Mapping[str, Any] | None = None, **options):
        """Instantiate ``name``: ``options`` are checked against its declared parameters,
        ``args`` and ``context`` (what the engine supplies, e.g. the model) are passed as
        they are.  A registry made with ``error=`` raises that class for every input error
        (the steering registry raises :class:`SteeringError`)."""
        try:
            cls = self.get(name)
            checked = validate(declared(cls), options, where=self.table, fill_defaults=False)
            return cls(*args, **dict(context or {}), **checked)
        except BBTError as exc:
            if self.error is None or isinstance(exc, self.error):
                raise
            raise self.error(str(exc)) from None

    def describe(self) -> list[dict]:
        """One row per (plugin, parameter), for the docs table and ``bbt plugins``."""
        rows = []
        for n in self.names():
            e = self.entry(n)
            ps = e.params
            if not ps:
                rows.append({"plugin": n, "summary": e.summary, "param": None})
            for p in ps.values():
                rows.append({"plugin": n, "summary": e.summary, "param": p})
        return rows


PLANNERS = Registry("planner", "planner")
STEERING = Registry("steering backend", "steering", error=SteeringError)
MODELS = Registry("model", "model")
CHANCE = Registry("chance evaluator", "chance")
SENSORS = Registry("sensor", "sensing")
REGISTRIES: dict[str, Registry] = {"planner": PLANNERS, "steering": STEERING,
                                   "model": MODELS, "chance": CHANCE, "sensor": SENSORS}

