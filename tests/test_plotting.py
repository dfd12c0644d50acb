"""Figures: a failed run shows its rejections, big trees are drawn in part, ellipses match."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest

from bbt.api import plan
from bbt.apps import plotting
from bbt.apps.config import load_problem

matplotlib.use("Agg")
ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


def test_ellipse_collection_matches_single_ellipse():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(20, 2, 2))
    covs = M @ np.swapaxes(M, 1, 2)
    w, h, ang = plotting._ellipse_params(covs, 2.0)
    for i in range(len(covs)):
        e = plotting.ellipse((0, 0), covs[i], 2.0)
        assert w[i] == pytest.approx(e.width, rel=1e-9, abs=1e-12)
        assert h[i] == pytest.approx(e.height, rel=1e-9, abs=1e-12)
        assert np.cos(np.radians(2 * (ang[i] - e.angle))) == pytest.approx(1.0, abs=1e-9)


def test_failed_run_figure_shows_rejections_and_subset(tmp_path, monkeypatch):
    problem, method = load_problem(ENV1, ["chance.delta=1e-6"])
    res = plan(problem, method, seed=0, max_samples=200)
    assert not res
    monkeypatch.setattr(plotting, "MAX_EDGES", 100)
    monkeypatch.setattr(plotting, "MAX_ELLIPSES", 50)
    fig = plotting.plot_result(res, problem)
    ax = fig.axes[0]
    assert "NO SOLUTION" in ax.get_title()
    texts = [t.get_text() for t in ax.texts]
    n_edges = res.stats["edges"]
    assert any(f"showing 100 of {n_edges} edges" in t for t in texts)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lb.startswith("chance-rejected step") for lb in labels)
    assert any("tightest rejection" in lb for lb in labels)
    assert any("2-sigma ellipse of position block of P" in lb for lb in labels)
    from matplotlib.collections import EllipseCollection
    ells = [c for c in ax.collections if isinstance(c, EllipseCollection)]
    assert len(ells) == 1 and len(ells[0].get_offsets()) == 50
    fig.savefig(tmp_path / "f.png")
