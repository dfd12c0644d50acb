"""Plan files: everything needed to execute a plan without the planner.

A plan file is JSON with a versioned schema (``"schema": "bbt.plan/1"``) holding the problem
document it was planned for (the TOML content after ``--set`` overrides, so the problem can
be rebuilt exactly), the planner, seed and result summary, and the plan itself: nominal
states and controls, feedback gains ``K_k``, Kalman gains ``L_k``, the sensing noise the
prediction assumed at each step, step durations, the linearisation along the nominal
(nonlinear models), and the predicted ``P_k``, ``P~_k`` and collision probabilities.

Files are written atomically (a temporary file in the same folder, then ``os.replace``), so
an interrupted write never leaves a truncated plan behind.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from bbt.apps.files import atomic_write
from bbt.base.errors import PlanFileError
from bbt.engine.result import PlanPath

__all__ = ["SCHEMA", "PlanFileError", "save_plan", "load_plan", "write_json_atomic"]

SCHEMA = "bbt.plan/1"


def write_json_atomic(path: str | Path, doc: dict) -> None:
    """Write ``doc`` as JSON to ``path`` atomically (:func:`bbt.apps.files.atomic_write`)."""
    atomic_write(path, json.dumps(doc))


_ARRAYS = ("vertices", "states", "controls", "gains", "kalman_gains", "noise_std", "dts", "P",
           "Pt", "probs")


def save_plan(path: str | Path, result, problem_doc: dict, source: str = "", tree=False,
              validation: dict | None = None) -> dict:
    """Save ``result`` (a solved :class:`bbt.engine.result.PlanResult`) and its problem document.

    ``tree=True`` adds the result's ``tree`` block (for ``bbt report``) and ``validation``
    a closed-loop validation summary to ``result``."""
    if result.path is None:
        raise ValueError("there is no plan to save: the run found no solution")
    p: PlanPath = result.path
    plan = {k: np.asarray(getattr(p, k)).tolist() for k in _ARRAYS}
    plan["vertex_ids"] = list(map(int, p.vertex_ids))
    plan["edge_starts"] = list(map(int, p.edge_starts))
    plan["cost"] = float(p.cost)
    plan["A"] = None if p.A is None else np.asarray(p.A).tolist()
    plan["B"] = None if p.B is None else np.asarray(p.B).tolist()
    doc = {
        "schema": SCHEMA,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source": source,
        "problem": problem_doc,
        "planner": result.planner,
        "seed": result.seed,
        "result": {k: v for k, v in result.to_dict(tree=tree).items() if k != "path"},
        "plan": plan,
    }
    if validation is not None:
        doc["result"]["validation"] = validation
    write_json_atomic(path, doc)
    return doc


def load_plan(path: str | Path, robot: dict | None = None):
    """Read a plan file: returns ``(problem, PlanPath, document)``.

    ``robot`` (a ``[robot]`` table, e.g. another problem file's) replaces the robot the plan
    was made for, so that the plan can be validated against a different robot (``bbt
    simulate --robot-from``): a plan for a point robot executed by a car with a footprint.
    The returned document is unchanged.

    Raises :class:`PlanFileError` naming the file and the field for anything malformed.
    """
    from bbt.apps.config import ConfigError, problem_from_dict

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise PlanFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PlanFileError(f"{path}: not a JSON plan file: {exc}") from None
    if not isinstance(doc, dict) or "schema" not in doc:
        raise PlanFileError(f"{path}: schema: missing (not a bbt plan file)")
    if doc["schema"] != SCHEMA:
        raise PlanFileError(f"{path}: schema: expected {SCHEMA!r}, got {doc['schema']!r}")
    for key in ("problem", "plan", "planner", "seed"):
        if key not in doc:
            raise PlanFileError(f"{path}: {key}: missing")
    problem_doc = doc["problem"]
    if robot is not None:
        if not isinstance(robot, dict) or not isinstance(problem_doc, dict):
            raise PlanFileError(f"{path}: robot: expected a [robot] table, got {robot!r}")
        problem_doc = {**problem_doc, "robot": robot}
    try:
        problem, _ = problem_from_dict(problem_doc, source=f"{path}: problem")
    except ConfigError as exc:
        raise PlanFileError(str(exc)) from None
    pl = doc["plan"]
    n, m = problem.model.n, problem.model.m
    from bbt.engine.sensing import measurement_matrix_rows

    ny = measurement_matrix_rows(problem.model, problem.sensor)
    arrays = {}
    try:
        for k in _ARRAYS:
            arrays[k] = np.asarray(pl[k], dtype=float)
        N = arrays["controls"].shape[0]
        expect = {"states": (N + 1, n), "controls": (N, m), "gains": (N, m, n),
                  "kalman_gains": (N, n, ny), "noise_std": (N + 1,), "dts": (N,),
                  "P": (N + 1, n, n), "Pt": (N + 1, n, n), "probs": (N + 1,)}
        for k, shape in expect.items():
            if arrays[k].shape != shape:
                raise PlanFileError(f"{path}: plan.{k}: expected shape {shape}, "
                                    f"got {arrays[k].shape}")
            if not np.isfinite(arrays[k]).all():
                raise PlanFileError(f"{path}: plan.{k}: contains NaN or infinite numbers")
        A = None if pl.get("A") is None else np.asarray(pl["A"], float)
        B = None if pl.get("B") is None else np.asarray(pl["B"], float)
        if not problem.model.is_linear:
            if A is None or A.shape != (N, n, n) or B is None or B.shape != (N, n, m):
                raise PlanFileError(f"{path}: plan.A/plan.B: the linearisation along the "
                                    "nominal is required for a nonlinear model")
        path_obj = PlanPath(
            vertex_ids=[int(v) for v in pl["vertex_ids"]], A=A, B=B,
            edge_starts=[int(v) for v in pl["edge_starts"]], cost=float(pl["cost"]),
            **arrays,
        )
    except KeyError as exc:
        raise PlanFileError(f"{path}: plan.{exc.args[0]}: missing") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, PlanFileError):
            raise
        raise PlanFileError(f"{path}: plan: malformed ({exc})") from None
    return problem, path_obj, doc
