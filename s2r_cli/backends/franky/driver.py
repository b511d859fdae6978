"""The robot path of ``lab`` and ``fr3``: an FR3 (real, or franky-sim) driven through ``franky``.

One class, no knowledge of which side of the gap it is on: ``lab`` points it at a loopback
address, ``fr3`` at the robot's IP. Decisions:

* **Measured TCP = FK(measured q)** with the project's one kinematic model
  (:class:`~s2r_cli.geometry.kinematics.FR3Kinematics`, flange + ``tcp_offset_m``, ``tcp_yaw_rad``), not
  the robot's ``O_T_EE``: franky-sim 1.0.4 reports the *desired* pose there (its Pinocchio
  ``data.oMf`` element is aliased and overwritten by the FK of ``q_d`` in the same step; measured
  here: ``O_T_EE`` == FK(``q_d``) to 1e-6 mm while lagging FK(``q``) by up to 2 cm). On a real FR3
  both agree; using FK everywhere keeps ``lab`` and ``fr3`` on one code path.
* **Command frame.** franky's Cartesian targets are for the end-effector frame configured on the
  robot (Desk, or franky-sim's default: flange + 0.1034 m, -pi/4 about z — the Franka Hand TCP).
  The driver reads ``F_T_EE`` once at connect and converts TCP targets to it, so a robot whose
  Desk has no end effector configured (``EE`` = flange) still moves the right point.
* **Cartesian targets are absolute, in the base frame.** franky's *relative* Cartesian targets
  are expressed in the end-effector frame, a trap for deltas given in the base frame.
* **Sampling.** Motions run asynchronously; the calling thread samples ``robot.state`` at
  ``state_rate_hz`` into the listener until the motion ends. Stamps come from :meth:`now_s`, one
  clock for every sample and message (:mod:`~s2r_cli.backends.clock`): on a real FR3 a host
  clock (monotonic, anchored to the Unix epoch at connect); on the lab with
  ``lab.clock=lockstep`` the lab's simulated clock, which also paces the samples.
* **Gripper width** is read after each gripper action and sampled during it; it is cached
  during arm motions (each read blocks for a gripper packet; the executor only actuates the
  gripper in pauses).
* **Failing fast.** libfranka waits for the Connect reply without a timeout (a silent host
  blocked ``franky.Robot`` for minutes), so :func:`probe_libfranka` does libfranka's handshake
  itself first (``franky.connect``), with ``connect_timeout_s`` per step: a wrong, dead or
  non-Franka address fails within seconds, with host, port and what to check in one line.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable

import numpy as np

from s2r_cli.backends.base import RobotState, StateListener, WaypointHook
from s2r_cli.backends.clock import Clock, WallClock
from s2r_cli.backends.franky.config import FrankyDriverConfig, FrankyLimits
from s2r_cli.backends.franky.connect import open_robot
from s2r_cli.backends.franky.motions import cartesian_motion, joint_motion
from s2r_cli.backends.franky.waypoint_timing import (
    WaypointProgress,
    align_feature,
    cartesian_features,
)
from s2r_cli.backends.realtime import RealtimeViolation
from s2r_cli.errors import BackendError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import FR3Kinematics, check_joint_limits
from s2r_cli.geometry.pose import check_pose, quat_angle


class MotionAborted(BackendError):
    """A motion was stopped before it finished (``stop()``, Ctrl-C) or failed on the robot."""


class FrankyDriver:
    """:class:`~s2r_cli.backends.base.RobotDriver` over ``franky.Robot`` + ``franky.Gripper``.

    ``abort_reason``: set by a backend that knows why a robot can stop a motion on its own
    (the lab: its real-time bound); asked when a motion fails, a non-``None`` answer raises
    :class:`~s2r_cli.backends.realtime.RealtimeViolation` with it.
    """

    abort_reason: Callable[[], str | None] | None = None

    def __init__(
        self, config: FrankyDriverConfig, name: str = "fr3", clock: Clock | None = None
    ) -> None:
        if not 0.0 < config.dynamics_factor <= 1.0:
            raise BackendError(f"dynamics_factor must be in (0, 1], got {config.dynamics_factor}")
        if not config.state_rate_hz >= 100.0:
            raise BackendError(f"state_rate_hz must be >= 100, got {config.state_rate_hz}")
        self.config = config
        self.name = name
        self.host = config.host
        #: stamps and pacing of every sample (the wall's, or a lockstep lab's own)
        self.clock: Clock = WallClock() if clock is None else clock
        self._lock = threading.RLock()  # one motion / gripper action at a time
        self._read_lock = threading.Lock()
        self._stop_requested = threading.Event()
        self._closed = False
        self._kin = FR3Kinematics(config.tcp_offset_m, config.tcp_yaw_rad)
        self._kin_hooks = FR3Kinematics(config.tcp_offset_m, config.tcp_yaw_rad)  # outside the lock

        import franky

        self._franky = franky
        #: every franky error derives from one of these (GripperException stands apart)
        self._errors: tuple[type[BaseException], ...] = (franky.Exception, franky.GripperException)
        self._robot, self._gripper = open_robot(franky, config, self._errors)
        try:
            if config.recover_on_connect and self._robot.has_errors:
                self._robot.recover_from_errors()
            self._robot.relative_dynamics_factor = franky.RelativeDynamicsFactor(
                config.dynamics_factor
            )
            self._dynamics_factor = float(config.dynamics_factor)
            #: franky's own limits (what its planner scales by the dynamics factor)
            self.limits = FrankyLimits.from_robot(self._robot)
            s = self._robot.state
            F_T_tcp = franky.Affine(
                [0.0, 0.0, config.tcp_offset_m],
                [0.0, 0.0, math.sin(config.tcp_yaw_rad / 2), math.cos(config.tcp_yaw_rad / 2)],
            )
            #: configured EE frame -> project TCP (identity on franky-sim and a Desk with the hand)
            self._EE_T_tcp = s.F_T_EE.inverse * F_T_tcp
            self._tcp_T_EE = self._EE_T_tcp.inverse
            self._width_m = float(self._gripper.width)
            # Cross-check at rest: the robot's own EE pose vs our FK (a wrong TCP config shows here)
            T_robot = s.O_T_EE * self._EE_T_tcp
            T_fk = self._kin.fk(np.asarray(s.q, dtype=np.float64))
            #: position / angle between the robot's reported TCP and FK(q) at connect
            self.connect_tcp_check = (
                float(np.linalg.norm(np.asarray(T_robot.translation) - T_fk[:3])),
                float(quat_angle(np.asarray(T_robot.quaternion), T_fk[3:])),
            )
        except self._errors as exc:
            raise BackendError(f"robot at {self.host}: {type(exc).__name__}: {exc}") from None

    def set_dynamics_factor(self, value: float) -> None:
        """Scale of franky's velocity/acceleration/jerk limits for the next motions, in (0, 1]."""
        if not 0.0 < value <= 1.0:
            raise BackendError(f"dynamics_factor must be in (0, 1], got {value}")
        self._robot.relative_dynamics_factor = self._franky.RelativeDynamicsFactor(float(value))
        self._dynamics_factor = float(value)

    # -- clock and state ------------------------------------------------------------------------

    def now_s(self) -> float:
        """Seconds since the Unix epoch on the driver's clock (:attr:`clock`)."""
        return self.clock.now_s()

    @property
    def EE_T_tcp(self) -> F64:
        """The configured end-effector frame -> hand TCP, as a pose 7-vector (for diagnostics)."""
        return np.array([*self._EE_T_tcp.translation, *self._EE_T_tcp.quaternion], dtype=np.float64)

    def _read(self) -> tuple[RobotState, F64]:
        """One measured sample and the commanded joints ``q_d`` of the same robot state."""
        with self._read_lock:  # one state read and one FK (not thread-safe) at a time
            s = self._robot.state
            t = self.now_s()
            q = np.array(s.q, dtype=np.float64)
            pose = self._kin.fk(q)
            q_d = np.array(s.q_d, dtype=np.float64)
        state = RobotState(
            t_s=t,
            q_rad=q,
            dq_rad_s=np.array(s.dq, dtype=np.float64),
            T_base_tcp=pose,
            gripper_width_m=self._width_m,
        )
        return state, q_d

    def _sample(self) -> RobotState:
        return self._read()[0]

    def state(self) -> RobotState:
        self._check_open()
        try:
            return self._sample()
        except self._errors as exc:
            raise BackendError(f"robot at {self.host}: cannot read state: {exc}") from None

    def _commanded_q(self) -> F64:
        try:
            return self._read()[1]
        except self._errors as exc:
            raise BackendError(f"robot at {self.host}: cannot read state: {exc}") from None

    # -- motions --------------------------------------------------------------------------------

    def move_joints(
        self,
        q_path_rad: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        # the FR3 limits first, before the robot is touched (this driver moves a real FR3)
        path = check_joint_limits(q_path_rad, f"{self.name} move_joints")
        self._check_open()
        Q = np.vstack([self._commanded_q()[None], path])
        motion = joint_motion(self._franky, Q, self.limits, self._dynamics_factor, self.config)
        progress = WaypointProgress(Q)
        self._run(
            motion,
            listener,
            f"joint path of {len(path)} waypoints",
            on_waypoint,
            len(path),
            lambda q_d: progress.update(q_d),
        )

    def move_cartesian(
        self,
        T_base_tcp_path: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        self._check_open()
        poses = check_pose(T_base_tcp_path, "Cartesian path")
        if poses.ndim != 2 or len(poses) == 0:
            raise BackendError(
                f"move_cartesian: expected an (N, 7) pose path, got shape {poses.shape}"
            )
        P = np.vstack([self._kin.fk(self._commanded_q())[None], poses])
        motion = cartesian_motion(
            self._franky, P, self.limits, self._dynamics_factor, self.config, self._tcp_T_EE
        )
        features = cartesian_features(P)
        progress = WaypointProgress(features)

        def where(q_d: F64) -> int:
            ref = features[min(progress.segment + 1, len(features) - 1), 3:]
            return progress.update(align_feature(self._kin_hooks.fk(q_d), ref))

        self._run(
            motion,
            listener,
            f"Cartesian path of {len(poses)} waypoints",
            on_waypoint,
            len(poses),
            where,
        )

    def _run(
        self,
        motion: object,
        listener: StateListener | None,
        what: str,
        on_waypoint: WaypointHook | None,
        n_waypoints: int,
        segment_of: Callable[[F64], int],
    ) -> None:
        """Start ``motion`` asynchronously; sample into ``listener``; call ``on_waypoint(j)`` once
        per waypoint, in order (``j = 0`` before the arm moves; ``j`` when the commanded
        configuration enters the segment towards waypoint ``j``; any left at the end)."""
        fired = -1

        def fire_upto(j: int) -> None:
            nonlocal fired
            while on_waypoint is not None and fired < min(j, n_waypoints - 1):
                fired += 1
                on_waypoint(fired)

        with self._lock:
            self._stop_requested.clear()
            fire_upto(0)
            try:
                # The first sample before the motion starts: once franky's control thread is
                # starting, a read from this thread (libfranka's readOnce) would race it for
                # the same states (libfranka is not thread-safe there).
                state, q_d = self._read()
                self._robot.move(motion, asynchronous=True)
                pacer = self.clock.pacer(1.0 / self.config.state_rate_hz, "motion")
                while True:
                    if listener is not None:
                        listener.on_state(state)
                    if on_waypoint is not None:
                        fire_upto(segment_of(q_d))
                    if pacer.wait(lambda timeout: bool(self._robot.join_motion(timeout=timeout))):
                        break
                    state, q_d = self._read()
                if listener is not None:
                    listener.on_state(self._sample())
                fire_upto(n_waypoints - 1)
            except self._errors as exc:
                self._recover()
                if self._stop_requested.is_set():
                    raise MotionAborted(
                        f"robot at {self.host}: {what} stopped on request"
                    ) from None
                why = self.abort_reason() if self.abort_reason is not None else None
                if why:
                    raise RealtimeViolation(
                        f"robot at {self.host}: {what} stopped: {why}"
                    ) from None
                raise MotionAborted(f"robot at {self.host}: {what} failed: {exc}") from None
            except BaseException:  # Ctrl-C, a failing listener or hook: do not leave the arm moving
                self._halt()
                raise
            if self._stop_requested.is_set():
                raise MotionAborted(f"robot at {self.host}: {what} stopped on request")

    def _follow(self, wait: Callable[[float], bool], listener: StateListener | None) -> None:
        """Sample the gripper action into ``listener`` until ``wait(timeout)`` is True."""
        pacer = self.clock.pacer(1.0 / self.config.state_rate_hz, "gripper")
        while True:
            if listener is not None:
                listener.on_state(self._sample())
            if pacer.wait(wait):
                break
        if listener is not None:
            listener.on_state(self._sample())

    def _halt(self) -> None:
        with contextlib.suppress(BaseException):
            self._robot.stop()
        with contextlib.suppress(BaseException):
            self._robot.join_motion(timeout=2.0)
        self._recover()

    def _recover(self) -> None:
        with contextlib.suppress(BaseException):
            if self._robot.has_errors:
                self._robot.recover_from_errors()

    # -- gripper --------------------------------------------------------------------------------

    def set_gripper(self, closed: bool, listener: StateListener | None = None) -> None:
        self._check_open()
        c = self.config
        with self._lock:
            self._stop_requested.clear()
            try:
                if closed:
                    # Any final width counts as success: closing on nothing (pushing with closed
                    # fingers) and closing on an object are both fine; the force is limited.
                    fut = self._gripper.grasp_async(
                        c.gripper_closed_width_m,
                        c.gripper_speed_m_s,
                        c.gripper_force_n,
                        epsilon_inner=c.grasp_epsilon_inner_m,
                        epsilon_outer=1.0,
                    )
                else:
                    fut = self._gripper.move_async(c.gripper_open_width_m, c.gripper_speed_m_s)

                def wait(timeout: float) -> bool:
                    done = bool(fut.wait(timeout))
                    self._width_m = float(self._gripper.width)
                    return done

                self._follow(wait, listener)
                ok = bool(fut.get())
            except self._errors as exc:
                raise MotionAborted(
                    f"gripper at {self.host}: {'close' if closed else 'open'} failed: {exc}"
                ) from None
            except BaseException:
                with contextlib.suppress(BaseException):
                    self._gripper.stop()
                raise
            if self._stop_requested.is_set():
                raise MotionAborted(f"gripper at {self.host}: stopped on request")
            if not ok:
                raise MotionAborted(
                    f"gripper at {self.host}: {'close' if closed else 'open'} did not succeed "
                    f"(width {self._width_m:.4f} m)"
                )

    @property
    def gripper_width_m(self) -> float:
        return self._width_m

    # -- lifecycle ------------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop arm and gripper motion; the running ``move_*``/``set_gripper`` raises MotionAborted."""
        if self._closed:
            return
        self._stop_requested.set()
        with contextlib.suppress(BaseException):
            self._robot.stop()
        with contextlib.suppress(BaseException):
            self._gripper.stop_async()

    def _check_open(self) -> None:
        if self._closed:
            raise BackendError(f"robot at {self.host}: driver is closed")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(BaseException):
            if self._robot.is_in_control:
                self._robot.stop()
                self._robot.join_motion(timeout=2.0)
        # franky closes its sockets when the objects go
        self._robot = None  # type: ignore[assignment]
        self._gripper = None  # type: ignore[assignment]

    def __enter__(self) -> FrankyDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
