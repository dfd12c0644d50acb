"""``bbt check``: the probes' verdicts on the experiments and on broken problem files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.check import check_file, effective_settings, grid_widest_path, steady_state_covariance
from bbt.apps.cli import main
from bbt.apps.config import load_problem

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted((ROOT / "experiments").glob("*.toml"))
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


def _file(tmp_path, obstacles="", regions="", goal="[5.0, 8.0, 0.0, 0.0]", cov="0.01, 0.01",
          delta=0.01, extra="", name="t.toml") -> Path:
    """A 10 x 10 double-integrator problem: start (5, 2), goal as given."""
    text = f"""
name = "check-test"
[model]
type = "double_integrator"
dt = 0.1
[sensing]
noise_std = 1.0
{regions}
[environment]
bounds = [[0.0, 10.0], [0.0, 10.0]]
{obstacles}
[sampling]
low = [0.0, 0.0, 0.0, 0.0]
high = [10.0, 10.0, 0.0, 0.0]
[start]
state = [5.0, 2.0, 0.0, 0.0]
cov = [{cov}, 0.001, 0.001]
[goal]
state = {goal}
{extra}
[chance]
delta = {delta}
"""
    path = tmp_path / name
    path.write_text(text)
    return path


def _boxes(*boxes) -> str:
    return "".join(f"[[environment.obstacles]]\nbox = {list(b)}\n" for b in boxes)


def _run(capsys, *args) -> tuple[int, str]:
    code = main(["check", *map(str, args)])
    return code, capsys.readouterr().out


def _codes(out: str) -> dict[str, str]:
    found = {}
    for line in out.splitlines():
        level, _, rest = line.partition(" ")
        if level in ("OK", "WARN", "BLOCK"):
            found[rest.split(":", 1)[0]] = level
    return found


@pytest.mark.parametrize("config", EXPERIMENTS, ids=lambda p: p.stem)
def test_every_experiment_passes(config, capsys):
    code, out = _run(capsys, config)
    assert code == 0, out
    assert "BLOCK" not in out
    codes = _codes(out)
    assert codes["path"] == "OK" and codes["start_chance"] == "OK"


def test_env1_needs_information_before_the_gap(capsys):
    code, out = _run(capsys, ENV1)
    assert code == 0
    line = next(ln for ln in out.splitlines() if ln.startswith("WARN narrow_passage"))
    # the gap is 1.0 wide (x from 4.5 to 5.5); the grid resolves it to a cell (0.05)
    width = float(line.split("about ")[1].split(" wide")[0])
    assert 0.9 <= width <= 1.0
    assert "needs information" in line and "0.5" in line


def test_walled_off_goal_blocks(tmp_path, capsys):
    ring = _boxes((3, 6, 7, 6.5), (3, 9.5, 7, 10), (3, 6, 3.5, 10), (6.5, 6, 7, 10))
    code, out = _run(capsys, _file(tmp_path, obstacles=ring))
    assert code == 2
    assert _codes(out)["path"] == "BLOCK"
    assert "BLOCK path: no collision-free path at all" in out


def test_ring_with_a_door_has_a_path(tmp_path, capsys):
    ring = _boxes((3, 6, 4.8, 6.5), (5.2, 6, 7, 6.5), (3, 9.5, 7, 10), (3, 6, 3.5, 10),
                  (6.5, 6, 7, 10))
    code, out = _run(capsys, _file(tmp_path, obstacles=ring))
    assert code == 0, out
    assert _codes(out)["path"] == "OK"
    assert _codes(out)["narrow_passage"] == "WARN"     # a 0.4 door against std 0.1 x 2.33


def test_corridor_narrower_than_the_start_spread_warns_with_its_width(tmp_path, capsys):
    # a wall across the map with a 0.6 wide opening; start std 0.5
    wall = _boxes((0, 5, 4.7, 5.5), (5.3, 5, 10, 5.5))
    code, out = _run(capsys, _file(tmp_path, obstacles=wall, cov="0.25, 0.25"))
    assert code == 0, out
    line = next(ln for ln in out.splitlines() if ln.startswith("WARN narrow_passage"))
    width = float(line.split("about ")[1].split(" wide")[0])
    assert 0.5 <= width <= 0.6
    assert "start's position std is 0.5" in line
    # the same opening is fine for a start that is precise enough
    code, out = _run(capsys, _file(tmp_path, obstacles=wall, cov="0.0004, 0.0004"))
    assert _codes(out)["narrow_passage"] == "OK"


def test_goal_close_to_an_obstacle_blocks_at_the_goal(tmp_path, capsys):
    # goal 0.2 from a box; without information regions the steady-state std is ~0.19,
    # so P(collision) at the goal is far above delta = 0.01 whatever the plan
    obstacle = _boxes((5.2, 7, 6, 9))
    f = _file(tmp_path, obstacles=obstacle, delta=0.01)
    code, out = _run(capsys, f)
    assert code == 2, out
    assert _codes(out)["goal_chance"] == "BLOCK"
    # a precise sensor at the goal makes it feasible again
    region = "[[sensing.regions]]\nbox = [4.0, 7.0, 5.1, 9.0]\nnoise_std = 0.01\n"
    code, out = _run(capsys, _file(tmp_path, obstacles=obstacle, regions=region))
    assert code == 0, out
    assert _codes(out)["goal_chance"] == "OK"


def test_goal_region_probability_out_of_reach_blocks(tmp_path, capsys):
    extra = "region = { box = [4.98, 7.98, 5.02, 8.02] }\nprobability = 0.9"
    code, out = _run(capsys, _file(tmp_path, extra=extra))
    assert code == 2
    assert _codes(out)["goal_region"] == "BLOCK"


def test_information_region_outside_the_bounds_or_in_an_obstacle_warns(tmp_path, capsys):
    regions = ("[[sensing.regions]]\nbox = [11.0, 0.0, 12.0, 1.0]\nnoise_std = 0.01\n"
               "[[sensing.regions]]\nbox = [1.2, 1.2, 1.8, 1.8]\nnoise_std = 0.01\n")
    obstacle = _boxes((1, 1, 2, 2))
    code, out = _run(capsys, _file(tmp_path, obstacles=obstacle, regions=regions))
    assert code == 0, out
    assert "WARN region_outside: sensing.regions[0]" in out
    assert "WARN region_in_obstacle: sensing.regions[1]" in out


def test_bad_key_exits_2_with_the_loaders_message(tmp_path, capsys):
    f = _file(tmp_path, extra="probabilty = 0.9")
    code, out = _run(capsys, f)
    assert code == 2
    assert "BLOCK load:" in out and "goal.probabilty: unknown key" in out
    # --set reaches the loader too
    code, out = _run(capsys, ENV1, "--set", "chance.delta=2")
    assert code == 2 and "chance.delta" in out


def test_start_inside_an_obstacle_is_the_loaders_error(tmp_path, capsys):
    code, out = _run(capsys, _file(tmp_path, obstacles=_boxes((4, 1, 6, 3))))
    assert code == 2
    assert "BLOCK load:" in out and "start.state" in out and "inside an obstacle" in out


def test_start_belief_against_the_chance_constraint(tmp_path, capsys):
    # start 0.3 below an obstacle with std 0.5
    code, out = _run(capsys, _file(tmp_path, obstacles=_boxes((4, 2.3, 6, 3)),
                                   cov="0.25, 0.25"))
    assert code == 2
    assert _codes(out)["start_chance"] == "BLOCK"


def test_plot_and_json(tmp_path, capsys):
    from matplotlib.image import imread

    png, js = tmp_path / "map.png", tmp_path / "check.json"
    code, _ = _run(capsys, ENV1, "--plot", png, "--json", js)
    assert code == 0
    img = imread(png)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert float(img[..., :3].var()) > 1e-3
    doc = json.loads(js.read_text())
    assert doc["blocked"] is False
    assert {f["code"] for f in doc["findings"]} >= {"start_chance", "path", "goal_chance"}
    sources = {s["source"].split(":")[0] for s in doc["settings"]}
    assert sources == {"file", "default", "derived"}      # env1 leaves epsilon_rel derived
    assert len(doc["path"]) > 10


def test_effective_settings_sources():
    problem, method = load_problem(ENV1, ["planner.gamma=7"])
    rows = {k: (v, s) for k, v, s in effective_settings(problem, method)}
    assert rows["planner.gamma"] == (7, "file")
    assert rows["planner.max_radius"] == (2.5, "file")
    assert rows["planner.reexpand"] == (False, "default")
    assert rows["steering.time_weight"] == (10.0, "file")
    assert rows["chance.delta"] == (0.01, "file")
    assert rows["sensing.margin_sigma"][1] == "default"
    problem, method = load_problem(ENV1)
    rows = {k: (v, s) for k, v, s in effective_settings(problem, method)}
    assert rows["planner.epsilon_rel"] == (0.0, "derived: 0: planner.epsilon is set (an "
                                                "absolute tolerance)")


def test_steady_state_matches_the_recursion():
    problem, _ = load_problem(ENV1)
    m = problem.model
    P = steady_state_covariance(m, 1.0)
    X = np.zeros((4, 4))
    for _ in range(20000):
        Pm = m.A @ X @ m.A.T + m.G @ m.G.T
        X = Pm - Pm @ np.linalg.solve(Pm + np.eye(4), Pm)
    assert np.allclose(P, X, rtol=1e-6, atol=1e-12)


def test_grid_path_is_collision_free():
    problem, _ = load_problem(ROOT / "experiments" / "double_integrator_env2.toml")
    env = problem.environment
    gp = grid_widest_path(env, problem.x0[:2], problem.goal.state[:2])
    assert gp is not None
    assert env.path_free(gp.points)
    assert np.allclose(gp.points[0], problem.x0[:2])
    assert np.allclose(gp.points[-1], problem.goal.state[:2])
    assert np.isclose(env.clearance(gp.points[1:-1]).min(), gp.bottleneck)


def test_check_file_reports_load_errors_as_one_finding(tmp_path):
    rep = check_file(tmp_path / "missing.toml")
    assert rep.blocked and [f["code"] for f in rep.findings] == ["load"]
