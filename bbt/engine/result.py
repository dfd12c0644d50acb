"""The result of a planning run: status, statistics, and the executable plan.

The plan is the best solution's vertex path with its concatenated nominal trajectory,
nominal controls, feedback gains, and the predicted beliefs along it (re-computed step by
step with the reference propagation, so that ``P``, ``P~``, ``P^`` and the Kalman gains of
every step are available to simulate or execute the plan).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bbt.base.protocols import Status

__all__ = ["PlanPath", "PlanResult"]


@dataclass
class PlanPath:
    """The executable plan along the best solution."""

    vertex_ids: list[int]
    vertices: np.ndarray          # (l+1, n) states of the visited vertices
    states: np.ndarray            # (N+1, n) nominal states
    controls: np.ndarray          # (N, m)
    gains: np.ndarray             # (N, m, n)
    kalman_gains: np.ndarray      # (N, n, ny) L_k of steps 1..N
    noise_std: np.ndarray         # (N+1,) sensing noise std at each nominal state
    dts: np.ndarray               # (N,) step durations
    P: np.ndarray                 # (N+1, n, n) predicted state covariance
    Pt: np.ndarray                # (N+1, n, n) predicted estimation-error covariance
    probs: np.ndarray             # (N+1,) predicted collision probability at each step
    edge_starts: list[int]        # index of each vertex in ``states``
    cost: float
    A: np.ndarray | None = None   # (N, n, n) linearisation, when the model is nonlinear
    B: np.ndarray | None = None
    goal_probability: float | None = None   # P(final position in the goal region)
    # with a sensor (bbt.engine.sensing): (N+1, ny) the rows the prediction used at every
    # step (not saved in plan files; the simulator re-evaluates them at the nominal)
    sensor_rows: np.ndarray | None = None

    @property
    def max_collision_probability(self) -> float:
        return float(self.probs.max()) if len(self.probs) else 0.0


@dataclass
class PlanResult:
    status: Status
    planner: str
    seed: int
    first_solution_time_s: float | None
    first_solution_propagations: int | None
    best_cost: float | None
    trace: list[tuple[float, float]]
    stats: dict
    elapsed_s: float
    path: PlanPath | None = None
    note: str = ""
    interrupted: bool = False
    stop_reason: str | None = None
    settings: dict = field(default_factory=dict)    # key -> {value, source[, rule]}
    warnings: list = field(default_factory=list)
    planner_obj: object = field(default=None, repr=False)
    diagnosis: object = None      # bbt.engine.diagnosis.Diagnosis when not solved

    def __bool__(self) -> bool:
        return bool(self.status)

    @classmethod
    def from_planner(cls, pl, note: str = "") -> PlanResult:
        g = pl.graph
        stats = {
            "vertices": len(g.states),
            "edges": len(g.edges),
            "belief_nodes": pl.tree.alive_count(),
            "belief_nodes_created": len(pl.tree.nodes),
            "propagations": pl.stats.propagations,
            "covariance_steps": pl.stats.steps,
            "pruned": pl.tree.pruned,
            "samples": g.samples,
            "batches": pl.stats.batches,
            "connect_calls": g.connect_calls,
            "edge_failures": dict(sorted(g.failures.items())),
            "propagation_rejected": dict(sorted(pl.stats.rejected.items())),
        }
        path = build_path(pl, pl.best) if pl.best is not None else None
        diagnosis = None
        if pl.best is None:
            from bbt.engine.diagnosis import diagnose

            diagnosis = diagnose(pl)
        return cls(
            status=Status.SOLVED if pl.best is not None else Status.NO_SOLUTION,
            planner=pl.name, seed=pl.seed,
            first_solution_time_s=pl.first_solution_time,
            first_solution_propagations=pl.first_solution_propagations,
            best_cost=None if pl.best is None else float(pl.best.cost),
            trace=list(pl.trace), stats=stats, elapsed_s=pl.elapsed(), path=path, note=note,
            interrupted=pl.interrupted, stop_reason=pl.stop_reason, planner_obj=pl,
            settings={k: dict(v) for k, v in pl.provenance.items()},
            warnings=list(pl.warnings),
            diagnosis=diagnosis,
        )

    def to_dict(self, tree: bool | dict = False) -> dict:
        """The ``--json`` document of ``bbt plan`` (its fields are listed in the README,
        "The --json document"): ``status``, ``planner``, ``seed``, ``first_solution_time_s``,
        ``first_solution_propagations``, ``best_cost``, ``elapsed_s``, ``interrupted``,
        ``trace`` ([time_s, cost] per improvement), ``stats``, ``path`` (None without a
        solution, else ``vertices``, ``nominal``, ``controls``,
        ``max_collision_probability``, ``cost``, ``final_cov``, ``goal_probability``,
        ``enters_information_region``), ``note`` when there is one and ``diagnosis``
        (None when solved, else ``findings`` -- each with a ``code`` and a ``text`` --
        and ``suggestions``, see :mod:`bbt.engine.diagnosis`); the CLI adds
        ``problem``, ``config`` and, with ``--validate``, ``validation``.  ``tree=True`` (or
        a dict of caps) adds ``tree``: the map, graph, belief nodes and progress marks the
        HTML report draws (:func:`bbt.engine.export.tree_block`)."""
        d = {
            "status": self.status.value,
            "planner": self.planner,
            "seed": self.seed,
            "first_solution_time_s": self.first_solution_time_s,
            "first_solution_propagations": self.first_solution_propagations,
            "best_cost": self.best_cost,
            "elapsed_s": self.elapsed_s,
            "interrupted": self.interrupted,
            "stop_reason": self.stop_reason,
            "settings": _jsonable(self.settings),
            "warnings": list(self.warnings),
            "trace": [[float(t), float(c)] for t, c in self.trace],
            "stats": self.stats,
            "path": None,
            "diagnosis": None if self.diagnosis is None else self.diagnosis.to_dict(),
        }
        if self.note:
            d["note"] = self.note
        if self.path is not None:
            p = self.path
            d["path"] = {
                "vertices": p.vertices.tolist(),
                "nominal": p.states.tolist(),
                "controls": p.controls.tolist(),
                "max_collision_probability": p.max_collision_probability,
                "probs": p.probs.tolist(),
                "cost": p.cost,
                "final_cov": p.P[-1].tolist(),
                "goal_probability": p.goal_probability,
                "enters_information_region": bool(np.any(p.noise_std < p.noise_std.max()))
                if len(p.noise_std) else False,
            }
        if tree and self.planner_obj is not None:
            from bbt.engine.export import tree_block

            caps = tree if isinstance(tree, dict) else {}
            d["tree"] = tree_block(self.planner_obj, self.path, elapsed_s=self.elapsed_s, **caps)
        return d


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def build_path(pl, sol) -> PlanPath:
    """Concatenate the solution's edges and re-propagate the beliefs step by step."""
    g = pl.graph
    model = pl.model
    P, Pt = pl.problem.P0, pl.problem.Pt0
    states = [pl.problem.x0[None, :]]
    controls, gains, kal, stds, dts, Ps, Pts, probs = [], [], [], [], [], [], [], []
    As, Bs = [], []
    Ps.append(P[None])
    Pts.append(Pt[None])
    probs.append(np.array([pl.start_prob]))
    ekf = pl.prop.ekf
    rows = []
    stds.append(pl.env.sensing_std(pl.problem.x0[list(model.position)][None]))
    starts = [0]
    cost = 0.0
    nonlinear = not model.is_linear
    for eid in sol.edge_ids:
        ge = g.edges[eid]
        e, data = ge.edge, ge.data
        pb = pl.prop.reference(P, Pt, data)
        cost += pb.cost
        states.append(e.states[1:])
        controls.append(e.controls)
        gains.append(np.broadcast_to(e.gains, (data.T, model.m, model.n)))
        kal.append(pb.L)
        if ekf:
            # a summary for plots: the smallest std of the rows used (of all rows at the
            # steps without any)
            nv = np.where(np.isfinite(pb.noise_var), pb.noise_var, data.Rvar.min(axis=1))
            if not rows:
                stds[0] = np.sqrt(nv[:1])
                rows.append(pb.avail[:1])
            rows.append(pb.avail[1:])
            stds.append(np.sqrt(nv[1:]))
        else:
            stds.append(np.sqrt(pb.noise_var[1:]))
        dts.append(np.full(data.T, model.dt) if e.dts is None else np.asarray(e.dts))
        Ps.append(pb.P[1:])
        Pts.append(pb.Pt[1:])
        probs.append(pb.probs[1:])
        if nonlinear:
            As.append(e.A)
            Bs.append(e.B)
        P, Pt = pb.P[-1], pb.Pt[-1]
        starts.append(starts[-1] + data.T)
    cat = np.concatenate
    n, m = model.n, model.m
    gc = pl.goal_constraint
    goal_prob = (gc.probability_inside(pl.problem.goal.state, P)
                 if gc.region is not None else None)
    ny = pl.prop.ny
    return PlanPath(
        vertex_ids=list(sol.vertex_ids),
        vertices=np.array([g.states[v] for v in sol.vertex_ids]),
        states=cat(states), controls=cat(controls) if controls else np.zeros((0, m)),
        gains=cat(gains) if gains else np.zeros((0, m, n)),
        kalman_gains=cat(kal) if kal else np.zeros((0, n, ny)),
        noise_std=cat(stds), dts=cat(dts) if dts else np.zeros(0),
        P=cat(Ps), Pt=cat(Pts), probs=cat(probs), edge_starts=starts, cost=float(cost),
        A=cat(As) if nonlinear and As else None, B=cat(Bs) if nonlinear and Bs else None,
        goal_probability=goal_prob, sensor_rows=cat(rows) if rows else None,
    )
