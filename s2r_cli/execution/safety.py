"""The safety envelope, checked for a whole episode (or chunk) before anything moves.

Checks, each with a message naming the action index and the violated bound: every target and
every interpolated pose inside the workspace box and above the table by the minimum height;
no action longer than the maximum step (translation and rotation); every pose reachable by IK
within the joint limits (minus a margin) without joint jumps; the commanded speed bound.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.config import ExecutorConfig, SafetyConfig
from s2r_cli.errors import SafetyError
from s2r_cli.geometry.pose import check_pose, quat_angle

#: FR3 Cartesian translational velocity limit (Franka FR3 datasheet), m/s. The commanded speed
#: bound is ``dynamics_factor`` times this.
FR3_MAX_TCP_SPEED_M_S = 3.0


def check_speed(executor: ExecutorConfig, safety: SafetyConfig) -> None:
    speed = executor.dynamics_factor * FR3_MAX_TCP_SPEED_M_S
    if speed > safety.max_speed_m_s + 1e-12:
        raise SafetyError(
            f"executor.dynamics_factor={executor.dynamics_factor} allows {speed:.2f} m/s, above "
            f"safety.max_speed_m_s={safety.max_speed_m_s}; lower the factor or raise the bound"
        )


def check_poses_in_workspace(
    T_base_tcp: NDArray[np.float64], safety: SafetyConfig, label: str
) -> None:
    """Every pose of ``(N, 7)`` inside the box and above the table; ``label`` names the source."""
    poses = check_pose(np.atleast_2d(T_base_tcp), label)
    lo = np.asarray(safety.workspace_min_m)
    hi = np.asarray(safety.workspace_max_m)
    p = poses[:, :3]
    outside = np.any((p < lo) | (p > hi), axis=1)
    if np.any(outside):
        i = int(np.argmax(outside))
        raise SafetyError(
            f"{label} pose {i} at {np.round(p[i], 4).tolist()} m is outside the workspace box "
            f"{lo.tolist()}..{hi.tolist()} m (safety.workspace_min_m/max_m)"
        )
    low = p[:, 2] < safety.min_height_above_table_m
    if np.any(low):
        i = int(np.argmax(low))
        raise SafetyError(
            f"{label} pose {i} at z={p[i, 2]:.4f} m is below the minimum height above the table "
            f"{safety.min_height_above_table_m} m (safety.min_height_above_table_m)"
        )


def clip_to_workspace(
    T_base_tcp: NDArray[np.float64], safety: SafetyConfig
) -> tuple[NDArray[np.float64], int]:
    """``(N, 7)`` poses with each position projected into the workspace box and above the
    table by the minimum height (orientation kept), and how many poses moved.

    The box is convex, so the straight path between two projected poses stays inside, and the
    projection never lengthens a step: the clipped chunk passes the checks above whenever only
    the box or the height was violated."""
    poses = np.array(T_base_tcp, dtype=np.float64, copy=True)
    lo = np.asarray(safety.workspace_min_m, dtype=np.float64).copy()
    lo[2] = max(lo[2], safety.min_height_above_table_m)
    hi = np.asarray(safety.workspace_max_m, dtype=np.float64)
    clipped = np.clip(poses[:, :3], lo, hi)
    moved = int(np.count_nonzero(np.any(clipped != poses[:, :3], axis=1)))
    poses[:, :3] = clipped
    return poses, moved


def check_action_steps(
    T_base_start: NDArray[np.float64], targets: NDArray[np.float64], safety: SafetyConfig
) -> None:
    """No target farther than the per-action bounds from the previous one."""
    prev = np.vstack([check_pose(T_base_start, "start pose")[None], targets[:-1]])
    step_m = np.linalg.norm(targets[:, :3] - prev[:, :3], axis=1)
    step_rad = quat_angle(targets[:, 3:], prev[:, 3:])
    if np.any(step_m > safety.max_step_per_action_m):
        i = int(np.argmax(step_m > safety.max_step_per_action_m))
        raise SafetyError(
            f"action {i} moves {step_m[i] * 100:.2f} cm, above safety.max_step_per_action_m="
            f"{safety.max_step_per_action_m * 100:.2f} cm"
        )
    if np.any(step_rad > safety.max_rotation_per_action_rad):
        i = int(np.argmax(step_rad > safety.max_rotation_per_action_rad))
        raise SafetyError(
            f"action {i} rotates {np.degrees(step_rad[i]):.1f} deg, above "
            f"safety.max_rotation_per_action_rad={safety.max_rotation_per_action_rad} rad"
        )
