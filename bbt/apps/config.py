"""Problem files: TOML, validated into a :class:`bbt.base.problem.Problem` (what to plan)
and a :class:`bbt.base.method.Method` (how).

The tables that describe *what* is planned (``[model]``'s type, ``[noise]``,
``[sensing]``, ``[environment]``, ``[sampling]``, ``[start]``, ``[goal]``,
``[chance] delta``) have a fixed schema; the tables that choose *how* (``[model]``'s
parameters, ``[planner]``, ``[steering]``, ``[chance]``'s evaluator) are checked against
the declared parameters of the registered plugins (:mod:`bbt.base.registry`), so a new
plugin's settings are file keys at once.  Unknown keys are errors that name the closest
valid key.  Every error is a :class:`ConfigError` whose message names the file and the
field, e.g. ``env.toml: start.cov: must be symmetric``.  See the README for the format.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from bbt.base.errors import BBTError, ConfigError, ModelError, ProblemError, SteeringError
from bbt.base.method import Method
from bbt.base.params import validate
from bbt.base.problem import Goal, Problem, a_matrix
from bbt.base.registry import CHANCE, MODELS, PLANNERS, SENSORS, STEERING
from bbt.engine.goal import goal_constraint

__all__ = ["ConfigError", "load_problem", "problem_from_dict", "parse_toml", "apply_overrides"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Number = Annotated[float, Field(allow_inf_nan=False)]
Vector = list[Number]
Matrix = list[list[Number]]


class Shape(_Strict):
    box: list[Number] | None = None
    polygon: list[list[Number]] | None = None
    polyhedron: list[list[Number]] | None = None     # 3-D: vertices of a convex polyhedron

    @field_validator("box")
    @classmethod
    def _box(cls, v):
        if v is not None and len(v) == 6:
            if not all(v[i] < v[i + 3] for i in range(3)):
                raise ValueError("box must be [xmin, ymin, zmin, xmax, ymax, zmax] with "
                                 "min < max on every axis")
            return v
        if v is not None and (len(v) != 4 or not (v[0] < v[2] and v[1] < v[3])):
            raise ValueError("box must be [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax"
                             " (or [xmin, ymin, zmin, xmax, ymax, zmax] in 3-D)")
        return v

    @field_validator("polyhedron")
    @classmethod
    def _polyhedron(cls, v):
        if v is not None and (len(v) < 4 or any(len(p) != 3 for p in v)):
            raise ValueError("polyhedron must be a list of at least 4 [x, y, z] vertices")
        return v

    def geometry3d(self, where: str):
        """The 3-D shape (:class:`bbt.engine.environment3d.Polyhedron`): a 6-number box or
        the convex hull of ``polyhedron`` vertices."""
        from bbt.engine.environment import EnvironmentSpecError
        from bbt.engine.environment3d import box3, polyhedron

        given = [k for k in ("box", "polygon", "polyhedron") if getattr(self, k) is not None]
        if len(given) != 1 or given[0] == "polygon":
            raise ProblemError(where, "in a 3-D workspace give exactly one of box = [xmin, "
                                      "ymin, zmin, xmax, ymax, zmax] or polyhedron = "
                                      "[[x, y, z], ...]")
        if self.box is not None and len(self.box) != 6:
            raise ProblemError(where + ".box", "a 3-D box needs 6 numbers [xmin, ymin, zmin, "
                                               "xmax, ymax, zmax]")
        try:
            return box3(*self.box) if self.box is not None else polyhedron(self.polyhedron)
        except EnvironmentSpecError as exc:
            raise ProblemError(where, str(exc)) from None

    @field_validator("polygon")
    @classmethod
    def _poly(cls, v):
        if v is not None and (len(v) < 3 or any(len(p) != 2 for p in v)):
            raise ValueError("polygon must be a list of at least 3 [x, y] points")
        return v

    def geometry(self, where: str):
        from bbt.engine.environment import box, polygon

        if self.polyhedron is not None:
            raise ProblemError(where, "polyhedron needs a 3-D workspace (bounds with 3 rows)")
        if (self.box is None) == (self.polygon is None):
            raise ProblemError(where, "give exactly one of box = [...] or polygon = [[x, y], ...]")
        if self.box is not None:
            if len(self.box) != 4:
                raise ProblemError(where + ".box", "a 2-D box needs 4 numbers [xmin, ymin, "
                                                   "xmax, ymax]")
            return box(*self.box)
        g = polygon(self.polygon)
        if not g.is_valid or g.area <= 0:
            raise ProblemError(where, "polygon is self-intersecting or has zero area")
        return g


Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegVector = list[Annotated[float, Field(ge=0, allow_inf_nan=False)]]


def _std_or_var(where: str, std, var, default=None):
    """One of a standard deviation ``std`` and a variance ``var`` (both may not be given):
    the standard deviation, ``sqrt(var)`` for a variance."""
    if std is not None and var is not None:
        raise ProblemError(where, "give exactly one of noise_std (a standard deviation) and "
                                  "noise_var (a variance), not both")
    if var is not None:
        return float(np.sqrt(var))
    if std is None and default is None:
        raise ProblemError(where, "needs noise_std (a standard deviation) or noise_var (a "
                                  "variance)")
    return float(default if std is None else std)


class Region(Shape):
    noise_std: Positive | None = None          # standard deviation of the sensing noise
    noise_var: Positive | None = None          # or its variance (noise_std ** 2)


class ModelCfg(_Strict):
    """``[model]``: ``type`` names a registered model; the other keys are its declared
    parameters (checked against the registry, see ``bbt plugins``)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    type: str


class NoiseCfg(_Strict):
    """Process noise ``G = sqrt(dt) diag(process_std)``: standard deviations per state per
    sqrt(second), or ``process_var``, the variances per state per second
    (``process_std ** 2``, the diagonal of the continuous-time noise intensity)."""

    process_std: NonNegVector | None = None
    process_var: NonNegVector | None = None


class SensingCfg(_Strict):
    """``[sensing]``: ``type`` names a registered sensor (default ``gps_regions``, the
    information regions); the other keys are its parameters (``bbt plugins sensor``)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    type: str = "gps_regions"
    # default 1.0; a standard deviation (a table or list of expressions for the sensors
    # that declare noise_std: landmarks, symbolic)
    noise_std: Positive | dict[str, str | Number] | list[str | Number] | None = None
    noise_var: Positive | None = None          # or its variance
    margin_sigma: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1.0
    regions: list[Region] = []


class EnvironmentCfg(_Strict):
    bounds: Matrix
    obstacles: list[Shape] = []

    @field_validator("bounds")
    @classmethod
    def _bounds(cls, v):
        if len(v) not in (2, 3) or any(len(r) != 2 or not r[0] < r[1] for r in v):
            raise ValueError("bounds must be [[xmin, xmax], [ymin, ymax]] (or, in 3-D, "
                             "[[xmin, xmax], [ymin, ymax], [zmin, zmax]]) with min < max")
        return v


class SamplingCfg(_Strict):
    low: Vector
    high: Vector


class StartCfg(_Strict):
    state: Vector
    cov: Vector | Matrix
    est_cov: Vector | Matrix | None = None


class GoalCfg(_Strict):
    state: Vector
    region: Shape | None = None
    probability: Number | None = None
    max_cov: Vector | Matrix | None = None

    @field_validator("region", mode="before")
    @classmethod
    def _region_shorthand(cls, v):
        """``region = [xmin, ymin, xmax, ymax]`` (or 6 numbers in 3-D) is a box and
        ``region = [[x, y], ...]`` a polygon, as ``{box = ...}`` / ``{polygon = ...}``."""
        if isinstance(v, list) and v:
            if all(isinstance(a, int | float) for a in v):
                return {"box": v}
            if all(isinstance(a, list) for a in v):
                return {"polyhedron" if all(len(a) == 3 for a in v) else "polygon": v}
        return v


class ChanceCfg(_Strict):
    """``[chance]``: ``delta`` (what) and the evaluator (how): ``method`` names a registered
    chance evaluator, the other keys are its parameters."""

    model_config = ConfigDict(extra="allow", frozen=True)
    delta: Number
    method: str = "monte_carlo"


class SteeringCfg(_Strict):
    """``[steering]``: ``backend`` names a registered backend, the other keys are its
    parameters."""

    model_config = ConfigDict(extra="allow", frozen=True)
    backend: str = "closed_form"


class ControllerCfg(_Strict):
    Q: Vector | Matrix | None = None
    R: Vector | Matrix | None = None


class PlannerCfg(_Strict):
    """``[planner]``: ``name`` names a registered planner; the budgets; and the parameters
    of any registered planner (each planner takes those it declares)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    name: str = "bbt"
    max_samples: Annotated[int, Field(ge=0)] | None = None
    time_limit: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    stop: Literal["first", "time", "exhaust"] = "first"


class RobotCfg(_Strict):
    """``[robot]``: the robot's size (a disc of ``radius``; the planner works in the
    configuration space of its centre, see :meth:`Environment.for_robot_radius`), or a
    polygon ``footprint`` in the body frame rotated by the ``heading`` state (default: the
    model's first angle; see :mod:`bbt.engine.footprint`)."""

    radius: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    footprint: Matrix | None = None
    heading: str | None = None


class ProblemCfg(_Strict):
    name: str = "problem"
    robot: RobotCfg = RobotCfg()
    model: ModelCfg
    noise: NoiseCfg = NoiseCfg()
    sensing: SensingCfg = SensingCfg()
    environment: EnvironmentCfg
    sampling: SamplingCfg | None = None
    start: StartCfg
    goal: GoalCfg
    chance: ChanceCfg
    steering: SteeringCfg = SteeringCfg()
    controller: ControllerCfg = ControllerCfg()
    planner: PlannerCfg = PlannerCfg()


# ------------------------------------------------------------------------------------------
def _matrix(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        if a.shape != (n,):
            raise ProblemError(name, f"expected {n} diagonal entries or {a_matrix(n)} matrix, "
                                     f"got {a.size} numbers")
        return np.diag(a)
    if a.shape != (n, n):
        raise ProblemError(name, f"expected {a_matrix(n)} matrix, got shape {a.shape}")
    return a


def _fmt_loc(loc) -> str:
    """``start.cov[2]``; pydantic's names of union members (``list[float]``) are dropped."""
    out = ""
    for part in loc:
        if isinstance(part, str) and not part.isidentifier():
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _plugin_params(registry, name: str, values: dict, where: str, fixed=(),
                   lenient: bool = False) -> dict:
    """Validate a plugin table.  A key that another plugin of the kind declares is named
    so -- or, with ``lenient`` (chance evaluators: harmless), left for that plugin."""
    own = registry.params(name)
    for key in list(values):
        if key not in own:
            others = [n for n in registry.names() if key in registry.params(n)]
            if others and lenient:
                del values[key]
            elif others:
                kind = {"model": "type", "steering": "backend", "chance": "method",
                        "sensing": "type"}[where]
                which = " | ".join(f'"{o}"' for o in others)
                raise ProblemError(f"{where}.{key}", f"only for {kind} = {which}, not {name!r}")
    try:
        return validate(own, values, where=where, fill_defaults=False, suggest=fixed)
    except BBTError as exc:
        field, _, msg = str(exc).partition(": ")
        raise ProblemError(field, msg) from None


def _build_model(cfg: ProblemCfg):
    """``[model]`` and ``[noise]``: the registered model ``type`` built from its parameters."""
    mt = cfg.model.type
    if mt not in MODELS:
        _unknown("model.type", mt, MODELS)
    values = dict(cfg.model.model_extra or {})
    ps, pv = cfg.noise.process_std, cfg.noise.process_var
    noise_key = "noise.process_var" if pv is not None else "noise.process_std"
    if ps is not None and pv is not None:
        raise ProblemError("noise", "give exactly one of process_std (standard deviations "
                                    "per sqrt(second)) and process_var (variances per "
                                    "second), not both")
    if pv is not None:
        ps = [float(np.sqrt(v)) for v in pv]
    for key in ("process_std", "process_var"):
        if key in values:
            raise ProblemError(f"model.{key}", f"set it as noise.{key}")
    params = _plugin_params(MODELS, mt, values, "model", fixed=("type",))
    params = {**{k: p.default for k, p in MODELS.params(mt).items()}, **params}
    if ps is not None:
        params["process_std"] = list(ps)
    elif mt == "symbolic":
        n = len(params.get("states") or ())
        raise ProblemError("noise.process_std",
                           f'required for type = "symbolic" ({n} values, one per state; or '
                           f'noise.process_var, the variances)')
    try:
        return MODELS.get(mt)(**params)
    except ModelError as exc:
        if exc.field.startswith("process_std"):
            raise ProblemError(noise_key + exc.field[len("process_std"):],
                               exc.message) from None
        raise ProblemError("model." + exc.field, exc.message) from None


def _unknown(field: str, name: str, registry) -> None:
    near = difflib.get_close_matches(str(name), registry.names(), n=1)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    raise ProblemError(field, f"unknown {registry.kind} {name!r}{hint} (available: "
                              f"{', '.join(registry.names())})")


def _method(cfg: ProblemCfg, n: int, m: int) -> Method:
    """The *how* tables as a :class:`Method`."""
    pc, sc, cc = cfg.planner, cfg.steering, cfg.chance
    for field, name, reg in (("planner.name", pc.name, PLANNERS),
                             ("steering.backend", sc.backend, STEERING),
                             ("chance.method", cc.method, CHANCE)):
        if name not in reg:
            _unknown(field, name, reg)
    planner_params = dict(pc.model_extra or {})
    try:
        planner_params = validate(PLANNERS.all_params(), planner_params, where="planner",
                                  fill_defaults=False,
                                  suggest=("name", "stop", "time_limit", "max_samples"))
    except BBTError as exc:
        field, _, msg = str(exc).partition(": ")
        raise ProblemError(field, msg) from None
    mw = planner_params.get("metric_weights")
    if mw is not None and len(mw) != n:
        raise ProblemError("planner.metric_weights", f"expected {n} weights")
    steering_params = _plugin_params(STEERING, sc.backend, dict(sc.model_extra or {}),
                                     "steering", fixed=("backend",))
    chance_params = _plugin_params(CHANCE, cc.method, dict(cc.model_extra or {}), "chance",
                                   fixed=("delta", "method"), lenient=True)
    Q = _matrix("controller.Q", cfg.controller.Q, n) if cfg.controller.Q is not None else None
    R = _matrix("controller.R", cfg.controller.R, m) if cfg.controller.R is not None else None
    try:
        return Method(planner=pc.name, planner_params=planner_params, steering=sc.backend,
                      steering_params=steering_params, chance=cc.method,
                      chance_params=chance_params, Q=Q, R=R, stop=pc.stop,
                      time_limit=pc.time_limit, max_samples=pc.max_samples)
    except BBTError as exc:
        field, _, msg = str(exc).partition(": ")
        raise ProblemError(field if "." in field else "planner", msg) from None


_SENSING_KEYS = ("type", "noise_std", "noise_var", "margin_sigma", "regions")


def _build_sensor(cfg: ProblemCfg, model):
    """``[sensing]``: the registered sensor ``type`` built for the model (None for the
    default ``gps_regions``, which the engine handles as before) and the noise standard
    deviation outside the information regions."""
    sc = cfg.sensing
    st = sc.type
    if st not in SENSORS:
        _unknown("sensing.type", st, SENSORS)
    st = SENSORS.normalise(st)
    own = SENSORS.params(st)
    values = dict(sc.model_extra or {})
    numeric = not isinstance(sc.noise_std, dict | list)
    if "noise_std" in own:
        if sc.noise_var is not None:
            raise ProblemError("sensing.noise_var", f"not for type = {st!r} (give noise_std)")
        if sc.noise_std is not None:
            values["noise_std"] = sc.noise_std
        default_std = 1.0
    else:
        if not numeric:
            raise ProblemError("sensing.noise_std", f"expected a number for type = {st!r}, "
                                                    f"got {sc.noise_std!r}")
        default_std = _std_or_var("sensing", sc.noise_std, sc.noise_var, 1.0)
    if st != "gps_regions" and sc.regions:
        raise ProblemError("sensing.regions", f'only for type = "gps_regions", not {st!r}')
    declared_somewhere = {k for nm in SENSORS.names() for k in SENSORS.params(nm)}
    for key in values:
        if key not in own and key not in declared_somewhere:
            common = ("type", "margin_sigma", *(() if "noise_std" in own else
                                                 ("noise_std", "noise_var")),
                      *(("regions",) if st == "gps_regions" else ()))
            valid = [*common, *own]
            near = difflib.get_close_matches(key, valid, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ProblemError(f"sensing.{key}", f"unknown key {key!r}{hint} (keys for "
                                                 f"type = {st!r}: {', '.join(valid)})")
    params = _plugin_params(SENSORS, st, values, "sensing", fixed=_SENSING_KEYS)
    for key, p in own.items():
        if p.required and key not in params:
            raise ProblemError(f"sensing.{key}", f"required for type = {st!r} ({p.doc})")
    if "noise_std" not in own:
        params["noise_std"] = default_std
    if st == "gps_regions":
        return None, default_std
    try:
        return SENSORS.get(st)(model, **params), default_std
    except ModelError as exc:
        raise ProblemError("sensing." + exc.field, exc.message) from None


def _sampling_box(cfg: ProblemCfg, model) -> tuple[np.ndarray, np.ndarray]:
    """``[sampling]`` as written, or when the file has none the box it would most often
    write: the position coordinates over the environment's bounds, angles over
    ``[-pi, pi]``, and every other state (velocities, speeds) between its start and goal
    values (rest states for a double integrator that starts and ends at rest)."""
    if cfg.sampling is not None:
        return (np.asarray(cfg.sampling.low, float), np.asarray(cfg.sampling.high, float))
    n = model.n
    x0 = np.asarray(cfg.start.state, float)
    xg = np.asarray(cfg.goal.state, float)
    if x0.shape != (n,) or xg.shape != (n,):
        where = "start.state" if x0.shape != (n,) else "goal.state"
        raise ProblemError(where, f"expected {n} values (one per state), got "
                                  f"{(x0 if x0.shape != (n,) else xg).size}")
    low, high = np.minimum(x0, xg), np.maximum(x0, xg)
    for i, (lo, hi) in zip(model.position, cfg.environment.bounds, strict=True):
        low[i], high[i] = lo, hi
    for i in model.angle_indices:
        low[i], high[i] = -np.pi, np.pi
    return low, high


def _build(cfg: ProblemCfg, source: str) -> tuple[Problem, Method]:
    from bbt.engine.environment import Environment

    model = _build_model(cfg)
    n, m = model.n, model.m
    space3d = len(cfg.environment.bounds) == 3
    if space3d:
        from bbt.engine.environment3d import Environment3D as Environment  # noqa: F811
    if len(model.position) != len(cfg.environment.bounds):
        raise ProblemError("environment.bounds",
                           f"{len(cfg.environment.bounds)} rows, but the model's position has "
                           f"{len(model.position)} coordinates (a 3-D workspace needs e.g. "
                           "model.dims = 3, or position = [\"x\", \"y\", \"z\"])")
    shape = (lambda s, where: s.geometry3d(where)) if space3d else (
        lambda s, where: s.geometry(where))
    obstacles = [shape(o, f"environment.obstacles[{i}]")
                 for i, o in enumerate(cfg.environment.obstacles)]
    regions = [(shape(r, f"sensing.regions[{i}]"),
                _std_or_var(f"sensing.regions[{i}]", r.noise_std, r.noise_var))
               for i, r in enumerate(cfg.sensing.regions)]
    sensor, default_std = _build_sensor(cfg, model)
    try:
        env = Environment(cfg.environment.bounds, obstacles, regions,
                          default_noise_std=default_std)
    except ValueError as exc:
        raise ProblemError("environment", str(exc)) from None
    if cfg.robot.radius > 0:
        if len(model.position) not in (2, 3):
            raise ProblemError("robot.radius", "a footprint needs a 2-D workspace")
        try:
            env = env.for_robot_radius(cfg.robot.radius)
        except ValueError as exc:
            raise ProblemError("robot.radius", str(exc)) from None
    env = _robot_footprint(cfg.robot, model, env)
    P0 = _matrix("start.cov", cfg.start.cov, n)
    Pt0 = _matrix("start.est_cov", cfg.start.est_cov, n) if cfg.start.est_cov is not None else P0
    method = _method(cfg, n, m)
    low, high = _sampling_box(cfg, model)
    problem = Problem(
        name=cfg.name, model=model, environment=env, x0=np.asarray(cfg.start.state, float),
        P0=P0, Pt0=Pt0, goal=Goal(
            state=np.asarray(cfg.goal.state, float),
            region=shape(cfg.goal.region, "goal.region") if cfg.goal.region else None,
            probability=cfg.goal.probability,
            max_cov=(_matrix("goal.max_cov", cfg.goal.max_cov, n)
                     if cfg.goal.max_cov is not None else None)),
        delta=cfg.chance.delta, sample_low=low, sample_high=high,
        sensing_margin=cfg.sensing.margin_sigma, source=source, sensor=sensor,
    )
    method.weights(problem)                 # controller.Q / R: symmetric PSD / PD
    try:
        method.make_chance(problem)
    except BBTError as exc:
        raise ProblemError("chance", str(exc)) from None
    goal_constraint(problem, method)
    # Build the steering backend once to validate its options against the model now.
    try:
        method.make_steering(problem)
    except SteeringError as exc:
        raise ProblemError("steering", str(exc)) from None
    return problem, method


def _robot_footprint(robot: RobotCfg, model, env):
    """``[robot] footprint`` and ``heading``: the map of a polygonal robot
    (:class:`bbt.engine.footprint.FootprintEnvironment`), or ``env`` unchanged."""
    if robot.footprint is None:
        if robot.heading is not None:
            raise ProblemError("robot.heading", "only with robot.footprint (a disc has no "
                                                "heading)")
        return env
    from bbt.engine.footprint import Footprint, FootprintEnvironment

    if robot.radius > 0:
        raise ProblemError("robot", "give one of radius (a disc) and footprint (a polygon), "
                                    "not both")
    if len(model.position) != 2:
        raise ProblemError("robot.footprint", "a polygon footprint needs a 2-D workspace "
                                              f"(the model's position has "
                                              f"{len(model.position)} coordinates)")
    names = list(getattr(model, "state_names", ()) or ())
    if robot.heading is not None:
        if robot.heading not in names:
            raise ProblemError("robot.heading", f"unknown state {robot.heading!r} (the "
                                                f"model's states: {', '.join(names)})")
        heading = names.index(robot.heading)
        if heading in model.position:
            raise ProblemError("robot.heading", f"{robot.heading!r} is a position "
                                                "coordinate, not a heading")
    elif model.angle_indices:
        heading = int(model.angle_indices[0])
    else:
        raise ProblemError("robot.heading", "the model has no angle to rotate the footprint "
                                            "by: name its heading state (robot.heading = "
                                            '"th"), or use robot.radius')
    try:
        fp = Footprint(robot.footprint, heading)
        return FootprintEnvironment.from_workspace(env, fp)
    except ValueError as exc:
        raise ProblemError("robot.footprint", str(exc)) from None


def _field_names(loc) -> list[str]:
    """The keys valid at ``loc`` of a problem document (for "did you mean")."""
    model = ProblemCfg
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            return []
        ann = field.annotation
        nxt = None
        for cand in (ann, *getattr(ann, "__args__", ())):
            for c in (cand, *getattr(cand, "__args__", ())):
                if isinstance(c, type) and issubclass(c, BaseModel):
                    nxt = c
        if nxt is None:
            return []
        model = nxt
    return list(model.model_fields)


def _pydantic_message(err: dict, errors: list[dict] = ()) -> str:
    kind = err["type"]
    key = err["loc"][-1] if err["loc"] else ""
    if kind == "extra_forbidden":
        near = difflib.get_close_matches(str(key), _field_names(err["loc"]), n=1)
        return f"unknown key {key!r}" + (f"; did you mean {near[0]!r}?" if near else "")
    if kind == "missing":
        return "required key is missing"
    msg = err["msg"]
    if kind.startswith("list_type") or "list[" in msg or kind == "union_tag_invalid" or (
            "valid list" in msg):
        where = _fmt_loc(err["loc"])
        # a Vector | Matrix field reports one error per member of the union
        matrix = any(_fmt_loc(e["loc"]) == where and "list[list[" in "".join(
            str(p) for p in e["loc"]) for e in errors)
        syntax = ("a TOML list: [a, b, ...] (the diagonal) or [[a, b], [c, d]] (a matrix)"
                  if matrix else "a TOML list of numbers, e.g. [0.1, 0.2]")
        got = err.get("input")
        example = f"[{got}]" if isinstance(got, str) and "," in got else "[0.1,0.2]"
        if isinstance(got, int | float) and not isinstance(got, bool):
            example = f"[{got}]"
        return (f"expected {syntax}, got {got!r} (on the command line: "
                f"--set '{where}={example}')")
    return msg


def _typo_of(data: dict, err: dict) -> str | None:
    """For a missing key, the unknown key next to it that looks like a typo of it
    (in tables that also take plugin parameters, the typo itself is no error)."""
    node = data
    for part in err["loc"][:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return None
    if not isinstance(node, dict):
        return None
    known = set(_field_names(err["loc"]))
    written = [k for k in node if k not in known]
    near = difflib.get_close_matches(str(err["loc"][-1]), written, n=1, cutoff=0.6)
    return near[0] if near else None


def problem_from_dict(data: dict, source: str = "<dict>") -> tuple[Problem, Method]:
    """Validate a parsed problem document into ``(Problem, Method)``; raises
    :class:`ConfigError` naming the source and the field."""
    try:
        cfg = ProblemCfg.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        # a typo shows up as an unknown key *and* a missing one: report the typo
        errors.sort(key=lambda e: e["type"] != "extra_forbidden")
        err = errors[0]
        if err["type"] == "missing" and (typo := _typo_of(data, err)) is not None:
            missing = err["loc"][-1]
            where = _fmt_loc((*err["loc"][:-1], typo))
            raise ConfigError(f"{source}: {where}: unknown key {typo!r}; did you mean "
                              f"{missing!r}? ({_fmt_loc(err['loc'])} is required)") from None
        raise ConfigError(f"{source}: {_fmt_loc(err['loc'])}: "
                          f"{_pydantic_message(err, errors)}") from None
    try:
        return _build(cfg, source)
    except ProblemError as exc:
        raise ConfigError(f"{source}: {exc.field}: {exc.message}") from None


def parse_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None


def apply_overrides(data: dict, overrides: list[str], source: str) -> dict:
    """Apply ``KEY=VALUE`` overrides (VALUE parsed as TOML, else taken as a string)."""
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{source}: --set {key}: {p} is not a table")
        node[parts[-1]] = value
    return data


def load_problem(path: str | Path, overrides: list[str] | None = None):
    """Read, override and validate a problem file: returns ``(Problem, Method)``."""
    data = parse_toml(path)
    if overrides:
        data = apply_overrides(data, overrides, str(path))
    return problem_from_dict(data, source=str(path))
