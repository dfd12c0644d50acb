r"""Models declared symbolically and compiled once with CasADi.

A :class:`SymbolicModel` is declared by its state and control names and the *discrete-time*
update of every state, written by the user as an expression of the states, the controls,
the step ``dt`` and named parameters::

    SymbolicModel(states=["px", "py", "th"], controls=["om"],
                  dynamics=["px + v*cos(th)*dt", "py + v*sin(th)*dt", "th + om*dt"],
                  dt=0.1, position=("px", "py"), process_std=[0.02, 0.02, 0.02],
                  angles=("th",), params={"v": 1.0})

The model is

.. math::

    x_{k+1} = f(x_k, u_k) + G w_k, \qquad y_k = h(x_k) + D v_k,
    \qquad G = \sqrt{dt}\,\mathrm{diag}(\text{process\_std}),

with ``w, v`` standard normal and ``D`` supplied by the environment (information regions).
``h`` defaults to the full state (``C = I``).

Expressions are either CasADi ``SX`` expressions (their free symbols are matched to the
declared names) or strings.  Strings are parsed by :func:`parse_expression`, a whitelist
over Python's :mod:`ast`: numbers, the declared names, ``dt``, ``pi``, the operators
``+ - * / **`` (and unary ``+``/``-``) and calls of the functions in :data:`FUNCTIONS`.
Everything else (attribute access, subscripts, lambdas, comprehensions, keyword arguments,
strings, unknown names such as ``__import__`` ...) raises :class:`ModelError`; nothing is
ever passed to ``eval``/``exec``.

On construction the model compiles, once, the CasADi functions ``f(x, u, dt)`` and its
Jacobians ``A = df/dx``, ``B = df/du`` (``dt`` is kept symbolic so that shorter steps can
be evaluated; parameters are substituted as constants), checks that the measurement is
linear (``C = dh/dx`` constant: the model's own ``C``; a nonlinear measurement is a sensor,
``[sensing] type = "symbolic"`` or ``"landmarks"``, see :mod:`bbt.plugins.sensors`), and
freezes itself.

``is_linear`` is True only when ``f`` is *linear*: constant Jacobians (``f`` affine, checked
symbolically with ``casadi.depends_on``) **and** ``f(0, 0) = 0``.  The rest of the library
treats ``is_linear`` models as ``x+ = A x + B u`` (the closed-form steering, the constant-
matrix propagation path, the simulator), so an affine model with an offset is reported as
nonlinear (``is_affine`` is True for it) and takes the time-varying path, which is exact for
it.  Linear models also expose the constant ``A`` and ``B``.
"""

from __future__ import annotations

import ast
import keyword
import math
import numbers
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from bbt.base.errors import ModelError
from bbt.base.params import Param
from bbt.engine.geometry import wrap_angle
from bbt.plugins.models.nominal import check_nominal

__all__ = ["ModelError", "SymbolicModel", "parse_expression", "FUNCTIONS"]

_MAX_EXPR_CHARS = 10_000
_MAX_DEPTH = 100



#: Functions allowed in expressions: name -> (CasADi implementation, number of arguments).
FUNCTIONS: Mapping[str, tuple[Any, int]] = MappingProxyType({
    "sin": (ca.sin, 1), "cos": (ca.cos, 1), "tan": (ca.tan, 1),
    "asin": (ca.asin, 1), "acos": (ca.acos, 1), "atan": (ca.atan, 1),
    "atan2": (ca.atan2, 2),
    "sinh": (ca.sinh, 1), "cosh": (ca.cosh, 1), "tanh": (ca.tanh, 1),
    "exp": (ca.exp, 1), "log": (ca.log, 1), "sqrt": (ca.sqrt, 1),
    "abs": (ca.fabs, 1), "fabs": (ca.fabs, 1), "sign": (ca.sign, 1),
    "fmin": (ca.fmin, 2), "fmax": (ca.fmax, 2), "min": (ca.fmin, 2), "max": (ca.fmax, 2),
    "hypot": (lambda a, b: ca.sqrt(a * a + b * b), 2),
    "sq": (lambda a: a * a, 1),
})

#: Named constants allowed in expressions.
CONSTANTS: Mapping[str, float] = MappingProxyType({"pi": math.pi})

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a ** b,
}
_OP_TEXT = {ast.Mod: "%", ast.FloorDiv: "//", ast.MatMult: "@", ast.LShift: "<<",
            ast.RShift: ">>", ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&",
            ast.Invert: "~", ast.Not: "not"}
_NODE_TEXT = {
    ast.Attribute: "attribute access", ast.Subscript: "subscript", ast.Lambda: "lambda",
    ast.ListComp: "comprehension", ast.SetComp: "comprehension",
    ast.DictComp: "comprehension", ast.GeneratorExp: "generator expression",
    ast.Compare: "comparison", ast.BoolOp: "boolean operator",
    ast.IfExp: "conditional expression", ast.NamedExpr: "assignment expression",
    ast.List: "list", ast.Tuple: "tuple", ast.Dict: "dict", ast.Set: "set",
    ast.Starred: "starred argument", ast.JoinedStr: "f-string",
    ast.FormattedValue: "f-string", ast.Await: "await", ast.Yield: "yield",
    ast.YieldFrom: "yield", ast.Slice: "slice",
}


def _snippet(node: ast.AST) -> str:
    try:
        text = ast.unparse(node)  # pure formatting of the tree; executes nothing
    except Exception:  # pragma: no cover - unparse of a parsed tree should not fail
        text = type(node).__name__
    return text if len(text) <= 60 else text[:57] + "..."


def parse_expression(text: str, symbols: Mapping[str, Any], *,
                     field: str = "expression") -> ca.SX:
    """Parse one expression string into a CasADi ``SX`` scalar, by whitelist (no ``eval``).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"px + v*cos(th)*dt"``.
    symbols : mapping of str to SX or float
        The names the expression may use (states, controls, parameters, ``dt``); the
        constants of :data:`CONSTANTS` are added unless shadowed.
    field : str
        Name of the entry for error messages (e.g. ``"dynamics[2]"``).

    Returns
    -------
    casadi.SX
        A scalar expression.

    Raises
    ------
    ModelError
        For a syntax error or any construct outside the whitelist; the message quotes the
        expression and the offending construct.
    """
    if not isinstance(text, str):
        raise ModelError(field, f"expected an expression string, got {type(text).__name__}")
    quoted = repr(text) if len(text) <= 80 else repr(text[:77] + "...")
    if not text.strip():
        raise ModelError(field, "empty expression")
    if len(text) > _MAX_EXPR_CHARS:
        raise ModelError(field, f"expression longer than {_MAX_EXPR_CHARS} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ModelError(field, f"{quoted}: syntax error: {exc.msg}") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise ModelError(field, f"{quoted}: cannot be parsed: {exc}") from None

    def refuse(node: ast.AST, what: str) -> ModelError:
        return ModelError(field, f"{quoted}: {what} is not allowed (in {_snippet(node)!r})")

    def visit(node: ast.AST, depth: int):
        if depth > _MAX_DEPTH:
            raise ModelError(field, f"{quoted}: expression nested deeper than {_MAX_DEPTH}")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                kind = "string literal" if isinstance(v, str | bytes) else \
                    f"constant of type {type(v).__name__}"
                raise refuse(node, kind)
            try:
                fv = float(v)
            except OverflowError:
                raise refuse(node, "a number this large") from None
            if not math.isfinite(fv):
                raise refuse(node, "a non-finite number")
            return fv
        if isinstance(node, ast.Name):
            name = node.id
            if name in symbols:
                return symbols[name]
            if name in CONSTANTS:
                return CONSTANTS[name]
            if name in FUNCTIONS:
                raise refuse(node, f"the function name {name!r} without a call")
            allowed = ", ".join(sorted(set(symbols) | set(CONSTANTS)))
            raise ModelError(field, f"{quoted}: unknown name {name!r} (allowed names: "
                                    f"{allowed}; functions: {', '.join(sorted(FUNCTIONS))})")
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                if isinstance(node.op, ast.BitXor):
                    raise ModelError(field, f"{quoted}: '^' is not a power in Python (it is "
                                            f"the bitwise xor); write '**' for a power: "
                                            f"{text.replace('^', '**')!r}")
                raise refuse(node, f"the operator {_OP_TEXT.get(type(node.op), '?')!r}")
            return op(visit(node.left, depth + 1), visit(node.right, depth + 1))
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -visit(node.operand, depth + 1)
            if isinstance(node.op, ast.UAdd):
                return visit(node.operand, depth + 1)
            raise refuse(node, f"the operator {_OP_TEXT.get(type(node.op), '?')!r}")
        if isinstance(node, ast.Call):
            if isinstance(node.func, ast.Attribute):
                raise refuse(node, "attribute access (a method call)")
            if not isinstance(node.func, ast.Name):
                raise refuse(node, "calling anything but a named function")
            fname = node.func.id
            if fname not in FUNCTIONS:
                raise ModelError(field, f"{quoted}: unknown function {fname!r} (allowed: "
                                        f"{', '.join(sorted(FUNCTIONS))})")
            if node.keywords:
                raise refuse(node, f"a keyword argument in the call of {fname!r}")
            for a in node.args:
                if isinstance(a, ast.Starred):
                    raise refuse(node, f"a starred argument in the call of {fname!r}")
            fn, arity = FUNCTIONS[fname]
            if len(node.args) != arity:
                raise ModelError(field, f"{quoted}: {fname}() takes {arity} argument"
                                        f"{'s' if arity > 1 else ''}, got {len(node.args)}")
            return fn(*(visit(a, depth + 1) for a in node.args))
        what = _NODE_TEXT.get(type(node), f"the construct {type(node).__name__}")
        raise refuse(node, what)

    try:
        value = visit(tree.body, 0)
    except ModelError:
        raise
    except RecursionError:
        raise ModelError(field, f"{quoted}: expression nested too deeply") from None
    except Exception as exc:  # CasADi refusing an operation (should not happen)
        raise ModelError(field, f"{quoted}: cannot be built: {exc}") from None
    return ca.SX(value)


# ------------------------------------------------------------------------------------------
def _names(value, what: str, *, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ModelError(what, f"expected a list of names, got {value!r}")
    names = tuple(value)
    if not names and not allow_empty:
        raise ModelError(what, "needs at least one name")
    for i, nm in enumerate(names):
        if not isinstance(nm, str) or not nm.isidentifier() or keyword.iskeyword(nm):
            raise ModelError(f"{what}[{i}]", f"{nm!r} is not a valid name (an identifier)")
        if nm.startswith("__"):
            raise ModelError(f"{what}[{i}]", f"{nm!r}: names may not start with '__'")
        if nm in FUNCTIONS or nm in CONSTANTS or nm == "dt":
            raise ModelError(f"{what}[{i}]", f"{nm!r} is reserved (a function, constant or dt)")
    return names


def _finite_float(value, what: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ModelError(what, f"expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise ModelError(what, f"must be {'positive and ' if positive else ''}finite, got {v}")
    return v


def _to_sx(expr, field: str, symbols: Mapping[str, Any]) -> ca.SX:
    """A string or a CasADi SX expression/number -> scalar SX over our own symbols."""
    if isinstance(expr, str):
        return parse_expression(expr, symbols, field=field)
    if isinstance(expr, bool):
        raise ModelError(field, f"expected an expression, got {expr!r}")
    if isinstance(expr, numbers.Real):
        return ca.SX(_finite_float(expr, field))
    if isinstance(expr, ca.MX):
        raise ModelError(field, "MX expressions are not supported; use SX or a string")
    if not isinstance(expr, ca.SX):
        raise ModelError(field, f"expected a string or a casadi SX expression, got "
                                f"{type(expr).__name__}")
    if expr.shape != (1, 1):
        raise ModelError(field, f"expected a scalar expression, got shape {expr.shape}")
    free = ca.symvar(expr)
    if not free:
        return ca.SX(expr)
    old, new = [], []
    for s in free:
        nm = s.name()
        if nm not in symbols:
            allowed = ", ".join(sorted(symbols))
            raise ModelError(field, f"symbol {nm!r} is not a declared name (allowed: {allowed})")
        old.append(s)
        new.append(ca.SX(symbols[nm]))
    return ca.substitute([expr], old, new)[0]


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


class SymbolicModel:
    """A discrete-time model ``x+ = f(x, u) + G w``, ``y = h(x) + D v`` compiled with CasADi.

    Parameters
    ----------
    states, controls : sequence of str
        Names of the state and control components (identifiers; ``dt``, ``pi`` and function
        names are reserved).
    dynamics : sequence of str or casadi.SX, one per state
        The discrete update ``x+_i = f_i(x, u)``, using the names above, ``dt`` and
        ``params`` (strings are parsed safely, see :func:`parse_expression`).
    dt : float
        Time step (the value of ``dt`` in the expressions).
    position : sequence of 2 or 3 str
        The state names that are the workspace position: (x, y), or (x, y, z) for a 3-D
        workspace.
    process_std : sequence of n floats, optional
        Standard deviations per unit time of the process noise; ``G = sqrt(dt) diag(.)``.
        Default: no process noise.
    measurement : sequence of str or SX, optional
        ``h(x)`` (expressions in the states and params); default the full state (``C = I``).
        It must be linear in the state (constant ``C``), the only case supported for now.
    angles : sequence of str, optional
        States that are angles: their errors are wrapped to ``[-pi, pi)``
        (:meth:`state_error`), and steering unwraps targets towards the start.
    params : mapping of str to float, optional
        Named constants usable in the expressions (substituted at compile time).
    name : str, optional
        Model name (default ``"symbolic"``).

    Attributes
    ----------
    n, m, ny : int
    dt : float
    G : (n, n) array, C : (ny, n) array (read-only)
    position : tuple of 2 or 3 int
        Indices of the position states.
    state_names, control_names : tuple of str
    angle_indices : tuple of int
    params : read-only mapping
    is_linear, is_affine : bool
        See the module docstring.  Linear models also have ``A`` (n, n), ``B`` (n, m).
    casadi_f : casadi.Function
        ``f(x, u, dt) -> x+`` (column vectors), for backends that build NLPs.
    casadi_jac : casadi.Function
        ``(x, u, dt) -> (A, B)``.

    The model is frozen after construction (assigning an attribute raises).
    """

    params = (
        Param("states", "strings", None, "state names, e.g. [\"px\", \"py\", \"th\"]",
              required=True),
        Param("controls", "strings", None, "control names", required=True),
        Param("dynamics", "strings", None, "discrete-time update of every state, as "
              "expressions of the states, controls, dt and params (** for powers)",
              required=True),
        Param("dt", "float", 0.1, "time step in seconds", gt=0),
        Param("position", "strings", None, "the states that are workspace coordinates",
              required=True),
        Param("process_std", "vector", None, "process noise standard deviation per state, "
              "per sqrt(second)", ge=0),
        Param("measurement", "strings", None, "linear measurement expressions",
              derived="the full state"),
        Param("angles", "strings", [], "states that are angles (wrapped to [-pi, pi))"),
        Param("params", "numbers", None, "named constants used in the expressions"),
    )

    def __init__(self, states, controls, dynamics, dt: float = 0.1, position=None,
                 process_std=None, measurement=None, angles=(), params=None,
                 name: str = "symbolic") -> None:
        s_names = _names(states, "states")
        c_names = _names(controls, "controls")
        p = {} if params is None else params
        if not isinstance(p, Mapping):
            raise ModelError("params", f"expected a table of name = number, got {p!r}")
        p_names = _names(list(p), "params", allow_empty=True)
        seen: dict[str, str] = {}
        for group, names in (("states", s_names), ("controls", c_names), ("params", p_names)):
            for i, nm in enumerate(names):
                if nm in seen:
                    raise ModelError(f"{group}[{i}]" if group != "params" else f"params.{nm}",
                                     f"name {nm!r} is already used in {seen[nm]}")
                seen[nm] = group
        param_values = {nm: _finite_float(p[nm], f"params.{nm}") for nm in p_names}
        dt_val = _finite_float(dt, "dt", positive=True)
        n, m = len(s_names), len(c_names)

        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", m)
        h_sym = ca.SX.sym("dt")
        symbols: dict[str, Any] = {nm: x[i] for i, nm in enumerate(s_names)}
        symbols.update({nm: u[i] for i, nm in enumerate(c_names)})
        symbols.update(param_values)
        symbols["dt"] = h_sym

        if isinstance(dynamics, str | bytes) or not isinstance(dynamics, Sequence):
            raise ModelError("dynamics", "expected a list of expressions, one per state")
        if len(dynamics) != n:
            raise ModelError("dynamics", f"expected {n} expressions (one per state "
                                         f"{', '.join(s_names)}), got {len(dynamics)}")
        f_expr = ca.vertcat(*[_to_sx(e, f"dynamics[{i}]", symbols)
                              for i, e in enumerate(dynamics)])

        # measurement: expressions of the states (and params) only
        if measurement is None:
            h_expr = x
            meas = None
        else:
            if isinstance(measurement, str | bytes) or not isinstance(measurement, Sequence) \
                    or len(measurement) == 0:
                raise ModelError("measurement", "expected a non-empty list of expressions")
            msym = {k: v for k, v in symbols.items() if k not in c_names}
            msym["dt"] = dt_val
            h_expr = ca.vertcat(*[_to_sx(e, f"measurement[{i}]", msym)
                                  for i, e in enumerate(measurement)])
            meas = tuple(str(e) for e in measurement)
        Cs = ca.jacobian(h_expr, x)
        if ca.depends_on(Cs, x):
            rows = [i for i in range(Cs.shape[0]) if ca.depends_on(Cs[i, :], x)]
            raise ModelError(f"measurement[{rows[0]}]",
                             "the model's measurement must be linear in the state (constant "
                             "C = dh/dx); declare a nonlinear one as a sensor: [sensing] "
                             'type = "symbolic", measurement = [...]')
        C = np.array(ca.evalf(Cs), dtype=float).reshape(Cs.shape)

        # position, angles
        if position is None or isinstance(position, str) or len(position) not in (2, 3):
            raise ModelError("position", f"expected two state names (or three in a 3-D "
                                         f"workspace), got {position!r}")
        pos = []
        for i, nm in enumerate(position):
            if nm not in s_names:
                raise ModelError(f"position[{i}]", f"{nm!r} is not a state "
                                                   f"({', '.join(s_names)})")
            pos.append(s_names.index(nm))
        if len(set(pos)) != len(pos):
            raise ModelError("position", "the position states must differ")
        if isinstance(angles, str) or not isinstance(angles, Sequence):
            raise ModelError("angles", f"expected a list of state names, got {angles!r}")
        ang = []
        for i, nm in enumerate(angles):
            if nm not in s_names:
                raise ModelError(f"angles[{i}]", f"{nm!r} is not a state ({', '.join(s_names)})")
            if s_names.index(nm) in ang:
                raise ModelError(f"angles[{i}]", f"{nm!r} is listed twice")
            ang.append(s_names.index(nm))
        if set(ang) & set(pos):
            raise ModelError("angles", "a position state cannot be an angle")

        # noise
        if process_std is None:
            std = np.zeros(n)
        else:
            try:
                std = np.asarray(process_std, dtype=float)
            except (TypeError, ValueError):
                raise ModelError("process_std", "expected numbers") from None
            if std.shape != (n,):
                raise ModelError("process_std", f"expected {n} values (one per state), "
                                                f"got shape {std.shape}")
            if not np.all(np.isfinite(std)) or np.any(std < 0):
                raise ModelError("process_std", f"must be finite and >= 0, got {std.tolist()}")
        G = math.sqrt(dt_val) * np.diag(std)

        # compile
        Jx = ca.jacobian(f_expr, x)
        Ju = ca.jacobian(f_expr, u)
        try:
            f_fun = ca.Function("f", [x, u, h_sym], [f_expr], ["x", "u", "dt"], ["x_next"])
            jac_fun = ca.Function("f_jacobians", [x, u, h_sym], [Jx, Ju], ["x", "u", "dt"],
                                  ["A", "B"])
        except RuntimeError as exc:  # pragma: no cover - the expressions are closed
            raise ModelError("dynamics", f"cannot be compiled: {exc}") from None
        xu = ca.vertcat(x, u)
        affine = not (ca.depends_on(Jx, xu) or ca.depends_on(Ju, xu))
        linear = False
        A_c = B_c = None
        if affine:
            A_c, B_c = (np.array(M, dtype=float) for M in jac_fun(np.zeros(n), np.zeros(m),
                                                                   dt_val))
            offset = np.array(f_fun(np.zeros(n), np.zeros(m), dt_val), dtype=float).ravel()
            linear = bool(np.all(np.isfinite(offset)) and not np.any(offset))

        put = object.__setattr__
        # the declaration, from which pickling rebuilds (compiled functions are not pickled)
        put(self, "_spec", {
            "states": list(s_names), "controls": list(c_names), "dynamics": list(dynamics),
            "dt": dt_val, "position": [s_names[i] for i in pos],
            "process_std": [float(v) for v in std],
            "measurement": None if measurement is None else list(measurement),
            "angles": [s_names[i] for i in ang], "params": dict(param_values),
            "name": str(name),
        })
        put(self, "name", str(name))
        put(self, "state_names", s_names)
        put(self, "control_names", c_names)
        put(self, "params", MappingProxyType(dict(param_values)))
        put(self, "dynamics", tuple(str(e) for e in dynamics))
        put(self, "measurement", meas)
        put(self, "n", n)
        put(self, "m", m)
        put(self, "ny", int(C.shape[0]))
        put(self, "dt", dt_val)
        put(self, "position", tuple(pos))
        put(self, "angle_indices", tuple(ang))
        put(self, "process_std", tuple(float(s) for s in std))
        put(self, "G", _readonly(G))
        put(self, "C", _readonly(C))
        put(self, "is_affine", bool(affine))
        put(self, "is_linear", linear)
        if linear:
            put(self, "A", _readonly(A_c))
            put(self, "B", _readonly(B_c))
        put(self, "casadi_f", f_fun)
        put(self, "casadi_jac", jac_fun)
        put(self, "_frozen", True)

    # -- immutability ------------------------------------------------------------------------
    def __setattr__(self, key, value):
        raise AttributeError(f"SymbolicModel is frozen: cannot set {key!r}")

    def __delattr__(self, key):
        raise AttributeError(f"SymbolicModel is frozen: cannot delete {key!r}")

    def __reduce__(self):
        spec = dict(self._spec)
        names = [*self.state_names, *self.control_names, *self.params, "dt"]
        for key in ("dynamics", "measurement"):
            if spec[key] is not None:
                spec[key] = [_encode(e, names) for e in spec[key]]
        return (_rebuild, (spec, names))

    def __repr__(self) -> str:
        return (f"SymbolicModel(name={self.name!r}, states={list(self.state_names)}, "
                f"controls={list(self.control_names)}, dt={self.dt}, "
                f"linear={self.is_linear})")

    # -- evaluation ----------------------------------------------------------------------------
    def _step_dt(self, dt, batch: tuple, N: int):
        if dt is None:
            return self.dt
        h = np.asarray(dt, dtype=float)
        if not np.all(np.isfinite(h)) or np.any(h < 0):
            raise ValueError("dt must be finite and non-negative")
        if h.ndim == 0:
            return float(h)
        try:
            return np.broadcast_to(h, batch).reshape(1, N)
        except ValueError:
            raise ValueError(f"dt of shape {h.shape} does not match the batch shape "
                             f"{batch}") from None

    def step(self, x, u, w=None, dt=None) -> np.ndarray:
        """One step ``f(x, u) + G w`` (noise-free when ``w`` is None), batched over rows.

        Parameters
        ----------
        x : (..., n) array
        u : (..., m) array (broadcast against ``x``; a scalar is accepted when m = 1)
        w : (..., n) array, optional
            Standard-normal process noise, entering as ``G w``.
        dt : float or (...,) array, optional
            Step duration(s) replacing ``dt`` in the expressions (default the model's); the
            noise is scaled to the step's duration (``G_k = sqrt(dt_k / dt) G``, the process
            noise covariance is proportional to the duration).  Angles are not wrapped.
        """
        n, m = self.n, self.m
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if u.ndim == 0:
            u = u.reshape(1)
        if x.ndim == 0 or x.shape[-1] != n:
            raise ValueError(f"x must have a trailing axis of length {n}, got shape {x.shape}")
        if u.shape[-1] != m:
            raise ValueError(f"u must have a trailing axis of length {m}, got shape {u.shape}")
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        N = int(np.prod(batch)) if batch else 1
        X = np.broadcast_to(x, (*batch, n)).reshape(N, n)
        U = np.broadcast_to(u, (*batch, m)).reshape(N, m)
        if N == 0:
            out = np.zeros((0, n))
        else:
            h = self._step_dt(dt, batch, N)
            out = np.array(self.casadi_f(X.T, U.T, h), dtype=float).reshape(n, N).T
        out = out.reshape(*batch, n)
        if w is not None:
            w = np.asarray(w, dtype=float)
            if w.ndim == 0 or w.shape[-1] != self.G.shape[1]:
                raise ValueError(f"w must have a trailing axis of length {self.G.shape[1]}, "
                                 f"got shape {w.shape}")
            noise = w @ self.G.T
            if dt is not None:
                h = np.broadcast_to(np.asarray(dt, dtype=float), batch)
                noise = np.sqrt(h / self.dt)[..., None] * noise
            out = out + noise
        return out

    def linearize(self, states, controls, dts=None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``A_k = df/dx``, ``B_k = df/du`` along a nominal trajectory (vectorised).

        Parameters
        ----------
        states : (T, n) or (T + 1, n) array
            Row ``k`` is the state step ``k`` starts from (a trailing final state is ignored).
        controls : (T, m) array (or (T,) when m = 1)
        dts : (T,) array, optional
            Step durations (default the model's ``dt``).

        Returns
        -------
        A_seq : (T, n, n) array, B_seq : (T, n, m) array
        """
        n, m = self.n, self.m
        states, controls, h = check_nominal(states, controls, dts, n, m)
        T = controls.shape[0]
        h = self.dt if h is None else h[None, :]
        if T == 0:
            return np.zeros((0, n, n)), np.zeros((0, n, m))
        A, B = self.casadi_jac(states[:T].T, controls.T, h)
        A = np.array(A, dtype=float).reshape(n, T, n).transpose(1, 0, 2)
        B = np.array(B, dtype=float).reshape(n, T, m).transpose(1, 0, 2)
        return np.ascontiguousarray(A), np.ascontiguousarray(B)

    def state_error(self, x, x_ref) -> np.ndarray:
        """``x - x_ref`` with the angle components wrapped to ``[-pi, pi)``; batched."""
        e = np.array(np.asarray(x, dtype=float) - np.asarray(x_ref, dtype=float))
        if e.ndim == 0 or e.shape[-1] != self.n:
            raise ValueError(f"states must have a trailing axis of length {self.n}, "
                             f"got {e.shape}")
        for i in self.angle_indices:
            e[..., i] = wrap_angle(e[..., i])
        return e

    def unwrap_towards(self, x, x_ref) -> np.ndarray:
        """``x`` with each angle shifted by a multiple of ``2 pi`` to lie within pi of
        ``x_ref``'s (the continuous continuation of ``x_ref`` towards ``x``)."""
        x = np.array(x, dtype=float)
        if self.angle_indices:
            idx = list(self.angle_indices)
            ref = np.asarray(x_ref, dtype=float)
            x[..., idx] = ref[..., idx] + wrap_angle(x[..., idx] - ref[..., idx])
        return x


def _encode(expr, names: list[str]):
    """A picklable stand-in for an SX expression: a serialised Function of the names."""
    if not isinstance(expr, ca.SX):
        return expr
    syms = [ca.SX.sym(nm) for nm in names]
    free = ca.symvar(expr)
    index = {nm: i for i, nm in enumerate(names)}
    named = ca.substitute([expr], free, [syms[index[s.name()]] for s in free])[0]
    return ("casadi-sx", ca.Function("expr", [ca.vertcat(*syms)], [named]).serialize())


def _decode(item, names: list[str]):
    if isinstance(item, tuple) and len(item) == 2 and item[0] == "casadi-sx":
        fn = ca.Function.deserialize(item[1])
        return fn(ca.vertcat(*[ca.SX.sym(nm) for nm in names]))
    return item


def _rebuild(spec: dict, names: list[str]) -> SymbolicModel:
    spec = dict(spec)
    for key in ("dynamics", "measurement"):
        if spec[key] is not None:
            spec[key] = [_decode(e, names) for e in spec[key]]
    return SymbolicModel(**spec)
