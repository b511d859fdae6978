"""``s2r export-lerobot --env-state`` and co-training (``--resume`` from a second source): the
vector's values against the source files, the sidecar, and each mismatch as one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import InputError, RequestError
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.export.sources import _env_state
from s2r_cli.policy.env_state import (
    EnvStateSpec,
    parse_env_state,
    spec_for_size,
    state_rows,
    task_one_hot,
)
from s2r_cli.recording.reader import asof_indices, read_episode_bag
from s2r_cli.tasks import TASK_NAMES

pytest.importorskip("lerobot", reason="needs the lerobot extra")

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    return " ".join(result.output.split())


def env_rows(root: Path) -> np.ndarray:
    import pandas as pd

    frames = pd.concat(pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet")))
    frames = frames.sort_values("index")
    return np.stack(frames["observation.environment_state"].to_numpy())


def state_column(root: Path) -> np.ndarray:
    import pandas as pd

    frames = pd.concat(pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet")))
    return np.stack(frames.sort_values("index")["observation.state"].to_numpy())


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """An expert set with images (one push_right_blue episode) and its sim replay session."""
    root = tmp_path_factory.mktemp("envstate")
    experts, session = root / "experts", root / "runs" / "sim"
    made = run(
        "generate-experts", "--out", str(experts), "-n", "1", "--tasks", "push_right_blue",
        "--images", *SMALL_CAMERA,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    played = run(
        "replay", "--experts", str(experts), "--backend", "sim", "--out", str(session),
        *SMALL_CAMERA,
    )  # fmt: skip
    assert played.exit_code == 0, played.output
    return experts, session


def test_the_layout_is_fixed_and_documented() -> None:
    assert TASK_NAMES == ("push_left_red", "push_left_blue", "push_right_red", "push_right_blue")
    np.testing.assert_array_equal(task_one_hot("push_right_red"), [0, 0, 1, 0])
    spec = parse_env_state("task,objects")
    assert spec == EnvStateSpec(True, True) and str(spec) == "task,objects"
    assert spec.names(("red", "blue"))[:5] == [
        "task.push_left_red", "task.push_left_blue", "task.push_right_red",
        "task.push_right_blue", "red.x",
    ]  # fmt: skip
    assert spec.size(2) == 18 and spec_for_size(14, 2) == EnvStateSpec(False, True)
    assert spec_for_size(4, 2) == EnvStateSpec(True, False) and spec_for_size(2, 2) is None
    assert parse_env_state(None) is None
    with pytest.raises(InputError, match="expected one of task, objects, task,objects"):
        parse_env_state("task,task")
    with pytest.raises(InputError, match="objects and positions exclude each other"):
        parse_env_state("objects,positions")


def test_positions_are_the_object_positions_only() -> None:
    spec = parse_env_state("task,positions")
    assert spec == EnvStateSpec(True, False, True) and str(spec) == "task,positions"
    assert spec.size(2) == 10 and spec_for_size(10, 2) == spec
    assert spec_for_size(6, 2) == EnvStateSpec(False, False, True)
    assert spec.names(("red", "blue"))[4:] == [
        "red.x",
        "red.y",
        "red.z",
        "blue.x",
        "blue.y",
        "blue.z",
    ]
    poses = np.arange(2 * 2 * 7, dtype=float).reshape(2, 2, 7)  # (T, objects, pose)
    rows = spec.rows("push_left_blue", poses, 2)
    np.testing.assert_array_equal(rows[:, :4], [[0, 1, 0, 0]] * 2)
    np.testing.assert_array_equal(rows[:, 4:], poses[..., :3].reshape(2, 6))
    vec = spec.vector("push_left_blue", ("red", "blue"), {"red": poses[1, 0], "blue": poses[1, 1]})
    np.testing.assert_array_equal(vec, rows[1])
    # every size s2r writes names one layout: what lerobot:DIR reads a checkpoint's layout from
    names = ("task", "objects", "task,objects", "positions", "task,positions")
    with_time = (*names, *(f"{n},time" for n in names), "time")
    sizes = [s.size(2) for s in map(parse_env_state, with_time)]
    assert len(set(sizes)) == 11
    assert all(spec_for_size(s.size(2), 2) == s for s in map(parse_env_state, with_time))


def test_time_is_the_action_index_last() -> None:
    spec = parse_env_state("task,objects,time")
    assert spec == EnvStateSpec(True, True, False, True) and str(spec) == "task,objects,time"
    assert spec.size(2) == 19 and spec.names(("red", "blue"))[-1] == "time.action_index"
    poses = np.zeros((3, 2, 7))
    rows = spec.rows("push_right_red", poses, 3)
    np.testing.assert_array_equal(rows[:, -1], [0, 1, 2])  # frame i is the start of action i
    np.testing.assert_array_equal(rows[:, :4], [[0, 0, 1, 0]] * 3)
    only = parse_env_state("time")
    np.testing.assert_array_equal(only.rows("push_left_red", None, 4), [[0], [1], [2], [3]])
    vec = spec.vector(
        "push_right_red", ("red", "blue"), {"red": poses[0, 0], "blue": poses[0, 1]}, 16
    )
    assert vec.shape == (19,) and vec[-1] == 16.0
    # with one object positions,time (3 + 1) and task (4) have one size: it names neither
    assert parse_env_state("positions,time").size(1) == parse_env_state("task").size(1)
    assert spec_for_size(4, 1) is None


def test_state_quaternion_is_continuous_around_the_tcp_pointing_down() -> None:
    # w ~ 0: the w >= 0 convention flips qx with the sign of measurement noise
    poses = np.array([[0.4, 0, 0.3, 1.0, 0, 0, 1e-6], [0.4, 0, 0.3, -1.0, 1e-5, 0, 2e-6]])
    rows = state_rows(poses, np.array([0.08, 0.07]))
    np.testing.assert_array_equal(rows[:, 3], [1.0, 1.0])
    np.testing.assert_array_equal(rows[1], [0.4, 0, 0.3, 1.0, -1e-5, 0, -2e-6, 0.07])
    assert rows.shape == (2, 8) and poses[1, 3] == -1.0  # the input is left alone


def test_objects_need_recorded_object_poses() -> None:
    with pytest.raises(
        RequestError,
        match=r"bag_x: env_state objects needs recorded object poses \(/s2r/objects or /s2r/objects/measured\)",
    ):
        _env_state(EnvStateSpec(False, True), "bag_x", "push_left_red", (), None, 3)
    rows, names = _env_state(EnvStateSpec(True, False), "bag_x", "push_left_blue", (), None, 3)
    assert rows is not None and rows.shape == (3, 4) and names[1] == "task.push_left_blue"
    np.testing.assert_array_equal(rows[:, 1], 1.0)


def test_bad_env_state_is_one_line(sources: tuple[Path, Path], tmp_path: Path) -> None:
    experts, _ = sources
    res = run("export-lerobot", "--source", str(experts), "--out", str(tmp_path / "d"), "--repo-id",
              "local/d", "--env-state", "colour")  # fmt: skip
    assert (
        "error: --env-state 'colour': expected one of task, objects, task,objects, positions, "
        "task,positions" in error_line(res)
    )


@pytest.mark.slow
def test_env_state_values_and_co_training(sources: tuple[Path, Path], tmp_path: Path) -> None:
    experts, session = sources
    out = tmp_path / "cotrain"
    common = ["--out", str(out), "--repo-id", "local/cotrain", "--env-state", "task,objects"]
    first = run("export-lerobot", "--source", str(experts), *common)
    assert first.exit_code == 0, first.output
    es = load_expert_set(experts)
    ep = es.load(es.episode_ids[0], with_images=False)
    idx = asof_indices(ep.t_s, ep.action_t_s, 0.05)
    rows = env_rows(out)
    assert rows.shape == (64, 18)
    assert np.all(state_column(out)[:, 3] > 0.9)  # TCP pointing down: qx ~ +1 throughout
    np.testing.assert_array_equal(rows[:, :4], np.tile([0, 0, 0, 1.0], (64, 1)))
    np.testing.assert_allclose(rows[:, 4:], ep.object_poses[idx].reshape(64, 14), atol=1e-6)
    # at the action start: the pushed cube (blue, the second object) moves during the episode
    assert rows[-1, 11 + 1] < rows[0, 11 + 1] - 0.05

    # co-training: the sim replay session appended with --resume
    mismatch = run(
        "export-lerobot", "--source", str(session), *common[:4], "--env-state", "task", "--resume"
    )
    assert (
        "features differ: the dataset has observation.environment_state task,objects, this run "
        "--env-state task; pass --env-state task,objects"
    ) in error_line(mismatch)
    no_images = run("export-lerobot", "--source", str(session), *common, "--no-images", "--resume")
    assert "features differ: the dataset has observation.images.front; pass --images" in error_line(
        no_images
    )
    second = run("export-lerobot", "--source", str(session), *common, "--resume")
    assert second.exit_code == 0, second.output
    sidecar = json.loads((out / "s2r_export.json").read_text())
    assert sidecar["env_state"] == "task,objects" and len(sidecar["env_state_names"]) == 18
    assert [s["kind"] for s in sidecar["sources"]] == ["expert set", "session"]
    assert len(sidecar["episodes"]) == 2
    bag = read_episode_bag(next((session / "bags").iterdir()))
    both = env_rows(out)
    assert both.shape[0] == 64 + len(bag.target_t_s)
    i_obj = asof_indices(bag.object_t_s, bag.target_t_s, 0.25)
    np.testing.assert_allclose(both[64:, 4:], bag.object_poses[i_obj].reshape(-1, 14), atol=1e-6)
    again = run(
        "export-lerobot", "--source", str(session), *common, "--resume"
    )  # nothing new: kept
    assert again.exit_code == 0 and "skipped" in again.output


@pytest.mark.slow
def test_state_only_export_without_images(sources: tuple[Path, Path], tmp_path: Path) -> None:
    experts, _ = sources
    out = tmp_path / "state"
    res = run("export-lerobot", "--source", str(experts), "--out", str(out), "--repo-id", "local/state",
              "--env-state", "objects", "--no-images")  # fmt: skip
    assert res.exit_code == 0, res.output
    info = json.loads((out / "meta" / "info.json").read_text())
    assert not any(k.startswith("observation.images") for k in info["features"])
    assert info["features"]["observation.environment_state"]["shape"] == [14]
    assert info["features"]["observation.environment_state"]["names"][0] == "red.x"
