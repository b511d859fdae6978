"""``export-lerobot --target-colour``: the framing that shows the cube to push in one colour.

The definition (``Framing``: its JSON, its checks, the view of an image by task), the exported
episode (images, task, environment state, actions), a real expert set exported through the CLI
and refused on a resume with another framing, and (slow) ``lerobot-train`` itself on such an
export, whose checkpoint ``lerobot:DIR`` recolours the camera image by the trial's task and
tells the network the task with the target colour, as the dataset stored it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import PolicyError, RequestError
from s2r_cli.export.colour_swap import with_target_colour
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.policy.env_state import EnvStateSpec
from s2r_cli.policy.framing import FULL_FRAME, Framing
from s2r_cli.policy.recolour import swap_colours
from s2r_cli.tasks import ALL_TASKS, task_by_name

RED, BLUE = (0.85, 0.1, 0.1), (0.1, 0.2, 0.85)
RGB = (("red", RED), ("blue", BLUE))
TABLE = (196, 160, 120)


def _scene(n: int = 1) -> np.ndarray:
    img = np.zeros((n, 12, 12, 3), np.uint8)
    img[:] = TABLE
    img[:, 2:5, 2:5] = np.rint(np.array(RED) * 255)
    img[:, 7:10, 7:10] = np.rint(np.array(BLUE) * 255)
    return img


def _episode(task_name: str) -> ExportEpisode:
    task = task_by_name(task_name)
    spec = EnvStateSpec(task=True, objects=False, positions=True, time=True)
    n = 3
    poses = np.zeros((n, 2, 7))
    poses[:, 0, :3] = [0.5, 0.1, 0.025]  # red
    poses[:, 1, :3] = [0.45, -0.1, 0.025]  # blue
    action = np.zeros((n, 8))
    action[:, 1] = 0.01
    action[:, 6] = 1.0
    return ExportEpisode(
        episode_id=2,
        instruction=task.instruction,
        images={"front": _scene(n)},
        state=np.zeros((n, 8)),
        action=action,
        joints=np.zeros((n, 7)),
        action_t_s=np.arange(n) * 0.1,
        source_id="ep2",
        source_path="experts/episode_000002.npz",
        env_state=spec.rows(task.name, poses, n),
        env_state_names=tuple(spec.names(["red", "blue"])),
    )


def test_the_view_recolours_only_the_other_colours_tasks() -> None:
    framing = Framing(None, target_colour="red", cube_rgb=RGB)
    image = _scene()[0]
    for task in ALL_TASKS:
        assert framing.task_seen(task).direction == task.direction
        assert framing.task_seen(task).color == "red"
        seen = framing.view(image, task)
        if task.color == "red":
            np.testing.assert_array_equal(seen, image)
        else:
            np.testing.assert_array_equal(seen, swap_colours(image, RED, BLUE))
            # the cubes traded colours (to within the rounding of the shading); the table stays
            assert np.abs(seen[3, 3].astype(int) - image[8, 8]).max() <= 5
            assert np.abs(seen[8, 8].astype(int) - image[3, 3]).max() <= 5
            np.testing.assert_array_equal(seen[0, 0], image[0, 0])
    # without a target colour the view is the crop alone, with or without a task
    np.testing.assert_array_equal(FULL_FRAME.view(image, None), image)
    with pytest.raises(PolicyError, match="recoloured by the task; no task was given"):
        framing.view(image, None)


def test_the_crop_applies_after_the_recolouring() -> None:
    framing = Framing((0.0, 0.0, 0.75, 0.75), target_colour="blue", cube_rgb=RGB)
    image = _scene()[0]
    seen = framing.view(image, task_by_name("push_left_red"))
    np.testing.assert_array_equal(seen, swap_colours(image, RED, BLUE)[:9, :9])
    assert str(framing) == "crop 0,0,0.75,0.75, the cube to push shown blue"
    assert framing.options == "{crop} 0,0,0.75,0.75 {target_colour} blue"


def test_json_round_trip_old_documents_and_bad_ones() -> None:
    framing = Framing((0.1, 0.2, 0.9, 1.0), target_colour="red", cube_rgb=RGB)
    doc = json.loads(json.dumps(framing.to_json()))
    assert doc["target_colour"] == "red" and doc["cube_rgb"]["blue"] == list(BLUE)
    assert Framing.from_json(doc, "x") == framing
    # a sidecar written before the recolouring existed: no target colour
    assert Framing.from_json({"crop": None}, "x") == FULL_FRAME
    assert "target_colour" not in FULL_FRAME.to_json()
    with pytest.raises(PolicyError, match=r"s.json: target_colour 'green': expected one of 're"):
        Framing.from_json({"crop": None, "target_colour": "green", "cube_rgb": {}}, "s.json")
    with pytest.raises(PolicyError, match=r"s.json: target_colour: needs the cubes 'red' or 'b"):
        Framing.from_json({"crop": None, "target_colour": "red", "cube_rgb": {}}, "s.json")
    bad_rgb = {"crop": None, "target_colour": "red", "cube_rgb": {"red": [1, 0.1], "blue": [0.1, 0.1, 1]}}  # fmt: skip
    with pytest.raises(PolicyError, match=r"cube 'red' rgb \[1.0, 0.1\]: expected 3 channels"):
        Framing.from_json(bad_rgb, "s.json")
    with pytest.raises(PolicyError, match='s.json: framing .*: expected "target_colour" a col'):
        Framing.from_json({"crop": None, "target_colour": 3}, "s.json")
    with pytest.raises(RequestError, match="cube colours given without a target colour"):
        Framing(None, cube_rgb=RGB)


def test_an_episode_of_the_other_colour_is_stored_recoloured_under_its_own_id() -> None:
    framing = Framing(None, target_colour="red", cube_rgb=RGB)
    red = _episode("push_right_red")
    assert with_target_colour(red, framing) is red
    blue = _episode("push_right_blue")
    seen = with_target_colour(blue, framing)
    assert seen.instruction == "push the red cube to the right"
    assert seen.source_id == "ep2"  # its one export: a resume knows it
    np.testing.assert_array_equal(seen.action, blue.action)
    np.testing.assert_array_equal(
        seen.images["front"], swap_colours(blue.images["front"], RED, BLUE)
    )
    names = list(blue.env_state_names)
    assert seen.env_state is not None and blue.env_state is not None
    assert seen.env_state[0, names.index("task.push_right_red")] == 1.0
    assert seen.env_state[0, names.index("task.push_right_blue")] == 0.0
    # the pushed (blue) cube's position is now in the red columns, as its colour is
    np.testing.assert_array_equal(
        seen.env_state[:, names.index("red.y")], blue.env_state[:, names.index("blue.y")]
    )


def test_the_cubes_poses_are_exchanged_with_their_colours() -> None:
    framing = Framing(None, target_colour="red", cube_rgb=RGB)
    a, b = np.arange(7.0), -np.arange(7.0)
    blue_task, red_task = task_by_name("push_left_blue"), task_by_name("push_left_red")
    out = framing.poses_seen({"red": a, "blue": b, "mug": a}, blue_task)
    assert out["red"] is b and out["blue"] is a and out["mug"] is a
    assert framing.poses_seen({"red": a}, blue_task) == {"blue": a}
    assert framing.poses_seen({"red": a, "blue": b}, red_task) == {"red": a, "blue": b}
    assert FULL_FRAME.poses_seen({"red": a, "blue": b}, blue_task) == {"red": a, "blue": b}


def _experts(tmp_path: Path, cli: CliRunner) -> Path:
    experts = tmp_path / "experts"
    made = cli.invoke(app, ["generate-experts", "--out", str(experts), "-n", "1", "--tasks",
                            "push_left_blue", "--images", "--set", "camera.width=64",
                            "--set", "camera.height=64"])  # fmt: skip
    assert made.exit_code == 0, made.output
    return experts


def test_cli_exports_a_blue_task_as_a_red_one_and_refuses_another_framing(tmp_path: Path) -> None:
    pytest.importorskip("lerobot", reason="needs the lerobot extra")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cli = CliRunner()
    experts = _experts(tmp_path, cli)
    out = tmp_path / "ds"
    args = ["export-lerobot", "-i", str(experts), "-o", str(out), "--repo-id", "local/red",
            "--env-state", "task,time", "--image-storage", "images"]  # fmt: skip
    first = cli.invoke(app, [*args, "--target-colour", "red"])
    assert first.exit_code == 0, first.output
    ds = LeRobotDataset("local/red", root=out)
    assert ds.meta.total_episodes == 1
    assert ds[0]["task"] == "push the red cube to the left"
    assert ds[0]["observation.environment_state"][:4].tolist() == [1.0, 0.0, 0.0, 0.0]
    sidecar = json.loads((out / "s2r_export.json").read_text())
    assert sidecar["framing"]["target_colour"] == "red"
    assert set(sidecar["framing"]["cube_rgb"]) == {"red", "blue"}
    # the same expert exported as recorded: the same actions, other images
    plain = tmp_path / "plain"
    made = cli.invoke(app, [*args[:4], str(plain), "--repo-id", "local/plain", *args[7:]])
    assert made.exit_code == 0, made.output
    as_recorded = LeRobotDataset("local/plain", root=plain)[0]
    assert float((as_recorded["action"] - ds[0]["action"]).abs().max()) == 0.0
    assert not np.array_equal(
        as_recorded["observation.images.front"], ds[0]["observation.images.front"]
    )
    again = cli.invoke(app, [*args, "--resume"])
    assert again.exit_code == 1
    assert "pass --crop none --target-colour red" in again.output
    both = cli.invoke(app, [*args, "-o", str(tmp_path / "x"), "--target-colour", "red", "--colour-swap"])  # fmt: skip
    assert both.exit_code == 1
    assert "--target-colour and --colour-swap: expected one of the two" in both.output
    bad = cli.invoke(app, [*args, "-o", str(tmp_path / "y"), "--target-colour", "green"])
    assert bad.exit_code == 1 and "--target-colour 'green': expected 'red' or 'blue'" in bad.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


@pytest.mark.slow
def test_a_checkpoint_sees_the_trial_as_its_dataset_stored_it(tmp_path: Path) -> None:
    pytest.importorskip("lerobot", reason="needs the lerobot extra")
    from lerobot_train import train_tiny_act

    from s2r_cli.policy import protocol
    from s2r_cli.policy.base import EpisodeContext
    from s2r_cli.policy.spec import make_policy

    cli = CliRunner()
    experts = _experts(tmp_path, cli)
    ds = tmp_path / "ds"
    exported = cli.invoke(app, ["export-lerobot", "-i", str(experts), "-o", str(ds), "--repo-id",
                                "local/red", "--env-state", "task,time", "--image-storage",
                                "images", "--target-colour", "red"])  # fmt: skip
    assert exported.exit_code == 0, exported.output
    folder = train_tiny_act(ds, "local/red", tmp_path / "train", dim_model=32, batch=4, steps=2)
    policy = make_policy(f"lerobot:{folder}")
    assert policy.metadata["framing"] == "full frame, the cube to push shown red"
    image = np.zeros((64, 64, 3), np.uint8)
    image[:] = TABLE
    image[10:20, 10:20] = np.rint(np.array((0.85, 0.1, 0.1)) * 255)
    image[40:50, 40:50] = np.rint(np.array((0.1, 0.2, 0.85)) * 255)
    sidecar = json.loads((ds / "s2r_export.json").read_text())
    rgb = sidecar["framing"]["cube_rgb"]
    for name in ("push_left_blue", "push_left_red"):
        task = task_by_name(name)
        obs = protocol.make_observation(
            image, [0.45, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0], 0.08, np.zeros(7), task.instruction
        )
        policy.reset(EpisodeContext(task.name, task.instruction))
        frame = policy._frame(obs)  # what the network is given, before its own resize
        want = swap_colours(image, rgb["red"], rgb["blue"]) if task.color == "blue" else image
        np.testing.assert_array_equal(frame["observation.images.front"], want)
        # the task it is told: push_left_red (the one-hot's first column), time 0
        np.testing.assert_array_equal(frame["observation.environment_state"], [1, 0, 0, 0, 0])
        assert policy.infer(obs)["actions"].shape == (8, 8)
    policy.reset(EpisodeContext("push_up_green", "push the green cube up"))
    with pytest.raises(PolicyError, match="unknown task 'push_up_green'; expected 'push_left_red'"):
        policy._frame(obs)
