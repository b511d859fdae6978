"""A path as one franky waypoint motion: joint waypoints, or Cartesian targets converted to the
end-effector frame configured on the robot, each with the velocity it is passed at
(:mod:`~s2r_cli.backends.franky.waypoint_timing`, ``config.blend``; zero: franky stops there).
The driver runs the motion and follows it (:class:`~s2r_cli.backends.franky.driver.FrankyDriver`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from s2r_cli.backends.franky.config import FrankyDriverConfig, FrankyLimits
from s2r_cli.backends.franky.waypoint_timing import cartesian_twists, joint_velocities
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import quat_rotate


def joint_motion(
    franky: Any, Q: F64, limits: FrankyLimits, dynamics_factor: float, config: FrankyDriverConfig
) -> Any:
    """``franky.JointWaypointMotion`` through ``Q[1:]`` (rad), starting from the commanded
    joints ``Q[0]``."""
    f, c, path = franky, config, Q[1:]
    if c.blend:
        V = joint_velocities(
            Q,
            limits.joint_v,
            limits.joint_a,
            dynamics_factor,
            c.blend_speed_fraction,
            c.blend_accel_fraction,
        )
    else:
        V = np.zeros_like(path)
    return f.JointWaypointMotion(
        [
            f.JointWaypoint(f.JointState(q, v), f.ReferenceType.Absolute)
            for q, v in zip(path, V, strict=True)
        ]
    )


def cartesian_motion(
    franky: Any,
    P: F64,
    limits: FrankyLimits,
    dynamics_factor: float,
    config: FrankyDriverConfig,
    tcp_T_EE: Any,
) -> Any:
    """``franky.CartesianWaypointMotion`` through the TCP poses ``P[1:]`` (absolute, base
    frame), starting from the commanded TCP pose ``P[0]``; ``tcp_T_EE`` (``franky.Affine``):
    the project TCP -> the robot's configured end-effector frame, which franky commands."""
    f, c, lim = franky, config, limits
    poses = P[1:]
    if c.blend:
        tw = cartesian_twists(
            P,
            lim.lin_v,
            lim.lin_a,
            lim.rot_v,
            lim.rot_a,
            dynamics_factor,
            c.blend_speed_fraction,
            c.blend_accel_fraction,
        )
    else:
        tw = np.zeros((len(poses), 6))
    r_tcp_ee = np.asarray(tcp_T_EE.translation, dtype=np.float64)
    waypoints = []
    for p, v in zip(poses, tw, strict=True):
        T_base_ee = f.Affine(p[:3], p[3:]) * tcp_T_EE
        # the EE frame point moves with v + w x r (r: TCP -> EE, in the base frame)
        v_ee = v[:3] + np.cross(v[3:], quat_rotate(p[3:], r_tcp_ee))
        target = f.CartesianState(f.RobotPose(T_base_ee), f.RobotVelocity(f.Twist(v_ee, v[3:])))
        waypoints.append(f.CartesianWaypoint(target, f.ReferenceType.Absolute))
    return f.CartesianWaypointMotion(waypoints)
