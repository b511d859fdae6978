"""``lerobot:DIR``: a LeRobot pretrained policy folder (ACT, Diffusion, ...), used for chunks.

The folder is what ``policy.save_pretrained(DIR)`` plus ``preprocessor.save_pretrained(DIR)`` /
``postprocessor.save_pretrained(DIR)`` write (LeRobot 0.4): ``config.json`` (with the policy
``type``), ``model.safetensors``, ``policy_preprocessor.json`` / ``policy_postprocessor.json`` and
their state files. Normalisation lives in those processors, so they are loaded with the model.

Inference follows LeRobot's own robot path (``lerobot.utils.control_utils.predict_action``):
``prepare_observation_for_inference`` (uint8 HWC -> float CHW in [0, 1], batch dim, task),
the preprocessor, then ``predict_action_chunk`` instead of ``select_action`` (s2r executes whole
chunks), then the postprocessor. The ``(H, 8)`` output is mapped to the action convention: the
rotation delta normalised (sign ``w >= 0``) and the gripper thresholded at 0.5 to {0, 1}.

Observation mapping: a visual feature ``observation.images.<name>`` is fed from
``observation/images/<name>`` if the request has it, and the policy's only visual feature (or
``observation.image``) from the main camera ``observation/image``; ``observation.state`` (8,)
from ``observation/state`` (its quaternion in the export's hemisphere: ``state_rows``) and ``observation.joints`` (7,) from ``observation/joints`` (the
features ``s2r export-lerobot`` writes). Each camera image is first recoloured and cropped by
the framing the training dataset was exported with (``export-lerobot --target-colour``,
``--crop``: :mod:`s2r_cli.policy.framing`; a recolouring framing also shows the policy its
task with the target colour),
then, if of another size than the policy's, resized (bilinear). ``observation.environment_state`` (ENV) is filled as ``s2r export-lerobot
--env-state`` writes it (:mod:`s2r_cli.policy.env_state`): its size tells the layout (task 4,
objects 7 per object of ``scene.cubes``, ..., ``time`` 1), the task comes from the episode
context (or the prompt), the object poses from ``observation/object_poses/<name>`` (sim, lab),
the time from the requests since the last reset (each one followed by ``actions_per_request``
actions: ``expert.k_actions``, what ``s2r evaluate`` executes per chunk).

torch and lerobot are imported only when a folder is loaded: a robot-side install without the
``lerobot`` extra can still use every other policy.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import PolicyError, S2RError, choices
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.env_state import (
    ENV_STATE_KEY,
    EnvStateSpec,
    layouts,
    spec_for_size,
    state_rows,
)
from s2r_cli.policy.framing import FULL_FRAME, framing_of_checkpoint
from s2r_cli.tasks import TASK_NAMES, Task, find_task

log = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"
REQUIRED_FILES = (CONFIG_FILE, WEIGHTS_FILE, PREPROCESSOR_FILE, POSTPROCESSOR_FILE)

GRIPPER_THRESHOLD = 0.5

#: LeRobot state feature -> (request key, dimension): what ``s2r export-lerobot`` writes.
STATE_INPUTS: dict[str, tuple[str, int]] = {
    "observation.state": (protocol.STATE_KEY, protocol.STATE_DIM),
    "observation.joints": (protocol.JOINTS_KEY, protocol.JOINTS_DIM),
}
_EXPECTED = (
    f"expected a LeRobot pretrained policy folder ({', '.join(REQUIRED_FILES)}), as written by "
    "policy.save_pretrained(DIR) and the pre/post-processors' save_pretrained(DIR)"
)
_INSTALL_HINT = "install the 'lerobot' extra: pip install 's2r[lerobot]' (or make install)"


DEFAULT_OBJECT_NAMES = ("red", "blue")


def env_state_spec(
    folder: Path, config: Mapping[str, Any], object_names: tuple[str, ...]
) -> EnvStateSpec | None:
    """The layout of the policy's ``observation.environment_state`` (``None``: it has none);
    :class:`PolicyError` in one line when its size fits no layout s2r fills."""
    inputs = config.get("input_features") or {}
    feature = inputs.get(ENV_STATE_KEY) if isinstance(inputs, dict) else None
    if feature is None:
        return None
    shape = feature.get("shape") if isinstance(feature, dict) else None
    size = shape[0] if isinstance(shape, list) and len(shape) == 1 else None
    spec = spec_for_size(size, len(object_names)) if isinstance(size, int) else None
    if spec is None:
        raise PolicyError(
            f"lerobot:{folder}: {ENV_STATE_KEY} has shape {shape}; s2r fills "
            f"{layouts(len(object_names))} values for the objects {list(object_names)}"
        )
    return spec


def read_policy_config(
    folder: Path, object_names: tuple[str, ...] = DEFAULT_OBJECT_NAMES
) -> dict[str, Any]:
    """``config.json`` of a policy folder, checked for what s2r can drive, without importing torch.

    Raises :class:`PolicyError` naming the folder when it is not a LeRobot policy folder, when
    its action dimension is not 8, or when it needs inputs s2r does not provide (an environment
    state whose size fits no layout for ``object_names`` included).
    """
    if not folder.is_dir():
        raise PolicyError(f"lerobot:{folder}: not a folder; {_EXPECTED}")
    missing = [name for name in REQUIRED_FILES if not (folder / name).is_file()]
    if missing:
        raise PolicyError(
            f"lerobot:{folder}: not a LeRobot policy folder, missing {', '.join(missing)}; {_EXPECTED}"
        )
    try:
        config = json.loads((folder / CONFIG_FILE).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyError(
            f"lerobot:{folder}: {CONFIG_FILE} is not valid JSON ({exc}); {_EXPECTED}"
        ) from exc
    if not isinstance(config, dict) or not isinstance(config.get("type"), str):
        raise PolicyError(f"lerobot:{folder}: {CONFIG_FILE} has no policy 'type'; {_EXPECTED}")
    outputs = config.get("output_features") or {}
    action = outputs.get("action") if isinstance(outputs, dict) else None
    shape = action.get("shape") if isinstance(action, dict) else None
    if shape != [protocol.ACTION_DIM]:
        raise PolicyError(
            f"lerobot:{folder}: the policy's action has shape {shape}, expected [{protocol.ACTION_DIM}] "
            "(dx, dy, dz, qx, qy, qz, qw, g)"
        )
    inputs = config.get("input_features") or {}
    for key, feature in inputs.items():
        ftype = feature.get("type") if isinstance(feature, dict) else None
        fshape = feature.get("shape") if isinstance(feature, dict) else None
        if ftype == "VISUAL":
            if not (isinstance(fshape, list) and len(fshape) == 3 and fshape[0] == 3):
                raise PolicyError(
                    f"lerobot:{folder}: visual input {key!r} has shape {fshape}, expected [3, H, W]"
                )
        elif ftype == "STATE":
            if key not in STATE_INPUTS or fshape != [STATE_INPUTS[key][1]]:
                expected = ", ".join(f"{k!r} of shape [{n}]" for k, (_, n) in STATE_INPUTS.items())
                raise PolicyError(
                    f"lerobot:{folder}: state input {key!r} of shape {fshape} cannot be fed; s2r feeds {expected}"
                )
        elif not (ftype == "ENV" and key == ENV_STATE_KEY):
            raise PolicyError(
                f"lerobot:{folder}: input {key!r} of type {ftype!r} cannot be fed; s2r provides "
                f"VISUAL (camera images), STATE (observation.state) and ENV ({ENV_STATE_KEY}) inputs"
            )
    env_state_spec(folder, config, object_names)
    return config


def _chunk_size(config: Mapping[str, Any]) -> int | None:
    # ACT's predict_action_chunk returns chunk_size actions, Diffusion's n_action_steps.
    key = "n_action_steps" if config.get("type") == "diffusion" else "chunk_size"
    value = config.get(key)
    return int(value) if isinstance(value, int) else None


def postprocess_actions(raw: NDArray[np.float64], what: str) -> NDArray[np.float64]:
    """Map a policy's ``(H, 8)`` output to the action convention: unit rotation deltas with
    ``w >= 0``, gripper thresholded at :data:`GRIPPER_THRESHOLD` to {0, 1}."""
    actions = protocol.check_actions(np.asarray(raw, dtype=np.float64), what=what)
    if not np.all(np.isfinite(actions)):
        i, j = np.argwhere(~np.isfinite(actions))[0]
        raise PolicyError(f"{what}: action {i} field {j} is not finite")
    quat = actions[:, 3:7]
    norm = np.linalg.norm(quat, axis=1, keepdims=True)
    if np.any(norm < 1e-6):
        raise PolicyError(f"{what}: action {int(np.argmin(norm))} has a zero rotation quaternion")
    quat = quat / norm
    quat = np.where(quat[:, 3:4] < 0.0, -quat, quat)
    out = actions.copy()
    out[:, 3:7] = quat
    out[:, 7] = (actions[:, 7] >= GRIPPER_THRESHOLD).astype(np.float64)
    return out


class LeRobotPolicy:
    """A loaded LeRobot policy with its processors. Build it with :func:`load_lerobot_policy`."""

    def __init__(
        self,
        folder: Path,
        config: dict[str, Any],
        device: str | None = None,
        object_names: tuple[str, ...] = DEFAULT_OBJECT_NAMES,
        actions_per_request: int | None = None,
    ) -> None:
        self.folder = folder
        self._actions_per_request = actions_per_request
        self._object_names = object_names
        self._env = env_state_spec(folder, config, object_names)
        self._task: str | None = None
        self._actions_done = 0  # since the last reset: the ``time`` of the environment state
        try:
            import torch
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.configs.types import FeatureType
            from lerobot.policies.factory import get_policy_class, make_pre_post_processors
            from lerobot.policies.utils import prepare_observation_for_inference
        except ImportError as exc:
            raise PolicyError(
                f"lerobot:{folder}: needs LeRobot and torch ({exc}); {_INSTALL_HINT}"
            ) from exc
        self._torch = torch
        self._prepare = prepare_observation_for_inference
        self._type = str(config["type"])
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # lerobot prints while loading
                cfg = PreTrainedConfig.from_pretrained(folder)
                if getattr(cfg, "pretrained_backbone_weights", None) is not None:
                    # The trained backbone is in model.safetensors; do not download ImageNet weights.
                    cfg.pretrained_backbone_weights = None
                if device is not None:
                    cfg.device = device
                policy_cls = get_policy_class(self._type)
                self._policy = policy_cls.from_pretrained(folder, config=cfg)
                overrides = (
                    {"device_processor": {"device": cfg.device}}
                    if _has_step(folder, "device_processor")
                    else {}
                )
                self._pre, self._post = make_pre_post_processors(
                    cfg, pretrained_path=str(folder), preprocessor_overrides=overrides
                )
        except PolicyError:
            raise
        except Exception as exc:  # draccus, safetensors and the processor registry raise many types
            raise PolicyError(
                f"lerobot:{folder}: cannot load policy type {self._type!r}: {type(exc).__name__}: {exc}"
            ) from exc
        self._cfg = cfg
        self._device = torch.device(cfg.device)
        self._visual = {
            k: tuple(f.shape) for k, f in cfg.input_features.items() if f.type is FeatureType.VISUAL
        }
        self._state_inputs = {
            k: STATE_INPUTS[k][0] for k in cfg.input_features if k in STATE_INPUTS
        }
        self._warned_resize: set[str] = set()
        self._framing, framing_from = (
            framing_of_checkpoint(folder) if self._visual else (FULL_FRAME, "no camera input")
        )
        log.info("lerobot policy: images framed as %s (%s)", self._framing, framing_from)
        self._metadata = {
            "policy": f"lerobot:{self._type}",
            "checkpoint": str(folder),
            "action_dim": protocol.ACTION_DIM,
            "chunk_size": _chunk_size(config),
            "device": str(cfg.device),
            "env_state": None if self._env is None else str(self._env),
            "framing": str(self._framing),
        }

    @property
    def metadata(self) -> dict[str, Any]:
        return dict(self._metadata)

    def reset(self, context: EpisodeContext | None = None) -> None:
        self._policy.reset()  # clears observation history (Diffusion) and action queues
        self._task = None if context is None else context.task
        self._actions_done = 0

    def close(self) -> None:
        pass

    def _camera_for(self, key: str, obs: Mapping[str, Any]) -> NDArray[np.uint8]:
        prefix = "observation.images."
        if key.startswith(prefix):
            named = protocol.IMAGES_PREFIX + key[len(prefix) :]
            if named in obs:
                return np.asarray(obs[named])
        if key == "observation.image" or len(self._visual) == 1:
            return np.asarray(obs[protocol.IMAGE_KEY])
        raise PolicyError(
            f"lerobot:{self.folder}: the policy needs camera {key!r}; send it as "
            f"{protocol.IMAGES_PREFIX}{key.removeprefix(prefix)!s}"
        )

    def _task_of(self, obs: Mapping[str, Any]) -> Task:
        name = self._task
        if name is None:  # a client that never resets: the prompt names the task
            name = EpisodeContext.from_prompt(str(obs.get(protocol.PROMPT_KEY, ""))).task
        task = find_task(name)
        if task is None:
            raise PolicyError(
                f"lerobot:{self.folder}: unknown task {name!r}; expected {choices(TASK_NAMES)}"
            )
        return task

    def _frame(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """The raw (numpy) observation LeRobot's inference path expects."""
        frame: dict[str, Any] = {}
        # a camera-less policy's framing is the full frame: no target colour
        needs_task = self._framing.target_colour is not None or self._env is not None
        task = self._task_of(obs) if needs_task else None
        for key in self._visual:
            frame[key] = np.array(
                self._framing.view(self._camera_for(key, obs), task), dtype=np.uint8, copy=True
            )  # recoloured and cropped as the training images were; writable for torch
        for key, request_key in self._state_inputs.items():
            value = np.asarray(obs[request_key], dtype=np.float64)
            if key == "observation.state":  # the export's quaternion hemisphere
                value = state_rows(value[None, :7], value[None, 7])[0]
            frame[key] = value.astype(np.float32)
        if self._env is not None:
            assert task is not None
            frame[ENV_STATE_KEY] = self._env_vector(obs, task)
        return frame

    def _env_vector(self, obs: Mapping[str, Any], task: Task) -> NDArray[np.float32]:
        """The environment state of ``task``; with a recolouring framing, of the task the
        policy is shown, with the two cubes' poses exchanged where their colours were (as
        ``export-lerobot --target-colour`` stored it)."""
        assert self._env is not None
        poses = self._framing.poses_seen(protocol.object_poses_of(obs), task)
        task = self._framing.task_seen(task)
        if self._env.needs_poses and not poses:
            raise PolicyError(
                f"lerobot:{self.folder}: {ENV_STATE_KEY} ({self._env}) needs the object poses "
                "(observation/object_poses/<name>); the sim and lab backends know them, a "
                "camera measures them ({objects} camera)"
            )
        try:
            vec = self._env.vector(task.name, self._object_names, poses, self._actions_done)
        except S2RError as exc:
            raise PolicyError(f"lerobot:{self.folder}: {exc}") from None
        return vec.astype(np.float32)

    def _resize(self, batch: dict[str, Any]) -> None:
        torch = self._torch
        for key, shape in self._visual.items():
            img = batch[key]
            if tuple(img.shape[-2:]) != shape[1:]:
                if key not in self._warned_resize:
                    log.warning(
                        "lerobot policy: resizing %s from %s to %s",
                        key,
                        tuple(img.shape[-2:]),
                        shape[1:],
                    )
                    self._warned_resize.add(key)
                batch[key] = torch.nn.functional.interpolate(
                    img, size=shape[1:], mode="bilinear", align_corners=False, antialias=True
                )

    def _predict_chunk(self, batch: dict[str, Any]) -> Any:
        if self._type == "diffusion":
            # DiffusionPolicy.predict_action_chunk reads its observation queues, which only
            # select_action fills; do what select_action does before predicting, minus the
            # action queue (s2r asks for whole chunks).
            from lerobot.policies.utils import populate_queues
            from lerobot.utils.constants import ACTION, OBS_IMAGES

            batch = dict(batch)
            batch.pop(ACTION, None)  # the preprocessor's batch carries an empty action
            if self._visual:
                batch[OBS_IMAGES] = self._torch.stack([batch[k] for k in self._visual], dim=-4)
            self._policy._queues = populate_queues(self._policy._queues, batch)
        return self._policy.predict_action_chunk(batch)

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        torch = self._torch
        frame = self._frame(obs)
        prompt = str(obs.get(protocol.PROMPT_KEY, ""))
        with torch.inference_mode():
            batch = self._prepare(frame, self._device, prompt)
            self._resize(batch)
            batch = self._pre(batch)
            chunk = self._predict_chunk(batch)
            chunk = self._post(chunk)
        raw = chunk.detach().to("cpu", torch.float64).numpy()
        if raw.ndim == 3:
            raw = raw[0]
        actions = postprocess_actions(raw, f"lerobot:{self.folder}")
        self._actions_done += min(self._actions_per_request or len(actions), len(actions))
        return {"actions": actions}


def _has_step(folder: Path, registry_name: str) -> bool:
    try:
        steps = json.loads((folder / PREPROCESSOR_FILE).read_text()).get("steps", [])
    except (OSError, json.JSONDecodeError, AttributeError):
        return False
    return any(isinstance(s, dict) and s.get("registry_name") == registry_name for s in steps)


def load_lerobot_policy(
    folder: str | Path,
    device: str | None = None,
    object_names: tuple[str, ...] = DEFAULT_OBJECT_NAMES,
    actions_per_request: int | None = None,
) -> LeRobotPolicy:
    """Load ``folder`` (checked first by :func:`read_policy_config`, without torch).
    ``object_names``: the world's objects, in the order of the environment state;
    ``actions_per_request``: how many of each returned chunk the caller executes (the
    environment state's ``time`` counts them; ``None``: the whole chunk)."""
    path = Path(folder).expanduser()
    config = read_policy_config(path, object_names)
    return LeRobotPolicy(
        path,
        config,
        device=device,
        object_names=object_names,
        actions_per_request=actions_per_request,
    )
