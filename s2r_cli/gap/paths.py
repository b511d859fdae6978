"""The two paths of a pair and the pushed cube: the sim target path of an expert episode, the
measured path of a bag, and which of the scene's objects the task pushes."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.geometry.arrays import F64
from s2r_cli.recording.reader import BagEpisode
from s2r_cli.tasks import find_task


def sim_target_path(ep: ExpertEpisode) -> tuple[F64, NDArray[np.int64]]:
    """Start pose + targets ``(1 + m*k, 7)`` and the chunk of each vertex (start: chunk 0)."""
    m, k = ep.chunks.shape[:2]
    poses = np.vstack([ep.init_T_base_tcp[None, :], ep.target_T_base_tcp])
    chunk = np.concatenate([[0], np.repeat(np.arange(m), k)]).astype(np.int64)
    return poses, chunk


def measured_path(bag: BagEpisode) -> tuple[F64, F64]:
    """``(t_s, T_base_tcp)`` of the bag from the start of the first action (times from the
    episode start). Without ``/target_pose`` messages, the whole ``/tcp_pose`` record."""
    t, T = bag.tcp_t_s, bag.T_base_tcp
    i0 = 0
    if len(bag.target_t_s):
        i0 = max(0, int(np.searchsorted(t, bag.target_t_s[0] + 0.5e-9, side="right")) - 1)
    return t[i0:] - bag.t_start_s, T[i0:]


def target_object(task: str, object_names: tuple[str, ...]) -> int | None:
    """Index of the pushed cube in ``object_names`` (``push_left_red`` -> ``red`` or ``red_cube``),
    ``None`` for a name that is no task of :mod:`s2r_cli.tasks` or a cube not in the scene."""
    found = find_task(task)
    if found is None:
        return None
    color = found.color
    for i, name in enumerate(object_names):
        if name == color:
            return i
    for i, name in enumerate(object_names):
        if color in name.replace("-", "_").split("_"):
            return i
    return None


def object_positions(bag: BagEpisode, task: str) -> tuple[F64 | None, F64 | None]:
    """Initial and final position of the pushed cube in the bag's object poses, if any: the
    ground truth (``/s2r/objects``, sim and lab), else the camera's (``/s2r/objects/measured``,
    a real cell)."""
    idx = target_object(task, bag.object_names)
    track = bag.objects()
    if idx is None or len(track.poses) == 0:
        return None, None
    return track.poses[0, idx, :3], track.poses[-1, idx, :3]
