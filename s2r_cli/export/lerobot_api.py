"""What the export asks of LeRobot: the feature spec and frame keys of an s2r dataset, the
``LeRobotDataset`` class (the ``s2r[lerobot]`` extra, imported only here and only when called),
adding and discarding an episode's frames, and quiet encoders."""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import ExportError
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.geometry.chunks import ACTION_NAMES
from s2r_cli.policy.env_state import ENV_STATE_KEY

ROBOT_TYPE = "fr3"
STATE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper")
JOINT_NAMES = tuple(f"fr3_joint{i}" for i in range(1, 8))
STATE_KEY = "observation.state"
JOINTS_KEY = "observation.joints"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
INSTALL_HINT = "pip install 's2r[lerobot]'"


def require_lerobot() -> Any:
    """The ``LeRobotDataset`` class, or an ExportError telling how to install the extra."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        raise ExportError(
            f"exporting to LeRobot needs the lerobot extra ({exc.name or exc}): {INSTALL_HINT}"
        ) from None
    return LeRobotDataset


@contextmanager
def quiet() -> Iterator[None]:
    """Silence SVT-AV1's banner, libav's info lines and the per-episode HF 'Map' bars (the CLI
    draws its own progress)."""
    os.environ.setdefault("SVT_LOG", "1")
    try:
        from datasets.utils import logging as ds_logging

        was_enabled = ds_logging.is_progress_bar_enabled()
        ds_logging.disable_progress_bar()
    except ImportError:  # pragma: no cover - datasets comes with lerobot
        was_enabled = False
    libav = logging.getLogger("libav")
    level = libav.level
    libav.setLevel(logging.ERROR)
    try:
        import av.logging

        av.logging.set_libav_level(av.logging.ERROR)  # LeRobot restores libav's own stderr logger
    except (ImportError, AttributeError):  # pragma: no cover - PyAV comes with lerobot
        pass
    try:
        yield
    finally:
        libav.setLevel(level)
        if was_enabled:
            ds_logging.enable_progress_bar()


def dataset_features(
    cameras: Mapping[str, tuple[int, int]],
    env_state_names: tuple[str, ...] = (),
    image_storage: str = "video",
) -> dict[str, dict[str, Any]]:
    """The LeRobot feature spec: one video (``image_storage="images"``: image) per camera
    (``(H, W)``), state, joints, action, and ``observation.environment_state`` when
    ``env_state_names`` are given."""
    feats: dict[str, dict[str, Any]] = {
        IMAGE_PREFIX + cam: {
            "dtype": "video" if image_storage == "video" else "image",
            "shape": (int(h), int(w), 3),
            "names": ["height", "width", "channels"],
        }
        for cam, (h, w) in sorted(cameras.items())
    }
    feats[STATE_KEY] = {"dtype": "float32", "shape": (8,), "names": list(STATE_NAMES)}
    feats[JOINTS_KEY] = {"dtype": "float32", "shape": (7,), "names": list(JOINT_NAMES)}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (8,), "names": list(ACTION_NAMES)}
    if env_state_names:
        feats[ENV_STATE_KEY] = {
            "dtype": "float32",
            "shape": (len(env_state_names),),
            "names": list(env_state_names),
        }
    return feats


def discard_partial_episode(ds: Any) -> None:
    """Drop frames added for an episode that was never saved (their temporary PNGs too, which
    ``save_episode`` of the next episode with the same index would otherwise encode)."""
    from lerobot.datasets.utils import DEFAULT_IMAGE_PATH

    buf = getattr(ds, "episode_buffer", None)
    if not buf or not buf.get("size"):
        return
    if ds.image_writer is not None:
        ds.image_writer.wait_until_done()
    ep_index = int(np.asarray(buf["episode_index"]).reshape(-1)[0])
    for key in ds.meta.camera_keys:
        img_dir = (
            ds.root
            / Path(
                DEFAULT_IMAGE_PATH.format(image_key=key, episode_index=ep_index, frame_index=0)
            ).parent
        )
        shutil.rmtree(img_dir, ignore_errors=True)
    ds.episode_buffer = ds.create_episode_buffer()


def add_episode(ds: Any, ep: ExportEpisode, images: Mapping[str, NDArray[np.uint8]]) -> None:
    """Add the episode's frames (``images`` at the dataset's size) and save it."""
    state = ep.state.astype(np.float32)
    joints = ep.joints.astype(np.float32)
    action = ep.action.astype(np.float32)
    env = None if ep.env_state is None else ep.env_state.astype(np.float32)
    keys = {cam: IMAGE_PREFIX + cam for cam in images}
    for i in range(ep.n_frames):
        frame: dict[str, Any] = {key: images[cam][i] for cam, key in keys.items()}
        frame[STATE_KEY] = state[i]
        frame[JOINTS_KEY] = joints[i]
        frame[ACTION_KEY] = action[i]
        if env is not None:
            frame[ENV_STATE_KEY] = env[i]
        frame["task"] = ep.instruction
        ds.add_frame(frame)
    ds.save_episode()
