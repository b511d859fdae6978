"""Small motions outside episodes: going to a joint configuration or a TCP pose, checked."""

from __future__ import annotations

import math

import numpy as np

from s2r_cli.backends.base import RobotDriver
from s2r_cli.execution.executor import Executor
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.chunks import TargetChunk
from s2r_cli.geometry.kinematics import check_joint_limits
from s2r_cli.geometry.pose import interpolate_path

#: Joint-space step of :func:`move_to_joints`, rad.
JOINT_STEP_RAD = 0.05


def move_to_joints(driver: RobotDriver, q_goal_rad: F64, margin_rad: float = 0.0) -> None:
    """Joint-space straight line from the measured configuration to ``q_goal_rad``."""
    q_goal = check_joint_limits(q_goal_rad, "joint goal", margin_rad)[0]
    q0 = driver.state().q_rad
    n = max(1, math.ceil(float(np.max(np.abs(q_goal - q0))) / JOINT_STEP_RAD))
    s = np.arange(1, n + 1)[:, None] / n
    driver.move_joints(q0 + s * (q_goal - q0))


def move_tcp_through(
    driver: RobotDriver, executor: Executor, T_base_poses: F64, gripper_closed: bool, label: str
) -> None:
    """Move the TCP through absolute poses ``(n, 7)`` with the executor (split into steps of half
    the per-action bound, then interpolation, IK and the safety envelope checked first), keeping
    the gripper as it is."""
    state = driver.state()
    step_m = 0.5 * executor.safety.max_step_per_action_m
    step_rad = 0.5 * executor.safety.max_rotation_per_action_rad
    poses = interpolate_path(np.vstack([state.T_base_tcp[None], T_base_poses]), step_m, step_rad)[
        1:
    ]
    targets = TargetChunk(poses, np.full(len(poses), 1.0 if gripper_closed else 0.0))
    plan = executor.plan(state.T_base_tcp, state.q_rad, targets, gripper_closed, label=label)
    executor.run(driver, plan)
