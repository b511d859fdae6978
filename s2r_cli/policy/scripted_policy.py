"""``scripted``: a closed-loop pusher that reads the world's object poses.

A competent, model-free baseline where the world knows object poses (``sim`` and ``lab``: the
observation then carries ``observation/object_poses/<name>``). Each request re-plans from the
*measured* TCP pose and the *current* cube poses, so it recovers from the tracking and physics
differences that break an open-loop replay. On ``fr3`` there are no poses and it refuses.

The planning itself is the scripted expert's (:class:`s2r_cli.experts.scripted.ScriptedPusher`): the same
reach-behind, descend, push, retract schedule, asked for the next chunk from the current state
(:func:`expert_planner`). With the cube where the expert episode had it and the TCP at the start
pose, its first chunk is the expert's first chunk.

``noise_m`` > 0 (``scripted:noise=0.01``) adds Gaussian noise of that standard deviation (m) to
each action's ``dx, dy, dz``: a policy family of graded skill for ranking studies. The noise is
seeded: the ``n``-th episode of a task since the policy was built draws from
``(seed, task index, n)``, so the same evaluation run gets the same noise (a resumed evaluation
counts its episodes from 0 again).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import PolicyError, S2RError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext

if TYPE_CHECKING:
    from s2r_cli.config import Config

DEFAULT_CHUNK_SIZE = 8


@dataclass(frozen=True)
class PushPlanRequest:
    """What the closed-loop planner is given for one chunk.

    ``T_base_tcp`` (7,) measured TCP pose; ``gripper_width_m`` measured finger opening; ``q_rad`` (7,)
    measured joints; ``object_poses`` ``T_base_object`` (7,) by object name; ``chunk_index``
    counts the chunks already requested in this episode; ``chunk_size`` the k to return.
    """

    task: str
    instruction: str
    T_base_tcp: NDArray[np.float64]
    gripper_width_m: float
    q_rad: NDArray[np.float64]
    object_poses: Mapping[str, NDArray[np.float64]]
    chunk_index: int
    chunk_size: int


class PushPlanner(Protocol):
    """Next ``(chunk_size, 8)`` chunk of actions from the current state."""

    def __call__(self, request: PushPlanRequest) -> ArrayLike: ...


def expert_planner(config: Config | None = None) -> PushPlanner:
    """The scripted expert's closed-loop planning as a :class:`PushPlanner`:
    :meth:`s2r_cli.experts.scripted.ScriptedPusher.next_chunk` from the measured TCP pose and the current
    position of the task's cube (object name = the task's colour)."""
    from s2r_cli.config import Config
    from s2r_cli.experts.scripted import ScriptedPusher
    from s2r_cli.tasks import task_by_name

    cfg = config if config is not None else Config()
    pusher = ScriptedPusher(cfg.expert, cfg.tasks, cfg.scene)

    def plan(request: PushPlanRequest) -> NDArray[np.float64]:
        try:
            task = task_by_name(request.task)
        except S2RError as exc:
            raise PolicyError(f"scripted policy: {exc}") from exc
        if task.color not in request.object_poses:
            raise PolicyError(
                f"scripted policy: task {task.name} needs the pose of object {task.color!r}; the "
                f"observation has {sorted(request.object_poses)}"
            )
        if request.chunk_size != cfg.expert.k_actions:
            raise PolicyError(
                f"scripted policy: chunk_size {request.chunk_size} differs from the expert's "
                f"k_actions {cfg.expert.k_actions}"
            )
        cube_position_m = request.object_poses[task.color][:3]
        return pusher.next_chunk(task, cube_position_m, request.T_base_tcp, request.chunk_index)

    return plan


class ScriptedPolicy:
    """Asks ``planner`` for a chunk at every request."""

    def __init__(
        self,
        planner: PushPlanner,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        noise_m: float = 0.0,
        seed: int = 0,
    ) -> None:
        if not noise_m >= 0.0:
            raise PolicyError(f"scripted policy: noise {noise_m!r} m, expected >= 0")
        self._planner = planner
        self._chunk_size = chunk_size
        self._noise_m = float(noise_m)
        self._seed = int(seed)
        self._episodes: dict[str, int] = {}
        self._rng = np.random.default_rng(self._seed)
        self._context: EpisodeContext | None = None
        self._t = 0

    @property
    def metadata(self) -> dict[str, Any]:
        md: dict[str, Any] = {
            "policy": "scripted",
            "action_dim": protocol.ACTION_DIM,
            "chunk_size": self._chunk_size,
            "needs": ["object_poses"],
        }
        if self._noise_m:
            md.update(noise_m=self._noise_m, seed=self._seed)
        return md

    def reset(self, context: EpisodeContext | None = None) -> None:
        self._context, self._t = context, 0
        if context is not None:
            from s2r_cli.tasks import TASK_NAMES

            n = self._episodes.get(context.task, 0)
            self._episodes[context.task] = n + 1
            index = (
                TASK_NAMES.index(context.task) if context.task in TASK_NAMES else len(TASK_NAMES)
            )
            self._rng = np.random.default_rng([self._seed, index, n])

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        if self._context is None:
            raise PolicyError(
                "scripted policy: no task; call reset(EpisodeContext(task=..., ...)) first"
            )
        poses = protocol.object_poses_of(obs)
        if not poses:
            raise PolicyError(
                "scripted policy: the observation has no object poses (observation/object_poses/<name>); "
                "the sim and lab backends know them, a camera measures them ({objects} camera)"
            )
        state = np.asarray(obs[protocol.STATE_KEY], dtype=np.float64)
        request = PushPlanRequest(
            task=self._context.task,
            instruction=self._context.instruction,
            T_base_tcp=state[:7].copy(),
            gripper_width_m=float(state[7]),
            q_rad=np.asarray(obs[protocol.JOINTS_KEY], dtype=np.float64).copy(),
            object_poses=poses,
            chunk_index=self._t,
            chunk_size=self._chunk_size,
        )
        chunk = protocol.check_actions(
            np.asarray(self._planner(request), dtype=np.float64), what="scripted planner"
        )
        if self._noise_m:
            chunk = chunk.copy()
            chunk[:, :3] += self._rng.normal(0.0, self._noise_m, size=(len(chunk), 3))
        self._t += 1
        return {"actions": chunk}

    def close(self) -> None:
        self._context = None
