"""Episodes of clients that never send reset (openpi's), as the policy server starts them.

The rules are in :mod:`s2r_cli.policy.server` ("Episodes without reset"): a connection's first
request, a request after the policy served another connection, another prompt, or another scene
(:func:`scene_change`) starts a new episode.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.policy import protocol

#: An object that moved less than this between two requests did not move (noise, settling).
OBJECT_MOVED_M = 0.02
#: The hand moves an object only when its TCP passes within this distance of it.
REACH_M = 0.10


def scene_change(
    tcp_before: NDArray[np.float64],
    poses_before: Mapping[str, NDArray[np.float64]],
    tcp_now: NDArray[np.float64],
    poses_now: Mapping[str, NDArray[np.float64]],
) -> str | None:
    """Why the world of the current request is not the previous request's continued (``None``:
    it is). Positions in metres, base frame; poses ``(7,)``, TCP positions ``(3,)``."""
    # imported here: the metrics' kernels import numba, which the policy server does not need
    from s2r_cli.metrics import point_segment_distance

    if set(poses_before) != set(poses_now):
        return f"the objects changed from {sorted(poses_before)} to {sorted(poses_now)}"
    for name in sorted(poses_now):
        before, now = poses_before[name][:3], poses_now[name][:3]
        moved = float(np.linalg.norm(now - before))
        if moved <= OBJECT_MOVED_M:
            continue
        reach = min(
            point_segment_distance(before, tcp_before, tcp_now),
            point_segment_distance(now, tcp_before, tcp_now),
        )
        if reach > REACH_M:
            return (
                f"object {name!r} moved {moved * 100:.1f} cm while the hand stayed "
                f"{reach * 100:.1f} cm away"
            )
    return None


class EpisodeTracker:
    """One connection's episode, as the server sees it (see the module docstring)."""

    def __init__(self) -> None:
        self.explicit = False  # the client sent a reset: it manages its episodes
        self._last: tuple[str, NDArray[np.float64], dict[str, NDArray[np.float64]]] | None = None

    def new_episode(self, obs: Mapping[str, Any], *, policy_elsewhere: bool) -> str | None:
        """Why the checked observation ``obs`` starts a new episode (``None``: it does not)."""
        if self.explicit:
            return None
        if self._last is None:
            return "first request of the connection"
        if policy_elsewhere:
            return "the policy served another connection since the last request"
        prompt, tcp, poses = self._last
        if obs[protocol.PROMPT_KEY] != prompt:
            return f"the prompt changed from {prompt!r}"
        return scene_change(tcp, poses, _tcp(obs), protocol.object_poses_of(obs))

    def seen(self, obs: Mapping[str, Any]) -> None:
        """Record ``obs`` as the latest request of the current episode."""
        self._last = (obs[protocol.PROMPT_KEY], _tcp(obs), protocol.object_poses_of(obs))


def _tcp(obs: Mapping[str, Any]) -> NDArray[np.float64]:
    return np.asarray(obs[protocol.STATE_KEY][:3], dtype=np.float64)
