"""``bbt check FILE``: validate a problem file and probe it before planning.

The file is read with the planner's own loader (:func:`bbt.apps.config.load_problem`), so a
bad file gets the loader's one-line error.  Then quick probes, each a *finding*
``{"level": "ok" | "warn" | "block", "code": str, "text": str}``:

``start_chance``
    the start belief against the chance constraint (the evaluator the planner uses, as
    :meth:`bbt.engine.search.BeliefPlanner.setup` computes ``start_prob``); blocking.
``start_position`` / ``goal_position``
    inside the bounds and free (the Problem refuses the opposite already; reported here).
``region_outside`` / ``region_in_obstacle`` / ``region_useless`` / ``region_unreachable``
    information regions that cannot help (warnings).
``path``
    a collision-free geometric path from start to goal at all.  The exact free space (the
    bounds minus the obstacles, shapely) decides whether start and goal are connected
    (blocking if not); a conservative occupancy grid (a cell is free only if its square
    misses every obstacle; 4-connected, so a grid path is a real path) gives the path.
``narrow_passage``
    the widest path on the grid (maximising the smallest clearance ``env.clearance`` of its
    cells) and its narrowest point, against ``z_{1-delta}`` times the start's position
    standard deviation (and the steady-state one without information, and with the best
    sensor); warnings.
``goal_best`` / ``goal_region`` / ``goal_chance`` / ``goal_max_cov``
    the goal belief at its best: for a linear model, the estimation-error covariance of the
    Kalman filter with the most precise sensor available (steady state of the Riccati
    recursion, or one step of process noise if the start is already more precise), a lower
    bound of the covariance with which any plan can arrive (``P = P^ + P~ >= P~``).  If even
    that misses the goal region's probability, violates the chance constraint at the goal,
    or exceeds ``goal.max_cov``, no plan can be a solution: blocking.  Nonlinear models
    (Dubins, symbolic) are said to be skipped, not guessed.

:func:`effective_settings` lists the planner, steering and chance parameters in effect
with where each came from.  Exit code of the command: 0 when nothing blocks, 2 otherwise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from scipy.special import ndtri

from bbt.engine.footprint import collision_coords, describe
from bbt.engine.passages import (  # noqa: F401 (grid_widest_path re-exported)
    GridPath,
    _bottleneck,
    _voxel_of,
    _voxels,
    grid_widest_path,
)

__all__ = ["Finding", "CheckReport", "effective_settings", "steady_state_covariance",
           "estimation_sequence", "grid_widest_path", "probe", "check_file", "format_report",
           "plot_check"]

LEVELS = ("ok", "warn", "block")


def Finding(level: str, code: str, text: str) -> dict:  # noqa: N802 (a record constructor)
    """One probe result (a plain dict, JSON as it is)."""
    assert level in LEVELS, level
    return {"level": level, "code": code, "text": text}


@dataclass
class CheckReport:
    """What ``bbt check`` found: findings, effective settings and the probes' geometry."""

    config: str
    problem: Any = None
    method: Any = None
    findings: list[dict] = field(default_factory=list)
    settings: list[tuple[str, Any, str]] = field(default_factory=list)
    path: np.ndarray | None = None          # (K, 2) grid path, start to goal
    narrowest: np.ndarray | None = None     # (2,) its point of least clearance
    narrowest_clearance: float | None = None
    best_cov: np.ndarray | None = None      # the goal belief's covariance at best (n x n)

    @property
    def blocked(self) -> bool:
        return any(f["level"] == "block" for f in self.findings)

    def to_dict(self) -> dict:
        return {
            "config": self.config,
            "problem": None if self.problem is None else self.problem.name,
            "blocked": self.blocked,
            "findings": list(self.findings),
            "settings": [{"key": k, "value": _jsonable(v), "source": s}
                         for k, v, s in self.settings],
            "path": None if self.path is None else self.path.tolist(),
            "narrowest": None if self.narrowest is None else self.narrowest.tolist(),
            "narrowest_clearance": self.narrowest_clearance,
        }


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    return v


# ------------------------------------------------------------------------------------------
# effective settings
def effective_settings(problem, method, document: dict | None = None
                       ) -> list[tuple[str, Any, str]]:
    """The planner, steering and chance settings in effect, as ``(key, value, source)``
    with ``source`` ``"file"`` (set in the problem file or by ``--set``), ``"default"``
    (the declared default of the registered plugin, or the Method's) or ``"derived: rule"``
    (computed from the problem by the planner, :mod:`bbt.engine.defaults`).

    ``document`` (the parsed problem file) decides the source of the keys a Method does
    not record as given (``planner.name``, ``planner.stop``, ...); without it a value equal
    to the default counts as the default.  Keys are the problem-file keys.
    """
    from bbt.base.method import Method
    from bbt.base.registry import CHANCE, PLANNERS, STEERING

    doc = document or {}
    base = Method()
    out: list[tuple[str, Any, str]] = []

    def fixed(key: str, value, default) -> None:
        table, _, name = key.partition(".")
        if document is not None:
            given = name in (doc.get(table) or {})
        else:
            given = not _same(value, default)
        out.append((key, value, "file" if given else "default"))

    from bbt.base.errors import BBTError

    try:     # the planner derives the unset values from the problem (bbt.engine.defaults)
        planner = PLANNERS.get(method.planner)(problem, method, seed=0)
        planner.default_termination()
        prov = planner.provenance
    except BBTError:
        prov = None

    def plugin(table: str, params: dict, given: dict) -> None:
        for name, p in params.items():
            info = (prov or {}).get(f"{table}.{name}")
            if info is not None and info["source"] == "derived":
                out.append((f"{table}.{name}", info["value"], f"derived: {info['rule']}"))
            elif name in given:
                out.append((f"{table}.{name}", given[name], "file"))
            else:
                out.append((f"{table}.{name}", p.default, "default"))

    fixed("planner.name", method.planner, base.planner)
    plugin("planner", PLANNERS.params(method.planner), method.planner_params)
    fixed("planner.stop", method.stop, base.stop)
    fixed("planner.time_limit", method.time_limit, base.time_limit)
    info = (prov or {}).get("planner.max_samples")
    if info is not None and info["source"] == "derived":
        out.append(("planner.max_samples", info["value"], f"derived: {info['rule']}"))
    else:
        fixed("planner.max_samples", method.max_samples, base.max_samples)
    fixed("steering.backend", method.steering, base.steering)
    plugin("steering", STEERING.params(method.steering), method.steering_params)
    out.append(("chance.delta", problem.delta, "file"))
    fixed("chance.method", method.chance, base.chance)
    plugin("chance", CHANCE.params(method.chance), method.chance_params)
    n, m = problem.model.n, problem.model.m
    for key, M, size in (("controller.Q", method.Q, n), ("controller.R", method.R, m)):
        if M is None:
            out.append((key, np.eye(size), "default"))
        else:
            out.append((key, np.asarray(M), "file"))
    env = problem.environment
    sensor = getattr(problem, "sensor", None)
    if sensor is None:
        fixed("sensing.noise_std", env.default_noise_std, 1.0)
    else:
        out.append(("sensing.type", sensor.name, "file"))
    fixed("sensing.margin_sigma", problem.sensing_margin, 1.0)
    return out


def _same(a, b) -> bool:
    try:
        return bool(np.all(np.asarray(a) == np.asarray(b))) and type(a) is type(b)
    except (TypeError, ValueError):
        return False


def _derived_text(key: str, method) -> str | None:
    """The declared ``derived`` text of a plugin parameter (how an unset default is
    derived), for the display."""
    from bbt.base.registry import CHANCE, PLANNERS, STEERING

    table, _, name = key.partition(".")
    reg, plugin_name = {"planner": (PLANNERS, method.planner),
                        "steering": (STEERING, method.steering),
                        "chance": (CHANCE, method.chance)}.get(table, (None, None))
    if reg is None:
        return None
    p = reg.params(plugin_name).get(name)
    return None if p is None else p.derived


# ------------------------------------------------------------------------------------------
# steady-state covariance
def _kalman_step(A, GG, C, Rv, X):
    """One step of the estimation-error recursion: predict with ``A``, ``G G'``, update with
    ``C`` and sensor covariance ``Rv`` (as :mod:`bbt.engine.propagation`)."""
    Pm = A @ X @ A.T + GG
    S = C @ Pm @ C.T + Rv
    K = np.linalg.solve(S, C @ Pm).T
    Pt = Pm - K @ C @ Pm
    return 0.5 * (Pt + Pt.T)


def steady_state_covariance(model, noise_std: float, max_iter: int = 200_000,
                            rtol: float = 1e-10) -> np.ndarray | None:
    """The steady-state estimation-error covariance ``P~`` (after the update) of a linear
    model measured with sensing noise ``noise_std`` (``D = noise_std I``); ``None`` if the
    model is not linear or the recursion does not settle (unobservable, unstable).

    Solved with :func:`scipy.linalg.solve_discrete_are` (the a-priori covariance), else by
    iterating the recursion from 0 (monotonically up to the steady state)."""
    if not model.is_linear or getattr(model, "A", None) is None:
        return None
    A = np.asarray(model.A, float)
    G = np.asarray(model.G, float)
    C = np.asarray(model.C, float)
    GG = G @ G.T
    Rv = float(noise_std) ** 2 * np.eye(C.shape[0])
    try:
        from scipy.linalg import solve_discrete_are

        Pm = solve_discrete_are(A.T, C.T, GG, Rv)
        if np.isfinite(Pm).all() and np.linalg.eigvalsh(0.5 * (Pm + Pm.T))[0] > -1e-9:
            S = C @ Pm @ C.T + Rv
            P = Pm - Pm @ C.T @ np.linalg.solve(S, C @ Pm)
            P = 0.5 * (P + P.T)
            if np.allclose(_kalman_step(A, GG, C, Rv, P), P, rtol=1e-6,
                           atol=1e-12 * max(1.0, float(np.abs(P).max()))):
                return P
    except (ValueError, np.linalg.LinAlgError):
        pass
    X = np.zeros_like(A)
    for _ in range(max_iter):
        Y = _kalman_step(A, GG, C, Rv, X)
        if not np.isfinite(Y).all() or np.abs(Y).max() > 1e12:
            return None
        if np.abs(Y - X).max() <= rtol * max(float(np.abs(Y).max()), 1e-300):
            return Y
        X = Y
    return None


def estimation_sequence(model, Pt0: np.ndarray, noise_std: float, max_steps: int = 5000,
                        keep: int = 400) -> list[tuple[float, np.ndarray]] | None:
    """``(N, P~_N)`` for the Kalman recursion from the start's ``P~_0`` measured at every
    step with sensing noise ``noise_std``: by the monotonicity of the Riccati map, with the
    most precise sensor ``P~_N`` is a lower bound of the covariance any plan of ``N`` steps
    arrives with (``P = P^ + P~ >= P~``).  At most ``keep`` steps are returned (the first
    ones, then spread out), and the steady state as ``N = inf`` when the recursion settles;
    ``None`` for a model that is not linear."""
    if not model.is_linear or getattr(model, "A", None) is None:
        return None
    A, G, C = (np.asarray(model.A, float), np.asarray(model.G, float),
               np.asarray(model.C, float))
    GG, Rv = G @ G.T, float(noise_std) ** 2 * np.eye(C.shape[0])
    X = np.asarray(Pt0, float)
    seq: list[tuple[float, np.ndarray]] = []
    for k in range(1, max_steps + 1):
        Y = _kalman_step(A, GG, C, Rv, X)
        if not np.isfinite(Y).all() or np.abs(Y).max() > 1e12:
            break
        seq.append((float(k), Y))
        if np.abs(Y - X).max() <= 1e-10 * max(float(np.abs(Y).max()), 1e-300):
            seq.append((float("inf"), Y))
            break
        X = Y
    if len(seq) > keep:
        head = seq[: keep // 2]
        rest = seq[keep // 2:]
        pick = np.unique(np.linspace(0, len(rest) - 1, keep - len(head)).astype(int))
        seq = head + [rest[i] for i in pick]
    return seq


def _psd_geq(X, Y) -> bool:
    """``X >= Y`` in the Loewner order (up to round-off)."""
    D = np.asarray(X, float) - np.asarray(Y, float)
    scale = max(float(np.abs(X).max()), float(np.abs(Y).max()), 1e-300)
    return bool(np.linalg.eigvalsh(0.5 * (D + D.T))[0] >= -1e-9 * scale)


def _std(P2) -> float:
    """sqrt of the largest eigenvalue of a 2x2 covariance."""
    return float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (P2 + P2.T))[-1], 0.0)))


# ------------------------------------------------------------------------------------------
# geometry
def _free_space(env):
    """The exact free space: the bounds box minus the obstacles (shapely)."""
    (x0, x1), (y0, y1) = env.bounds
    free = shapely.box(x0, y0, x1, y1)
    if env.obstacles:
        free = free.difference(shapely.union_all(env.obstacles))
    return free


def _component(free, point):
    """The connected part of ``free`` (a Polygon or MultiPolygon) that holds ``point``."""
    for part in getattr(free, "geoms", [free]):
        if shapely.intersects_xy(part, point[0], point[1]):
            return part
    return None


# ------------------------------------------------------------------------------------------
# probes
def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(v):.3g}" for v in p) + ")"


def probe(problem, method, report: CheckReport | None = None) -> CheckReport:
    """Run every probe on a loaded problem; findings appended to ``report`` (new if None)."""
    from bbt.engine.goal import goal_constraint

    rep = report or CheckReport(config=problem.source)
    rep.problem, rep.method = problem, method
    add = rep.findings.append
    env, model = problem.environment, problem.model
    pos = list(model.position)
    ix = np.ix_(pos, pos)
    delta = float(problem.delta)
    z = float(ndtri(1.0 - delta))
    chance = method.make_chance(problem)
    x0p, gp = problem.x0[pos], problem.goal.state[pos]
    # a robot with a footprint: the chance constraint's marginal has the heading too
    marg = collision_coords(model, env)

    # -- start belief against the chance constraint ------------------------------------
    c0 = float(env.clearance(x0p[None])[0])
    p0 = float(chance.probabilities(problem.x0[marg][None], problem.P0[np.ix_(marg, marg)][None],
                                    np.array([c0]))[0])
    s0 = _std(problem.P0[ix])
    if p0 >= delta:
        add(Finding("block", "start_chance", f"the start belief collides with probability "
                    f"{p0:.3g} >= delta {delta:g} (position std {s0:.3g}, clearance "
                    f"{c0:.3g}): the planner cannot start"))
    else:
        add(Finding("ok", "start_chance", f"start belief collision probability {p0:.3g} < "
                    f"delta {delta:g} (position std {s0:.3g})"))

    if getattr(env, "footprint", None) is not None:
        # the probes below reason about positions: they check the reference point in the
        # workspace, a necessary condition only (optimistic: they block nothing that the
        # footprint could pass); the planner checks the footprint itself
        add(Finding("ok", "footprint", f"robot: {describe(env.footprint)}; the probes below "
                    "check its reference point in the workspace (necessary, not sufficient)"))
        problem = dataclasses.replace(problem, environment=env.workspace)
        env = env.workspace
        chance = method.make_chance(problem)
        c0 = float(env.clearance(x0p[None])[0])

    # -- start and goal positions (the Problem refused the opposite already) ------------
    for code, name, p in (("start_position", "start", x0p), ("goal_position", "goal", gp)):
        c = float(env.clearance(p[None])[0])
        add(Finding("ok", code, f"{name} {_fmt(p)} is inside the bounds and free "
                    f"(clearance {c:.3g})"))

    if getattr(env, "dim", 2) == 3:
        best_std = _regions_and_path_3d(rep, env, model, x0p, gp, z, delta, s0, ix)
    else:
        best_std = _regions_and_path_2d(rep, env, model, x0p, gp, z, delta, s0, ix)

    # -- the goal belief at best -----------------------------------------------------------
    seq = estimation_sequence(model, problem.Pt0, best_std)
    if not seq:
        why = ("is nonlinear" if not model.is_linear
               else "has no bounded covariance")
        add(Finding("ok", "goal_best", f"the {model.name} model {why}: "
                    "the goal belief at best is not computed (goal probes skipped)"))
        return rep
    steps = np.array([k for k, _ in seq])
    covs = np.stack([P for _, P in seq])
    cg = float(env.clearance(gp[None])[0])
    pgs = chance.probabilities(np.repeat(gp[None], len(seq), axis=0), covs[:, ix[0], ix[1]],
                               np.full(len(seq), cg))
    spread = np.array([_std(P[ix]) for P in covs])
    i = int(np.lexsort((spread, pgs))[0])          # least collision, then least spread
    rep.best_cov = covs[i]
    sb = float(spread[i])
    steady = np.isinf(steps[-1]) and np.allclose(covs[i], covs[-1], rtol=1e-3, atol=0)
    when = ("steady state" if steady else
            f"{int(steps[i])} step(s) after the start, the most favourable arrival")
    add(Finding("ok", "goal_best", f"goal belief at best (sensor noise_std {best_std:g}, "
                f"{when}): position std {sb:.3g}"))
    gc = goal_constraint(problem, method)
    goal = problem.goal
    if goal.region is not None:
        pr = max(gc.probability_inside(goal.state, P) for P in covs)
        if pr < goal.probability:
            add(Finding("block", "goal_region", f"even at best the goal region is reached "
                        f"with probability {pr:.3g} < goal.probability {goal.probability:g}"))
        else:
            add(Finding("ok", "goal_region", f"goal region reachable with probability up to "
                        f"{pr:.3g} >= {goal.probability:g}"))
    pg = float(pgs[i])
    if pg >= delta:
        add(Finding("block", "goal_chance", f"even at best the goal belief collides with "
                    f"probability {pg:.3g} >= delta {delta:g} (goal clearance {cg:.3g}, "
                    f"position std at best {sb:.3g}; needs clearance > {z * sb:.3g})"))
    else:
        add(Finding("ok", "goal_chance", f"goal belief at best collides with probability "
                    f"{pg:.3g} < delta {delta:g} (goal clearance {cg:.3g})"))
        local = float(env.sensing_std(gp[None])[0])
        P_local = steady_state_covariance(model, local) if local > best_std else None
        if P_local is not None:
            pl = float(chance.probabilities(gp[None], P_local[ix][None], np.array([cg]))[0])
            if pl >= delta:
                add(Finding("warn", "goal_local", f"with the sensing at the goal (noise_std "
                            f"{local:g}) the goal belief settles at position std "
                            f"{_std(P_local[ix]):.3g} and collides with probability "
                            f"{pl:.3g} >= delta {delta:g}: the plan must arrive with "
                            "information gathered elsewhere"))
    if goal.max_cov is not None:
        if not any(_psd_geq(goal.max_cov, P) for P in covs):
            add(Finding("block", "goal_max_cov", "even at best the goal covariance exceeds "
                        "goal.max_cov"))
        else:
            add(Finding("ok", "goal_max_cov", "goal.max_cov is within reach at best"))
    return rep


def _usable_regions(rep, env, model, usable: list) -> tuple:
    """The regions' summary finding, the best usable sensing std, and the steady-state
    covariances without information and with the best sensor (kept on ``rep``)."""
    if env.regions and usable:
        rep.findings.append(Finding(
            "ok", "regions", f"{len(usable)} of {len(env.regions)} information region(s) "
            f"usable, best noise_std {min(usable):g} (default {env.default_noise_std:g})"))
    best_std = min([env.default_noise_std, *usable])
    P_noinfo = steady_state_covariance(model, env.default_noise_std)
    P_best = steady_state_covariance(model, best_std)
    rep.best_cov = P_best
    return best_std, P_noinfo, P_best


def _regions_and_path_2d(rep, env, model, x0p, gp, z, delta, s0, ix) -> float:
    """The information-region, steady-state, path and narrow-passage probes of a 2-D map
    (exact free space by shapely); returns the best usable sensing std."""
    add = rep.findings.append
    # -- information regions ------------------------------------------------------------
    free = _free_space(env)
    comp = _component(free, x0p)
    (bx0, bx1), (by0, by1) = env.bounds
    bbox = shapely.box(bx0, by0, bx1, by1)
    union = shapely.union_all(env.obstacles) if env.obstacles else None
    usable = []
    for i, (geom, std) in enumerate(env.regions):
        where = f"sensing.regions[{i}] (noise_std {std:g})"
        if geom.intersection(bbox).area <= 0:
            add(Finding("warn", "region_outside", f"{where} lies outside the bounds: it "
                        "gives no information"))
            continue
        if union is not None and geom.intersection(bbox).difference(union).area <= 0:
            add(Finding("warn", "region_in_obstacle", f"{where} lies inside obstacles: it "
                        "gives no information"))
            continue
        if std >= env.default_noise_std:
            add(Finding("warn", "region_useless", f"{where} is no more precise than the "
                        f"default sensing.noise_std {env.default_noise_std:g}"))
            continue
        if comp is not None and geom.intersection(comp).area <= 0:
            add(Finding("warn", "region_unreachable", f"{where} cannot be reached from the "
                        "start"))
            continue
        usable.append(std)
    best_std, P_noinfo, P_best = _usable_regions(rep, env, model, usable)

    # -- geometric path and its narrowest passage ----------------------------------------
    connected = comp is not None and shapely.intersects_xy(comp, gp[0], gp[1])
    gpath = grid_widest_path(env, x0p, gp) if connected else None
    if not connected:
        add(Finding("block", "path", "no collision-free path at all from the start "
                    f"{_fmt(x0p)} to the goal {_fmt(gp)}: obstacles and bounds separate them"))
    elif gpath is None:
        h = max(np.diff(env.bounds, axis=1).ravel()) / 200.0
        add(Finding("warn", "path", "start and goal are connected only through a gap "
                    f"narrower than the probe's grid cell (~{h:.3g}); the belief will hardly "
                    "pass it"))
    else:
        rep.path, rep.narrowest = gpath.points, gpath.narrowest
        rep.narrowest_clearance = gpath.bottleneck
        length = float(np.linalg.norm(np.diff(gpath.points, axis=0), axis=1).sum())
        add(Finding("ok", "path", f"a collision-free path exists (grid path of length "
                    f"{length:.3g}, cell {gpath.cell:.3g})"))
        add(_narrow_finding(env, gpath, x0p, gp, z, delta, s0, P_noinfo, P_best, ix))
    return best_std


def voxel_widest_path(env, start, goal, max_cells: int = 200_000) -> GridPath | None:
    """:func:`grid_widest_path` on the 6-connected voxel grid of a 3-D map (a voxel is
    free only if it misses every obstacle's bounding box, so the path is collision-free)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    shape, cell, centers, free, clr = _voxels(env, max_cells)
    s = _voxel_of(env, np.asarray(start, float), shape, cell, centers, free)
    g = _voxel_of(env, np.asarray(goal, float), shape, cell, centers, free)
    if s is None or g is None:
        return None
    b = _bottleneck(shape, free, clr, s, g)
    if b is None:
        return None
    mask = free & (clr >= b)
    w = np.ones_like(clr)
    pos = clr > 0
    w[pos] += (b / clr[pos]) ** 4
    idx = np.arange(len(clr)).reshape(shape)
    rows, cols, vals = [], [], []
    for ax in range(3):
        a = np.take(idx, range(shape[ax] - 1), axis=ax).ravel()
        c = np.take(idx, range(1, shape[ax]), axis=ax).ravel()
        ok = mask[a] & mask[c]
        rows.append(a[ok])
        cols.append(c[ok])
        vals.append(cell[ax] * 0.5 * (w[a[ok]] + w[c[ok]]))
    G = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(len(clr), len(clr))).tocsr()
    _, prev = dijkstra(G, directed=False, indices=s, return_predecessors=True)
    cells = [g]
    while cells[-1] != s:
        cells.append(int(prev[cells[-1]]))
    cells = cells[::-1]
    k = cells[int(np.argmin(clr[cells]))]
    pts = np.vstack([start, centers[cells], goal])
    return GridPath(points=pts, bottleneck=float(clr[k]), narrowest=centers[k].copy(),
                    cell=float(max(cell)))


def _regions_and_path_3d(rep, env, model, x0p, gp, z, delta, s0, ix) -> float:
    """The probes of :func:`_regions_and_path_2d` on a 3-D map, on a conservative voxel
    grid (:func:`voxel_widest_path`) instead of shapely's exact free space: a missing
    voxel path is a warning, not a block (the grid may close a gap that exists)."""
    add = rep.findings.append
    lo, hi = env.bounds[:, 0], env.bounds[:, 1]
    usable = []
    for i, (geom, std) in enumerate(env.regions):
        where = f"sensing.regions[{i}] (noise_std {std:g})"
        if (geom.bbox[3:] <= lo).any() or (geom.bbox[:3] >= hi).any():
            add(Finding("warn", "region_outside", f"{where} lies outside the bounds: it "
                        "gives no information"))
            continue
        if std >= env.default_noise_std:
            add(Finding("warn", "region_useless", f"{where} is no more precise than the "
                        f"default sensing.noise_std {env.default_noise_std:g}"))
            continue
        usable.append(std)
    best_std, P_noinfo, P_best = _usable_regions(rep, env, model, usable)
    gpath = voxel_widest_path(env, x0p, gp)
    if gpath is None:
        add(Finding("warn", "path", "no collision-free path from the start "
                    f"{_fmt(x0p)} to the goal {_fmt(gp)} on the probe's voxel grid (a gap "
                    "narrower than a voxel, or none at all)"))
    else:
        rep.path, rep.narrowest = gpath.points, gpath.narrowest
        rep.narrowest_clearance = gpath.bottleneck
        length = float(np.linalg.norm(np.diff(gpath.points, axis=0), axis=1).sum())
        add(Finding("ok", "path", f"a collision-free path exists (voxel path of length "
                    f"{length:.3g}, voxel {gpath.cell:.3g})"))
        add(_narrow_finding(env, gpath, x0p, gp, z, delta, s0, P_noinfo, P_best, ix))
    return best_std


def _narrow_finding(env, gpath, x0p, gp, z, delta, s0, P_noinfo, P_best, ix) -> dict:
    c = gpath.bottleneck
    at = _fmt(gpath.narrowest)
    ends = min(float(env.clearance(x0p[None])[0]), float(env.clearance(gp[None])[0]))
    if c >= ends - gpath.cell:
        return Finding("ok", "narrow_passage", f"the best path is narrowest at the start or "
                       f"goal itself (clearance {c:.3g}); see start_chance and goal_chance")
    head = (f"the narrowest gap on the best path is about {2 * c:.3g} wide (clearance "
            f"{c:.3g}) at {at}")
    need = c / z
    if c >= z * s0:
        return Finding("ok", "narrow_passage", f"{head}; the start's position std {s0:.3g} "
                       f"passes it (needs < {need:.3g} at delta {delta:g})")
    text = (f"{head}; the start's position std is {s0:.3g}, so the robot needs information "
            f"(a sensing region) before it (std < {need:.3g} for delta {delta:g})")
    if P_noinfo is not None:
        sn = _std(P_noinfo[ix])
        text += (f"; without a sensing region it settles at {sn:.3g} at best"
                 + (", still too wide" if sn > need else ""))
    if P_best is not None and _std(P_best[ix]) > need:
        text += f"; even the most precise sensor gives only {_std(P_best[ix]):.3g}"
    return Finding("warn", "narrow_passage", text)


# ------------------------------------------------------------------------------------------
def check_file(path: str | Path, overrides: list[str] | None = None) -> CheckReport:
    """Load ``path`` with the planner's loader (``--set`` ``overrides``) and probe it; a file
    the loader refuses gives one blocking ``load`` finding with the loader's message."""
    from bbt.apps.config import apply_overrides, parse_toml, problem_from_dict
    from bbt.base.errors import BBTError

    rep = CheckReport(config=str(path))
    try:
        document = apply_overrides(parse_toml(path), list(overrides or ()), str(path))
        problem, method = problem_from_dict(document, source=str(path))
    except BBTError as exc:
        rep.findings.append(Finding("block", "load", str(exc)))
        return rep
    rep.settings = effective_settings(problem, method, document)
    return probe(problem, method, rep)


def _show(v) -> str:
    if isinstance(v, np.ndarray):
        if v.ndim == 2 and np.allclose(v, np.diag(np.diag(v))):
            d = np.diag(v)
            return "I" if np.allclose(d, 1.0) else f"diag({', '.join(f'{x:g}' for x in d)})"
        return np.array2string(v, precision=3, separator=", ")
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return repr(v)
    return "unset" if v is None else str(v)


def format_report(rep: CheckReport) -> str:
    """The settings block and one line per finding, ``OK|WARN|BLOCK code: text``."""
    lines = []
    if rep.problem is not None:
        lines.append(f"{rep.config}: {rep.problem.name}")
    if rep.settings:
        lines.append("settings (source: file = the file or --set, default = declared, "
                     "derived = from the problem):")
        rows = []
        for k, v, s in rep.settings:
            shown = _show(v)
            if v is None and s == "default" and rep.method is not None:
                d = _derived_text(k, rep.method)
                if d:
                    shown = f"unset ({d})"
            rows.append((k, shown, s))
        wk = max(len(r[0]) for r in rows)
        wv = max(len(r[1]) for r in rows)
        lines += [f"  {k:<{wk}}  {v:<{wv}}  {s}" for k, v, s in rows]
    for f in rep.findings:
        lines.append(f"{f['level'].upper()} {f['code']}: {f['text']}")
    nb = sum(f["level"] == "block" for f in rep.findings)
    nw = sum(f["level"] == "warn" for f in rep.findings)
    lines.append(f"{'planning is blocked' if nb else 'nothing blocks planning'} "
                 f"({nb} blocking, {nw} warning(s))")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------
def plot_check(rep: CheckReport, filename) -> None:
    """The map: bounds, obstacles, information regions (with their noise std), goal region,
    start and goal with the 2-sigma ellipses of the start covariance (and of the goal
    belief at best), the grid path and its narrowest point."""
    from matplotlib.patches import Polygon as MplPolygon

    from bbt.apps.plotting import draw_environment, ellipse, plt

    problem = rep.problem
    env = problem.environment
    pos = list(problem.model.position)
    ix = np.ix_(pos, pos)
    if len(pos) == 3:
        from bbt.apps.plotting3d import plot_check_3d

        plot_check_3d(rep, filename)
        return
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_environment(ax, env)
    boxes = np.array([env.bounds[:, 0].tolist() + env.bounds[:, 1].tolist()]
                     + [[g.bounds[0], g.bounds[1], g.bounds[2], g.bounds[3]]
                        for g, _ in env.regions])
    lo, hi = boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)
    pad = 0.02 * (hi - lo)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])      # regions outside the bounds in view
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    for geom, std in env.regions:
        c = geom.representative_point()
        ax.text(c.x, c.y, f"noise std {std:g}", ha="center", va="center", fontsize=7,
                color="#08519c", zorder=8)
    goal = problem.goal
    if goal.region is not None:
        ax.add_patch(MplPolygon(np.asarray(goal.region.exterior.coords), closed=True,
                                facecolor="#fdd0a2", edgecolor="#e6550d", alpha=0.5, lw=1.0,
                                zorder=2, label=f"goal region (P >= {goal.probability:g})"))
    s, g = problem.x0[pos], goal.state[pos]
    if rep.path is not None:
        ax.plot(rep.path[:, 0], rep.path[:, 1], "-", color="#2ca02c", lw=1.2, zorder=4,
                label="widest grid path")
    if rep.narrowest is not None:
        ax.plot(*rep.narrowest, "x", color="#d62728", ms=10, mew=2, zorder=9,
                label=f"narrowest (clearance {rep.narrowest_clearance:.3g})")
    ax.add_patch(ellipse(s, problem.P0[ix], 2.0, facecolor="none", edgecolor="#1f77b4",
                         lw=1.2, zorder=6, label="2-sigma of P0"))
    ax.add_patch(ellipse(g, problem.P0[ix], 2.0, facecolor="none", edgecolor="#ff7f0e",
                         lw=1.2, ls="--", zorder=6))
    if rep.best_cov is not None:
        ax.add_patch(ellipse(g, rep.best_cov[ix], 2.0, facecolor="none", edgecolor="#9467bd",
                             lw=1.2, zorder=6, label="2-sigma at best (goal)"))
    ax.plot(*s, "s", color="#1f77b4", ms=7, zorder=7, label="start")
    ax.plot(*g, "*", color="#ff7f0e", ms=11, zorder=7, label="goal")
    verdict = "blocked" if rep.blocked else "nothing blocks planning"
    ax.set_title(f"bbt check {problem.name}: {verdict}", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.8)
    Path(filename).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(filename, dpi=120, bbox_inches="tight")
    plt.close(fig)
