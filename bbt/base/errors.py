"""One error hierarchy for everything bbt raises on bad input.

Every error that means "what you gave bbt cannot be used" derives from :class:`BBTError`,
so that callers (and the command line, which maps it to exit code 2) catch one root and
nothing else; a ``ValueError`` or ``TypeError`` raised from deeper down is a bug and is
shown as such.  As in python-control's ``control.exception``, the concrete classes also
derive from the built-in exception they refine, so ``except ValueError`` keeps working.

============================  =========================================================
class                         raised for
============================  =========================================================
:class:`InputError`           a bad value (the base of the ``ValueError`` branch)
:class:`ArgumentError`        an argument of the wrong kind (``TypeError`` branch)
:class:`ProblemError`         a planning problem that is not well formed (has ``field``)
:class:`ConfigError`          a problem file that cannot be used (names file and field)
:class:`ParameterError`       a declared plugin parameter out of its type or range
:class:`UnknownPluginError`   no planner / backend / model / evaluator of that name
:class:`SteeringError`        a bad steering configuration (re-exported by ``steering``)
:class:`ModelError`           a model declaration that cannot be built (has ``field``)
:class:`PlanFileError`        a plan file that cannot be read
:class:`HarnessError`         bad benchmark or sweep parameters
============================  =========================================================
"""

from __future__ import annotations

__all__ = ["BBTError", "InputError", "ArgumentError", "ProblemError", "ConfigError",
           "ParameterError", "UnknownPluginError", "SteeringError", "ModelError",
           "PlanFileError", "HarnessError"]


class BBTError(Exception):
    """Root of every bbt input error."""


class InputError(BBTError, ValueError):
    """A value that bbt cannot use."""


class ArgumentError(BBTError, TypeError):
    """An argument of the wrong kind (e.g. an object that does not satisfy a protocol)."""


class _FieldError(InputError):
    """An error about one named entry; ``str(exc)`` is ``"field: message"``."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class ProblemError(_FieldError):
    """A planning problem that is not well formed; ``field`` names the offending entry."""


class ModelError(_FieldError):
    """A model declaration that cannot be built; ``field`` names the offending entry."""


class ConfigError(InputError):
    """A problem file that cannot be used; the message names the file and the field."""


class ParameterError(InputError):
    """A declared parameter given a value outside its type or range."""


class UnknownPluginError(InputError):
    """No plugin of that kind is registered under the name asked for."""


class SteeringError(InputError):
    """A bad steering configuration (unknown backend, bad option)."""


class PlanFileError(InputError):
    """A plan file that cannot be read or does not match its schema."""


class HarnessError(InputError):
    """Bad benchmark or sweep parameters (unknown planner, no seeds, ...)."""
