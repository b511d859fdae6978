"""The PyBullet scene of the ``sim`` backend: its parameters and how it is built.

The world origin is the robot base, which sits on the table top (``z = 0``). The arm is the
Panda URDF shipped with ``pybullet_data`` (Panda and FR3 share the DH parameters) with the FR3
joint limits of ``s2r_cli.geometry.kinematics`` written into the engine (``changeDynamics``), so PyBullet
itself stops a joint at the FR3 limit. The hand TCP is not a URDF link: it is the ``panda_hand``
link frame (flange rotated -pi/4 about z) moved ``tcp_offset_m`` along its z axis, the same
definition as the Pinocchio model (the URDF's ``panda_grasptarget`` sits at 0.105 m, not 0.1034).

Everything here runs once per backend; episodes reset the loaded scene instead of rebuilding it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pybullet_data

from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.config import SimPhysicsConfig
from s2r_cli.errors import ConfigError

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]

#: FR3 joint torque limits (franka_description), N m: the default motor force of each joint.
FR3_TAU_MAX_NM: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)

#: Link / joint names in ``franka_panda/panda.urdf``.
ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
HAND_LINK_NAME = "panda_hand"
#: Yaw of ``panda_hand`` about the flange z axis in the Panda URDF.
HAND_YAW_RAD = -math.pi / 4


@dataclass(frozen=True)
class SimSceneParams:
    """Every knob of the PyBullet world and its controller, with working defaults.

    Physics: fixed ``time_step_s``, fixed ``solver_iterations``, never real time. The state is
    sampled every ``steps_per_tick`` physics steps: the largest whole number of steps whose
    period is not longer than ``1 / control_rate_hz`` (1/240 s and 100 Hz give 2 steps, i.e.
    120 Hz: never below the requested rate). Joint control: PyBullet POSITION_CONTROL with
    ``joint_position_gain`` (fraction of the position error corrected per step),
    ``joint_velocity_gain``, force ``joint_force_nm`` per joint and a velocity cap of
    ``speed_factor`` times the FR3 ``DQ_MAX``. A waypoint counts as reached when every joint is
    within ``waypoint_tolerance_rad`` (``goal_tolerance_rad`` for the last waypoint of a path);
    after ``waypoint_timeout_s`` of simulated time the driver moves on and counts a timeout.

    Contact physics (friction, mass, restitution, damping, contact stiffness) is ``physics``,
    the config's ``sim.physics`` (see :class:`~s2r_cli.config.SimPhysicsConfig`: Bullet
    multiplies a pair's friction coefficients).
    """

    # physics
    time_step_s: float = 1.0 / 240.0
    control_rate_hz: float = 100.0
    solver_iterations: int = 50
    gravity_m_s2: float = 9.81
    # arm control
    joint_position_gain: float = 0.1
    joint_velocity_gain: float = 1.0
    joint_force_nm: tuple[float, ...] = FR3_TAU_MAX_NM
    speed_factor: float = 0.5
    waypoint_tolerance_rad: float = 0.01
    goal_tolerance_rad: float = 0.001
    waypoint_timeout_s: float = 2.0
    cartesian_step_m: float = 0.01
    cartesian_step_rad: float = 0.1
    # gripper (widths are the finger opening, both fingers together)
    gripper_open_width_m: float = 0.08
    gripper_closed_width_m: float = 0.0
    gripper_force_n: float = 20.0
    gripper_speed_m_s: float = 0.1
    gripper_tolerance_m: float = 0.001
    gripper_timeout_s: float = 1.5
    # robot model
    urdf: str = "franka_panda/panda.urdf"
    tcp_offset_m: float = 0.1034
    #: TCP rotation about the flange z axis; the URDF's ``panda_hand`` already has -pi/4.
    tcp_yaw_rad: float = -math.pi / 4
    # table: top at z = 0, the floor ``table_height_m`` below it
    table_x_m: tuple[float, float] = (-0.2, 1.0)
    table_y_m: tuple[float, float] = (-0.7, 0.7)
    table_thickness_m: float = 0.05
    table_height_m: float = 0.75
    table_rgba: RGBA = (0.72, 0.62, 0.5, 1.0)
    # cubes
    cube_names: tuple[str, ...] = ("red", "blue")
    cube_rgba: tuple[RGBA, ...] = ((0.85, 0.1, 0.1, 1.0), (0.1, 0.2, 0.85, 1.0))
    cube_size_m: float = 0.05
    physics: SimPhysicsConfig = field(default_factory=SimPhysicsConfig)
    #: Where each cube is parked after loading and on a reset that does not place it.
    cube_park_xy_m: tuple[tuple[float, float], ...] = ((0.5, 0.25), (0.5, -0.25))
    # camera (base frame)
    camera_eye_m: Vec3 = (1.25, 0.0, 0.65)
    camera_target_m: Vec3 = (0.45, 0.0, 0.0)
    camera_up: Vec3 = (0.0, 0.0, 1.0)
    camera_fov_deg: float = 50.0
    camera_width: int = 256
    camera_height: int = 256
    camera_near_m: float = 0.05
    camera_far_m: float = 5.0

    def __post_init__(self) -> None:
        def need(ok: bool, key: str, expected: str) -> None:
            if not ok:
                raise ConfigError(f"sim scene {key}={getattr(self, key)!r}: expected {expected}")

        positive = (
            "time_step_s",
            "control_rate_hz",
            "joint_position_gain",
            "speed_factor",
            "waypoint_tolerance_rad",
            "goal_tolerance_rad",
            "waypoint_timeout_s",
            "cartesian_step_m",
            "cartesian_step_rad",
            "gripper_force_n",
            "gripper_speed_m_s",
            "gripper_tolerance_m",
            "gripper_timeout_s",
            "tcp_offset_m",
            "table_thickness_m",
            "table_height_m",
            "cube_size_m",
            "camera_fov_deg",
            "camera_near_m",
        )
        for key in positive:
            need(
                math.isfinite(getattr(self, key)) and getattr(self, key) > 0,
                key,
                "a positive number",
            )
        need(
            isinstance(self.solver_iterations, int) and self.solver_iterations >= 1,
            "solver_iterations",
            "an int >= 1",
        )
        need(math.isfinite(self.tcp_yaw_rad), "tcp_yaw_rad", "a finite angle")
        need(self.joint_velocity_gain >= 0, "joint_velocity_gain", ">= 0")
        need(self.speed_factor <= 1.0, "speed_factor", "<= 1 (a fraction of the FR3 DQ_MAX)")
        need(
            len(self.joint_force_nm) == 7 and min(self.joint_force_nm) > 0,
            "joint_force_nm",
            "7 positive forces",
        )
        need(
            self.control_rate_hz * self.time_step_s <= 1.0, "control_rate_hz", "<= 1 / time_step_s"
        )
        for key in ("gripper_open_width_m", "gripper_closed_width_m"):
            need(0.0 <= getattr(self, key) <= 0.08, key, "a width in [0, 0.08] m")
        need(
            self.gripper_closed_width_m < self.gripper_open_width_m,
            "gripper_closed_width_m",
            "< gripper_open_width_m",
        )
        need(
            self.table_x_m[0] < 0 < self.table_x_m[1],
            "table_x_m",
            "(min, max) around the base at x = 0",
        )
        need(
            self.table_y_m[0] < 0 < self.table_y_m[1],
            "table_y_m",
            "(min, max) around the base at y = 0",
        )
        n = len(self.cube_names)
        need(n >= 1 and len(set(self.cube_names)) == n, "cube_names", "distinct names")
        need(len(self.cube_rgba) == n, "cube_rgba", f"one colour per cube ({n})")
        need(len(self.cube_park_xy_m) == n, "cube_park_xy_m", f"one (x, y) per cube ({n})")
        need(self.camera_far_m > self.camera_near_m, "camera_far_m", "> camera_near_m")
        need(
            self.camera_width >= 1 and self.camera_height >= 1,
            "camera_width",
            "a positive image size",
        )

    @property
    def steps_per_tick(self) -> int:
        """Physics steps between two state samples (see the class docstring)."""
        return max(1, math.floor(1.0 / (self.control_rate_hz * self.time_step_s) + 1e-9))

    @property
    def tick_s(self) -> float:
        """Simulated seconds between two state samples (the effective control period)."""
        return self.steps_per_tick * self.time_step_s


class SceneIds(NamedTuple):
    """PyBullet body / joint / link indices of a built scene."""

    robot: int
    table: int
    floor: int
    cubes: dict[str, int]
    arm_joints: tuple[int, ...]
    finger_joints: tuple[int, ...]
    hand_link: int


def configure_physics(cid: int, params: SimSceneParams) -> None:
    """Deterministic stepping: fixed step, fixed iterations, ordered overlapping pairs."""
    p.setPhysicsEngineParameter(
        fixedTimeStep=params.time_step_s,
        numSolverIterations=params.solver_iterations,
        numSubSteps=0,
        deterministicOverlappingPairs=1,
        physicsClientId=cid,
    )
    p.setGravity(0.0, 0.0, -params.gravity_m_s2, physicsClientId=cid)
    p.setRealTimeSimulation(0, physicsClientId=cid)


def build_scene(
    cid: int, params: SimSceneParams, q_min_rad: np.ndarray, q_max_rad: np.ndarray
) -> SceneIds:
    """Load floor, table, robot and cubes into client ``cid``; returns their ids."""
    configure_physics(cid, params)
    data = pybullet_data.getDataPath()
    # The floor is a finite box, not a plane: an infinite AABB would pair with every link.
    f_half = [3.0, 3.0, 0.05]
    f_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=f_half, physicsClientId=cid)
    f_vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=f_half, rgbaColor=[0.35, 0.35, 0.38, 1.0], physicsClientId=cid
    )
    floor = p.createMultiBody(
        0.0, f_col, f_vis, [0.0, 0.0, -params.table_height_m - f_half[2]], physicsClientId=cid
    )

    (x0, x1), (y0, y1) = params.table_x_m, params.table_y_m
    half = [(x1 - x0) / 2, (y1 - y0) / 2, params.table_thickness_m / 2]
    centre = [(x0 + x1) / 2, (y0 + y1) / 2, -params.table_thickness_m / 2]
    t_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    t_vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half, rgbaColor=list(params.table_rgba), physicsClientId=cid
    )
    table = p.createMultiBody(0.0, t_col, t_vis, centre, physicsClientId=cid)

    robot = p.loadURDF(
        f"{data}/{params.urdf}",
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        useFixedBase=True,
        physicsClientId=cid,
    )
    by_name: dict[str, int] = {}
    link_by_name: dict[str, int] = {}
    for j in range(p.getNumJoints(robot, physicsClientId=cid)):
        info = p.getJointInfo(robot, j, physicsClientId=cid)
        by_name[info[1].decode()] = j
        link_by_name[info[12].decode()] = j
    try:
        arm = tuple(by_name[n] for n in ARM_JOINT_NAMES)
        fingers = tuple(by_name[n] for n in FINGER_JOINT_NAMES)
        hand = link_by_name[HAND_LINK_NAME]
    except KeyError as exc:
        raise ConfigError(
            f"sim scene urdf={params.urdf!r}: no joint/link {exc} (expected the Panda URDF)"
        ) from None
    for j, lo, hi in zip(arm, q_min_rad, q_max_rad, strict=True):
        p.changeDynamics(
            robot, j, jointLowerLimit=float(lo), jointUpperLimit=float(hi), physicsClientId=cid
        )

    cubes: dict[str, int] = {}
    h = params.cube_size_m / 2
    c_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[h, h, h], physicsClientId=cid)
    for name, rgba, (x, y) in zip(
        params.cube_names, params.cube_rgba, params.cube_park_xy_m, strict=True
    ):
        c_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[h, h, h], rgbaColor=list(rgba), physicsClientId=cid
        )
        body = p.createMultiBody(
            params.physics.cube_mass_kg, c_col, c_vis, [x, y, h], physicsClientId=cid
        )
        cubes[name] = body
    ids = SceneIds(robot, table, floor, cubes, arm, fingers, hand)
    apply_physics(cid, ids, params.physics)
    return ids


def apply_physics(cid: int, ids: SceneIds, phys: SimPhysicsConfig) -> None:
    """Write ``phys`` into the engine: the cubes, the table, the fingers. At build, and again
    whenever a fit tries other physics (the values survive ``restoreState``)."""
    for body in ids.cubes.values():
        _apply_cube_physics(cid, body, phys)
    p.changeDynamics(
        ids.table, -1, lateralFriction=phys.table_lateral_friction, physicsClientId=cid
    )
    for j in ids.finger_joints:
        p.changeDynamics(
            ids.robot, j, lateralFriction=phys.finger_lateral_friction, physicsClientId=cid
        )


def _apply_cube_physics(cid: int, body: int, phys: SimPhysicsConfig) -> None:
    extra: dict[str, float] = {}
    if phys.contact_stiffness_n_m is not None and phys.contact_damping is not None:
        extra = {
            "contactStiffness": phys.contact_stiffness_n_m,
            "contactDamping": phys.contact_damping,
        }
    if phys.cube_linear_damping is not None:
        extra["linearDamping"] = phys.cube_linear_damping
    if phys.cube_angular_damping is not None:
        extra["angularDamping"] = phys.cube_angular_damping
    p.changeDynamics(
        body,
        -1,
        mass=phys.cube_mass_kg,
        lateralFriction=phys.cube_lateral_friction,
        spinningFriction=phys.cube_spinning_friction,
        rollingFriction=phys.cube_rolling_friction,
        restitution=phys.cube_restitution,
        physicsClientId=cid,
        **extra,
    )


def camera_matrices(params: SimSceneParams) -> tuple[list[float], list[float]]:
    """PyBullet view and projection matrices (column-major 16-lists) of the fixed camera."""
    view = p.computeViewMatrix(
        list(params.camera_eye_m), list(params.camera_target_m), list(params.camera_up)
    )
    proj = p.computeProjectionMatrixFOV(
        params.camera_fov_deg,
        params.camera_width / params.camera_height,
        params.camera_near_m,
        params.camera_far_m,
    )
    return list(view), list(proj)
