import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.config import (
    EXPERT_SEGMENTS,
    REPO_CONFIG_DIR,
    SECTIONS,
    TASK_COLORS,
    Config,
    config_from_dict,
    load_config,
)
from s2r_cli.errors import ConfigError
from s2r_cli.experts.scripted import SCHEDULE, ScriptedPusher, segment_counts
from s2r_cli.tasks import COLORS


def test_repo_configs_equal_the_embedded_defaults():
    """configs/*.yaml document the defaults; they must not drift from the code."""
    assert load_config(config_dir=REPO_CONFIG_DIR) == Config()
    assert sorted(p.stem for p in REPO_CONFIG_DIR.glob("*.yaml")) == sorted(SECTIONS)


def test_set_overrides_one_value():
    cfg = load_config(overrides=["executor.max_step_m=0.005", "camera.width=1000"])
    assert cfg.executor.max_step_m == 0.005 and cfg.camera.width == 1000
    assert cfg.executor.kind == "joint"


def test_config_file_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        yaml.safe_dump({"executor": {"kind": "cartesian"}, "lab": {"placement_error_std_m": 0.0}})
    )
    cfg = load_config(f)
    assert cfg.executor.kind == "cartesian" and cfg.lab.placement_error_std_m == 0.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["executor.foo=1"], "unknown key 'executor.foo'; valid keys: 'kind', 'max_step_m'"),
        (["nosection.x=1"], "unknown key 'nosection'; valid keys: 'robot', 'executor'"),
        (["executor.max_step_m=-1"], "executor.max_step_m: Input should be greater than 0"),
        (["executor.kind=magic"], "executor.kind"),
        (["executor"], "expected dotted.key=value"),
    ],
)
def test_bad_overrides_name_the_key(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_config(overrides=overrides)


def test_malformed_yaml_names_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("executor: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="missing.yaml: config file not found"):
        load_config(tmp_path / "missing.yaml")


# --- combinations that cannot work: one line naming keys, values and what is expected -------


def _message(overrides: list[str]) -> str:
    with pytest.raises(ConfigError) as exc:
        load_config(overrides=overrides)
    message = str(exc.value)
    assert "\n" not in message and message.startswith("config: ")
    return message


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            ["expert.k_actions=1", "expert.m_chunks=2"],
            "expert.m_chunks=2 x expert.k_actions=1 = 2 actions: expected at least 5 (one per "
            "segment: reach, descend, close, push, retract)",
        ),
        (
            ["robot.gripper_closed_width_m=0.05", "robot.gripper_open_width_m=0.05"],
            "robot.gripper_closed_width_m=0.05: expected below robot.gripper_open_width_m=0.05",
        ),
        (
            ["safety.workspace_min_m=[0.8, -0.45, 0.0]"],
            "safety.workspace_min_m=(0.8, -0.45, 0.0), safety.workspace_max_m=(0.75, 0.45, 0.7): "
            "expected min < max on every axis (x: 0.8 >= 0.75)",
        ),
        (
            ["safety.min_height_above_table_m=0.7"],
            "safety.min_height_above_table_m=0.7: expected below the workspace top",
        ),
        (["scene.table_x_m=[0.1, 1.0]"], "scene.table_x_m=(0.1, 1.0): expected (min, max) with"),
        (
            ["scene.cubes=[{name: green, rgba: [0, 1, 0, 1]}, {name: blue, rgba: [0, 0, 1, 1]}]"],
            "scene.cubes: names ['green', 'blue']: expected one cube per task colour, 'red' and "
            "'blue'",
        ),
        (
            ["scene.cubes=[{name: red, rgba: [1, 0, 0, 1]}, {name: red, rgba: [1, 0, 0, 1]}]"],
            "scene.cubes: names ['red', 'red']",
        ),
        (
            ["scene.cubes=[{name: red, rgba: [255, 0, 0, 1]}, {name: blue, rgba: [0, 0, 1, 1]}]"],
            "scene.cubes 'red' rgba=(255.0, 0.0, 0.0, 1.0): expected values in [0, 1]",
        ),
        (["camera.target_m=[1.25, 0.0, 0.65]"], "camera.eye_m=(1.25, 0.0, 0.65): expected away"),
        (["camera.up=[-0.8, 0.0, -0.65]"], "camera.up=(-0.8, 0.0, -0.65): expected a non-zero"),
        (["camera.up=[0, 0, 0]"], "camera.up=(0.0, 0.0, 0.0): expected a non-zero direction"),
        (["tasks.region_x_m=[0.6, 0.4]"], "tasks.region_x_m=(0.6, 0.4): expected (min, max)"),
        (
            ["tasks.region_y_m=[0.0, 0.1]"],
            "tasks.region_y_m=(0.0, 0.1) is 0.1 m wide: expected wider than "
            "tasks.push_distance_m=0.12",
        ),
        (
            ["tasks.success_distance_m=0.2"],
            "tasks.success_distance_m=0.2: expected at most tasks.push_distance_m=0.12",
        ),
        (
            ["sim.control_rate_hz=1000"],
            "sim.control_rate_hz=1000.0: expected at most 1 / sim.time_step_s = 240 Hz",
        ),
        (
            ["tasks.region_x_m=[0.4, 1.1]"],
            "tasks.region_x_m=(0.4, 1.1): expected inside the table scene.table_x_m=(-0.2, 1.0)",
        ),
        (
            ["safety.workspace_max_m=[0.55, 0.45, 0.7]"],
            "tasks.region_x_m=(0.4, 0.6): expected inside the workspace "
            "safety.workspace_min_m/max_m x = (0.15, 0.55)",
        ),
        (
            ["expert.push_z_m=0.06"],
            "expert.push_z_m=0.06: expected below the cube top scene.cube_size_m=0.05",
        ),
        (
            ["expert.push_z_m=0.005"],
            "expert.push_z_m=0.005: expected within the safety envelope's heights [0.012, 0.7] m",
        ),
        (["expert.retract_z_m=0.9"], "expert.retract_z_m=0.9: expected within the safety"),
    ],
)
def test_impossible_combinations_are_one_line_errors(overrides, expected):
    assert expected in _message(overrides)


def test_every_problem_is_reported_at_once():
    message = _message(
        [
            "expert.k_actions=1",
            "expert.m_chunks=2",
            "robot.gripper_closed_width_m=0.08",
            "robot.gripper_open_width_m=0.05",
            "executor.max_step_m=-1",
        ]
    )
    assert message.count("; ") == 2
    for key in ("expert.m_chunks=2", "robot.gripper_closed_width_m=0.08", "executor.max_step_m"):
        assert key in message


def test_boundaries_of_the_combination_checks_are_valid():
    cfg = load_config(
        overrides=[
            "expert.m_chunks=1",
            "expert.k_actions=5",  # one action per segment
            "tasks.success_distance_m=0.12",  # = push_distance_m
            "robot.gripper_closed_width_m=0.079",
        ]
    )
    assert cfg.expert.m_chunks * cfg.expert.k_actions == 5
    assert ScriptedPusher(cfg.expert, cfg.tasks, cfg.scene).n_actions == 5
    assert segment_counts(5) == (1, 1, 1, 1, 1)


def test_saved_config_with_a_bad_combination_names_the_file():
    data = Config().model_dump(mode="json")
    data["expert"]["k_actions"] = 1
    data["expert"]["m_chunks"] = 2
    with pytest.raises(ConfigError, match=r"^manifest\.json: config: expert\.m_chunks=2 x "):
        config_from_dict(data, "manifest.json")


def test_config_constants_match_the_code_they_stand_for():
    assert TASK_COLORS == COLORS
    assert tuple(name for name, _, _ in SCHEDULE) == EXPERT_SEGMENTS


def test_generate_experts_with_a_bad_combination_fails_in_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "experts"
    result = CliRunner().invoke(
        app,
        ["generate-experts", "--set", "expert.k_actions=1", "--set", "expert.m_chunks=2",
         "--out", str(out), "-n", "1"],
    )  # fmt: skip
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        "error: config: expert.m_chunks=2 x expert.k_actions=1 = 2 actions: expected at least 5 "
        "(one per segment: reach, descend, close, push, retract)"
    ]
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert not out.exists() and list(tmp_path.iterdir()) == []


# --- the test suite's own rule (tests/conftest.py): under CI=true a skip fails ----------------


def test_under_ci_a_skipped_test_fails(tmp_path):
    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_deps.py").write_text(
        "import pytest\n\n"
        "def test_needs_a_missing_dependency():\n"
        "    pytest.importorskip('s2r_no_such_dependency')\n\n"
        "@pytest.mark.xfail(reason='a known failure stays an xfail')\n"
        "def test_known_failure():\n"
        "    assert False\n"
    )

    def run(ci: str | None) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k != "CI"}
        if ci is not None:
            env["CI"] = ci
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore"]
        return subprocess.run(
            cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
        )

    local = run(None)
    assert local.returncode == 0 and "1 skipped, 1 xfailed" in local.stdout, local.stdout
    ci = run("true")
    assert ci.returncode == 1, ci.stdout
    assert "1 failed, 1 xfailed" in ci.stdout
    assert "skipped under CI=true (CI must install every dependency)" in ci.stdout
