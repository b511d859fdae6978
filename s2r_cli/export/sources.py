"""Where exported episodes come from: a replay/evaluate session, or an expert set.

Both sources give one frame per action, at the moment the action starts:

* session (the real dataset): action boundaries are the stamps of ``/target_pose``; image,
  measured TCP pose, gripper width and joints are the latest message at or before each
  boundary (as-of), refused if older than the configured staleness bound; actions are the
  ``/action_chunk`` messages flattened (those sent but never started, after the last
  ``/target_pose``, are dropped).
* expert set (the sim dataset, generated with ``--images``): the images stored at every action
  start; state and joints as-of ``action_t_s`` on the measured sim path; actions the chunks.

State is ``(x, y, z, qx, qy, qz, qw, gripper_width_m)``, measured, in both, its quaternion in
the hemisphere of the TCP pointing down (:func:`s2r_cli.policy.env_state.state_rows`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import yaml

from s2r_cli.errors import BagError, ExportError, RequestError, S2RError
from s2r_cli.experts.expert_set import MANIFEST
from s2r_cli.export.config import ExportConfig
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.policy.env_state import EnvStateSpec, state_rows
from s2r_cli.recording import topics as tp
from s2r_cli.storage.session import INDEX_NAME as SESSION_INDEX

if TYPE_CHECKING:
    from s2r_cli.config import Config

DEFAULT_CAMERA = "front"


@dataclass(frozen=True)
class SourceEpisode:
    """An episode of a source, before it is loaded."""

    episode_id: int
    source_id: str  # stable across runs: how resume recognises an exported episode
    path: Path  # bag folder or episode file
    status: str  # "success", "failure", "aborted" (sessions), ...
    reason: str | None = None
    #: Exported with ``include_failures`` when not a success (False: never, e.g. aborted).
    exportable_failure: bool = True
    #: Why the read side's rule leaves it out (:mod:`s2r_cli.recorded`), ``None`` if it counts:
    #: the same reason ``gap-report`` and ``identify`` give for the episode.
    excluded: str | None = None
    #: Frames (actions started) when known before loading, else ``None``. ``0``: a trial stopped
    #: before its first action (a complete bag without ``/target_pose``): nothing to export.
    frames: int | None = None


class Source(Protocol):
    kind: str
    path: Path

    def episodes(self) -> list[SourceEpisode]: ...

    def load(self, entry: SourceEpisode) -> ExportEpisode: ...

    def describe(self) -> dict[str, Any]: ...

    def recorded_config(self) -> Config:
        """The configuration the source was recorded under (its camera frames the images)."""
        ...


def open_source(
    path: Path,
    config: ExportConfig | None = None,
    env_state: EnvStateSpec | None = None,
    images: bool = True,
    objects: str | None = None,
) -> Source:
    """The session or expert set at ``path``; ExportError naming both markers otherwise.
    ``env_state``: the ``observation.environment_state`` each loaded episode carries;
    ``images=False``: an expert set without images is accepted (and none are loaded);
    ``objects``: a session's object poses (``truth``, ``camera``; ``None``: the ground truth
    where recorded, else the camera's)."""
    config = config or ExportConfig()
    path = Path(path)
    if (path / SESSION_INDEX).is_file():
        return SessionSource(path, config, env_state, objects)
    if (path / MANIFEST).is_file() or (
        path.is_dir() and any((d / MANIFEST).is_file() for d in path.iterdir() if d.is_dir())
    ):
        if objects == "camera":
            raise RequestError(
                f"{{objects}} camera: {path} is an expert set, whose object poses are the "
                "simulator's; the camera's are in a session recorded with --objects camera"
            )
        return ExpertSetSource(path, config, env_state, images)
    what = "does not exist" if not path.exists() else "is neither a session nor an expert set"
    raise ExportError(
        f"{path}: {what}: expected {SESSION_INDEX} (a folder from s2r replay / s2r evaluate) "
        f"or {MANIFEST} (a folder from s2r generate-experts --images)"
    )


def _camera_name(config: ExportConfig, source_config: Any) -> str:
    if config.camera_name:
        return config.camera_name
    try:
        name = source_config["camera"]["name"]
    except (KeyError, TypeError):
        return DEFAULT_CAMERA
    return str(name) if str(name).replace("_", "").isalnum() else DEFAULT_CAMERA


def _started_actions(bag: Path) -> int | None:
    """Actions started in the bag folder ``bag`` (its ``/target_pose`` messages), from the
    message counts rosbag2 keeps in ``metadata.yaml``, without reading the recording. ``None``
    if the metadata does not tell (unreadable, topic not registered): loading the bag reports
    what is wrong."""
    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text(encoding="utf-8"))
        for topic in info["rosbag2_bagfile_information"]["topics_with_message_count"]:
            if topic["topic_metadata"]["name"] == tp.TARGET_POSE:
                return int(topic["message_count"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return None
    return None


def _asof(stamps: np.ndarray, ts: np.ndarray, max_staleness_s: float, topic: str) -> np.ndarray:
    from s2r_cli.recording.reader import asof_indices

    return asof_indices(stamps, ts, max_staleness_s, topic=topic)


def _env_state(
    spec: EnvStateSpec | None,
    where: str,
    task: str,
    object_names: tuple[str, ...],
    object_poses: np.ndarray | None,
    n: int,
) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """``(rows (n, D), names)`` of the environment state; ``object_poses`` ``(n, n_obj, 7)`` at
    the action starts, ``None`` where the source recorded none."""
    if spec is None:
        return None, ()
    if spec.needs_poses and (object_poses is None or not object_names):
        raise RequestError(
            f"{where}: {{env_state}} {spec} needs recorded object poses "
            f"({' or '.join(tp.OBJECT_TOPICS.values())}), and this source has none (a real "
            "cell has them only from its camera: record with --objects camera); use "
            "{env_state} task"
        )
    try:
        rows = spec.rows(task, object_poses if spec.needs_poses else None, n)
    except S2RError as exc:
        raise ExportError(f"{where}: {exc}") from None
    return rows, tuple(spec.names(object_names))


# -------------------------------------------------------------------------------------- session


class SessionSource:
    """A ``runs/NAME`` folder: ``session.json`` + one bag per episode."""

    kind = "session"

    def __init__(
        self,
        path: Path,
        config: ExportConfig,
        env_state: EnvStateSpec | None = None,
        objects: str | None = None,
    ) -> None:
        from s2r_cli.recorded.rule import EpisodeRule
        from s2r_cli.storage.session import Session

        self.path = Path(path)
        self.config = config
        self.env_state = env_state
        self.objects = objects
        session = Session.open(self.path)  # SessionError naming the file and field if invalid
        rule = EpisodeRule.of_session(session)
        self.session_kind = session.info.kind
        self.camera = _camera_name(config, session.info.config)
        self._recorded = dict(session.info.config)
        self._entries: list[SourceEpisode] = []
        self._instructions: dict[str, str] = {}
        self._tasks: dict[str, str] = {}
        for e in session.entries.values():
            start = e.t_start_unix
            source_id = (
                f"{self.session_kind}:{e.episode_id}@{start if start is not None else e.bag}"
            )
            reason = e.reason or None
            excluded = rule.entry_problem(e)
            # A failure may have stopped before its first action (an evaluation trial whose
            # first chunk was refused): its bag is complete but holds no frame.
            frames = (
                _started_actions(self.path / e.bag)
                if e.status == "failure" and e.bag is not None and excluded is None
                else None
            )
            self._entries.append(
                SourceEpisode(
                    e.episode_id,
                    source_id,
                    self.path / e.bag if e.bag is not None else self.path,
                    e.status,
                    reason,
                    # An aborted episode is an incomplete recording: never a demonstration.
                    exportable_failure=e.status == "failure" and e.bag is not None,
                    frames=frames,
                    excluded=excluded,
                )
            )
            self._instructions[source_id] = e.instruction
            self._tasks[source_id] = e.task

    def episodes(self) -> list[SourceEpisode]:
        return list(self._entries)

    def recorded_config(self) -> Config:
        from s2r_cli.config import config_from_dict

        return config_from_dict(self._recorded, f"{self.path / SESSION_INDEX}: config")

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "session_kind": self.session_kind,
            "path": str(self.path.resolve()),
        }

    def load(self, entry: SourceEpisode) -> ExportEpisode:
        from s2r_cli.recording.reader import read_episode_bag

        bag = read_episode_bag(entry.path)
        where = str(bag.path)
        t = bag.target_t_s
        if len(t) == 0:
            raise BagError(f"{where}: {tp.TARGET_POSE} holds no action start")
        sent = bag.chunks.reshape(-1, 8)
        if len(sent) < len(t):
            raise BagError(
                f"{where}: {len(t)} actions started ({tp.TARGET_POSE}) but {tp.ACTION_CHUNK} holds "
                f"only {len(sent)}"
            )
        actions = np.array(sent[: len(t)], dtype=np.float64)
        mismatch = np.flatnonzero(actions[:, 7] != bag.target_g)
        if mismatch.size:
            i = int(mismatch[0])
            raise BagError(
                f"{where}: action {i} at t={t[i]:.6f} s has g={actions[i, 7]:g} in {tp.ACTION_CHUNK} "
                f"but {tp.GRIPPER_COMMAND} says {bag.target_g[i]:g}: actions and targets do not pair"
            )
        if tuple(bag.joint_names[:7]) != tp.ARM_JOINT_NAMES:
            raise BagError(
                f"{where}: {tp.JOINT_STATES} joints {list(bag.joint_names[:7])}, expected {list(tp.ARM_JOINT_NAMES)}"
            )
        s_bound, i_bound = self.config.max_state_staleness_s, self.config.max_image_staleness_s
        i_tcp = _asof(bag.tcp_t_s, t, s_bound, f"{where}: {tp.TCP_POSE}")
        i_grip = _asof(bag.gripper_t_s, t, s_bound, f"{where}: {tp.GRIPPER_WIDTH}")
        i_joint = _asof(bag.joint_t_s, t, s_bound, f"{where}: {tp.JOINT_STATES}")
        i_img = _asof(bag.image_t_s, t, i_bound, f"{where}: {tp.IMAGE}")
        images = bag.images([int(i) for i in i_img])
        instruction = str(
            bag.metadata.get("instruction") or self._instructions.get(entry.source_id) or ""
        )
        poses = None
        track = bag.objects(self.objects)
        if self.env_state is not None and len(track.t_s) and bag.object_names:
            i_obj = _asof(track.t_s, t, i_bound, f"{where}: {track.topic}")
            poses = track.poses[i_obj]
        task = str(bag.metadata.get("task") or self._tasks.get(entry.source_id) or "")
        env, env_names = _env_state(self.env_state, where, task, bag.object_names, poses, len(t))
        return ExportEpisode(
            episode_id=entry.episode_id,
            instruction=instruction,
            images={self.camera: images},
            state=state_rows(bag.T_base_tcp[i_tcp], bag.gripper_width_m[i_grip]),
            action=actions,
            joints=np.array(bag.q_rad[i_joint], dtype=np.float64),
            action_t_s=t - bag.t_start_s,
            source_id=entry.source_id,
            source_path=where,
            env_state=env,
            env_state_names=env_names,
        )


# ----------------------------------------------------------------------------------- expert set


class ExpertSetSource:
    """An expert set folder (or a folder of its shard folders) generated with ``--images``."""

    kind = "expert set"

    def __init__(
        self,
        path: Path,
        config: ExportConfig,
        env_state: EnvStateSpec | None = None,
        images: bool = True,
    ) -> None:
        from s2r_cli.experts.expert_set import load_expert_set

        self.path = Path(path)
        self.config = config
        self.env_state = env_state
        self.with_images = images
        self.expert_set = load_expert_set(self.path)
        if images and not self.expert_set.images:
            raise ExportError(
                f"{self.path}: expert set has no camera images; regenerate it with "
                "s2r generate-experts --images"
            )
        cfg = self.expert_set.config.model_dump(mode="json")
        self.camera = _camera_name(config, cfg)
        digest = hashlib.sha1(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:10]
        self._tag = f"experts:seed={self.expert_set.seed}:config={digest}"

    def episodes(self) -> list[SourceEpisode]:
        out = []
        for episode_id in self.expert_set.episode_ids:
            file, entry = self.expert_set.entries[episode_id]
            out.append(
                SourceEpisode(
                    episode_id,
                    f"{self._tag}:episode={episode_id}",
                    file,
                    "success" if entry.success else "failure",
                    None if entry.success else "the expert failed in simulation",
                )
            )
        return out

    def recorded_config(self) -> Config:
        return self.expert_set.config

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "path": str(self.path.resolve()), "seed": self.expert_set.seed}

    def load(self, entry: SourceEpisode) -> ExportEpisode:
        ep = self.expert_set.load(entry.episode_id, with_images=self.with_images)
        if self.with_images and ep.images is None:
            raise ExportError(
                f"{entry.path}: episode {entry.episode_id} has no images; regenerate the expert set "
                "with s2r generate-experts --images"
            )
        bound = self.config.max_state_staleness_s
        idx = _asof(ep.t_s, ep.action_t_s, bound, f"{entry.path}: measured sim path (t_s)")
        env, env_names = _env_state(
            self.env_state,
            str(entry.path),
            ep.task,
            ep.object_names,
            ep.object_poses[idx],
            len(idx),
        )
        return ExportEpisode(
            episode_id=ep.episode_id,
            instruction=ep.instruction,
            images={self.camera: ep.images} if ep.images is not None else {},
            state=state_rows(ep.T_base_tcp[idx], ep.gripper_width_m[idx]),
            action=ep.chunks.reshape(-1, 8).copy(),
            joints=ep.q_rad[idx].copy(),
            action_t_s=np.asarray(ep.action_t_s, dtype=np.float64).copy(),
            source_id=entry.source_id,
            source_path=str(entry.path),
            env_state=env,
            env_state_names=env_names,
        )
