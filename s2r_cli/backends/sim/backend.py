"""The ``sim`` backend: PyBullet in DIRECT mode, deterministic, simulated clock.

:class:`SimBackend` loads the scene once (``sim_scene.build_scene``) and snapshots it;
:meth:`SimBackend.reset` starts an episode by restoring that snapshot, flushing every cached
contact manifold, then setting joints and object poses. An episode's physics therefore depends
only on its own inputs, never on the episodes run before it in the same process (tested bit for
bit), and no URDF is reloaded (a reset costs well under a millisecond).

Hot path (``move_joints``): per waypoint one motor command; per control tick ``steps_per_tick``
``stepSimulation`` calls, then one ``getJointStates`` (arm + fingers) and, only when a listener
is attached, one ``getLinkState`` of the hand for the TCP. Sampling does not perturb the physics
(:meth:`SimBackend.replay_bare` of the same commands ends in the same state bit for bit).
Nothing is rendered unless :meth:`SimCamera.frame` is called.

Motion semantics: the arm is servoed to each waypoint in turn; an intermediate waypoint counts
as passed within ``waypoint_tolerance_rad`` (the arm does not stop there), the last one of a
call within ``goal_tolerance_rad`` (it does: each ``move_joints`` call ends at rest, so send the
waypoints of several actions in one call where no pause is wanted). A waypoint not reached
within ``waypoint_timeout_s`` (blocked) is abandoned and counted in :attr:`SimDriver.last_motion`;
the sim never raises for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.base import F64, RobotState, StateListener, WaypointHook
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import (
    HAND_YAW_RAD,
    SceneIds,
    SimSceneParams,
    build_scene,
    camera_matrices,
)
from s2r_cli.errors import BackendError, SafetyError, choices
from s2r_cli.geometry.kinematics import DQ_MAX_RAD_S, Q_MAX_RAD, Q_MIN_RAD, READY_Q_RAD
from s2r_cli.geometry.pose import check_pose, interpolate

if TYPE_CHECKING:
    from s2r_cli.geometry.kinematics import FR3Kinematics

#: ``success_fn(task, initial_poses, final_poses) -> (success, one-line reason)``; the rule lives
#: in ``s2r_cli.tasks``.
SuccessFn = Callable[[str, dict[str, F64], dict[str, F64]], tuple[bool, str]]

#: Joint values may exceed the FR3 limits by this much (float noise of IK) before being refused.
LIMIT_SLACK_RAD = 1e-6


@dataclass(frozen=True)
class MotionReport:
    """How the last ``move_joints`` / ``set_gripper`` went (the sim never refuses to go on)."""

    waypoints: int
    timeouts: int  # waypoints abandoned after ``waypoint_timeout_s``
    steps: int  # physics steps taken
    final_error_rad: float  # max |q - q_goal| at the end (gripper: |width - goal| in m)
    stopped: bool  # ended early by ``stop()``


@dataclass(frozen=True)
class SimCommand:
    """One motor command and the physics steps the driver ran after it (``command_log``)."""

    arm_q_rad: tuple[float, ...] | None  # new arm target, or None (unchanged)
    gripper_width_m: float | None  # new gripper target, or None (unchanged)
    steps: int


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


def check_joint_path(q_path_rad: object, what: str = "joint path") -> F64:
    """An ``(N, 7)`` finite array within the FR3 limits, else :class:`SafetyError` naming the
    waypoint and joint (checked before anything moves)."""
    q = np.asarray(q_path_rad, dtype=np.float64)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 7 or len(q) == 0:
        raise SafetyError(f"{what}: expected shape (N, 7) with N >= 1, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise SafetyError(f"{what}: contains NaN or inf")
    bad = (q < Q_MIN_RAD - LIMIT_SLACK_RAD) | (q > Q_MAX_RAD + LIMIT_SLACK_RAD)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise SafetyError(
            f"{what}: waypoint {i} joint {j + 1} = {q[i, j]:.4f} rad outside the FR3 limits "
            f"[{Q_MIN_RAD[j]:.4f}, {Q_MAX_RAD[j]:.4f}]; nothing moved"
        )
    return q


class _Sim:
    """The PyBullet client and the scene, shared by driver, camera and world."""

    def __init__(self, params: SimSceneParams) -> None:
        self.params = params
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise BackendError("sim: could not start a PyBullet DIRECT client")
        self.ids: SceneIds = build_scene(self.cid, params, Q_MIN_RAD, Q_MAX_RAD)
        self.steps = 0  # physics steps since the last reset: the simulated clock
        self.total_steps = 0  # physics steps since the backend started (for benchmarks)
        self.connected = True

    def disconnect(self) -> None:
        if self.connected:
            self.connected = False
            p.disconnect(self.cid)

    def require(self) -> None:
        if not self.connected:
            raise BackendError("sim: the backend is closed")


class SimDriver:
    """:class:`~s2r_cli.backends.base.RobotDriver` for the PyBullet arm (see module docstring)."""

    name = "sim"

    def __init__(self, sim: _Sim, kinematics: FR3Kinematics | None = None) -> None:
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
        #: Set to a list to log every command with its step count (``SimBackend.replay_bare``).
        self.command_log: list[SimCommand] | None = None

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
        path = check_joint_path(q_path_rad, "sim move_joints")
        prm = self._sim.params
        self._stop = False
        sim, cid, robot, joints, n = self._sim, self._sim.cid, self._robot, self._all, self._n
        step, get_states = p.stepSimulation, p.getJointStates
        on_state = listener.on_state if listener is not None else None
        steps0, timeouts, err, last = sim.steps, 0, 0.0, len(path) - 1
        log = self.command_log
        for i, row in enumerate(path.tolist()):
            if on_waypoint is not None:
                on_waypoint(i)
            self._command_arm(row)
            wp_steps0 = sim.steps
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
            if log is not None:
                log.append(SimCommand(tuple(row), None, sim.steps - wp_steps0))
            if self._stop:
                self._hold_current()
                break
        sim.total_steps += sim.steps - steps0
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
        sim.total_steps += sim.steps - steps0
        if self.command_log is not None:
            self.command_log.append(SimCommand(None, goal, sim.steps - steps0))
        self.last_motion = MotionReport(1, 0, sim.steps - steps0, err, self._stop)

    def settle(self, duration_s: float, listener: StateListener | None = None) -> None:
        """Hold the current commands for ``duration_s`` of simulated time (sampling as usual)."""
        self._sim.require()
        sim, cid, n = self._sim, self._sim.cid, self._n
        on_state = listener.on_state if listener is not None else None
        ticks = max(0, round(duration_s / self._sim.params.tick_s))
        for _ in range(ticks):
            for _ in range(n):
                p.stepSimulation(physicsClientId=cid)
            sim.steps += n
            sim.total_steps += n
            if on_state is not None:
                on_state(self.state())
        if self.command_log is not None:
            self.command_log.append(SimCommand(None, None, ticks * n))

    def _hold_current(self) -> None:
        js = p.getJointStates(self._robot, self._arm, physicsClientId=self._sim.cid)
        self._command_arm([s[0] for s in js])
        if self.command_log is not None:
            self.command_log.append(SimCommand(tuple(self._q_hold), None, 0))

    def stop(self) -> None:
        """Ends the running motion at the next control tick and holds the arm where it is."""
        self._stop = True

    def close(self) -> None:
        self._sim.disconnect()


class SimCamera:
    """:class:`~s2r_cli.backends.base.Camera`: the fixed camera, rendered with TinyRenderer."""

    def __init__(self, sim: _Sim, name: str = "front") -> None:
        self._sim = sim
        self.name = name
        self.width = sim.params.camera_width
        self.height = sim.params.camera_height
        self._view, self._proj = camera_matrices(sim.params)
        V = np.array(self._view).reshape(4, 4).T  # PyBullet matrices are column-major
        P = np.array(self._proj).reshape(4, 4).T
        self._PV = P @ V

    def frame(self) -> NDArray[np.uint8]:
        self._sim.require()
        _, _, rgba, _, _ = p.getCameraImage(
            self.width,
            self.height,
            self._view,
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._sim.cid,
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        return np.ascontiguousarray(img[:, :, :3])

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        """Simulated time stands still while PyBullet renders: render now."""
        img = self.frame()
        return lambda: img

    def project(self, points_base_m: F64) -> F64:
        """Pixel coordinates ``(N, 2)`` (column u, row v) of base-frame points ``(N, 3)``."""
        pts = np.atleast_2d(np.asarray(points_base_m, dtype=np.float64))
        clip = np.c_[pts, np.ones(len(pts))] @ self._PV.T
        ndc = clip[:, :2] / clip[:, 3:4]
        u = (ndc[:, 0] + 1.0) * 0.5 * self.width
        v = (1.0 - ndc[:, 1]) * 0.5 * self.height
        return np.c_[u, v]

    def close(self) -> None:
        """The camera shares the backend's client; :meth:`SimBackend.close` releases it."""


class SimWorld:
    """:class:`~s2r_cli.backends.base.World`: ground-truth cube poses, exact placement, and the
    success label from ``success_fn`` (the task rule, owned by ``s2r_cli.tasks``)."""

    def __init__(self, sim: _Sim, success_fn: SuccessFn | None = None) -> None:
        self._sim = sim
        self._bodies = dict(sim.ids.cubes)
        self.object_names: tuple[str, ...] = tuple(self._bodies)
        self.success_fn = success_fn

    def _body(self, name: str) -> int:
        try:
            return self._bodies[name]
        except KeyError:
            raise BackendError(
                f"sim: unknown object {name!r}; objects: {choices(self.object_names)}"
            ) from None

    def object_pose(self, name: str) -> F64:
        self._sim.require()
        pos, quat = p.getBasePositionAndOrientation(self._body(name), physicsClientId=self._sim.cid)
        x, y, z, w = quat
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        return np.array([pos[0], pos[1], pos[2], x, y, z, w])

    def object_poses(self) -> dict[str, F64]:
        return {name: self.object_pose(name) for name in self.object_names}

    def place_object(self, name: str, T_base_object: F64) -> F64:
        """Teleport ``name`` to the pose exactly, at rest; returns the pose read back."""
        self._sim.require()
        body = self._body(name)
        T = check_pose(T_base_object, f"placement of {name!r}")
        cid = self._sim.cid
        p.resetBasePositionAndOrientation(body, T[:3].tolist(), T[3:].tolist(), physicsClientId=cid)
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)
        return self.object_pose(name)

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        if self.success_fn is None:
            raise BackendError("sim: no success rule configured (pass success_fn to SimBackend)")
        return self.success_fn(task, initial_poses, self.object_poses())


class SimBackend:
    """The ``sim`` backend: ``driver``, ``camera`` and ``world`` over one PyBullet client.

    ``with SimBackend(SimSceneParams()) as sim: sim.reset(q0, poses); sim.driver.move_joints(...)``
    """

    name = "sim"
    #: PyBullet steps as fast as it can: no real time to lose
    realtime = None

    def __init__(
        self,
        params: SimSceneParams | None = None,
        success_fn: SuccessFn | None = None,
        kinematics: FR3Kinematics | None = None,
        camera_name: str = "front",
    ) -> None:
        self.params = params if params is not None else SimSceneParams()
        self._sim = _Sim(self.params)
        try:
            self.driver = SimDriver(self._sim, kinematics)
            self.camera = SimCamera(self._sim, camera_name)
            self.world = SimWorld(self._sim, success_fn)
            self._base_state = p.saveState(physicsClientId=self._sim.cid)
            self.reset()
        except BaseException:
            self._sim.disconnect()
            raise

    @property
    def client_id(self) -> int:
        """The PyBullet client id (for extra queries, e.g. ``p.getContactPoints``)."""
        return self._sim.cid

    @property
    def total_steps(self) -> int:
        """Physics steps taken through this backend since it started."""
        return self._sim.total_steps

    def reset(
        self,
        initial_q_rad: F64 | None = None,
        object_poses: Mapping[str, F64] | None = None,
        gripper_closed: bool = False,
    ) -> None:
        """Start an episode: the loaded scene's snapshot, then the arm at ``initial_q_rad``
        (default ready pose) at rest, holding it, the gripper open (or closed), cubes at
        ``object_poses`` (the others parked), the clock at 0. No URDF is reloaded."""
        self._sim.require()
        q0 = check_joint_path(
            READY_Q_RAD if initial_q_rad is None else initial_q_rad, "sim reset initial_q_rad"
        )[0]
        poses = dict(object_poses or {})
        for name in poses:
            if name not in self.world.object_names:
                raise BackendError(
                    f"sim reset: unknown object {name!r}; objects: {choices(self.world.object_names)}"
                )
        prm, cid, ids = self.params, self._sim.cid, self._sim.ids
        p.restoreState(stateId=self._base_state, physicsClientId=cid)
        self._flush_contacts()
        width = prm.gripper_closed_width_m if gripper_closed else prm.gripper_open_width_m
        for j, qj in zip(ids.arm_joints, q0.tolist(), strict=True):
            p.resetJointState(ids.robot, j, qj, 0.0, physicsClientId=cid)
        for j in ids.finger_joints:
            p.resetJointState(ids.robot, j, width / 2, 0.0, physicsClientId=cid)
        self.driver._q_hold = q0.tolist()
        self.driver.configure_motors()
        self.driver._command_gripper(width)
        self.driver.gripper_closed = bool(gripper_closed)
        self.driver.last_motion = None
        h = prm.cube_size_m / 2
        for name, (x, y) in zip(prm.cube_names, prm.cube_park_xy_m, strict=True):
            self.world.place_object(name, poses.get(name, np.array([x, y, h, 0.0, 0.0, 0.0, 1.0])))
        self._sim.steps = 0

    def _flush_contacts(self) -> None:
        """Drop every cached contact manifold of the cubes and the table.

        ``restoreState`` restores body and joint states but keeps the persistent contact
        manifolds created since the snapshot (with their warm-start impulses). A manifold that
        survives a reset makes the next episode depend on the previous one (measured: 4 mm of
        cube position after a push). Moving cubes and table apart and running collision
        detection removes their broadphase pairs and with them the manifolds.
        """
        cid, ids = self._sim.cid, self._sim.ids
        far = 100.0
        for k, body in enumerate(ids.cubes.values()):
            p.resetBasePositionAndOrientation(
                body, [far + 2.0 * k, far, far], [0, 0, 0, 1], physicsClientId=cid
            )
        table_pos, table_orn = p.getBasePositionAndOrientation(ids.table, physicsClientId=cid)
        p.resetBasePositionAndOrientation(
            ids.table, [-far, -far, -far], table_orn, physicsClientId=cid
        )
        p.performCollisionDetection(physicsClientId=cid)
        p.resetBasePositionAndOrientation(ids.table, table_pos, table_orn, physicsClientId=cid)

    def replay_bare(self, log: Sequence[SimCommand]) -> int:
        """Re-issue logged commands with their step counts and no sampling at all: the same
        physics as the logged motion minus the driver's per-tick work (the benchmark baseline).
        After the same :meth:`reset`, the end state equals the logged run's bit for bit."""
        self._sim.require()
        step, cid, drv = p.stepSimulation, self._sim.cid, self.driver
        total = 0
        for cmd in log:
            if cmd.arm_q_rad is not None:
                drv._command_arm(list(cmd.arm_q_rad))
            if cmd.gripper_width_m is not None:
                drv._command_gripper(cmd.gripper_width_m)
            for _ in range(cmd.steps):
                step(physicsClientId=cid)
            total += cmd.steps
        self._sim.steps += total
        self._sim.total_steps += total
        return total

    def step_bare(self, n_steps: int) -> None:
        """``n_steps`` plain ``stepSimulation`` calls: the benchmark baseline, same scene."""
        self._sim.require()
        step, cid = p.stepSimulation, self._sim.cid
        for _ in range(n_steps):
            step(physicsClientId=cid)
        self._sim.steps += n_steps
        self._sim.total_steps += n_steps

    def close(self) -> None:
        """Disconnect PyBullet. Idempotent."""
        self._sim.disconnect()

    def __enter__(self) -> SimBackend:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


__all__ = [
    "MotionReport",
    "SimBackend",
    "SimCamera",
    "SimCommand",
    "SimDriver",
    "SimSceneParams",
    "SimWorld",
    "SuccessFn",
    "check_joint_path",
]
