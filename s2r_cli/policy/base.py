"""The one interface every policy implements, in-process or behind the network protocol.

The shape follows openpi's ``BasePolicy`` (``infer(obs) -> dict`` with ``"actions"``), so a model
served by an openpi-style server and a policy running inside ``s2r evaluate`` look the same to the
evaluation loop. Two additions over openpi:

* :meth:`Policy.reset` takes an :class:`EpisodeContext`: the episode a trial reproduces or the task
  it runs. The ``expert`` oracle needs it (which episode's chunks to return), a learned policy uses
  it to clear its observation history, a remote policy forwards it to its server.
* :meth:`Policy.close` releases what the policy holds (a connection, a model); idempotent.

A client that never calls reset (openpi's) still names the task: the ``prompt`` of each request is
one of the tasks' instructions, and :meth:`EpisodeContext.from_prompt` maps it back.

The observation dict and the reply dict are specified in :mod:`s2r_cli.policy.protocol`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from s2r_cli.errors import PolicyError, choices


@dataclass(frozen=True)
class EpisodeContext:
    """What a policy is told when an episode (a trial) starts.

    ``task`` is the task name (``push_left_red``...), ``instruction`` its language form (the
    ``prompt`` of every request in the episode), ``episode_id`` the expert episode the trial
    reproduces (the ``expert`` policy requires it; ``None`` for a fresh trial).
    """

    task: str
    instruction: str
    episode_id: int | None = None

    @classmethod
    def from_prompt(cls, prompt: str) -> EpisodeContext:
        """The context of a fresh trial of the task whose instruction ``prompt`` is.

        Case, surrounding whitespace, repeated spaces and a final ``.`` or ``!`` do not matter; the
        task name itself (``push_left_red``) is accepted too. Raises :class:`PolicyError` listing
        the valid instructions.
        """
        from s2r_cli.tasks import ALL_TASKS

        wanted = " ".join(prompt.lower().split()).rstrip(".! ")
        for task in ALL_TASKS:
            if wanted in (task.instruction, task.name):
                return cls(task=task.name, instruction=task.instruction)
        raise PolicyError(
            f"prompt {prompt!r} names no task; expected one of the instructions "
            f"{choices(t.instruction for t in ALL_TASKS)}"
        )

    def to_message(self) -> dict[str, Any]:
        """Plain msgpack-able dict (sent by :class:`~s2r_cli.policy.client.WebsocketPolicy`)."""
        return {"task": self.task, "instruction": self.instruction, "episode_id": self.episode_id}

    @classmethod
    def from_message(cls, msg: object) -> EpisodeContext:
        """Inverse of :meth:`to_message`; raises :class:`PolicyError` on a malformed dict."""
        if not isinstance(msg, Mapping):
            raise PolicyError(f"episode context: expected a map, got {type(msg).__name__}")
        task, instruction = msg.get("task"), msg.get("instruction")
        episode_id = msg.get("episode_id")
        if not isinstance(task, str) or not isinstance(instruction, str):
            raise PolicyError("episode context: 'task' and 'instruction' must be strings")
        if episode_id is not None and (
            isinstance(episode_id, bool) or not isinstance(episode_id, int)
        ):
            raise PolicyError(
                f"episode context: 'episode_id' must be an int or null, got {episode_id!r}"
            )
        return cls(task=task, instruction=instruction, episode_id=episode_id)


@runtime_checkable
class Policy(Protocol):
    """A chunk policy.

    ``metadata`` holds at least ``policy`` (a name), ``action_dim`` (8) and ``chunk_size`` (the
    number of actions ``infer`` returns, ``None`` if it varies). ``infer`` takes one observation
    (see :func:`s2r_cli.policy.protocol.check_observation`) and returns a dict with ``"actions"``:
    an ``(H, 8)`` float array of actions ``(dx, dy, dz, qx, qy, qz, qw, g)``. A policy that cannot
    answer raises :class:`PolicyError`.
    """

    @property
    def metadata(self) -> dict[str, Any]: ...

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]: ...

    def reset(self, context: EpisodeContext | None = None) -> None: ...

    def close(self) -> None: ...


def reads_object_poses(metadata: Mapping[str, Any]) -> bool:
    """Whether a policy (by its metadata) reads ``observation/object_poses/*``: it ``needs``
    them (``scripted``, a served policy that says so), or its environment state holds them
    (``lerobot:DIR`` trained with ``--env-state ...objects`` or ``...positions``)."""
    needs = metadata.get("needs") or ()
    if isinstance(needs, (list, tuple)) and "object_poses" in needs:
        return True
    env = metadata.get("env_state")
    return isinstance(env, str) and any(p in env.split(",") for p in ("objects", "positions"))
