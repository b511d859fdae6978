"""``expert``: the open-loop oracle, returning the chunks of the matching expert episode.

Evaluating it through the closed loop reproduces a replay (same chunks, each executed from the
measured pose), which checks the evaluation path against the replay path. It ignores the
observation apart from counting requests: the t-th request of an episode gets chunk t.

Which episode: :meth:`ExpertPolicy.reset` with an :class:`EpisodeContext` whose ``episode_id``
names it. The chunks come from a loader ``episode_id -> (m, k, 8)``; :meth:`from_expert_set`
builds one over an expert-set folder (:func:`s2r_cli.experts.expert_set.load_expert_set`), loading each
episode only when it is used.

Without an ``episode_id`` (a context naming only the task, as the policy server makes from the
``prompt`` for a client that never resets, such as openpi's) the episode is found by its scene,
when the policy has a scene loader (an expert set has): the episode of the context's task whose
initial object poses are nearest the next request's ``observation/object_poses/*``, within
:data:`SCENE_TOLERANCE_M` for every object (a placement by hand on the lab is off by up to ~3 cm).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import PolicyError
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.protocol import ACTION_DIM, object_poses_of

ChunkLoader = Callable[[int], ArrayLike]
#: ``episode_id -> {object name: initial T_base_object (7,)}``.
SceneLoader = Callable[[int], Mapping[str, ArrayLike]]

#: Largest horizontal offset of an object from its place in the expert episode's scene.
SCENE_TOLERANCE_M = 0.05


class ExpertPolicy:
    """Replays ``load_chunks(episode_id)`` chunk by chunk.

    ``tasks`` (optional) maps episode id to task name; when given, :meth:`reset` refuses a
    context whose task differs (a trial set up for another task than the episode's).
    ``load_scene`` (optional, with ``tasks``) lets it find an episode by its scene.
    """

    def __init__(
        self,
        load_chunks: ChunkLoader,
        *,
        tasks: Mapping[int, str] | None = None,
        chunk_size: int | None = None,
        source: str = "expert",
        load_scene: SceneLoader | None = None,
    ) -> None:
        self._load = load_chunks
        self._load_scene = load_scene if tasks is not None else None
        self._scenes: dict[int, dict[str, NDArray[np.float64]]] = {}
        self._pending_task: str | None = None  # an episode of this task, to find by its scene
        self._tasks = dict(tasks) if tasks is not None else None
        self._source = source
        self._chunk_size = chunk_size
        self._chunks: NDArray[np.float64] | None = None
        self._episode_id: int | None = None
        self._t = 0

    @classmethod
    def from_expert_set(cls, expert_dir: str | Path) -> ExpertPolicy:
        """An expert policy over an expert set (one folder, or a folder of shards), loading each
        episode's chunks (not its images) when a trial selects it."""
        from s2r_cli.experts.expert_set import load_expert_set

        expert_set = load_expert_set(Path(expert_dir))
        tasks = {eid: entry.task for eid, (_, entry) in expert_set.entries.items()}

        def load(episode_id: int) -> NDArray[np.float64]:
            if episode_id not in tasks:
                raise KeyError(episode_id)
            return np.asarray(
                expert_set.load(episode_id, with_images=False).chunks, dtype=np.float64
            )

        def load_scene(episode_id: int) -> dict[str, NDArray[np.float64]]:
            ep = expert_set.load(episode_id, with_images=False)
            return dict(zip(ep.object_names, ep.init_object_poses, strict=True))

        return cls(
            load,
            tasks=tasks,
            chunk_size=expert_set.config.expert.k_actions,
            source=f"expert set {expert_set.root}",
            load_scene=load_scene,
        )

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "expert", "action_dim": ACTION_DIM, "chunk_size": self._chunk_size}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self._chunks, self._episode_id, self._t, self._pending_task = None, None, 0, None
        if context is None:
            return
        if context.episode_id is None:
            if self._load_scene is None:
                raise PolicyError(
                    "expert policy: the episode context names no episode_id; the expert oracle can "
                    "only reproduce a trial set up from an expert episode"
                )
            self._pending_task = context.task  # found by the scene of the first request
            return
        self._select(context.episode_id, context.task)

    def _select(self, eid: int, task: str) -> None:
        if self._tasks is not None:
            if eid not in self._tasks:
                raise PolicyError(f"expert policy: {self._source} has no episode {eid}")
            if self._tasks[eid] != task:
                raise PolicyError(
                    f"expert policy: episode {eid} of {self._source} is task {self._tasks[eid]!r}, "
                    f"the trial is {task!r}"
                )
        try:
            chunks = np.asarray(self._load(eid), dtype=np.float64)
        except KeyError as exc:
            raise PolicyError(f"expert policy: {self._source} has no episode {eid}") from exc
        if chunks.ndim != 3 or chunks.shape[2] != ACTION_DIM or chunks.shape[0] < 1:
            raise PolicyError(
                f"expert policy: episode {eid} of {self._source} has chunks of shape {chunks.shape}, "
                f"expected (m, k, {ACTION_DIM})"
            )
        self._chunks, self._episode_id = chunks, eid
        self._chunk_size = int(chunks.shape[1])

    def _scene(self, eid: int) -> dict[str, NDArray[np.float64]]:
        if eid not in self._scenes:
            assert self._load_scene is not None
            self._scenes[eid] = {
                name: np.asarray(pose, dtype=np.float64)
                for name, pose in self._load_scene(eid).items()
            }
        return self._scenes[eid]

    def _find_by_scene(self, task: str, obs: Mapping[str, Any]) -> int:
        """The episode of ``task`` whose initial scene is where ``obs`` has the objects."""
        poses = object_poses_of(obs)
        if not poses:
            raise PolicyError(
                "expert policy: no episode_id, and the observation has no object poses "
                "(observation/object_poses/<name>) to find the episode by; the sim and lab backends "
                "send them, and a camera with {objects} camera"
            )
        assert self._tasks is not None
        candidates = sorted(eid for eid, t in self._tasks.items() if t == task)
        if not candidates:
            raise PolicyError(f"expert policy: {self._source} has no episode of task {task!r}")

        def offset(eid: int) -> float:
            scene = self._scene(eid)
            if set(scene) != set(poses):
                return float("inf")
            return max(float(np.linalg.norm(scene[n][:2] - poses[n][:2])) for n in poses)

        best = min(candidates, key=offset)
        off = offset(best)
        if off > SCENE_TOLERANCE_M:
            nearest = (
                f"nearest: episode {best}, {off * 100:.1f} cm off"
                if np.isfinite(off)
                else f"its episodes have objects {sorted(self._scene(best))}, "
                f"the observation {sorted(poses)}"
            )
            raise PolicyError(
                f"expert policy: no episode of task {task!r} in {self._source} starts with the "
                f"objects where the observation has them ({nearest}; tolerance "
                f"{SCENE_TOLERANCE_M * 100:.0f} cm)"
            )
        return best

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        if self._chunks is None and self._pending_task is not None:
            self._select(self._find_by_scene(self._pending_task, obs), self._pending_task)
            self._pending_task = None
        if self._chunks is None:
            raise PolicyError(
                "expert policy: no episode selected; call reset(EpisodeContext(..., episode_id=N)) first"
            )
        if self._t >= len(self._chunks):
            raise PolicyError(
                f"expert policy: episode {self._episode_id} has only {len(self._chunks)} chunks "
                f"(request {self._t + 1})"
            )
        chunk = self._chunks[self._t].copy()
        self._t += 1
        return {"actions": chunk}

    def close(self) -> None:
        self._chunks = None
