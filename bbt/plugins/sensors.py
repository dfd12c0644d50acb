r"""Built-in sensors (``[sensing] type = ...``); the protocol is in :mod:`bbt.engine.sensing`.

* ``gps_regions`` (the default): the full state (the model's ``C``) with the noise of the
  environment's information regions, exactly as before (``sensing.regions``,
  ``sensing.noise_std`` outside them, ``margin_sigma`` on the region depth).
* ``full_state``: ``y = x + v`` with one noise level ``sensing.noise_std`` everywhere.
* ``landmarks``: range and/or bearing to fixed landmarks, each measured only within
  ``max_range`` (and/or inside a field of view ``fov`` about the heading), with a noise
  standard deviation that is an expression of the range ``r``.  Per landmark ``j`` at
  ``l_j`` and position ``p`` (heading ``th`` when the model has one):
  ``range_j = |l_j - p|``, ``bearing_j = wrap(atan2(l_jy - p_y, l_jx - p_x) - th)``.
  The Jacobians are analytic: ``d range / dp = (p - l) / r``, ``d bearing / dp =
  (dy, -dx) / r^2`` with ``(dx, dy) = l - p``, ``d bearing / dth = -1``.
* ``symbolic``: ``measurement``, ``noise_std`` and ``available`` as expressions of the
  state names (parsed by the whitelist of :func:`bbt.plugins.models.symbolic.parse_expression`,
  never evaluated as Python), compiled once with CasADi (``dh/dx`` by automatic
  differentiation).

Each is constructed with the problem's model and its declared parameters.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping

import casadi as ca
import numpy as np

from bbt.base.errors import ModelError
from bbt.base.params import Param
from bbt.engine.geometry import wrap_angle
from bbt.plugins.models.symbolic import parse_expression

__all__ = ["GPSRegions", "FullState", "Landmarks", "SymbolicSensor"]


def _map(fn: ca.Function, X: np.ndarray, ny: int, n: int | None = None) -> np.ndarray:
    """Evaluate a CasADi function of one column at every row of ``X`` (M, n): (M, ny), or
    (M, ny, n) for a Jacobian output (CasADi maps a wider input column-wise)."""
    M = X.shape[0]
    out = np.asarray(fn(X.T), dtype=float)
    if n is None:
        return out.reshape(ny, M).T
    return out.reshape(ny, M, n).transpose(1, 0, 2)


def _rebuild(cls, model, kwargs):
    return cls(model, **kwargs)


class _FromSpec:
    """Pickled as its declaration (the compiled functions are rebuilt on unpickling)."""

    def __reduce__(self):
        model, kwargs = self._spec
        return (_rebuild, (type(self), model, kwargs))


class GPSRegions:
    """Today's sensing: the model's C with the noise of the information regions (default)."""

    name = "gps_regions"
    params = ()
    uses_environment = True

    def __init__(self, model, noise_std: float = 1.0) -> None:
        self.ny = int(np.asarray(model.C).shape[0])
        self.angle_rows = ()


class FullState:
    """The full state with one noise level (``sensing.noise_std``) everywhere."""

    name = "full_state"
    params = ()
    uses_environment = False

    def __init__(self, model, noise_std: float = 1.0) -> None:
        self.n = int(model.n)
        self.ny = self.n
        self.std = float(noise_std)
        self.angle_rows = tuple(getattr(model, "angle_indices", ()))

    def measure(self, X):
        return np.asarray(X, dtype=float)

    def jacobian(self, X):
        return np.broadcast_to(np.eye(self.n), (len(X), self.n, self.n)).copy()

    def noise_std(self, X):
        return np.full((len(X), self.ny), self.std)

    def availability(self, X):
        return None

    def constant(self):
        return np.eye(self.n), self.std


#: NumPy twins of the whitelisted functions (bbt.plugins.models.symbolic.FUNCTIONS).
_NP_FUNCS = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
    "atan": np.arctan, "atan2": np.arctan2, "sinh": np.sinh, "cosh": np.cosh,
    "tanh": np.tanh, "exp": np.exp, "log": np.log, "sqrt": np.sqrt, "abs": np.abs,
    "fabs": np.abs, "sign": np.sign, "fmin": np.fmin, "fmax": np.fmax, "min": np.fmin,
    "max": np.fmax, "hypot": np.hypot, "sq": np.square,
}
_NP_OPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
           ast.Div: np.divide, ast.Pow: np.power}


def _numpy_function(text: str, name: str, field: str):
    """A whitelisted expression of one variable ``name`` as a vectorised NumPy function.

    The text is first checked by :func:`parse_expression` (which refuses everything
    outside the whitelist); the checked tree is then evaluated node by node with the NumPy
    twins of the allowed functions (CasADi's per-point calls cost microseconds each, which
    the range noise of thousands of closed-loop runs per step cannot afford)."""
    from bbt.plugins.models.symbolic import CONSTANTS

    parse_expression(text, {name: ca.SX.sym(name)}, field=field)
    tree = ast.parse(text.strip(), mode="eval").body

    def ev(node, v):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return v if node.id == name else CONSTANTS[node.id]
        if isinstance(node, ast.BinOp):
            return _NP_OPS[type(node.op)](ev(node.left, v), ev(node.right, v))
        if isinstance(node, ast.UnaryOp):
            x = ev(node.operand, v)
            return -x if isinstance(node.op, ast.USub) else x
        return _NP_FUNCS[node.func.id](*(ev(a, v) for a in node.args))

    def fn(v):
        v = np.asarray(v, dtype=float)
        with np.errstate(all="ignore"):
            return np.broadcast_to(np.asarray(ev(tree, v), dtype=float), v.shape)

    return fn


def _range_function(text, field: str):
    """A noise expression of the range ``r`` (or a number) as a vectorised function."""
    if isinstance(text, bool) or not isinstance(text, str | int | float):
        raise ModelError(field, f"expected an expression of r (a string) or a number, got "
                                f"{text!r}")
    if not isinstance(text, str):
        c = float(text)
        return lambda v: np.full(np.shape(v), c)
    return _numpy_function(text, "r", field)


class Landmarks(_FromSpec):
    """Range and/or bearing to landmarks within a maximum range / field of view."""

    name = "landmarks"
    uses_environment = False
    params = (
        Param("landmarks", "matrix", None, "landmark positions [[x, y], ...] (workspace "
              "coordinates)", required=True),
        Param("measure", "strings", ["range", "bearing"], 'what is measured of every '
              'landmark: "range", "bearing" or both'),
        Param("max_range", "float", None, "a landmark is measured only within this distance "
              "(unlimited when unset)", gt=0),
        Param("fov", "float", None, "full field-of-view angle in radians about the heading "
              "(unlimited when unset; needs a heading)", gt=0, le=2 * math.pi),
        Param("heading", "str", None, "the heading state (bearing is relative to it)",
              derived="the model's only angle state, else none (absolute bearing)"),
        Param("noise_std", "dict", None, 'standard deviation per measured kind as an '
              'expression of the range r, e.g. {range = "0.05 + 0.02*r", bearing = "0.01"}',
              required=True),
    )

    def __init__(self, model, landmarks=None, measure=("range", "bearing"), max_range=None,
                 fov=None, heading=None, noise_std=None) -> None:
        self._spec = (model, dict(landmarks=landmarks, measure=measure, max_range=max_range,
                                  fov=fov, heading=heading, noise_std=noise_std))
        L = np.asarray(landmarks, dtype=float) if landmarks is not None else np.zeros((0, 2))
        if L.ndim != 2 or L.shape[1] != 2 or L.shape[0] < 1:
            raise ModelError("landmarks", "expected a list of [x, y] positions, got "
                                          f"{landmarks!r}")
        self.landmarks = L
        measure = list(measure)
        if not measure or len(set(measure)) != len(measure) or any(
                m not in ("range", "bearing") for m in measure):
            raise ModelError("measure", f'expected "range", "bearing" or both (each once), '
                                        f"got {measure!r}")
        self.measure_kinds = tuple(measure)
        self.n = int(model.n)
        self.pos = list(model.position)
        names = list(getattr(model, "state_names", ()) or ())
        angles = list(getattr(model, "angle_indices", ()) or ())
        if heading is None:
            self.heading = angles[0] if len(angles) == 1 else None
        else:
            if heading not in names:
                raise ModelError("heading", f"{heading!r} is not a state (states: "
                                            f"{', '.join(names) or 'unnamed'})")
            self.heading = names.index(heading)
        if fov is not None and self.heading is None:
            raise ModelError("fov", "a field of view needs a heading state (set heading)")
        self.max_range = None if max_range is None else float(max_range)
        self.fov = None if fov is None else float(fov)
        if not isinstance(noise_std, dict):
            raise ModelError("noise_std", 'expected a table {range = "expression of r", '
                                          'bearing = ...}, got ' f"{noise_std!r}")
        extra = set(noise_std) - set(self.measure_kinds)
        if extra:
            raise ModelError(f"noise_std.{sorted(extra)[0]}",
                             f"not measured (measure = {list(self.measure_kinds)})")
        self._std = {}
        for kind in self.measure_kinds:
            if kind not in noise_std:
                raise ModelError(f"noise_std.{kind}", "required: the noise of every measured "
                                                      "kind")
            self._std[kind] = _range_function(noise_std[kind], f"noise_std.{kind}")
        # the noise must be a positive number at every range the sensor can see
        rmax = self.max_range if self.max_range is not None else 1e3
        rs = np.linspace(0.0, rmax, 201)
        for kind, fn in self._std.items():
            v = fn(rs)
            if not (np.isfinite(v).all() and (v > 0).all()):
                bad = float(rs[np.flatnonzero(~(np.isfinite(v) & (v > 0)))[0]])
                raise ModelError(f"noise_std.{kind}", f"must be positive and finite for "
                                                      f"0 <= r <= {rmax:g} (at r = {bad:g}: "
                                                      f"{v[rs == bad][0]:g})")
        k = len(self.measure_kinds)
        self.ny = k * L.shape[0]
        self.angle_rows = tuple(j * k + i for j in range(L.shape[0])
                                for i, m in enumerate(self.measure_kinds) if m == "bearing")

    # -- geometry per landmark: (M, nl) arrays ---------------------------------------------
    def _geometry(self, X):
        X = np.asarray(X, dtype=float)
        p = X[:, self.pos]
        d = self.landmarks[None, :, :] - p[:, None, :]          # l - p  (M, nl, 2)
        r = np.sqrt((d * d).sum(-1))
        b = np.arctan2(d[..., 1], d[..., 0])
        if self.heading is not None:
            b = b - X[:, self.heading, None]
        return d, np.maximum(r, 1e-12), wrap_angle(b)

    def _rows(self, per_kind: dict) -> np.ndarray:
        """Interleave per-kind (M, nl, ...) arrays into (M, ny, ...) rows."""
        parts = [per_kind[m] for m in self.measure_kinds]
        st = np.stack(parts, axis=2)                           # (M, nl, k, ...)
        return st.reshape(st.shape[0], self.ny, *st.shape[3:])

    def _d_range(self, d, r):
        M, nl = r.shape
        J = np.zeros((M, nl, self.n))
        J[..., self.pos[0]] = -d[..., 0] / r
        J[..., self.pos[1]] = -d[..., 1] / r
        return J

    def _d_bearing(self, d, r):
        M, nl = r.shape
        J = np.zeros((M, nl, self.n))
        r2 = r * r
        J[..., self.pos[0]] = d[..., 1] / r2
        J[..., self.pos[1]] = -d[..., 0] / r2
        if self.heading is not None:
            J[..., self.heading] = -1.0
        return J

    def measure(self, X):
        d, r, b = self._geometry(X)
        return self._rows({"range": r, "bearing": b})

    def jacobian(self, X):
        d, r, _ = self._geometry(X)
        return self._rows({"range": self._d_range(d, r), "bearing": self._d_bearing(d, r)})

    def noise_std(self, X):
        _, r, _ = self._geometry(X)
        return self._rows({m: fn(r) for m, fn in self._std.items()})

    def availability(self, X):
        if self.max_range is None and self.fov is None:
            return None
        d, r, b = self._geometry(X)
        g, dg = [], []
        if self.max_range is not None:           # r - max_range <= 0
            g.append(r - self.max_range)
            dg.append(self._d_range(d, r))
        if self.fov is not None:                 # |bearing| - fov / 2 <= 0
            g.append(np.abs(b) - 0.5 * self.fov)
            dg.append(np.sign(b)[..., None] * self._d_bearing(d, r))
        G = np.stack(g, axis=-1)                 # (M, nl, q)
        DG = np.stack(dg, axis=-2)               # (M, nl, q, n)
        k = len(self.measure_kinds)              # every row of a landmark shares them
        G = np.repeat(G, k, axis=1)
        DG = np.repeat(DG, k, axis=1)
        return G, DG

    def constant(self):
        return None


def _inequality(text, symbols, field: str) -> ca.SX:
    """``"a <= b"`` (or ``>=``, ``<``, ``>``) as ``g = a - b`` with ``g <= 0``."""
    if not isinstance(text, str):
        raise ModelError(field, f"expected an inequality string such as "
                                f"\"(x-2)**2 + (y-8)**2 <= 9\", got {text!r}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ModelError(field, f"{text!r}: syntax error: {exc.msg}") from None
    node = tree.body
    if not (isinstance(node, ast.Compare) and len(node.ops) == 1
            and isinstance(node.ops[0], ast.LtE | ast.Lt | ast.GtE | ast.Gt)):
        raise ModelError(field, f"{text!r}: expected one inequality 'lhs <= rhs' (or >=)")
    lhs = parse_expression(ast.unparse(node.left), symbols, field=field)
    rhs = parse_expression(ast.unparse(node.comparators[0]), symbols, field=field)
    return lhs - rhs if isinstance(node.ops[0], ast.LtE | ast.Lt) else rhs - lhs


class SymbolicSensor(_FromSpec):
    """Measurement rows, their noise and availability as expressions of the state."""

    name = "symbolic"
    uses_environment = False
    params = (
        Param("measurement", "strings", None, "h(x): one expression of the state names per "
              "row", required=True),
        Param("noise_std", ("strings", "vector"), None, "standard deviation of every row, an "
              "expression of the state names (or a number)", required=True),
        Param("available", "strings", None, 'per row, where it is measured, an inequality '
              'such as "(x-2)**2 + (y-8)**2 <= 9" ("" or unset: always)'),
        Param("angle_rows", "vector", [], "indices of the rows that are angles (innovations "
              "wrapped to [-pi, pi))"),
    )

    def __init__(self, model, measurement=None, noise_std=None, available=None,
                 angle_rows=()) -> None:
        self._spec = (model, dict(measurement=measurement, noise_std=noise_std,
                                  available=available, angle_rows=angle_rows))
        names = list(getattr(model, "state_names", ()) or ())
        self.n = int(model.n)
        if len(names) != self.n:
            names = [f"x{i}" for i in range(self.n)]
        x = ca.SX.sym("x", self.n)
        sym = {nm: x[i] for i, nm in enumerate(names)}
        mp = getattr(model, "params", None)
        if isinstance(mp, Mapping):             # a symbolic model's named constants
            sym.update({k: float(v) for k, v in mp.items() if k not in sym})
        if not measurement:
            raise ModelError("measurement", "needs at least one expression")
        h = [parse_expression(t, sym, field=f"measurement[{i}]")
             for i, t in enumerate(measurement)]
        ny = len(h)
        if noise_std is None or len(noise_std) != ny:
            raise ModelError("noise_std", f"expected {ny} entries (one per measurement row), "
                                          f"got {noise_std!r}")
        s = []
        for i, t in enumerate(noise_std):
            if isinstance(t, str):
                s.append(parse_expression(t, sym, field=f"noise_std[{i}]"))
            else:
                if not (math.isfinite(float(t)) and float(t) > 0):
                    raise ModelError(f"noise_std[{i}]", f"must be positive, got {t!r}")
                s.append(ca.SX(float(t)))
        g = None
        if available is not None:
            if len(available) != ny:
                raise ModelError("available", f"expected {ny} entries (one per measurement "
                                              f"row; \"\" for always), got {len(available)}")
            g = [ca.SX(-1.0) if not str(t).strip() else
                 _inequality(t, sym, f"available[{i}]") for i, t in enumerate(available)]
        rows = []
        for i in angle_rows:
            if float(i) != int(i) or not 0 <= int(i) < ny:
                raise ModelError("angle_rows", f"{i!r} is not a row index in 0..{ny - 1}")
            rows.append(int(i))
        self.angle_rows = tuple(rows)
        self.ny = ny
        H = ca.vertcat(*h)
        S = ca.vertcat(*s)
        self._h = ca.Function("h", [x], [H])
        self._C = ca.Function("C", [x], [ca.jacobian(H, x)])
        self._s = ca.Function("s", [x], [S])
        self._const = None
        if g is None and not ca.depends_on(ca.jacobian(H, x), x) and not ca.depends_on(S, x):
            C0 = np.asarray(self._C(np.zeros(self.n)), dtype=float)
            s0 = np.asarray(self._s(np.zeros(self.n)), dtype=float).ravel()
            if np.all(s0 == s0[0]) and not np.any(np.asarray(self._h(np.zeros(self.n)))):
                self._const = (C0, float(s0[0]))
        self._g = None
        if g is not None:
            G = ca.vertcat(*g)
            self._g = ca.Function("g", [x], [G, ca.jacobian(G, x)])

    def measure(self, X):
        return _map(self._h, np.asarray(X, dtype=float), self.ny)

    def jacobian(self, X):
        return _map(self._C, np.asarray(X, dtype=float), self.ny, self.n)

    def noise_std(self, X):
        return _map(self._s, np.asarray(X, dtype=float), self.ny)

    def availability(self, X):
        if self._g is None:
            return None
        X = np.asarray(X, dtype=float)
        G, DG = self._g(X.T)
        M = X.shape[0]
        G = np.asarray(G, dtype=float).reshape(self.ny, M).T
        DG = np.asarray(DG, dtype=float).reshape(self.ny, M, self.n).transpose(1, 0, 2)
        return G[..., None], DG[..., None, :]

    def constant(self):
        return self._const
