"""``observation.environment_state``: the task and the object poses, for policies without language.

LeRobot's trainable policies (ACT, Diffusion) take no instruction, so on the four-task set they
cannot know which cube to push. ``s2r export-lerobot --env-state`` writes this vector and
``lerobot:DIR`` fills the same one at inference. Layout, in this order:

* ``task``: a one-hot over :data:`s2r_cli.tasks.TASK_NAMES` (``push_left_red``,
  ``push_left_blue``, ``push_right_red``, ``push_right_blue``), 4 values;
* ``objects``: each object's pose ``x y z qx qy qz qw`` (base frame, m) in ``object_names``
  order (the order of ``scene.cubes``), 7 values per object. Privileged: only worlds that know
  the poses (sim, lab) have it;
* ``positions``: instead of ``objects``, each object's position ``x y z`` only, 3 values per
  object. A pusher needs no cube orientation, and a policy that reads it is lost where the
  cubes turn more than in its training world (the lab's cubes turn up to 4x the yaw range of
  PyBullet's: docs/results.md);
* ``time``: last, one value, the index of the action that starts at this frame (0, 1, 2, ...
  from the episode's start; at inference, the actions executed since the episode's reset,
  which ``lerobot:DIR`` counts as ``expert.k_actions`` per chunk it returned). The scripted expert's schedule is indexed by time (actions 20-25 of 64:
  descend), and a policy that cannot tell how far into the episode it is averages the
  schedule's late and early descents into one that goes too deep (docs/results.md). Train with
  ``observation.environment_state`` MIN_MAX- or MEAN_STD-normalised: the raw index runs to 64.

Sizes with two objects: task 4, positions 6, task,positions 10, objects 14, task,objects 18, and
one more with ``time``; each size names one layout, which is how ``lerobot:DIR`` reads a
checkpoint (a size that two layouts share, as with one object, is refused).

``observation.state`` (same module: the one convention the export and ``lerobot:DIR`` share):
the measured TCP pose and gripper width, its quaternion in the hemisphere of
:data:`STATE_Q_REF` (``q . Q_REF >= 0``), the TCP pointing down. The pose convention elsewhere
(``w >= 0``) is discontinuous exactly there: with ``w`` ~ 0 its sign is measurement noise, and
``qx`` jumped between -1 and +1 within an episode (44 % of the frames of an expert set).

Nothing here imports torch or lerobot.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from s2r_cli.errors import InputError, RequestError, choices
from s2r_cli.geometry.arrays import F64

ENV_STATE_KEY = "observation.environment_state"
#: The reference of observation.state's quaternion sign, ``(qx, qy, qz, qw)``: the TCP pointing
#: down (the ready pose's orientation up to a rotation about the vertical).
STATE_Q_REF = np.array([1.0, 0.0, 0.0, 0.0])
PARTS = ("task", "objects", "positions", "time")
TIME_NAME = "time.action_index"
POSE_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def _task_names() -> tuple[str, ...]:
    from s2r_cli.tasks import TASK_NAMES  # tasks imports the config: not at import time

    return TASK_NAMES


@dataclass(frozen=True)
class EnvStateSpec:
    """Which parts the vector holds (``task`` first, then ``objects`` or ``positions``, then
    ``time``)."""

    task: bool
    objects: bool
    positions: bool = False
    time: bool = False

    def __str__(self) -> str:
        on = (self.task, self.objects, self.positions, self.time)
        return ",".join(p for p, flag in zip(PARTS, on, strict=True) if flag)

    @property
    def needs_poses(self) -> bool:
        """Whether the vector holds object poses (the world must know them)."""
        return self.objects or self.positions

    @property
    def fields(self) -> tuple[str, ...]:
        """The values per object: the pose, its position or none."""
        return POSE_FIELDS if self.objects else POSE_FIELDS[:3] if self.positions else ()

    def size(self, n_objects: int) -> int:
        task_size = len(_task_names()) if self.task else 0
        return task_size + len(self.fields) * n_objects + int(self.time)

    def names(self, object_names: Sequence[str]) -> list[str]:
        """The feature's ``names``: ``task.<name>``, ``<object>.<field>``, then
        :data:`TIME_NAME`."""
        out = [f"task.{t}" for t in _task_names()] if self.task else []
        out += [f"{o}.{f}" for o in object_names for f in self.fields]
        return out + ([TIME_NAME] if self.time else [])

    def rows(
        self, task: str, object_poses: F64 | None, n_frames: int, first_action: int = 0
    ) -> F64:
        """``(n_frames, size)`` vectors of one episode: ``object_poses`` ``(n_frames, n_obj, 7)``
        (``None`` without ``objects`` or ``positions``); frame ``i`` is action
        ``first_action + i``."""
        n = n_frames
        if object_poses is not None and len(object_poses) != n:
            raise InputError(
                f"environment state {self}: {len(object_poses)} object poses for {n} frames"
            )
        parts: list[F64] = []
        if self.task:
            parts.append(np.tile(task_one_hot(task), (n, 1)))
        if self.needs_poses:
            if object_poses is None:
                raise InputError(f"environment state {self}: no object poses")
            poses = np.asarray(object_poses, dtype=np.float64)[..., : len(self.fields)]
            parts.append(poses.reshape(n, -1))
        if self.time:
            parts.append(np.arange(first_action, first_action + n, dtype=np.float64)[:, None])
        return np.concatenate(parts, axis=1)

    def vector(
        self,
        task: str,
        object_names: Sequence[str],
        poses: Mapping[str, F64] | None,
        action_index: int = 0,
    ) -> F64:
        """One vector from the task, the poses by object name and the index of the next action
        since the episode's start (inference)."""
        stacked = None
        if self.needs_poses:
            if poses is None or any(n not in poses for n in object_names):
                have = sorted(poses or {})
                raise InputError(
                    f"environment state {self}: needs the poses of {list(object_names)}, "
                    f"the observation has {have}"
                )
            stacked = np.stack([np.asarray(poses[n], dtype=np.float64)[:7] for n in object_names])
        return self.rows(task, None if stacked is None else stacked[None], 1, action_index)[0]


def state_rows(T_base_tcp: F64, gripper_width_m: F64) -> F64:
    """``(N, 8)`` ``observation.state`` rows: the pose with its quaternion in the hemisphere of
    :data:`STATE_Q_REF`, then the gripper width."""
    pose = np.array(T_base_tcp, dtype=np.float64, copy=True).reshape(-1, 7)
    flip = pose[:, 3:7] @ STATE_Q_REF < 0.0
    pose[flip, 3:7] *= -1.0
    return np.column_stack([pose, np.asarray(gripper_width_m, dtype=np.float64).reshape(-1)])


def parse_env_state(text: str | None) -> EnvStateSpec | None:
    """``task``, ``objects``, ``positions`` or ``task,`` one of them, each optionally with
    ``,time`` (``None`` or empty: no environment state)."""
    if text is None or not text.strip():
        return None
    wanted = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in wanted if p not in PARTS]
    if bad or len(set(wanted)) != len(wanted) or {"objects", "positions"} <= set(wanted):
        raise RequestError(
            f"{{env_state}} {text!r}: expected one of {', '.join(str(s) for s in _SPECS)} "
            f"(parts {choices(PARTS)}; objects and positions exclude each other)"
        )
    return EnvStateSpec(
        "task" in wanted, "objects" in wanted, "positions" in wanted, "time" in wanted
    )


def task_one_hot(task: str) -> F64:
    names = _task_names()
    if task not in names:
        raise InputError(f"environment state: unknown task {task!r}; tasks: {choices(names)}")
    out = np.zeros(len(names))
    out[names.index(task)] = 1.0
    return out


def spec_for_size(size: int, n_objects: int) -> EnvStateSpec | None:
    """The layout of a vector of ``size`` values in a world of ``n_objects`` (None: none fits,
    or more than one does)."""
    fits = [spec for spec in _SPECS if spec.size(n_objects) == size]
    return fits[0] if len(fits) == 1 else None


def layouts(n_objects: int) -> str:
    """``task (4), objects (14), ...``: the sizes s2r fills, for messages."""
    return ", ".join(f"{s} ({s.size(n_objects)})" for s in _SPECS)


#: Every layout, in the order messages list them: without ``time``, then with it.
_POSE_PARTS = (
    (True, False, False),
    (False, True, False),
    (True, True, False),
    (False, False, True),
    (True, False, True),
)
_SPECS = (
    *(EnvStateSpec(*parts, time) for time in (False, True) for parts in _POSE_PARTS),
    EnvStateSpec(False, False, False, True),
)
