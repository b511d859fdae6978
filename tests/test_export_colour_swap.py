"""``export-lerobot --colour-swap``: the recolouring (properties on synthetic images), the swapped
episode (task, environment state, actions), and a real expert set exported and resumed through
the CLI into a dataset LeRobot loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import RequestError
from s2r_cli.export.colour_swap import colour_swapped, cube_colours, swap_colours
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.policy.env_state import EnvStateSpec

RED, BLUE = (0.85, 0.1, 0.1), (0.1, 0.2, 0.85)
TABLE = (196, 160, 120)
COLOURS = {"red": RED, "blue": BLUE}


def _scene(shade_red: float = 1.0, shade_blue: float = 1.0) -> np.ndarray:
    img = np.zeros((1, 12, 12, 3), np.uint8)
    img[:] = TABLE
    img[0, 2:5, 2:5] = np.rint(np.array(RED) * 255 * shade_red)
    img[0, 7:10, 7:10] = np.rint(np.array(BLUE) * 255 * shade_blue)
    img[0, 0, 11] = (230, 230, 230)  # the robot: grey
    return img


@pytest.mark.parametrize("shade", [1.0, 0.6, 0.3])
def test_cube_pixels_trade_colours_and_nothing_else_changes(shade: float) -> None:
    img = _scene(shade, shade)
    out = swap_colours(img, RED, BLUE)
    # atol: the input's rounding, scaled up to 8.5x by the channel ratios
    np.testing.assert_allclose(out[0, 3, 3], np.array(BLUE) * 255 * shade, atol=5)
    np.testing.assert_allclose(out[0, 8, 8], np.array(RED) * 255 * shade, atol=5)
    untouched = np.ones((12, 12), bool)
    untouched[2:5, 2:5] = untouched[7:10, 7:10] = False
    np.testing.assert_array_equal(out[0][untouched], img[0][untouched])
    # swapping twice gives the scene back (up to rounding)
    again = swap_colours(out, RED, BLUE)
    assert np.abs(again.astype(int) - img.astype(int)).max() <= 5


def test_a_noisy_table_is_never_taken_for_a_cube() -> None:
    rng = np.random.default_rng(0)
    table = np.clip(np.array(TABLE) + rng.normal(0, 12, (1, 40, 40, 3)), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(swap_colours(table, RED, BLUE), table)


def _episode(task: str, instruction: str, spec: EnvStateSpec) -> ExportEpisode:
    n = 3
    poses = np.zeros((n, 2, 7))
    poses[:, 0, :3] = [0.5, 0.1, 0.025]  # red
    poses[:, 1, :3] = [0.45, -0.1, 0.025]  # blue
    rng = np.random.default_rng(1)
    action = np.zeros((n, 8))
    action[:, :3] = rng.normal(0, 0.01, (n, 3))
    action[:, 6] = 1.0
    return ExportEpisode(
        episode_id=4,
        instruction=instruction,
        images={"front": np.repeat(_scene(), n, axis=0)},
        state=np.zeros((n, 8)),
        action=action,
        joints=np.zeros((n, 7)),
        action_t_s=np.arange(n) * 0.1,
        source_id="ep4",
        source_path="experts/episode_000004.npz",
        env_state=spec.rows(task, poses, n),
        env_state_names=tuple(spec.names(["red", "blue"])),
    )


def test_the_swapped_episode_has_the_other_colour_task_and_the_same_actions() -> None:
    spec = EnvStateSpec(task=True, objects=False, positions=True, time=True)
    ep = _episode("push_right_red", "push the red cube to the right", spec)
    sw = colour_swapped(ep, COLOURS)
    assert sw.instruction == "push the blue cube to the right" and sw.source_id == "ep4+swap"
    np.testing.assert_array_equal(sw.action, ep.action)
    names = list(ep.env_state_names)
    assert ep.env_state is not None and sw.env_state is not None
    assert sw.env_state[0, names.index("task.push_right_blue")] == 1.0
    assert sw.env_state[0, names.index("task.push_right_red")] == 0.0
    # the object columns swap with the colours: "blue" is now where red was
    np.testing.assert_array_equal(
        sw.env_state[:, names.index("blue.x")], ep.env_state[:, names.index("red.x")]
    )
    np.testing.assert_array_equal(sw.env_state[:, -1], ep.env_state[:, -1])  # time
    np.testing.assert_array_equal(
        sw.images["front"][0, 3, 3], swap_colours(_scene(), RED, BLUE)[0, 3, 3]
    )


def test_colours_other_than_the_tasks_are_refused() -> None:
    with pytest.raises(RequestError, match="needs the cubes 'red' or 'blue'.*has 'red' or 'green'"):
        cube_colours([("red", RED), ("green", (0.1, 0.8, 0.1))])
    with pytest.raises(RequestError, match=r"cube 'blue' rgb \[0.0, 0.2, 0.85\]: expected every"):
        cube_colours([("red", RED), ("blue", (0.0, 0.2, 0.85))])


def test_cli_exports_each_episode_twice_and_resumes_without_duplicates(tmp_path: Path) -> None:
    pytest.importorskip("lerobot", reason="needs the lerobot extra")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cli = CliRunner()
    experts = tmp_path / "experts"
    made = cli.invoke(app, ["generate-experts", "--out", str(experts), "-n", "1", "--tasks",
                            "push_left_red", "--images", "--set", "camera.width=64",
                            "--set", "camera.height=64"])  # fmt: skip
    assert made.exit_code == 0, made.output
    out = tmp_path / "ds"
    args = ["export-lerobot", "-i", str(experts), "-o", str(out), "--repo-id", "local/swap",
            "--env-state", "task,time", "--image-storage", "images", "--colour-swap"]  # fmt: skip
    first = cli.invoke(app, args)
    assert first.exit_code == 0, first.output
    ds = LeRobotDataset("local/swap", root=out)
    assert ds.meta.total_episodes == 2
    a, b = ds[0], ds[ds.meta.episodes["length"][0]]
    assert a["task"] == "push the red cube to the left"
    assert b["task"] == "push the blue cube to the left"
    assert a["observation.environment_state"][:4].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert b["observation.environment_state"][:4].tolist() == [0.0, 1.0, 0.0, 0.0]
    assert float((a["action"] - b["action"]).abs().max()) == 0.0
    assert not np.array_equal(a["observation.images.front"], b["observation.images.front"])
    again = cli.invoke(app, [*args, "--resume"])
    assert again.exit_code == 0, again.output
    assert LeRobotDataset("local/swap", root=out).meta.total_episodes == 2
    bad = cli.invoke(app, [*args[:-1], "--no-images", "--colour-swap", "-o", str(tmp_path / "x")])
    assert bad.exit_code == 1 and "--colour-swap: there are no images to recolour" in bad.output
