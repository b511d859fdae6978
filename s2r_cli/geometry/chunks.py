"""Action chunks and the target frames they produce (paper, Sec. III-B).

An action is ``(dx, dy, dz, qx, qy, qz, qw, g)``: a base-frame delta (see
:func:`s2r_cli.geometry.pose.apply_delta`) and a gripper state, ``g = 1`` closed, ``0`` open.
A chunk is ``(k, 8)``; an episode is ``(m, k, 8)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import PoseError
from s2r_cli.geometry.pose import apply_delta_unchecked, check_pose, check_unit_quat, delta

ACTION_DIM = 8
ACTION_NAMES = ("dx", "dy", "dz", "qx", "qy", "qz", "qw", "g")


class TargetChunk(NamedTuple):
    """The targets of one chunk: ``T_base_tcp`` ``(k, 7)`` and gripper states ``(k,)`` in {0, 1}."""

    T_base_tcp: NDArray[np.float64]
    gripper: NDArray[np.float64]


def check_chunk(chunk: ArrayLike, what: str = "chunk") -> NDArray[np.float64]:
    """Validate a ``(k, 8)`` chunk: finite, unit rotation deltas, gripper in {0, 1}."""
    arr = np.asarray(chunk, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != ACTION_DIM or arr.shape[0] < 1:
        raise PoseError(f"{what}: expected shape (k, {ACTION_DIM}) with k >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise PoseError(f"{what}: action {bad[0]} field {ACTION_NAMES[bad[1]]} is not finite")
    out = arr.copy()
    out[:, 3:7] = check_unit_quat(arr[:, 3:7], f"{what} rotation delta")
    if not np.all(np.isin(arr[:, 7], (0.0, 1.0))):
        raise PoseError(
            f"{what}: gripper values must be 0 (open) or 1 (closed), got {sorted(set(arr[:, 7].tolist()))}"
        )
    return out


def chunk2traj(T_base_start: ArrayLike, chunk: ArrayLike) -> TargetChunk:
    """``f_chunk2traj``: the first target is ``a_1`` applied to ``T_base_start``, each next one is
    applied to the previous target."""
    start = check_pose(T_base_start, "chunk start pose")
    actions = check_chunk(chunk)
    targets = np.empty((len(actions), 7))
    prev = start
    for i, a in enumerate(actions):
        prev = apply_delta_unchecked(prev, a[:7])
        targets[i] = prev
    return TargetChunk(targets, actions[:, 7].copy())


def chain_open_loop(T_base_start: ArrayLike, chunks: ArrayLike) -> TargetChunk:
    """Open-loop chaining (replay): chunk ``t+1`` starts at the last *target* of chunk ``t``.

    ``chunks`` is ``(m, k, 8)``; returns ``m*k`` targets.
    """
    arr = np.asarray(chunks, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != ACTION_DIM:
        raise PoseError(f"chunks: expected shape (m, k, {ACTION_DIM}), got {arr.shape}")
    start = check_pose(T_base_start, "episode start pose")
    poses, grips = [], []
    for t, chunk in enumerate(arr):
        tc = chunk2traj(start, check_chunk(chunk, f"chunk {t}"))
        poses.append(tc.T_base_tcp)
        grips.append(tc.gripper)
        start = tc.T_base_tcp[-1]
    return TargetChunk(np.concatenate(poses), np.concatenate(grips))


def actions_from_path(
    T_base_start: ArrayLike, T_base_path: ArrayLike, gripper: ArrayLike
) -> NDArray[np.float64]:
    """The actions whose ``chunk2traj`` from ``T_base_start`` reproduces ``T_base_path`` ``(N, 7)``."""
    path = check_pose(T_base_path, "path")
    grip = np.asarray(gripper, dtype=np.float64)
    if path.ndim != 2 or grip.shape != (len(path),):
        raise PoseError(f"path {path.shape} and gripper {grip.shape} must be (N, 7) and (N,)")
    prevs = np.concatenate([check_pose(T_base_start, "start pose")[None], path[:-1]])
    deltas = delta(prevs, path)
    return np.concatenate([deltas, grip[:, None]], axis=1)
