"""The environment-state path end to end: ``s2r export-lerobot --env-state task,objects,time
--no-images`` -> ``lerobot-train`` itself (a tiny ACT, a few CPU steps, offline) -> the
checkpoint as ``lerobot:DIR`` -> ``s2r evaluate`` one trial on sim; and a checkpoint whose
environment state fits no layout is refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from lerobot_train import train_tiny_act
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.env_state import ENV_STATE_KEY
from s2r_cli.policy.spec import make_policy

pytest.importorskip("lerobot", reason="needs the lerobot extra")

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("e2e")
    experts, ds = root / "experts", root / "ds"
    made = run("generate-experts", "--out", str(experts), "-n", "1", *SMALL_CAMERA)
    assert made.exit_code == 0, made.output
    exported = run(
        "export-lerobot", "--source", str(experts), "--out", str(ds), "--repo-id", "local/e2e",
        "--env-state", "task,objects,time", "--no-images",
    )  # fmt: skip
    assert exported.exit_code == 0, exported.output
    folder = train_tiny_act(ds, "local/e2e", root / "train", dim_model=64, batch=8, steps=4)
    config = json.loads((folder / "config.json").read_text())
    assert config["input_features"]["observation.environment_state"] == {
        "type": "ENV",
        "shape": [19],
    }
    assert not any(k.startswith("observation.images") for k in config["input_features"])
    return folder


def _obs(**poses: np.ndarray) -> dict[str, object]:
    return protocol.make_observation(
        np.zeros((64, 64, 3), dtype=np.uint8),
        [0.45, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0],
        0.08,
        np.zeros(7),
        "push the red cube to the left",
        object_poses=poses or None,
    )


@pytest.mark.slow
def test_trained_checkpoint_fills_the_environment_state(checkpoint: Path) -> None:
    policy = make_policy(f"lerobot:{checkpoint}")
    assert policy.metadata["env_state"] == "task,objects,time"
    cube = np.array([0.5, 0.0, 0.025, 0, 0, 0, 1.0])
    other = np.array([0.5, 0.2, 0.025, 0, 0, 0, 1.0])
    policy.reset(EpisodeContext("push_left_red", "push the red cube to the left"))
    frame = policy._frame(_obs(red=cube, blue=other))  # what the network is given
    vec = frame[ENV_STATE_KEY]
    np.testing.assert_array_equal(vec[:4], [1, 0, 0, 0])
    np.testing.assert_allclose(vec[4:18], np.concatenate([cube, other]))
    assert vec[18] == 0.0  # time: no action executed yet
    a = policy.infer(_obs(red=cube, blue=other))["actions"]
    assert a.shape == (8, 8)
    assert policy._frame(_obs(red=cube, blue=other))[ENV_STATE_KEY][18] == 8.0  # k = 8 later
    with pytest.raises(PolicyError, match=r"environment_state \(task,objects,time\) needs the obj"):
        policy.infer(_obs())
    with pytest.raises(PolicyError, match=r"needs the poses of \['red', 'blue'\].*\['red'\]"):
        policy.infer(_obs(red=cube))
    policy.reset(None)  # no context: the prompt names the task
    b = policy.infer(_obs(red=cube, blue=other))["actions"]
    np.testing.assert_array_equal(a, b)  # the same vector (ACT infers without sampling)


@pytest.mark.slow
def test_trained_checkpoint_is_evaluated_on_sim(checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    res = run(
        "evaluate", "--policy", f"lerobot:{checkpoint}", "--backend", "sim", "--trials", "1",
        "--tasks", "push_left_red", "--device", "cpu", "--out", str(out), *SMALL_CAMERA,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "evaluation.json").read_text())
    assert (
        doc["overall"]["trials"] == 1 and doc["policy_metadata"]["env_state"] == "task,objects,time"
    )
    assert doc["trials"][0]["chunks"] >= 1  # chunks of the trained policy were executed


@pytest.mark.slow
def test_checkpoint_of_another_environment_state_size_is_refused(
    checkpoint: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(checkpoint, bad)
    config = json.loads((bad / "config.json").read_text())
    config["input_features"]["observation.environment_state"]["shape"] = [25]
    (bad / "config.json").write_text(json.dumps(config))
    res = run("evaluate", "--policy", f"lerobot:{bad}", "--backend", "sim", "--trials", "1",
              "--out", str(tmp_path / "e"))  # fmt: skip
    assert res.exit_code == 1
    assert (
        f"lerobot:{bad}: observation.environment_state has shape [25]; s2r fills task (4), "
        "objects (14), task,objects (18), positions (6), task,positions (10), task,time (5)"
    ) in " ".join(res.output.split())
    assert "time (1) values for the objects ['red', 'blue']" in " ".join(res.output.split())
