"""Defaults derived from the problem (bbt.engine.defaults): the formulas, their scale
invariance (a map 10x larger gets 10x the radii and 100x the covariance tolerance), the
steering rule checked against the steering itself, and that a value the file sets wins."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.config import problem_from_dict
from bbt.base.method import Method
from bbt.engine.defaults import ORDER_TOLERANCE, RELATIVE_EPSILON, k_rrg, problem_scale, rrg_gamma
from bbt.plugins.planners import BBT

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


def untuned(doc: dict) -> dict:
    """The document without its [planner] tuning and [steering] options."""
    doc = copy.deepcopy(doc)
    doc.pop("planner", None)
    doc["steering"] = {"backend": doc.get("steering", {}).get("backend", "closed_form")}
    return doc


def scaled(doc: dict, k: float) -> dict:
    """env1 with every length multiplied by ``k`` (so variances by ``k**2``)."""
    doc = copy.deepcopy(doc)
    env = doc["environment"]
    env["bounds"] = [[k * a, k * b] for a, b in env["bounds"]]
    for ob in env["obstacles"] + doc["sensing"]["regions"]:
        ob["box"] = [k * v for v in ob["box"]]
    doc["sensing"]["regions"] = [dict(r, noise_std=k * r["noise_std"])
                                 for r in doc["sensing"]["regions"]]
    doc["sensing"]["noise_std"] *= k
    for key in ("low", "high"):
        doc["sampling"][key] = [k * v for v in doc["sampling"][key]]
    for key in ("start", "goal"):
        doc[key]["state"] = [k * v for v in doc[key]["state"]]
    for key in ("cov", "est_cov"):
        doc["start"][key] = [k * k * v for v in doc["start"][key]]
    doc["noise"]["process_std"] = [k * v for v in doc["noise"]["process_std"]]
    return doc


def test_rrg_formulas():
    # d = 2: zeta = pi; d = 3: zeta = 4 pi / 3
    assert rrg_gamma(2, 100.0) == pytest.approx(2 * math.sqrt(1.5) * math.sqrt(100 / math.pi))
    assert rrg_gamma(3, 8.0) == pytest.approx(2 * (4 / 3) ** (1 / 3)
                                              * (8.0 / (4 * math.pi / 3)) ** (1 / 3))
    assert k_rrg(1, 2) == k_rrg(2, 2) == math.ceil(math.e * 1.5 * math.log(2)) == 3
    assert k_rrg(100, 2) == math.ceil(math.e * 1.5 * math.log(100))
    assert k_rrg(1000, 4) == math.ceil(math.e * 1.25 * math.log(1000))


@pytest.fixture(scope="module")
def env1_doc():
    return tomllib.loads(ENV1.read_text())


def _planner(doc, source="d.toml"):
    problem, method = problem_from_dict(doc, source=source)
    return BBT(problem, method, seed=0)


def test_derived_values_scale_with_the_map(env1_doc):
    small = _planner(untuned(env1_doc))
    big = _planner(untuned(scaled(env1_doc, 10.0)))
    s, b = small.settings, big.settings
    assert b.max_radius == pytest.approx(10 * s.max_radius, rel=1e-12)
    assert b.gamma == pytest.approx(10 * s.gamma, rel=1e-12)
    assert b.epsilon == pytest.approx(100 * s.epsilon, rel=1e-12)
    assert s.epsilon == pytest.approx(RELATIVE_EPSILON * 0.25)      # env1: P0 position 0.25
    # the relative tolerance is a fraction of each pair's variances: the same on both maps
    assert s.epsilon_rel == b.epsilon_rel == ORDER_TOLERANCE
    assert small.tree.rel == big.tree.rel == ORDER_TOLERANCE
    for pl in (small, big):
        assert pl.provenance["planner.max_radius"]["source"] == "derived"
        assert pl.provenance["steering.time_weight"]["source"] == "derived"
    # the same edge in steps on both maps (so the same number of chance checks per edge)
    for pl in (small, big):
        r = pl.settings.max_radius
        x_b = np.zeros(4)
        x_b[0] = r
        edge = pl.steering.connect(np.zeros(4), x_b)
        assert edge and edge.steps == pl.scale.steps_per_edge


def test_gamma_from_the_free_space(env1_doc):
    pl = _planner(untuned(env1_doc))
    sc = pl.scale
    assert sc.dims == 2 and sc.diagonal == pytest.approx(math.hypot(10, 10))
    # env1's obstacles cover about 4 % of the 10 x 10 box
    assert 0.9 < sc.free_fraction < 0.99
    assert pl.settings.gamma == pytest.approx(1.5 * rrg_gamma(2, 100 * sc.free_fraction))
    assert pl.settings.max_neighbors is None and pl.graph.neighbor_cap() == k_rrg(2, 2)


def test_values_the_file_sets_win(env1_doc):
    pl = _planner(env1_doc)             # env1 sets max_radius, epsilon, time_weight, ...
    assert pl.settings.max_radius == 2.5 and pl.settings.epsilon == 1e-3
    assert pl.provenance["planner.max_radius"] == {"value": 2.5, "source": "file"}
    assert pl.provenance["steering.time_weight"] == {"value": 10.0, "source": "file"}
    assert pl.steering.time_weight == 10.0
    assert pl.provenance["planner.gamma"] == {"value": 10.0, "source": "file"}
    # an absolute epsilon in the file switches the relative tolerance off (derived 0)
    assert pl.provenance["planner.epsilon_rel"]["source"] == "derived"
    assert pl.settings.epsilon_rel == 0.0 and pl.tree.rel == 0.0


def test_monte_carlo_samples_resolve_delta(env1_doc):
    doc = untuned(env1_doc)
    doc["chance"] = {"delta": 0.001}
    pl = _planner(doc)
    assert pl.chance.samples == 10_000
    assert pl.provenance["chance.samples"]["source"] == "derived"
    doc["chance"] = {"delta": 0.001, "samples": 500}
    pl = _planner(doc)
    assert pl.chance.samples == 500 and pl.warnings
    assert "chance.samples = 500" in pl.warnings[0] and "10000" in pl.warnings[0]


def test_sample_budget_follows_the_time_limit(env1_doc):
    problem, method = problem_from_dict(untuned(env1_doc))
    assert method.max_samples is None
    pl = BBT(problem, method, seed=0)
    assert pl.default_termination().sample_budget == 2000          # 1000 x d, d = 2
    assert pl.provenance["planner.max_samples"]["source"] == "derived"
    assert pl.default_termination(time_limit=5.0).sample_budget is None
    assert pl.default_termination(max_samples=77).sample_budget == 77


def test_scale_of_a_problem_with_an_exact_start():
    """A start known exactly still gets a positive covariance scale (from the process
    noise of an edge), so the tolerance is never zero by accident."""
    doc = untuned(tomllib.loads(ENV1.read_text()))
    doc["start"]["cov"] = [0.0, 0.0, 0.0, 0.0]
    doc["start"]["est_cov"] = [0.0, 0.0, 0.0, 0.0]
    problem, _ = problem_from_dict(doc)
    sc = problem_scale(problem)
    G = problem.model.G
    assert sc.cov_scale == pytest.approx((G @ G.T)[0, 0] * sc.steps_per_edge)
    assert Method().planner == "bbt"
