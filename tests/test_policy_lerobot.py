"""``lerobot:DIR``: tiny ACT / Diffusion checkpoints made and saved here, loaded, served."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from s2r_cli.errors import PolicyError
from s2r_cli.geometry.chunks import check_chunk
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.lerobot_policy import postprocess_actions, read_policy_config
from s2r_cli.policy.server import PolicyServer
from s2r_cli.policy.spec import make_policy


def _stats(action_dim: int, image_key: str) -> dict[str, dict[str, Any]]:
    """Made-up dataset statistics (LeRobot's normalisation lives in the saved processors)."""
    import torch

    return {
        image_key: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)},
        "observation.state": {
            "mean": torch.tensor([0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.04]),
            "std": torch.full((8,), 0.1),
            "min": torch.full((8,), -1.0),
            "max": torch.full((8,), 1.0),
        },
        "observation.joints": {"mean": torch.zeros(7), "std": torch.ones(7)},
        "action": {
            "mean": torch.tensor([0.0] * 6 + [1.0, 0.5])[:action_dim],
            "std": torch.full((action_dim,), 0.01),
            "min": torch.full((action_dim,), -0.01),
            "max": torch.full((action_dim,), 0.01),
        },
    }


def _features(action_dim: int, image_key: str, joints: bool) -> dict[str, Any]:
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = {
        image_key: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
    }
    if joints:  # s2r export-lerobot writes observation.joints too; LeRobot makes it a STATE input
        inputs["observation.joints"] = PolicyFeature(type=FeatureType.STATE, shape=(7,))
    return {
        "input_features": inputs,
        "output_features": {"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
    }


def _save(policy: Any, cfg: Any, stats: dict[str, Any], folder: Path) -> Path:
    from lerobot.policies.factory import make_pre_post_processors

    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    for part in (policy, pre, post):
        part.save_pretrained(folder)
    return folder


def make_tiny_act(folder: Path, action_dim: int = 8) -> Path:
    """The tiny offline ACT (docs/ARCHITECTURE.md) (no pretrained backbone, dim_model 64, one layer each),
    with the features of an ``s2r export-lerobot`` dataset (one named camera, state, joints)."""
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    cfg = ACTConfig(
        **_features(action_dim, "observation.images.main", joints=True),
        chunk_size=8,
        n_action_steps=8,
        dim_model=64,
        n_heads=2,
        dim_feedforward=128,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        pretrained_backbone_weights=None,
        device="cpu",
    )
    return _save(ACTPolicy(cfg), cfg, _stats(action_dim, "observation.images.main"), folder)


def make_tiny_diffusion(folder: Path) -> Path:
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    cfg = DiffusionConfig(
        **_features(8, "observation.image", joints=False),
        n_obs_steps=2,
        horizon=16,  # n_action_steps <= horizon - n_obs_steps + 1
        n_action_steps=8,
        crop_shape=None,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=8,
        num_inference_steps=3,
        device="cpu",
    )
    return _save(DiffusionPolicy(cfg), cfg, _stats(8, "observation.image"), folder)


@pytest.fixture(scope="module")
def act_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("lerobot")
    return make_tiny_act(tmp_path_factory.mktemp("act"))


def _obs(size: int = 64) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    return protocol.make_observation(
        rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
        [0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0],
        0.0,
        np.zeros(7),
        "push the red cube to the left",
    )


def _assert_valid_chunk(actions: np.ndarray, k: int = 8) -> None:
    assert actions.shape == (k, 8)
    check_chunk(actions)  # finite, unit rotation deltas, gripper in {0, 1}
    assert np.all(actions[:, 6] >= 0.0)


@pytest.mark.slow
def test_act_checkpoint_loads_and_predicts_a_chunk(act_dir: Path) -> None:
    policy = make_policy(f"lerobot:{act_dir}")
    md = policy.metadata
    assert md["policy"] == "lerobot:act" and md["action_dim"] == 8 and md["chunk_size"] == 8
    policy.reset(EpisodeContext("push_left_red", "push the red cube to the left"))
    _assert_valid_chunk(policy.infer(_obs())["actions"])
    _assert_valid_chunk(policy.infer(_obs(size=96))["actions"])  # another camera size is resized


@pytest.mark.slow
def test_act_checkpoint_served_over_websocket(act_dir: Path) -> None:
    with PolicyServer(make_policy(f"lerobot:{act_dir}"), port=0) as server:
        client = make_policy(server.uri)
        assert client.metadata["chunk_size"] == 8 and client.metadata["policy"] == "lerobot:act"
        client.reset(EpisodeContext("push_left_red", "push the red cube to the left"))
        reply = client.infer(_obs(size=256))
        _assert_valid_chunk(reply["actions"])
        assert reply["server_timing"]["infer_ms"] > 0.0
        client.close()


@pytest.mark.slow
def test_diffusion_checkpoint_predicts_a_chunk(tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    policy = make_policy(f"lerobot:{make_tiny_diffusion(tmp_path)}")
    assert policy.metadata["policy"] == "lerobot:diffusion"
    policy.reset(None)
    for _ in range(2):  # the second request uses the observation history
        _assert_valid_chunk(policy.infer(_obs())["actions"])


@pytest.mark.slow
def test_policy_with_another_action_dimension_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    folder = make_tiny_act(tmp_path / "act7", action_dim=7)
    with pytest.raises(
        PolicyError, match=rf"lerobot:{folder}: the policy's action has shape \[7\], expected \[8\]"
    ):
        make_policy(f"lerobot:{folder}")


def _fake_folder(folder: Path, config: dict[str, Any]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(config))
    for name in ("model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        (folder / name).write_text("{}")
    return folder


ACT_LIKE = {
    "type": "act",
    "input_features": {"observation.state": {"type": "STATE", "shape": [8]}},
    "output_features": {"action": {"type": "ACTION", "shape": [8]}},
}


def test_folder_that_is_not_a_policy_is_refused(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match=rf"lerobot:{tmp_path / 'nope'}: not a folder"):
        make_policy(f"lerobot:{tmp_path / 'nope'}")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(
        PolicyError, match=rf"lerobot:{tmp_path}: not a LeRobot policy folder, missing config.json"
    ):
        make_policy(f"lerobot:{tmp_path}")
    bad = _fake_folder(tmp_path / "notype", {"model": "x"})
    with pytest.raises(PolicyError, match="has no policy 'type'"):
        make_policy(f"lerobot:{bad}")
    (bad / "config.json").write_text("{not json")
    with pytest.raises(PolicyError, match="config.json is not valid JSON"):
        make_policy(f"lerobot:{bad}")


@pytest.mark.parametrize(
    ("inputs", "match"),
    [
        (
            {"observation.state": {"type": "STATE", "shape": [14]}},
            r"state input 'observation.state' of shape \[14\]",
        ),
        (
            {"observation.environment_state": {"type": "ENV", "shape": [3]}},
            r"observation.environment_state has shape \[3\]; s2r fills task \(4\), objects \(14\), "
            r"task,objects \(18\), positions \(6\), task,positions \(10\), task,time \(5\), "
            r".*, time \(1\) values for the objects \['red', 'blue'\]",
        ),
        (
            {"observation.other_env": {"type": "ENV", "shape": [4]}},
            "input 'observation.other_env' of type 'ENV' cannot be fed",
        ),
        ({"observation.image": {"type": "VISUAL", "shape": [1, 64, 64]}}, r"expected \[3, H, W\]"),
    ],
)
def test_inputs_s2r_cannot_feed_are_refused(
    tmp_path: Path, inputs: dict[str, Any], match: str
) -> None:
    folder = _fake_folder(tmp_path / "p", {**ACT_LIKE, "input_features": inputs})
    with pytest.raises(PolicyError, match=match):
        read_policy_config(folder)


def test_missing_lerobot_extra_says_what_to_install(tmp_path: Path) -> None:
    folder = _fake_folder(tmp_path / "p", ACT_LIKE)
    code = (
        "import sys\n"
        "sys.modules['torch'] = None; sys.modules['lerobot'] = None  # as on a robot-side install\n"
        "from s2r_cli.errors import PolicyError\n"
        "from s2r_cli.policy.spec import make_policy\n"
        "try:\n"
        f"    make_policy('lerobot:{folder}')\n"
        "except PolicyError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout
    assert f"lerobot:{folder}: needs LeRobot and torch" in out
    assert "install the 'lerobot' extra" in out


def test_postprocess_actions_thresholds_gripper_and_normalises_rotation() -> None:
    raw = np.zeros((3, 8))
    raw[:, 3:7] = [[0.0, 0.0, 0.0, 2.0], [0.0, 0.0, 0.1, -0.9], [0.1, 0.0, 0.0, 1.0]]
    raw[:, 7] = [0.49, 0.5, 1.3]
    out = postprocess_actions(raw, "test")
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:7], axis=1), 1.0)
    assert np.all(out[:, 6] > 0)  # sign w >= 0
    np.testing.assert_array_equal(out[:, 7], [0.0, 1.0, 1.0])
    check_chunk(out)
    raw[1, 0] = np.nan
    with pytest.raises(PolicyError, match="action 1 field 0 is not finite"):
        postprocess_actions(raw, "test")
    raw[1, 0] = 0.0
    raw[2, 3:7] = 0.0
    with pytest.raises(PolicyError, match="action 2 has a zero rotation quaternion"):
        postprocess_actions(raw, "test")


@pytest.mark.slow
def test_serve_policy_serves_a_checkpoint_until_interrupted(act_dir: Path) -> None:
    """The engine of ``s2r serve-policy``, in its own process, stopped by Ctrl-C (SIGINT)."""
    import signal
    import socket
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = (
        "from s2r_cli.policy.server import ServeRequest, serve_policy\n"
        f"serve_policy(ServeRequest('lerobot:{act_dir}', port={port}))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while True:
            try:
                client = make_policy(f"ws://127.0.0.1:{port}")
                break
            except PolicyError:
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                assert time.monotonic() < deadline, "server did not come up"
                time.sleep(0.5)
        _assert_valid_chunk(client.infer(_obs())["actions"])
        client.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
