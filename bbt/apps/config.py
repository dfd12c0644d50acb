"""Problem files: TOML, validated into typed models, then into a :class:`bbt.base.problem.Problem`.

Unknown keys are errors.  Every error is a :class:`ConfigError` (a ``ValueError``) whose
message names the file and the field, e.g. ``env.toml: start.cov: must be symmetric``.
See the README for the full format.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from bbt.base.problem import Goal, Problem, ProblemError

__all__ = ["ConfigError", "load_problem", "problem_from_dict", "parse_toml", "apply_overrides",
           "PlannerConfig"]


class ConfigError(ValueError):
    """A problem file that cannot be used; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Number = Annotated[float, Field(allow_inf_nan=False)]
Vector = list[Number]
Matrix = list[list[Number]]


class Shape(_Strict):
    box: list[Number] | None = None
    polygon: list[list[Number]] | None = None

    @field_validator("box")
    @classmethod
    def _box(cls, v):
        if v is not None and (len(v) != 4 or not (v[0] < v[2] and v[1] < v[3])):
            raise ValueError("box must be [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax")
        return v

    @field_validator("polygon")
    @classmethod
    def _poly(cls, v):
        if v is not None and (len(v) < 3 or any(len(p) != 2 for p in v)):
            raise ValueError("polygon must be a list of at least 3 [x, y] points")
        return v

    def geometry(self, where: str):
        from bbt.engine.environment import box, polygon

        if (self.box is None) == (self.polygon is None):
            raise ProblemError(where, "give exactly one of box = [...] or polygon = [[x, y], ...]")
        if self.box is not None:
            return box(*self.box)
        g = polygon(self.polygon)
        if not g.is_valid or g.area <= 0:
            raise ProblemError(where, "polygon is self-intersecting or has zero area")
        return g


class Region(Shape):
    noise_std: Annotated[float, Field(gt=0, allow_inf_nan=False)]


class ModelCfg(_Strict):
    type: Literal["double_integrator", "single_integrator", "dubins", "symbolic"]
    dt: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.1
    turning_radius: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    dims: Annotated[int, Field(ge=2)] | None = None
    # type = "symbolic" only (bbt.plugins.models.symbolic.SymbolicModel; expressions parsed safely)
    states: list[str] | None = None
    controls: list[str] | None = None
    dynamics: list[str] | None = None
    position: list[str] | None = None
    angles: list[str] | None = None
    params: dict[str, Number] | None = None
    measurement: list[str] | None = None


_SYMBOLIC_KEYS = ("states", "controls", "dynamics", "position", "angles", "params",
                  "measurement")


class NoiseCfg(_Strict):
    process_std: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] | None = None


class SensingCfg(_Strict):
    noise_std: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    margin_sigma: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1.0
    regions: list[Region] = []


class EnvironmentCfg(_Strict):
    bounds: Matrix
    obstacles: list[Shape] = []

    @field_validator("bounds")
    @classmethod
    def _bounds(cls, v):
        if len(v) != 2 or any(len(r) != 2 or not r[0] < r[1] for r in v):
            raise ValueError("bounds must be [[xmin, xmax], [ymin, ymax]] with min < max")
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


class ChanceCfg(_Strict):
    delta: Number
    method: Literal["monte_carlo", "gaussian_bound"] = "monte_carlo"
    samples: Annotated[int, Field(ge=1)] = 1000
    seed: int = 0


class SteeringCfg(_Strict):
    model_config = ConfigDict(extra="allow", frozen=True)
    backend: str = "closed_form"


class ControllerCfg(_Strict):
    Q: Vector | Matrix | None = None
    R: Vector | Matrix | None = None


class PlannerConfig(_Strict):
    """The ``[planner]`` table: planner choice, budgets and tunables."""

    name: Literal["bbt", "rrbt", "informed"] = "bbt"
    batch_size: Annotated[int, Field(ge=1)] = 20
    rounds_per_batch: Annotated[int, Field(ge=1)] = 4
    gamma: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 10.0
    max_radius: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 2.5
    max_neighbors: Annotated[int, Field(ge=1)] = 10
    epsilon: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    chunk: Annotated[int, Field(ge=1)] = 256
    reexpand: bool = False
    order: Literal["partial", "cost"] = "partial"
    metric_weights: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] | None = None
    max_samples: Annotated[int, Field(ge=0)] | None = 1000
    time_limit: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    stop: Literal["first", "time", "exhaust"] = "first"
    informed_sampling: bool = True    # planner "informed" only (bbt.plugins.planners.informed)


class ProblemCfg(_Strict):
    name: str = "problem"
    model: ModelCfg
    noise: NoiseCfg = NoiseCfg()
    sensing: SensingCfg = SensingCfg()
    environment: EnvironmentCfg
    sampling: SamplingCfg
    start: StartCfg
    goal: GoalCfg
    chance: ChanceCfg
    steering: SteeringCfg = SteeringCfg()
    controller: ControllerCfg = ControllerCfg()
    planner: PlannerConfig = PlannerConfig()


# ------------------------------------------------------------------------------------------
def _matrix(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        if a.shape != (n,):
            raise ProblemError(name, f"expected {n} diagonal entries or an {n}x{n} matrix, "
                                     f"got {a.size} numbers")
        return np.diag(a)
    if a.shape != (n, n):
        raise ProblemError(name, f"expected an {n}x{n} matrix, got shape {a.shape}")
    return a


def _fmt_loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _build_model(cfg: ProblemCfg):
    from bbt.plugins.models import double_integrator, single_integrator

    mt = cfg.model.type
    ps = cfg.noise.process_std
    if mt == "symbolic":
        return _build_symbolic(cfg)
    for key in _SYMBOLIC_KEYS:
        if getattr(cfg.model, key) is not None:
            raise ProblemError(f"model.{key}", f'only for type = "symbolic", not {mt!r}')
    if mt == "double_integrator":
        if cfg.model.turning_radius is not None or cfg.model.dims is not None:
            raise ProblemError("model", "double_integrator takes only dt")
        if ps is not None and len(ps) != 4:
            raise ProblemError("noise.process_std",
                               f"double_integrator needs 4 values, got {len(ps)}")
        return double_integrator(cfg.model.dt, tuple(ps) if ps else (0.03, 0.03, 0.02, 0.02))
    if mt == "single_integrator":
        d = cfg.model.dims or (len(ps) if ps else 2)
        if ps is not None and len(ps) != d:
            raise ProblemError("noise.process_std", f"single_integrator with {d} dims needs {d} "
                                                    f"values, got {len(ps)}")
        return single_integrator(cfg.model.dt, tuple(ps) if ps else (0.03,) * d)
    # dubins
    from bbt.plugins.models.dubins import DubinsModel

    if ps is not None and len(ps) != 3:
        raise ProblemError("noise.process_std", f"dubins needs 3 values, got {len(ps)}")
    return DubinsModel(dt=cfg.model.dt, turning_radius=cfg.model.turning_radius or 1.0,
                       process_std=tuple(ps) if ps else (0.02, 0.02, 0.02))


def _build_symbolic(cfg: ProblemCfg):
    """``[model] type = "symbolic"``: a :class:`bbt.plugins.models.symbolic.SymbolicModel`."""
    from bbt.plugins.models.symbolic import ModelError, SymbolicModel

    mc = cfg.model
    for key in ("turning_radius", "dims"):
        if getattr(mc, key) is not None:
            raise ProblemError(f"model.{key}", 'not used by type = "symbolic"')
    for key in ("states", "controls", "dynamics", "position"):
        if getattr(mc, key) is None:
            raise ProblemError(f"model.{key}", 'required for type = "symbolic"')
    n = len(mc.states)
    ps = cfg.noise.process_std
    if ps is None:
        raise ProblemError("noise.process_std",
                           f'required for type = "symbolic" ({n} values, one per state)')
    if len(ps) != n:
        raise ProblemError("noise.process_std",
                           f"the symbolic model has {n} states, got {len(ps)} values")
    try:
        return SymbolicModel(states=mc.states, controls=mc.controls, dynamics=mc.dynamics,
                             dt=mc.dt, position=mc.position, process_std=ps,
                             measurement=mc.measurement, angles=mc.angles or (),
                             params=mc.params)
    except ModelError as exc:
        where = "noise." if exc.field.startswith("process_std") else "model."
        raise ProblemError(where + exc.field, exc.message) from None


def _build(cfg: ProblemCfg, source: str) -> tuple[Problem, PlannerConfig]:
    from bbt.engine.environment import Environment

    model = _build_model(cfg)
    n, m = model.n, model.m
    obstacles = [o.geometry(f"environment.obstacles[{i}]")
                 for i, o in enumerate(cfg.environment.obstacles)]
    regions = [(r.geometry(f"sensing.regions[{i}]"), r.noise_std)
               for i, r in enumerate(cfg.sensing.regions)]
    try:
        env = Environment(cfg.environment.bounds, obstacles, regions,
                          default_noise_std=cfg.sensing.noise_std)
    except ValueError as exc:
        raise ProblemError("environment", str(exc)) from None
    P0 = _matrix("start.cov", cfg.start.cov, n)
    Pt0 = _matrix("start.est_cov", cfg.start.est_cov, n) if cfg.start.est_cov is not None else P0
    Q = _matrix("controller.Q", cfg.controller.Q, n) if cfg.controller.Q is not None else np.eye(n)
    R = _matrix("controller.R", cfg.controller.R, m) if cfg.controller.R is not None else np.eye(m)
    opts = {k: v for k, v in (cfg.steering.model_extra or {}).items()}
    pc = cfg.planner
    if pc.metric_weights is not None and len(pc.metric_weights) != n:
        raise ProblemError("planner.metric_weights", f"expected {n} weights")
    problem = Problem(
        name=cfg.name, model=model, environment=env, x0=np.asarray(cfg.start.state, float),
        P0=P0, Pt0=Pt0, goal=Goal(
            state=np.asarray(cfg.goal.state, float),
            region=cfg.goal.region.geometry("goal.region") if cfg.goal.region else None,
            probability=cfg.goal.probability,
            max_cov=(_matrix("goal.max_cov", cfg.goal.max_cov, n)
                     if cfg.goal.max_cov is not None else None)),
        delta=cfg.chance.delta, sample_low=np.asarray(cfg.sampling.low, float),
        sample_high=np.asarray(cfg.sampling.high, float), Q=Q, R=R,
        sensing_margin=cfg.sensing.margin_sigma, chance_method=cfg.chance.method,
        chance_samples=cfg.chance.samples,
        chance_seed=cfg.chance.seed, steering_backend=cfg.steering.backend,
        steering_options=opts, planner_options=pc.model_dump(), source=source,
    )
    # Build the steering backend once to validate its name and options now.
    import steering

    try:
        problem.make_steering()
    except steering.SteeringError as exc:
        raise ProblemError("steering", str(exc)) from None
    except TypeError as exc:
        raise ProblemError("steering", f"bad option for backend {cfg.steering.backend!r}: "
                                       f"{exc}") from None
    return problem, pc


def problem_from_dict(data: dict, source: str = "<dict>") -> tuple[Problem, PlannerConfig]:
    """Validate a parsed problem document; raises :class:`ConfigError`."""
    try:
        cfg = ProblemCfg.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = _fmt_loc(err["loc"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "required key is missing"
        raise ConfigError(f"{source}: {loc}: {msg}") from None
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
    """Read, override and validate a problem file: returns ``(Problem, PlannerConfig)``."""
    data = parse_toml(path)
    if overrides:
        data = apply_overrides(data, overrides, str(path))
    return problem_from_dict(data, source=str(path))
