"""Problem files: validation, clear errors naming file and field, and the CLI's exit code 2."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bbt.apps.cli import main
from bbt.apps.config import ConfigError, apply_overrides, load_problem, problem_from_dict

ROOT = Path(__file__).resolve().parents[1]
ENV1 = ROOT / "experiments" / "double_integrator_env1.toml"


def env1_dict() -> dict:
    return tomllib.loads(ENV1.read_text())


def test_env1_loads_into_typed_problem():
    problem, pc = load_problem(ENV1)
    assert problem.model.n == 4 and problem.model.m == 2
    np.testing.assert_allclose(problem.model.G, np.sqrt(0.1) * np.diag([0.03, 0.03, 0.02, 0.02]))
    np.testing.assert_array_equal(problem.model.C, np.eye(4))
    assert problem.delta == 0.01
    assert pc.planner == "bbt" and pc.planner_params["max_radius"] == 2.5
    assert "batch_size" not in pc.planner_params      # the declared default applies
    assert len(problem.environment.obstacles) == 2
    assert problem.environment.sensing_std(np.array([[5.0, 0.5]]))[0] == 0.01
    assert problem.environment.sensing_std(np.array([[5.0, 3.0]]))[0] == 1.0


def test_builtin_example_is_the_experiment_file():
    packaged = ROOT / "bbt" / "examples" / "double_integrator_env1.toml"
    assert packaged.read_text() == ENV1.read_text()


def _set(d, dotted, value):
    parts = dotted.split(".")
    node = d
    for p in parts[:-1]:
        node = node[p] if not p.isdigit() else node[int(p)]
    last = parts[-1]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value


_DELETE = object()

BAD = [
    ("unknown top-level key", "colour", "red", "colour: unknown key"),
    ("unknown nested key", "chance.deltta", 0.1, "chance.deltta: unknown key"),
    ("missing section", "goal", _DELETE, "goal: required key is missing"),
    ("delta above 1", "chance.delta", 1.5, "chance.delta"),
    ("delta zero", "chance.delta", 0.0, "chance.delta"),
    ("nan in start", "start.state", [5.0, float("nan"), 0.0, 0.0], "start.state"),
    ("inf in cov", "start.cov", [float("inf"), 1.0, 1.0, 1.0], "start.cov"),
    ("wrong dimension", "start.state", [5.0, 2.8, 0.0], "start.state"),
    ("non-symmetric cov", "start.cov",
     [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "start.cov: must be symmetric"),
    ("non-PSD cov", "start.cov", [1.0, -1.0, 1.0, 1.0], "start.cov: must be positive semidefinite"),
    ("est_cov above cov", "start.est_cov", [1.0, 1.0, 1.0, 1.0], "start.est_cov"),
    ("start in obstacle", "start.state", [2.0, 4.7, 0.0, 0.0], "start.state: position"),
    ("goal out of bounds", "goal.state", [11.0, 8.0, 0.0, 0.0], "goal.state: position"),
    ("inverted sampling box", "sampling.low", [0.0, 11.0, 0.0, 0.0], "sampling: inverted box"),
    ("empty sampling box", "sampling.high", [0.0, 0.0, 0.0, 0.0], "sampling: empty box"),
    ("unknown backend", "steering.backend", "warp_drive",
     "steering.backend: unknown steering backend 'warp_drive'"),
    ("bad backend option", "steering.warp", 9, "steering.warp: unknown key"),
    ("unknown model", "model.type", "hovercraft", "model.type"),
    ("unknown chance method", "chance.method", "vibes", "chance.method"),
    ("bad box", "environment.obstacles.0.box", [1.0, 1.0, 0.0, 2.0],
     "environment.obstacles[0].box"),
    ("negative noise", "sensing.noise_std", -1.0, "sensing.noise_std"),
    ("non-PD R", "controller.R", [1.0, 0.0], "controller.R"),
    ("bad planner key", "planner.batch_size", 0, "planner.batch_size"),
]


@pytest.mark.parametrize("what,key,value,expect", BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_the_field(what, key, value, expect):
    d = env1_dict()
    _set(d, key, value)
    with pytest.raises(ConfigError) as info:
        problem_from_dict(d, source="env.toml")
    msg = str(info.value)
    assert msg.startswith("env.toml: "), msg
    assert expect in msg, msg
    assert "\n" not in msg


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_malformed_toml_exit_code_2_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[model\ntype = ")
    assert main(["plan", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err and "malformed TOML" in err


def test_missing_file_exit_code_2(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_bad_field_via_subprocess_has_no_traceback(tmp_path):
    d = ENV1.read_text().replace("delta = 0.01", "delta = 2.0")
    f = tmp_path / "d.toml"
    f.write_text(d)
    proc = subprocess.run([sys.executable, "-m", "bbt", "plan", str(f)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "chance.delta" in lines[0] and str(f) in lines[0]


def test_overrides_parse_toml_values_and_strings():
    d = apply_overrides(env1_dict(), ["chance.delta=0.2", "steering.backend=closed_form",
                                      "planner.stop=\"time\"", "sampling.low=[1,1,0,0]"], "x")
    assert d["chance"]["delta"] == 0.2
    assert d["steering"]["backend"] == "closed_form"
    assert d["planner"]["stop"] == "time"
    assert d["sampling"]["low"] == [1, 1, 0, 0]
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        apply_overrides(env1_dict(), ["novalue"], "x")


def test_cli_set_override_reaches_validation(capsys):
    assert main(["plan", str(ENV1), "--set", "chance.delta=3"]) == 2
    assert "chance.delta" in capsys.readouterr().err


def _rename(d, table, old, new):
    node = d
    for p in table:
        node = node[p]
    node[new] = node.pop(old)


TYPOS = [
    (("chance",), "delta", "delat",
     "chance.delat: unknown key 'delat'; did you mean 'delta'? (chance.delta is required)"),
    ((), "environment", "enviroment",
     "enviroment: unknown key 'enviroment'; did you mean 'environment'?"),
    (("sensing",), "noise_std", "noise_sdt",
     "sensing.noise_sdt: unknown key 'noise_sdt'; did you mean 'noise_std'?"),
    (("sensing", "regions", 0), "noise_std", "noise_sdt",
     "sensing.regions[0].noise_sdt: unknown key 'noise_sdt'; did you mean 'noise_std'?"),
    (("steering",), "time_weight", "time_wieght",
     "steering.time_wieght: unknown key 'time_wieght'; did you mean 'time_weight'?"),
    (("goal",), "state", "stat", "goal.stat: unknown key 'stat'; did you mean 'state'?"),
]


@pytest.mark.parametrize("table,old,new,expect", TYPOS, ids=[t[2] for t in TYPOS])
def test_typo_names_the_key_written_and_the_valid_one(table, old, new, expect):
    d = env1_dict()
    _rename(d, table, old, new)
    with pytest.raises(ConfigError) as info:
        problem_from_dict(d, source="env.toml")
    assert str(info.value).startswith("env.toml: " + expect), str(info.value)


@pytest.mark.parametrize("key,value,syntax,example", [
    ("start.cov", "0.3,0.3,0.1,0.1", "[[a, b], [c, d]] (a matrix)",
     "--set 'start.cov=[0.3,0.3,0.1,0.1]'"),
    ("controller.Q", "1,2,3,4", "[a, b, ...] (the diagonal)", "--set 'controller.Q=[1,2,3,4]'"),
    ("sampling.low", "0,0,0,0", "[0.1, 0.2]", "--set 'sampling.low=[0,0,0,0]'"),
])
def test_set_without_brackets_shows_the_toml_list_syntax(key, value, syntax, example, capsys):
    assert main(["plan", str(ENV1), "--quiet", "--set", f"{key}={value}"]) == 2
    err = capsys.readouterr().err
    assert f"{key}: expected a TOML list" in err and syntax in err and example in err, err
    assert "list[" not in err and "float]" not in err


def test_matrix_shape_messages_use_the_right_article():
    from bbt.base.problem import a_matrix

    assert [a_matrix(n) for n in (2, 8, 11, 18, 80, 3)] == [
        "a 2x2", "an 8x8", "an 11x11", "an 18x18", "an 80x80", "a 3x3"]
    d = env1_dict()
    d["start"]["cov"] = [0.3, 0.3]
    with pytest.raises(ConfigError, match="start.cov: expected 4 diagonal entries or a 4x4 "
                                          "matrix, got 2 numbers"):
        problem_from_dict(d, source="env.toml")
    d["start"]["cov"] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ConfigError, match=r"start.cov: expected a 4x4 matrix, got shape"):
        problem_from_dict(d, source="env.toml")


def test_variances_are_accepted_instead_of_standard_deviations():
    ref, _ = problem_from_dict(env1_dict(), source="env.toml")
    d = env1_dict()
    d["noise"] = {"process_var": [0.03 ** 2, 0.03 ** 2, 0.02 ** 2, 0.02 ** 2]}
    d["sensing"]["noise_var"] = d["sensing"].pop("noise_std") ** 2
    region = d["sensing"]["regions"][0]
    region["noise_var"] = region.pop("noise_std") ** 2
    problem, _ = problem_from_dict(d, source="env.toml")
    np.testing.assert_allclose(problem.model.G, ref.model.G, rtol=1e-12)
    pts = np.array([[5.0, 0.5], [5.0, 3.0]])
    np.testing.assert_allclose(problem.environment.sensing_std(pts), [0.01, 1.0], rtol=1e-12)
    np.testing.assert_allclose(problem.environment.sensing_std(pts),
                               ref.environment.sensing_std(pts))


@pytest.mark.parametrize("edit,expect", [
    (lambda d: d["noise"].update(process_var=[1e-3] * 4),
     "noise: give exactly one of process_std (standard deviations per sqrt(second)) and "
     "process_var (variances per second), not both"),
    (lambda d: d["sensing"].update(noise_var=1.0),
     "sensing: give exactly one of noise_std (a standard deviation) and noise_var"),
    (lambda d: d["sensing"]["regions"][0].update(noise_var=1e-4),
     "sensing.regions[0]: give exactly one of noise_std"),
    (lambda d: d["sensing"]["regions"][0].pop("noise_std"),
     "sensing.regions[0]: needs noise_std (a standard deviation) or noise_var (a variance)"),
    (lambda d: d.update(noise={"process_var": [1e-3] * 3}),
     "noise.process_var: double_integrator needs 4 values"),
    (lambda d: d.update(noise={"process_var": [1e-3, -1.0, 0.0, 0.0]}),
     "noise.process_var[1]"),
    (lambda d: d["sensing"].update(noise_std=None) or d["sensing"].pop("noise_std")
     or d["sensing"].update(noise_var=0.0), "sensing.noise_var"),
])
def test_std_and_var_exclusive_and_checked(edit, expect):
    d = env1_dict()
    edit(d)
    with pytest.raises(ConfigError) as info:
        problem_from_dict(d, source="env.toml")
    assert expect in str(info.value), str(info.value)


def test_sampling_box_defaults_to_the_bounds_angles_and_the_start_goal_range():
    """Without [sampling]: positions over the bounds, angles over [-pi, pi], the other
    states between their start and goal values; a written [sampling] wins."""
    doc = tomllib.loads((ROOT / "experiments" / "dubins.toml").read_text())
    written, _ = problem_from_dict(doc)
    doc.pop("sampling")
    problem, _ = problem_from_dict(doc)
    (x0, x1), (y0, y1) = doc["environment"]["bounds"]
    np.testing.assert_array_equal(problem.sample_low, [x0, y0, -np.pi])
    np.testing.assert_array_equal(problem.sample_high, [x1, y1, np.pi])
    assert not np.array_equal(written.sample_low, problem.sample_low)   # dubins.toml sets it
    env1 = tomllib.loads((ROOT / "experiments" / "double_integrator_env1.toml").read_text())
    env1.pop("sampling")
    problem, _ = problem_from_dict(env1)
    (x0, x1), (y0, y1) = env1["environment"]["bounds"]
    np.testing.assert_array_equal(problem.sample_low, [x0, y0, 0.0, 0.0])   # rest states
    np.testing.assert_array_equal(problem.sample_high, [x1, y1, 0.0, 0.0])


def test_goal_region_as_a_bare_list():
    doc = tomllib.loads((ROOT / "experiments" / "single_integrator_wall.toml").read_text())
    x, y = doc["goal"]["state"]
    doc["goal"]["region"] = [x - 1.0, y - 1.0, x + 1.0, y + 1.0]
    doc["goal"]["probability"] = 0.9
    problem, _ = problem_from_dict(doc)
    assert problem.goal.region.bounds == (x - 1.0, y - 1.0, x + 1.0, y + 1.0)
    doc["goal"]["region"] = [[x - 1, y - 1], [x + 1, y - 1], [x, y + 1]]
    problem, _ = problem_from_dict(doc)
    assert problem.goal.region.area == pytest.approx(2.0)
    doc["goal"]["region"] = [x - 1.0, y + 1.0, x + 1.0, y - 1.0]
    with pytest.raises(ConfigError, match="goal.region"):
        problem_from_dict(doc)
