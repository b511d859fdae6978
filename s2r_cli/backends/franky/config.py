"""What the franky driver is given (:class:`FrankyDriverConfig`) and what it reads from the
robot at connect (:class:`FrankyLimits`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from s2r_cli.config import Config
from s2r_cli.geometry.arrays import F64


@dataclass(frozen=True)
class FrankyDriverConfig:
    """Everything the driver needs; :meth:`from_config` takes it from the run's :class:`Config`."""

    host: str
    dynamics_factor: float = 0.3
    tcp_offset_m: float = 0.1034
    tcp_yaw_rad: float = -math.pi / 4
    gripper_open_width_m: float = 0.08
    gripper_closed_width_m: float = 0.0
    gripper_speed_m_s: float = 0.1
    gripper_force_n: float = 20.0
    grasp_epsilon_inner_m: float = 0.005
    state_rate_hz: float = 200.0
    #: per step of the connect probe (TCP connect, then libfranka's Connect reply)
    connect_timeout_s: float = 3.0
    enforce_realtime: bool = False
    recover_on_connect: bool = True
    #: Fly through waypoints with the velocities of a time law along the path (see
    #: ``waypoint_timing``): cruise at ``blend_speed_fraction`` and accelerate/brake within
    #: ``blend_accel_fraction`` of franky's limits times the dynamics factor. ``False``: franky's
    #: zero-velocity waypoints (the arm slows towards every waypoint).
    blend: bool = True
    blend_speed_fraction: float = 0.5
    blend_accel_fraction: float = 0.5

    @classmethod
    def from_config(cls, cfg: Config, host: str, **overrides: object) -> FrankyDriverConfig:
        values: dict[str, object] = {
            "host": host,
            "dynamics_factor": cfg.executor.dynamics_factor,
            "tcp_offset_m": cfg.robot.tcp_offset_m,
            "tcp_yaw_rad": cfg.robot.tcp_yaw_rad,
            "gripper_open_width_m": cfg.robot.gripper_open_width_m,
            "gripper_closed_width_m": cfg.robot.gripper_closed_width_m,
            "gripper_speed_m_s": cfg.robot.gripper_speed_m_s,
            "gripper_force_n": cfg.robot.gripper_force_n,
            # sample 25 % above the recording rate (margin for scheduling jitter), never below
            # 100 Hz; every sample costs CPU that the lab's 1 kHz simulation loop also needs
            "state_rate_hz": max(1.25 * cfg.recording.state_rate_hz, 100.0),
        }
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class FrankyLimits:
    """franky's velocity/acceleration limits (joint rad/s, rad/s^2; translation m/s, m/s^2;
    rotation rad/s, rad/s^2), read from the robot at connect."""

    joint_v: F64
    joint_a: F64
    lin_v: float
    lin_a: float
    rot_v: float
    rot_a: float

    @classmethod
    def from_robot(cls, r: Any) -> FrankyLimits:
        """The limits of a connected ``franky.Robot``."""
        return cls(
            joint_v=np.asarray(r.joint_velocity_limit.get(), dtype=np.float64),
            joint_a=np.asarray(r.joint_acceleration_limit.get(), dtype=np.float64),
            lin_v=float(r.translation_velocity_limit.get()),
            lin_a=float(r.translation_acceleration_limit.get()),
            rot_v=float(r.rotation_velocity_limit.get()),
            rot_a=float(r.rotation_acceleration_limit.get()),
        )
