"""The ``sim`` backend's robot: the PyBullet arm and gripper, deterministic, simulated clock.

Hot path (``move_joints``): per waypoint one motor command; per control tick ``steps_per_tick``
``stepSimulation`` calls, then one ``getJointStates`` (arm + fingers) and, only when a listener
is attached, one ``getLinkState`` of the hand for the TCP. Sampling does not perturb the physics
(the same motor commands replayed with bare ``stepSimulation`` calls end in the same state bit
for bit; ``tests/test_sim_backend.py``). Nothing is rendered unless ``SimCamera.frame`` is called.

Motion semantics: the arm is servoed to each waypoint in turn; an intermediate waypoint counts
as passed within ``waypoint_tolerance_rad`` (the arm does not stop there), the last one of a
call within ``goal_tolerance_rad`` (it does: each ``move_joints`` call ends at rest, so send the
waypoints of several actions in one call where no pause is wanted). A waypoint not reached
within ``waypoint_timeout_s`` (blocked) is abandoned and counted in :attr:`SimDriver.last_motion`;
the sim never raises for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from s2r_cli.backends.base import RobotState, StateListener, WaypointHook
from s2r_cli.backends.sim.client import SimClient
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import HAND_YAW_RAD
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import DQ_MAX_RAD_S, READY_Q_RAD, check_joint_limits
from s2r_cli.geometry.pose import check_pose, interpolate

if TYPE_CHECKING:
    from s2r_cli.geometry.kinematics import FR3Kinematics


@dataclass(frozen=True)
class MotionReport:
    """How the last ``move_joints`` / ``set_gripper`` went (the sim never refuses to go on)."""

    waypoints: int
    timeouts: int  # waypoints abandoned after ``waypoint_timeout_s``
    steps: int  # physics steps taken
    final_error_rad: float  # max |q - q_goal| at the end (gripper: |width - goal| in m)
    stopped: bool  # ended early by ``stop()``


def _tcp_from_hand(
    pos: tuple[float, ...],
    quat: tuple[float, ...],
    offset_m: float,
    yaw_cs: tuple[float, float] | None,
) -> list[float]:
    """Hand link frame -> TCP pose 7-list: ``offset_m`` along the hand z axis, then the extra
    yaw about it (``yaw_cs`` = cos, sin of half the angle; ``None`` for none); ``w >= 0``."""
    x, y, z, w = quat
    if yaw_cs is not None:
        c, s = yaw_cs
        x, y, z, w = x * c + y * s, y * c - x * s, z * c + w * s, w * c - z * s
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    zx = 2.0 * (x * z + w * y)
    zy = 2.0 * (y * z - w * x)
    zz = 1.0 - 2.0 * (x * x + y * y)
    return [pos[0] + offset_m * zx, pos[1] + offset_m * zy, pos[2] + offset_m * zz, x, y, z, w]


class SimDriver:
    """:class:`~s2r_cli.backends.base.RobotDriver` for the PyBullet arm (see module docstring)."""

    name = "sim"

    def __init__(self, sim: SimClient, kinematics: FR3Kinematics | None = None) -> None:
        self._sim = sim
        prm = sim.params
        self._dt = prm.time_step_s
        self._n = prm.steps_per_tick
        self._robot = sim.ids.robot
        self._arm = list(sim.ids.arm_joints)
        self._fingers = list(sim.ids.finger_joints)
        self._all = self._arm + self._fingers
        self._hand = sim.ids.hand_link
        self._tcp_m = prm.tcp_offset_m
        extra_yaw = prm.tcp_yaw_rad - HAND_YAW_RAD
        self._yaw_cs = (
            None if extra_yaw == 0.0 else (math.cos(extra_yaw / 2), math.sin(extra_yaw / 2))
        )
        self._vmax = [float(v) * prm.speed_factor for v in DQ_MAX_RAD_S]
        self._forces = [float(f) for f in prm.joint_force_nm]
        self._zeros7 = [0.0] * 7
        self._kp7 = [prm.joint_position_gain] * 7
        self._kd7 = [prm.joint_velocity_gain] * 7
        self._wp_ticks = max(1, math.ceil(prm.waypoint_timeout_s / prm.tick_s))
        self._grip_ticks = max(1, math.ceil(prm.gripper_timeout_s / prm.tick_s))
        self._kin = kinematics
        self._stop = False
        self._q_hold: list[float] = [float(v) for v in READY_Q_RAD]
        self._grip_goal_m = prm.gripper_open_width_m
        self.gripper_closed = False
        self.last_motion: MotionReport | None = None

    # -- clock and state ---------------------------------------------------------------------

    def now_s(self) -> float:
        """Simulated seconds since the last :meth:`SimBackend.reset` (steps x time step)."""
        return self._sim.steps * self._dt

    def state(self) -> RobotState:
        self._sim.require()
        js = p.getJointStates(self._robot, self._all, physicsClientId=self._sim.cid)
        return self._make_state(js)

    def _make_state(self, js: tuple[tuple[float, ...], ...]) -> RobotState:
        ls = p.getLinkState(
            self._robot, self._hand, computeForwardKinematics=True, physicsClientId=self._sim.cid
        )
        return RobotState(
            t_s=self._sim.steps * self._dt,
            q_rad=np.array([s[0] for s in js[:7]]),
            dq_rad_s=np.array([s[1] for s in js[:7]]),
            T_base_tcp=np.array(_tcp_from_hand(ls[4], ls[5], self._tcp_m, self._yaw_cs)),
            gripper_width_m=js[7][0] + js[8][0],
        )

    def tcp_pose(self) -> F64:
        """The measured TCP pose ``(7,)`` (same as ``state().T_base_tcp``)."""
        self._sim.require()
        ls = p.getLinkState(
            self._robot, self._hand, computeForwardKinematics=True, physicsClientId=self._sim.cid
        )
        return np.array(_tcp_from_hand(ls[4], ls[5], self._tcp_m, self._yaw_cs))

    # -- commands ----------------------------------------------------------------------------

    def reset(self, q_rad: list[float], gripper_closed: bool) -> None:
        """Start an episode (``SimBackend.reset``, after the scene's snapshot is restored): the
        arm at ``q_rad`` at rest and holding it, the gripper at rest open (or closed) and
        commanded there, no motion report."""
        cid, prm = self._sim.cid, self._sim.params
        width = prm.gripper_closed_width_m if gripper_closed else prm.gripper_open_width_m
        for j, qj in zip(self._arm, q_rad, strict=True):
            p.resetJointState(self._robot, j, qj, 0.0, physicsClientId=cid)
        for j in self._fingers:
            p.resetJointState(self._robot, j, width / 2, 0.0, physicsClientId=cid)
        self._q_hold = list(q_rad)
        self.configure_motors()
        self._command_gripper(width)
        self.gripper_closed = bool(gripper_closed)
        self.last_motion = None

    def configure_motors(self) -> None:
        """Per-joint velocity caps (``speed_factor`` x FR3 ``DQ_MAX``; PyBullet keeps a joint's
        ``maxVelocity`` until it is set again, so the per-waypoint command need not repeat it)."""
        cid, prm = self._sim.cid, self._sim.params
        for j, qj, vmax, force in zip(
            self._arm, self._q_hold, self._vmax, self._forces, strict=True
        ):
            p.setJointMotorControl2(
                self._robot,
                j,
                p.POSITION_CONTROL,
                targetPosition=qj,
                targetVelocity=0.0,
                force=force,
                positionGain=prm.joint_position_gain,
                velocityGain=prm.joint_velocity_gain,
                maxVelocity=vmax,
                physicsClientId=cid,
            )

    def _command_arm(self, q: list[float]) -> None:
        p.setJointMotorControlArray(
            self._robot,
            self._arm,
            p.POSITION_CONTROL,
            targetPositions=q,
            targetVelocities=self._zeros7,
            forces=self._forces,
            positionGains=self._kp7,
            velocityGains=self._kd7,
            physicsClientId=self._sim.cid,
        )
        self._q_hold = q

    def _command_gripper(self, width_m: float) -> None:
        prm = self._sim.params
        for j in self._fingers:
            p.setJointMotorControl2(
                self._robot,
                j,
                p.POSITION_CONTROL,
                targetPosition=width_m / 2,
                targetVelocity=0.0,
                force=prm.gripper_force_n,
                positionGain=prm.joint_position_gain,
                velocityGain=prm.joint_velocity_gain,
                maxVelocity=prm.gripper_speed_m_s / 2,
                physicsClientId=self._sim.cid,
            )
        self._grip_goal_m = width_m

    def move_joints(
        self,
        q_path_rad: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        """Drive through each waypoint of ``(N, 7)`` in turn (see ``SimSceneParams``)."""
        self._sim.require()
        path = check_joint_limits(q_path_rad, "sim move_joints")
        prm = self._sim.params
        self._stop = False
        sim, cid, robot, joints, n = self._sim, self._sim.cid, self._robot, self._all, self._n
        step, get_states = p.stepSimulation, p.getJointStates
        on_state = listener.on_state if listener is not None else None
        steps0, timeouts, err, last = sim.steps, 0, 0.0, len(path) - 1
        for i, row in enumerate(path.tolist()):
            if on_waypoint is not None:
                on_waypoint(i)
            self._command_arm(row)
            tol = prm.goal_tolerance_rad if i == last else prm.waypoint_tolerance_rad
            for _ in range(self._wp_ticks):
                for _ in range(n):
                    step(physicsClientId=cid)
                sim.steps += n
                js = get_states(robot, joints, physicsClientId=cid)
                if on_state is not None:
                    on_state(self._make_state(js))
                err = 0.0
                for k in range(7):  # plain floats: cheaper than numpy for 7 values
                    d = js[k][0] - row[k]
                    if d > err:
                        err = d
                    elif -d > err:
                        err = -d
                if err < tol or self._stop:
                    break
            else:
                timeouts += 1
            if self._stop:
                self._hold_current()
                break
        self.last_motion = MotionReport(len(path), timeouts, sim.steps - steps0, err, self._stop)

    def move_cartesian(
        self,
        T_base_tcp_path: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        """Straight lines (interpolated at ``cartesian_step_m``) from the measured TCP through the
        absolute waypoints, by Pinocchio IK and :meth:`move_joints`. IK for the whole path is
        solved before anything moves; an unreachable pose raises ``UnreachableError``."""
        self._sim.require()
        targets = check_pose(
            np.atleast_2d(np.asarray(T_base_tcp_path, dtype=np.float64)), "sim move_cartesian path"
        )
        prm = self._sim.params
        kin = self._kinematics()
        start = self.state()
        poses = [start.T_base_tcp]
        first_of_target = []  # dense index where the way to each target starts
        for T in targets:
            first_of_target.append(len(poses) - 1)
            poses.extend(interpolate(poses[-1], T, prm.cartesian_step_m, prm.cartesian_step_rad))
        q_path = kin.ik_path(np.asarray(poses[1:]), start.q_rad)
        hook = None
        if on_waypoint is not None:
            starts = {j: i for i, j in enumerate(first_of_target)}

            def hook(j: int) -> None:
                if j in starts:
                    on_waypoint(starts[j])

        self.move_joints(q_path, listener, hook)

    def _kinematics(self) -> FR3Kinematics:
        if self._kin is None:
            from s2r_cli.geometry.kinematics import FR3Kinematics

            prm = self._sim.params
            self._kin = FR3Kinematics(prm.tcp_offset_m, prm.tcp_yaw_rad)
        return self._kin

    def set_gripper(self, closed: bool, listener: StateListener | None = None) -> None:
        """Move both fingers to the closed/open width (force-limited) and step until the width is
        within ``gripper_tolerance_m``, the fingers are blocked (an object), or the timeout."""
        self._sim.require()
        prm = self._sim.params
        self._stop = False
        goal = prm.gripper_closed_width_m if closed else prm.gripper_open_width_m
        self._command_gripper(goal)
        self.gripper_closed = bool(closed)
        sim, cid, robot, joints, n = self._sim, self._sim.cid, self._robot, self._all, self._n
        on_state = listener.on_state if listener is not None else None
        steps0, still, err = sim.steps, 0, 0.0
        blocked_speed = 0.05 * prm.gripper_speed_m_s  # fingers this slow count as still
        for tick in range(self._grip_ticks):
            for _ in range(n):
                p.stepSimulation(physicsClientId=cid)
            sim.steps += n
            js = p.getJointStates(robot, joints, physicsClientId=cid)
            if on_state is not None:
                on_state(self._make_state(js))
            err = abs(js[7][0] + js[8][0] - goal)
            speed = abs(js[7][1]) + abs(js[8][1])
            still = still + 1 if speed < blocked_speed else 0
            if err < prm.gripper_tolerance_m or (tick >= 5 and still >= 5) or self._stop:
                break
        self.last_motion = MotionReport(1, 0, sim.steps - steps0, err, self._stop)

    def _hold_current(self) -> None:
        js = p.getJointStates(self._robot, self._arm, physicsClientId=self._sim.cid)
        self._command_arm([s[0] for s in js])

    def stop(self) -> None:
        """Ends the running motion at the next control tick and holds the arm where it is."""
        self._stop = True

    def close(self) -> None:
        self._sim.disconnect()
