"""The crop end to end: ``s2r export-lerobot --crop workspace`` -> ``lerobot-train`` itself (a
tiny image ACT, a few CPU steps, offline) -> the checkpoint as ``lerobot:DIR``, which reads the
framing from the dataset it was trained on and crops the camera image the same way before
its resize; ``s2r evaluate`` runs it on sim; a checkpoint whose dataset is gone is refused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from lerobot_train import train_tiny_act
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.config import Config
from s2r_cli.errors import PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.framing import workspace_crop
from s2r_cli.policy.spec import make_policy

pytest.importorskip("lerobot", reason="needs the lerobot extra")

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")
FEATURE = "observation.images.front"


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("crop_e2e")
    experts, ds = root / "experts", root / "ds"
    made = run("generate-experts", "--out", str(experts), "-n", "1", "--images", *SMALL_CAMERA)
    assert made.exit_code == 0, made.output
    exported = run(
        "export-lerobot", "--source", str(experts), "--out", str(ds), "--repo-id", "local/crop",
        "--env-state", "task,time", "--crop", "workspace", "--image-size", "16x48",
        "--image-storage", "images",
    )  # fmt: skip
    assert exported.exit_code == 0, exported.output
    folder = train_tiny_act(ds, "local/crop", root / "train", dim_model=32, batch=4, steps=2)
    config = json.loads((folder / "config.json").read_text())
    assert config["input_features"][FEATURE]["shape"] == [3, 16, 48]
    return folder


@pytest.mark.slow
def test_checkpoint_crops_the_camera_image_as_its_dataset_did(checkpoint: Path) -> None:
    framing = workspace_crop(Config())
    policy = make_policy(f"lerobot:{checkpoint}")
    assert policy.metadata["framing"] == str(framing)
    image = np.arange(64 * 64 * 3, dtype=np.uint32).reshape(64, 64, 3).astype(np.uint8)
    obs = protocol.make_observation(
        image,
        [0.45, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0],
        0.08,
        np.zeros(7),
        "push the red cube to the left",
    )
    policy.reset(EpisodeContext("push_left_red", "push the red cube to the left"))
    x0, y0, x1, y1 = framing.box_px(64, 64)
    frame = policy._frame(obs)  # what the network is given, before its own resize
    np.testing.assert_array_equal(frame[FEATURE], image[y0:y1, x0:x1])
    assert policy.infer(obs)["actions"].shape == (8, 8)


@pytest.mark.slow
def test_cropped_checkpoint_is_evaluated_on_sim(checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    res = run(
        "evaluate", "--policy", f"lerobot:{checkpoint}", "--backend", "sim", "--trials", "1",
        "--tasks", "push_left_red", "--device", "cpu", "--out", str(out), *SMALL_CAMERA,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "evaluation.json").read_text())
    assert doc["policy_metadata"]["framing"] == str(workspace_crop(Config()))
    assert doc["trials"][0]["chunks"] >= 1


@pytest.mark.slow
def test_checkpoint_whose_dataset_moved_is_refused(checkpoint: Path, tmp_path: Path) -> None:
    moved = tmp_path / "moved"
    shutil.copytree(checkpoint, moved)
    train_config = json.loads((moved / "train_config.json").read_text())
    train_config["dataset"]["root"] = str(tmp_path / "gone")
    (moved / "train_config.json").write_text(json.dumps(train_config))
    with pytest.raises(PolicyError, match="which is gone, so its image framing is unknown"):
        make_policy(f"lerobot:{moved}")
    (moved / "s2r_framing.json").write_text(json.dumps({"crop": None}))
    assert make_policy(f"lerobot:{moved}").metadata["framing"] == "full frame"


@pytest.mark.slow
def test_a_checkpoint_trains_on_from_its_weights(checkpoint: Path, tmp_path: Path) -> None:
    """The runner's ``--init``: lerobot-train ``--policy.path`` with the runner's other knobs,
    on a dataset of its own; the result keeps the architecture and the framing."""
    ds = tmp_path / "ds"
    exported = run(
        "export-lerobot", "--source", str(checkpoint.parents[3] / "experts"), "--out", str(ds),
        "--repo-id", "local/more", "--env-state", "task,time", "--crop", "workspace",
        "--image-size", "16x48", "--image-storage", "images",
    )  # fmt: skip
    assert exported.exit_code == 0, exported.output
    folder = train_tiny_act(
        ds, "local/more", tmp_path / "train", dim_model=32, batch=4, steps=1, init=checkpoint
    )
    config = json.loads((folder / "config.json").read_text())
    assert config["dim_model"] == 32
    assert config["input_features"][FEATURE]["shape"] == [3, 16, 48]
    train_config = json.loads((folder / "train_config.json").read_text())
    assert train_config["dataset"]["root"] == str(ds)
    assert Path(train_config["policy"]["pretrained_path"]) == checkpoint
    policy = make_policy(f"lerobot:{folder}")
    assert policy.metadata["framing"] == str(workspace_crop(Config()))
