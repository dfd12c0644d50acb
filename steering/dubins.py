"""Dubins steering: shortest forward paths of bounded curvature, and their LQG policy.

Geometry
--------
:func:`dubins_path` returns the shortest of the six Dubins words LSL, RSR, LSR, RSL, RLR,
LRL (Dubins 1957; LaValle, *Planning Algorithms*, Sec. 15.3.1) between two configurations
``(x, y, theta)`` for a car of unit speed and minimum turning radius ``r``.  It is written
from the circle-tangent construction: every word is made of arcs on the left/right turning
circles of the start and goal (centres ``p + r(-sin th, cos th)`` and
``p + r(sin th, -cos th)``),

* CSC words follow the outer (LSL, RSR) or inner (LSR, RSL) common tangent of the two
  circles; the inner tangents exist only when the centres are at least ``2 r`` apart;
* CCC words (RLR, LRL) go through a third circle tangent to both, whose centre is ``2 r``
  from both centres (only when they are at most ``4 r`` apart); both placements of the
  middle circle are tried.

Computations are done in the frame scaled by ``1 / r`` (unit radius), so every radius
``r > 0`` is handled alike.  Degenerate cases are made robust by clipping: inner tangents
and middle circles that exist only up to rounding get a zero straight length / a clipped
``acos`` argument, arcs within ``1e-10`` rad of a full turn are taken as no turn,
(nearly) concentric turning circles may use the start heading as the tangent direction,
whichever turns less, and configurations that coincide up to ``1e-9`` (position over
``r``, and heading) are joined by a straight step of their (tiny) distance instead of a
full loop.  (Mathematically the shortest path to a configuration rotated in place by a
tiny angle is a loop of length about ``2 pi r``; OMPL applies the same convention with a
``1e-6`` threshold, so the two differ only for headings between ``1e-9`` and ``1e-6``.)

Steering
--------
:class:`DubinsSteering` discretises the shortest path at unit speed with the model's ``dt``
and attaches finite-horizon time-varying LQR gains computed on the linearised error
dynamics of :class:`bbt.plugins.models.dubins.DubinsModel` (paper, Sec. V-C).  The heading
component of the error ``x - x_bar`` is an angle difference; the belief layer / simulator
is responsible for wrapping it to ``[-pi, pi)`` (``DubinsModel.state_error``) before using
the linear error dynamics and the gains.

Note that at fixed unit speed the along-track error is not controllable in the
linearisation (``u`` only steers the heading, which moves the cross-track error), so the
gains stabilise the cross-track and heading errors while the along-track error is only
carried along (marginally stable, not amplified).  For the same reason a steady-state
(infinite-horizon) LQR gain does not exist and only ``gains="tvlqr"`` is supported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bbt.base.params import Param
from bbt.engine.geometry import wrap_angle
from bbt.plugins.models.dubins import DubinsModel
from steering.base import Capability, ConnectFailure, Edge, SteeringError, weight_matrix
from steering.gains import tv_lqr

__all__ = ["DubinsPath", "DubinsSteering", "dubins_path", "WORDS"]

WORDS: tuple[str, ...] = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")

_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_ARC_EPS = 1e-10     # arcs within this of a full turn (rad) are no turn
_CENTRE_EPS = 1e-10  # concentric turning circles (unit-radius frame)
_EXIST_EPS = 1e-10   # slack on the existence of inner tangents / middle circles
_SAME_EPS = 1e-9     # configurations this close (unit-radius frame, rad) coincide
_CURV_SIGN = {"L": 1.0, "R": -1.0, "S": 0.0}


def _mod2pi(a: float) -> float:
    """``a`` mod ``2 pi`` in ``[0, 2 pi)``, values within ``_ARC_EPS`` of ``2 pi`` -> 0."""
    a = a % _TWO_PI
    if a > _TWO_PI - _ARC_EPS:
        return 0.0
    return a


def _advance(x: np.ndarray, y: np.ndarray, th: np.ndarray, kappa: np.ndarray,
             s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact configuration after arc length ``s`` at constant curvature ``kappa``.

    The chord has length ``s sinc(dth / 2)`` along the mean heading ``th + dth / 2``, which
    is exact for arcs and straight lines alike and accurate for small steps.
    """
    dth = kappa * s
    mid = th + 0.5 * dth
    chord = s * np.sinc(dth / _TWO_PI)  # np.sinc(z) = sin(pi z) / (pi z)
    return x + chord * np.cos(mid), y + chord * np.sin(mid), th + dth


@dataclass(frozen=True, eq=False)
class DubinsPath:
    """A Dubins path from ``start``: three segments of a word such as ``"LSR"``.

    Attributes
    ----------
    start : (3,) array
        Start configuration ``(x, y, theta)`` (heading as given).
    goal : (3,) array
        The requested goal configuration (``sample(length)`` reproduces it up to rounding).
    turning_radius : float
    word : str
        One of :data:`WORDS`.
    segments : (3,) array
        Segment lengths in distance units (arc lengths are ``r`` times the turned angle).
    """

    start: np.ndarray
    goal: np.ndarray
    turning_radius: float
    word: str
    segments: np.ndarray
    _bounds: np.ndarray = field(init=False, repr=False)
    _starts: np.ndarray = field(init=False, repr=False)
    _kappa: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        seg = np.array(self.segments, dtype=float).reshape(3)
        for attr in ("start", "goal"):
            object.__setattr__(self, attr, np.array(getattr(self, attr), dtype=float).reshape(3))
        kappa = np.array([_CURV_SIGN[c] / self.turning_radius for c in self.word])
        starts = np.empty((3, 3))
        x, y, th = (float(v) for v in self.start)
        for i in range(3):
            starts[i] = (x, y, th)
            x, y, th = _advance(x, y, th, kappa[i], seg[i])
        bounds = np.array([seg[0], seg[0] + seg[1]])
        for arr in (seg, kappa, starts, bounds, self.start, self.goal):
            arr.setflags(write=False)
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "_kappa", kappa)
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_bounds", bounds)

    @property
    def length(self) -> float:
        """Total path length ``sum(segments)``."""
        return float(self.segments[0] + self.segments[1] + self.segments[2])

    @property
    def curvatures(self) -> np.ndarray:
        """Signed curvature of each segment (``+1/r`` left, ``-1/r`` right, 0 straight)."""
        return self._kappa

    def sample(self, s) -> np.ndarray:
        """Exact configurations at arc lengths ``s`` (scalar or 1-D), heading in [-pi, pi).

        Returns a ``(K, 3)`` array.  ``s`` must lie in ``[0, length]`` (up to ``1e-9``
        relative slack, which is clipped).
        """
        return self._sample(s, wrap=True)

    def _sample(self, s, wrap: bool = True) -> np.ndarray:
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        L = self.length
        tol = 1e-9 * max(1.0, L)
        if s.size and (not np.all(np.isfinite(s)) or s.min() < -tol or s.max() > L + tol):
            raise ValueError(f"arc lengths must be finite and in [0, {L}]")
        s = np.clip(s, 0.0, L)
        idx = np.searchsorted(self._bounds, s, side="right")
        origin = self._starts[idx]
        local = s - np.concatenate(([0.0], self._bounds))[idx]
        x, y, th = _advance(origin[:, 0], origin[:, 1], origin[:, 2], self._kappa[idx], local)
        out = np.stack([x, y, th], axis=1)
        if wrap:
            out[:, 2] = wrap_angle(out[:, 2])
        return out


def _as_config(q, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.size != 3:
        raise ValueError(f"{name} must be a configuration (x, y, theta), got shape {q.shape}")
    q = q.reshape(3).copy()
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be finite, got {q}")
    return q


def _candidates(x1: float, y1: float, th0: float, th1: float):
    """All feasible words in the unit-radius frame with the start at the origin.

    Yields ``(word, (a, b, c))`` with normalised segment lengths (angles for arcs), in the
    order LSL, LRL, RSR, RLR, LSR, RSL.  Each right-handed word is the mirror image of its
    left-handed one: the same construction with every angle taken with the opposite sign.
    """
    s0, c0, s1, c1 = math.sin(th0), math.cos(th0), math.sin(th1), math.cos(th1)
    # turning-circle centres: left = p + (-sin, cos), right = p + (sin, -cos)
    l0x, l0y, r0x, r0y = -s0, c0, s0, -c0
    l1x, l1y, r1x, r1y = x1 - s1, y1 + c1, x1 + s1, y1 - c1
    yield from _same_side(("LSL", "LRL"), 1.0, l0x, l0y, l1x, l1y, th0, th1)
    yield from _same_side(("RSR", "RLR"), -1.0, r0x, r0y, r1x, r1y, th0, th1)
    # LSR: inner tangent from the start's left circle to the goal's right circle;
    # centre offset in the tangent frame is (l, -2); RSL: right to left, offset (l, +2)
    yield from _inner("LSR", 1.0, l0x, l0y, r1x, r1y, th0, th1)
    yield from _inner("RSL", -1.0, r0x, r0y, l1x, l1y, th0, th1)


def _same_side(words: tuple[str, str], sgn: float, ax: float, ay: float, bx: float, by: float,
               th0: float, th1: float):
    """The outer-tangent word (``LSL`` / ``RSR``) and the middle-circle words (``LRL`` /
    ``RLR``) between the start's circle centred at ``(ax, ay)`` and the goal's at
    ``(bx, by)``, both turning to the left (``sgn = 1``) or both to the right (``-1``)."""
    straight, middle = words
    vx, vy = bx - ax, by - ay
    D = math.hypot(vx, vy)
    psi = math.atan2(vy, vx)
    seg = (_mod2pi(sgn * (psi - th0)), D, _mod2pi(sgn * (th1 - psi)))
    if D < _CENTRE_EPS:  # (nearly) concentric: the tangent direction is arbitrary
        alt = (0.0, D, _mod2pi(sgn * (th1 - th0)))
        if alt[0] + alt[2] < seg[0] + seg[2]:
            seg = alt
    yield straight, seg
    # middle circle (turning the other way) at distance 2 from both centres
    if D <= 4.0 + _EXIST_EPS:
        phi = math.atan2(vy, vx) if D > 0.0 else 0.0
        g = math.acos(min(1.0, D / 4.0))
        for sg in (g, -g):
            a = phi + sg
            mx, my = ax + 2.0 * math.cos(a), ay + 2.0 * math.sin(a)
            h1 = a + sgn * _HALF_PI
            h2 = math.atan2(my - by, mx - bx) + sgn * _HALF_PI
            yield middle, (_mod2pi(sgn * (h1 - th0)), _mod2pi(sgn * (h1 - h2)),
                           _mod2pi(sgn * (th1 - h2)))


def _inner(word: str, sgn: float, ax: float, ay: float, bx: float, by: float, th0: float,
           th1: float):
    """The inner-tangent word (``LSR`` for ``sgn = 1``, ``RSL`` for ``-1``) from the start's
    circle centred at ``(ax, ay)`` to the goal's at ``(bx, by)``, if the circles are apart."""
    vx, vy = bx - ax, by - ay
    l2 = vx * vx + vy * vy - 4.0
    if l2 >= -_EXIST_EPS:
        ls = math.sqrt(max(l2, 0.0))
        psi = math.atan2(vy, vx) + sgn * math.atan2(2.0, ls)
        yield word, (_mod2pi(sgn * (psi - th0)), ls, _mod2pi(sgn * (psi - th1)))


def dubins_path(q0, q1, turning_radius: float) -> DubinsPath:
    """The shortest Dubins path from ``q0`` to ``q1`` (each ``(x, y, theta)``).

    Parameters
    ----------
    q0, q1 : array-like of 3 floats
        Start and goal configurations; headings may be any real angle.
    turning_radius : float
        Minimum turning radius ``r > 0``.

    Returns
    -------
    DubinsPath
        ``length == 0`` (word ``"LSL"`` with zero segments) when ``q0 == q1``.  Ties between
        words are broken in the order of :data:`WORDS` candidates as generated.
    """
    q0 = _as_config(q0, "q0")
    q1 = _as_config(q1, "q1")
    try:
        r = float(turning_radius)
    except (TypeError, ValueError):
        raise ValueError(f"turning_radius must be a positive number, got {turning_radius!r}") \
            from None
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"turning_radius must be a positive finite number, got {r!r}")
    x1 = (q1[0] - q0[0]) / r
    y1 = (q1[1] - q0[1]) / r
    dth = float(wrap_angle(q1[2] - q0[2]))
    d = math.hypot(x1, y1)
    if d < _SAME_EPS and abs(dth) < _SAME_EPS:
        # coincident up to rounding: a (possibly empty) straight step, not a full loop
        return DubinsPath(start=q0, goal=q1, turning_radius=r, word="LSL",
                          segments=np.array([0.0, r * d, 0.0]))
    best_word, best, best_len = "LSL", (0.0, 0.0, 0.0), math.inf
    for word, seg in _candidates(x1, y1, float(q0[2]), float(q1[2])):
        total = seg[0] + seg[1] + seg[2]
        if total < best_len:
            best_word, best, best_len = word, seg, total
    return DubinsPath(start=q0, goal=q1, turning_radius=r, word=best_word,
                      segments=r * np.asarray(best, dtype=float))



class DubinsSteering:
    """Connect backend for the Dubins car: shortest Dubins path + TV-LQR gains.

    Parameters
    ----------
    model : DubinsModel, optional
        The vehicle; its ``dt`` and ``turning_radius`` are used.  Built from
        ``turning_radius`` / ``dt`` (defaults 1.0 / 0.1) when omitted.
    turning_radius, dt : float, optional
        Only without ``model`` (or equal to the model's values).
    Q, R : weights of the feedback design, default ``2 I_3`` and ``1`` (paper).
        A scalar, a diagonal (1-D) or a full matrix.
    gains : str
        ``"tvlqr"`` (finite-horizon time-varying LQR along each edge, the only option:
        the linearisation has an uncontrollable along-track mode, so no steady-state LQR).
    Qf : terminal weight of the TV-LQR, default ``Q``.

    ``connect(x_a, x_b)`` discretises the shortest path at unit speed: ``T = ceil(L / dt)``
    steps at arc lengths ``s_k = min(k dt, L)`` (the last step shorter; a last step shorter
    than ``1e-9 dt`` is merged into the previous one), nominal controls the mean turning
    rate of each step, ``states[0] == x_a`` and ``states[-1] == x_b`` exactly (headings
    wrapped to ``[-pi, pi)``), ``cost = L``, and per-step noise inputs
    ``G_k = sqrt(dt_k) diag(process_std)`` (:meth:`DubinsModel.noise_input`).
    """

    name = "dubins"
    capabilities = frozenset({Capability.NONLINEAR, Capability.EXACT,
                              Capability.TIME_VARYING_GAINS})
    params = (
        Param("turning_radius", "float", None, "minimum turning radius (must equal the "
              "model's)", gt=0, derived="the model's"),
        Param("dt", "float", None, "time step (must equal the model's)", gt=0,
              derived="the model's"),
        Param("gains", "str", "tvlqr", "feedback design", choices=("tvlqr",)),
        Param("Qf", "matrix", None, "terminal weight of the TV-LQR", derived="Q"),
    )

    def __init__(self, model: DubinsModel | None = None, turning_radius: float | None = None,
                 dt: float | None = None, Q=None, R=None, gains: str = "tvlqr", Qf=None):
        if model is not None:
            if not isinstance(model, DubinsModel):
                raise SteeringError(f"model must be a DubinsModel, got {type(model).__name__}")
            for label, given, own in (("turning_radius", turning_radius, model.turning_radius),
                                      ("dt", dt, model.dt)):
                if given is not None and not math.isclose(float(given), own, rel_tol=1e-12):
                    raise SteeringError(
                        f"{label}={given} conflicts with the model's {label}={own}")
        else:
            try:
                model = DubinsModel(dt=0.1 if dt is None else dt,
                                    turning_radius=1.0 if turning_radius is None
                                    else turning_radius)
            except ValueError as exc:
                raise SteeringError(str(exc)) from None
        if gains != "tvlqr":
            raise SteeringError(
                f"gains={gains!r} is not supported by the Dubins backend; use 'tvlqr' (the "
                "linearised Dubins error dynamics have an uncontrollable along-track mode, "
                "so there is no steady-state LQR gain)")
        self.model = model
        self.turning_radius = model.turning_radius
        self.dt = model.dt
        self.gains = gains
        self.Q = weight_matrix(2.0 if Q is None else Q, model.n, "Q", definite=False)
        self.R = weight_matrix(1.0 if R is None else R, model.m, "R", definite=True)
        self.Qf = None if Qf is None else weight_matrix(Qf, model.n, "Qf", definite=False)

    def __repr__(self) -> str:
        return (f"DubinsSteering(turning_radius={self.turning_radius}, dt={self.dt}, "
                f"gains={self.gains!r})")

    def path(self, x_a, x_b) -> DubinsPath:
        """The shortest Dubins path between two states (geometry only)."""
        return dubins_path(x_a, x_b, self.turning_radius)

    def distance(self, x_a, x_b) -> float:
        """Length of the shortest Dubins path (the edge cost)."""
        return dubins_path(x_a, x_b, self.turning_radius).length

    def connect(self, x_a, x_b) -> Edge | ConnectFailure:
        """Nominal Dubins edge from ``x_a`` to ``x_b`` with TV-LQR gains, or a failure."""
        x_a = np.asarray(x_a, dtype=float)
        x_b = np.asarray(x_b, dtype=float)
        if x_a.size != 3 or x_b.size != 3:
            raise SteeringError(
                f"states must have 3 entries (x, y, theta), got shapes {x_a.shape}, {x_b.shape}")
        x_a = x_a.reshape(3)
        x_b = x_b.reshape(3)
        if not (np.all(np.isfinite(x_a)) and np.all(np.isfinite(x_b))):
            return ConnectFailure("non_finite", "x_a or x_b has a non-finite entry")
        path = dubins_path(x_a, x_b, self.turning_radius)
        L = path.length
        if not L > 0.0:
            return ConnectFailure("zero_length", "x_a and x_b coincide")
        dt = self.dt
        T = max(1, math.ceil(L / dt))
        if T > 1 and L - (T - 1) * dt < 1e-9 * dt:
            T -= 1
        s = np.minimum(np.arange(T + 1) * dt, L)
        s[-1] = L
        raw = path._sample(s, wrap=False)  # unwrapped heading: exact turning per step
        dts = np.full(T, dt)
        dts[-1] = L - s[T - 1]
        controls = (np.diff(raw[:, 2]) / dts)[:, None]
        states = raw
        states[:, 2] = wrap_angle(states[:, 2])
        states[0] = x_a
        states[-1] = x_b
        states[[0, -1], 2] = wrap_angle(states[[0, -1], 2])
        A, B = self.model.linearize(states[:-1], controls, dts)
        K = tv_lqr(A, B, self.Q, self.R, self.Qf)
        # the process noise of each step scales with its duration (the last is shorter)
        G = self.model.noise_input(dts)
        return Edge(states=states, controls=controls, gains=K, cost=L, A=A, B=B, G=G,
                    dts=dts, info={"word": path.word, "segments": path.segments.copy(),
                                   "length": L})
