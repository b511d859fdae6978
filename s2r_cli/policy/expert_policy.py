"""``expert``: the open-loop oracle, returning the chunks of the matching expert episode.

Evaluating it through the closed loop reproduces a replay (same chunks, each executed from the
measured pose), which checks the evaluation path against the replay path. It ignores the
observation apart from counting requests: the t-th request of an episode gets chunk t.

Which episode: :meth:`ExpertPolicy.reset` with an :class:`EpisodeContext` whose ``episode_id``
names it. The chunks come from a loader ``episode_id -> (m, k, 8)``; :meth:`from_expert_set`
builds one over an expert-set folder (:func:`s2r_cli.expert_set.load_expert_set`), loading each
episode only when it is used.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import PolicyError
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.protocol import ACTION_DIM

ChunkLoader = Callable[[int], ArrayLike]


class ExpertPolicy:
    """Replays ``load_chunks(episode_id)`` chunk by chunk.

    ``tasks`` (optional) maps episode id to task name; when given, :meth:`reset` refuses a
    context whose task differs (a trial set up for another task than the episode's).
    """

    def __init__(
        self,
        load_chunks: ChunkLoader,
        *,
        tasks: Mapping[int, str] | None = None,
        chunk_size: int | None = None,
        source: str = "expert",
    ) -> None:
        self._load = load_chunks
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
        from s2r_cli.expert_set import load_expert_set

        expert_set = load_expert_set(Path(expert_dir))
        tasks = {eid: entry.task for eid, (_, entry) in expert_set.entries.items()}

        def load(episode_id: int) -> NDArray[np.float64]:
            if episode_id not in tasks:
                raise KeyError(episode_id)
            return np.asarray(
                expert_set.load(episode_id, with_images=False).chunks, dtype=np.float64
            )

        return cls(
            load,
            tasks=tasks,
            chunk_size=expert_set.config.expert.k_actions,
            source=f"expert set {expert_set.root}",
        )

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "expert", "action_dim": ACTION_DIM, "chunk_size": self._chunk_size}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self._chunks, self._episode_id, self._t = None, None, 0
        if context is None:
            return
        if context.episode_id is None:
            raise PolicyError(
                "expert policy: the episode context names no episode_id; the expert oracle can only "
                "reproduce a trial set up from an expert episode"
            )
        eid = context.episode_id
        if self._tasks is not None:
            if eid not in self._tasks:
                raise PolicyError(f"expert policy: {self._source} has no episode {eid}")
            if self._tasks[eid] != context.task:
                raise PolicyError(
                    f"expert policy: episode {eid} of {self._source} is task {self._tasks[eid]!r}, "
                    f"the trial is {context.task!r}"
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

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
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
