"""The lab server's 1 kHz tick without franky-sim's per-tick Python machinery.

franky-sim 1.0.4 runs its robot in Python: every 1 ms tick it polls six non-blocking sockets
through exceptions, evaluates ~17 "tracked state components" (closures, finite-difference
trackers), runs Pinocchio's ``computeAllTerms`` for a PD law, builds two frozen dataclasses of
~60 tuples and packs them with ~45 ``struct.pack`` calls. That is ~0.8-0.9 ms of every 1 ms tick
on this machine while idle: the lab fell behind real time during ordinary motions (sim/wall
0.84), see ``docs/ARCHITECTURE.md``.

:class:`LabTick` keeps franky-sim for everything that is rare and protocol-shaped (TCP commands:
connect, move, stop, gripper commands, UDP "motion finished"), and replaces the per-tick path:

* **I/O**: one ``select`` over the sockets that exist (and the parent's control pipe) instead of
  an exception per socket per tick; a TCP socket is read only when readable (and for a short
  window after, since franky-sim parses one message per call).
* **Control**: franky-sim's joint PD law ``kp (q_d - q) - kv dq + C(q, dq) dq`` with its two
  torque clips, plus s2r's velocity feed-forward ``kv dq_d`` (see ``lab_server``), with one
  ``nonLinearEffects`` and one ``computeGeneralizedGravity`` call instead of ``computeAllTerms``.
  Cartesian position targets go through franky-sim's own 5-step damped least-squares IK.
* **State**: the same fields with the same filters (exponential finite differences, alpha 0.95)
  as franky-sim's tracked components, kept in preallocated arrays, including its quirks: the
  reported ``O_T_EE`` is FK(``q_d``) (its Pinocchio frame placement is aliased), ``ddq_d`` is the
  filtered derivative of the *measured* ``dq``.
* **Packets**: one preallocated float32 buffer in franky-sim's wire layout; each tick writes
  the dynamic fields and sends the buffer with one ``sendto``.

``tests/test_lab_tick.py`` runs franky-sim's own tick and this one side by side on identical
command sequences and compares the state packets field by field.

Only the motion modes s2r uses are accelerated: joint position, Cartesian position and idle.
A velocity or torque motion is refused (the motion is stopped, franky raises on the client).
"""

from __future__ import annotations

import select
import struct
from typing import Any

import numpy as np
import pinocchio as pin

from s2r_cli.backends.lab.state import (
    DYNAMIC_OFFSETS,
    N_FLOATS,
    STATE_FLOATS,
    StateFilters,
    joint_torques,
    update_state,
)

F64 = np.ndarray

#: message id (uint64) + floats + motion generator mode, controller mode (uint8) + 41 errors +
#: 41 reflex reasons + robot mode (uint8) + control command success rate (float32)
PACKET_BYTES = 8 + 4 * N_FLOATS + 2 + 41 + 41 + 1 + 4
_TAIL = 8 + 4 * N_FLOATS  # offset of the mode bytes
_GRIPPER = struct.Struct("<I dd?H")
_MESSAGE_ID = struct.Struct("<Q")
_UDP_COMMAND_BYTES = 371  # franky-sim's UDPCommand.STRUCT (checked in tests/test_lab_tick.py)
_FINISHED_AT = (
    8 + 8 * (7 + 7 + 16 + 6 + 2) + 1
)  # offset of motion_generation_finished  # message id, width, max width, is grasping, temperature

_ALPHA = 0.95  # franky-sim's finite-difference filter
_TCP_WINDOW_TICKS = 50  # keep reading a TCP socket this long after it was readable


def _franka_pose(pose: Any) -> F64:
    """SE3 -> libfranka's column-major 4x4 as 16 values."""
    return np.asarray(pose.homogeneous, dtype=np.float64).flatten(order="F")


class UnsupportedMotion(RuntimeError):
    """A motion mode the fast tick does not implement (velocity, torque)."""


class LabTick:
    """One franky-sim robot with gripper, ticked at 1 kHz by :meth:`run_once`.

    Built after ``SimulationServer.init()`` and before its first tick. ``dq_ff_max`` bounds the
    velocity feed-forward estimate (rad/s per joint); ``None`` disables the feed-forward.
    ``gripper_every_n``: send the gripper state every n-th tick. ``extra_fds``: further objects
    with ``fileno()`` to watch (the control pipe); :meth:`run_once` returns those readable.
    ``dq_limit``: joint velocity limits (rad/s) a command step may not exceed (see
    :meth:`accept_command`); ``None`` accepts any step, as franky-sim does.
    """

    def __init__(
        self,
        sim: Any,
        server: Any,
        dq_ff_max: F64 | None,
        gripper_every_n: int = 1,
        extra_fds: tuple[Any, ...] = (),
        dq_limit: F64 | None = None,
    ) -> None:
        from franky_sim import constants
        from franky_sim.franka_robot_protocol import RobotMode

        if len(server.robot_servers) != 1:
            raise ValueError("LabTick drives exactly one robot")
        self._sim = sim
        self._mj = __import__("mujoco")
        self.rs = server.robot_servers[0]
        self.gs = self.rs.gripper_server
        self.robot = self.rs.robot
        r = self.robot
        self._qadr = np.asarray(r._qpos_addrs)
        self._dadr = np.asarray(r._dof_addrs)
        self._fqadr = np.asarray(r._finger_qpos_addrs)
        self._fdadr = np.asarray(r._finger_dof_addrs)
        self._tau_lo = np.asarray(constants.FRANKA_TORQUE_LIMITS_LOW, dtype=np.float64)
        self._tau_hi = np.asarray(constants.FRANKA_TORQUE_LIMITS_HIGH, dtype=np.float64)
        self._hand_force_limit = float(constants.FRANKA_HAND_FORCE_LIMIT)
        self._dq_ff_max = None if dq_ff_max is None else np.asarray(dq_ff_max, dtype=np.float64)
        self._gripper_every_n = max(1, int(gripper_every_n))
        self._extra = tuple(extra_fds)
        self._robot_mode_move = int(RobotMode.kMove)
        self._robot_mode_idle = int(RobotMode.kIdle)
        self._modes = self._mode_tables()

        self.t = float(r._BaseRobot__t)  # the robot's clock: += 0.001 per tick, as franky-sim
        self.prev_t = float(r._BaseRobot__prev_t)
        self.ticks = 0
        self._tcp_window = {id(self.rs): 0, id(self.gs): 0}
        # -- filters (franky-sim's tracked components) --
        self._filters = StateFilters()
        self._no_elbow = np.zeros(2)
        # -- the velocity feed-forward estimate (lab_server._add_velocity_feedforward) --
        self._ff_q: F64 | None = None
        self._ff_n = 0
        self._ff_dq = np.zeros(7)
        self._ff_key = b""
        self._no_ff = np.zeros(7)
        self._kp = np.ascontiguousarray(r.kp, dtype=np.float64)
        self._kv = np.ascontiguousarray(r.kv, dtype=np.float64)
        self._holding: tuple[Any, F64] = ((), np.zeros(7))
        # -- this tick's explicit values --
        self._qd_target = np.asarray(r.initial_q, dtype=np.float64)
        self._qd_obs = True
        self._elbow_explicit: F64 | None = None
        self._Oc_explicit: Any = None
        self._Oc_obs = True
        self._tau_d = np.zeros(7)
        self._applied = np.zeros(7)
        # -- the published state (what :meth:`state_fields` returns) --
        self._pkt = bytearray(PACKET_BYTES)
        self._floats = np.frombuffer(self._pkt, dtype="<f4", count=N_FLOATS, offset=8)
        self._work = np.zeros(N_FLOATS)
        self._views: dict[str, F64] = {}
        o = 0
        for name, n in STATE_FLOATS:
            self._views[name] = self._work[o : o + n]
            o += n
        self.fields: dict[str, F64] = self._views
        self._gpkt = bytearray(_GRIPPER.size)
        self._ubuf = bytearray(2048)
        self._motion_id = 0
        self._motion_first_state = 0
        #: commands dropped: answering a state from before the current motion / of a wrong size
        self.stale_commands = 0
        self.malformed_commands = 0
        #: joint velocity bound of a command step (FR3 dq_max), ``None``: unchecked
        self._dq_limit = None if dq_limit is None else np.asarray(dq_limit, dtype=np.float64)
        self._last_command: tuple[int, int, F64] | None = None
        #: why the robot would have stopped with a reflex (read and cleared by the server loop)
        self.reflex: str | None = None
        self.refresh_static()
        self._install_state_property()

    # -- franky-sim internals (pinned franky-sim==1.0.4; see tests/test_lab_tick.py) ----------

    @property
    def _pin_model(self) -> Any:
        return self.robot._BaseRobot__model

    @property
    def _pin_data(self) -> Any:
        return self.robot._BaseRobot__data  # replaced by set_load / set_NE_T_EE: never cache

    def _mode_tables(self) -> dict[str, Any]:
        from franky_sim.franka_robot_protocol import StateControllerMode as C
        from franky_sim.franka_robot_protocol import StateMotionGeneratorMode as G
        from franky_sim.franka_robot_server import ControlMode as M
        from franky_sim.franka_robot_server import ImpedanceControlMode as Imp

        return {
            "M": M,
            "gen": {
                M.POSITION: int(G.kJointPosition),
                M.VELOCITY: int(G.kJointVelocity),
                M.CARTESIAN_POSITION: int(G.kCartesianPosition),
                M.CARTESIAN_VELOCITY: int(G.kCartesianVelocity),
                M.IDLE: int(G.kIdle),
                M.TORQUE: int(G.kNone),
            },
            "ctrl": {
                Imp.JOINT_IMPEDANCE: int(C.kJointImpedance),
                Imp.CARTESIAN_IMPEDANCE: int(C.kCartesianImpedance),
                Imp.NONE: int(C.kOther),
            },
            "ext": int(C.kExternalController),
        }

    def _install_state_property(self) -> None:
        """franky-sim's TCP handlers read ``robot.state`` (start/stop motion, StopMove): serve
        them this tick's values (its own tracked components are no longer evaluated)."""
        from franky_sim.franka_robot_state import FrankaRobotState

        tick = self
        base = type(self.robot)

        class _Robot(base):  # type: ignore[misc, valid-type]
            @property
            def state(self) -> Any:
                f = tick.fields
                return FrankaRobotState(
                    **{k: tuple(float(x) for x in v) for k, v in f.items() if k in _TUPLE_FIELDS},
                    m_ee=float(f["m_ee"][0]),
                    m_load=float(f["m_load"][0]),
                    control_command_success_rate=1.0,
                )

        _Robot.__name__ = base.__name__
        self.robot.__class__ = _Robot

    def refresh_static(self) -> None:
        """Fields that change only through TCP commands (load, NE_T_EE, EE_T_K)."""
        r = self.robot
        p = r._BaseRobot__robot_parameters
        tcp0 = r._BaseRobot__initial_tcp_placement
        ne_t_ee = np.asarray(r._BaseRobot__NE_T_EE, dtype=np.float64)
        v = self._views
        v["F_T_EE"][:] = _franka_pose(tcp0 * pin.SE3(ne_t_ee.reshape((4, 4), order="F")))
        v["EE_T_K"][:] = r.EE_T_K
        v["F_T_NE"][:] = _franka_pose(tcp0)
        v["NE_T_EE"][:] = ne_t_ee
        v["m_ee"][:] = p.ee_mass
        v["I_ee"][:] = p.ee_inertia
        v["F_x_Cee"][:] = p.ee_com[:3]
        v["m_load"][:] = r.m_load
        v["I_load"][:] = r.I_load
        v["F_x_Cload"][:] = r.F_x_Cload[:3]

    # -- one tick -------------------------------------------------------------------------------

    def run_once(self) -> list[Any]:
        """Commands, control, one MuJoCo step, state, packets. Returns the readable extra fds."""
        ready = self._poll()
        self.step({id(x) for x in ready})
        return [x for x in ready if any(x is e for e in self._extra)]

    def _poll(self) -> list[Any]:
        """One ``select`` over every socket that exists now and the extra fds."""
        watch: list[Any] = [*self._extra]
        for s in (self.rs, self.gs):
            if s is None:
                continue
            sock = s._FrankaServer__tcp_socket or s._FrankaServer__server_socket
            if sock is not None:
                watch.append(sock)
            if s._FrankaServer__udp_socket is not None:
                watch.append(s._FrankaServer__udp_socket)
        return select.select(watch, [], [], 0)[0] if watch else []

    def step(self, ready_ids: set[int]) -> None:
        """One tick, given the ids of the readable sockets."""
        rs, gs = self.rs, self.gs
        rs._FrankaRobotServer__has_new_command = False
        self.note_motion_start()
        self._serve_tcp(rs, ready_ids)
        self.note_motion_start()  # a Move in this tick: its commands answer states from now on
        self._serve_udp(rs, ready_ids)
        self._control()
        if gs is not None:
            self._serve_tcp(gs, ready_ids)
            gs._post_process_commands()  # settle detection while a gripper motion runs
        self._hand_pre_step()
        self._mj.mj_step(self.robot.model, self.robot.data)
        self._post_step()
        self._send()
        self.ticks += 1

    def _serve_tcp(self, s: Any, ready_ids: set[int]) -> None:
        sock = s._FrankaServer__tcp_socket or s._FrankaServer__server_socket
        key = id(s)
        if sock is not None and id(sock) in ready_ids:
            self._tcp_window[key] = _TCP_WINDOW_TICKS
        if self._tcp_window[key] > 0:
            self._tcp_window[key] -= 1
            s._FrankaServer__process_tcp_commands()
            self.refresh_static()

    def _serve_udp(self, rs: Any, ready_ids: set[int]) -> None:
        """Drain the robot's UDP socket; every command goes through :meth:`accept_command`."""
        udp = rs._FrankaServer__udp_socket
        if udp is None or id(udp) not in ready_ids:
            return
        buf = self._ubuf
        while True:
            try:
                n = udp.recv_into(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # the client went away: franky-sim resets on the TCP side
                return
            if n != _UDP_COMMAND_BYTES:
                self.malformed_commands += 1
                continue
            self.accept_command(bytes(buf[:n]))

    def note_motion_start(self) -> None:
        """Remember the first state message id of a motion that has just started."""
        motion_id = self.rs._FrankaRobotServer__current_motion_id
        if motion_id != self._motion_id:
            self._motion_id = motion_id
            if motion_id:
                self._motion_first_state = self.rs._FrankaServer__message_id

    def accept_command(self, data: bytes) -> bool:
        """Hand one UDP command to franky-sim's handler, unless it is stale.

        libfranka stamps each command with the id of the state it answers. A command answering a
        state sent *before* the current motion started belongs to the previous motion: libfranka
        keeps sending ``motion_generation_finished`` commands until it sees the robot idle, and
        under load the last of them reach the server in the same tick as the next Move. franky-sim
        takes them for the new motion: it stops the motion it has just started and reports it
        finished, and the arm skips a whole motion (``tests/test_lab_tick.py`` shows it). A real
        FR3 ignores them; so does the lab. Returns whether the command was taken."""
        self.note_motion_start()
        (message_id,) = _MESSAGE_ID.unpack_from(data)
        if self._motion_id and message_id < self._motion_first_state:
            self.stale_commands += 1
            return False
        if not self._within_velocity_limits(data, message_id):
            return False
        self.rs._handle_udp_command(data)
        return True

    def _within_velocity_limits(self, data: bytes, message_id: int) -> bool:
        """A real FR3 refuses a joint position command whose step from the previous one exceeds
        the joint velocity limits (its ``joint_motion_generator_velocity_limits_violation``
        reflex). franky-sim applies any jump: after the client stalled, one command moved a
        joint at 6 rad/s to its limit (a recorded lab path 88 cm off). The step is measured over
        the states the two commands answer; a violation is kept in :attr:`reflex` (the server
        stops the motion) and the command is dropped."""
        rs, limit = self.rs, self._dq_limit
        if limit is None or rs._FrankaRobotServer__control_mode != self._modes["M"].POSITION:
            self._last_command = None
            return True
        if data[_FINISHED_AT]:
            return True
        q_c = np.frombuffer(data, dtype="<f8", count=7, offset=8)
        last = self._last_command
        self._last_command = (self._motion_id, message_id, q_c.copy())
        if last is None or last[0] != self._motion_id or message_id <= last[1]:
            return True
        speed = np.abs(q_c - last[2]) / ((message_id - last[1]) * 0.001)
        j = int(np.argmax(speed / limit))
        if speed[j] <= limit[j]:
            return True
        self.reflex = (
            f"joint motion generator velocity limits violation: a command moved joint {j + 1} at "
            f"{speed[j]:.2f} rad/s (limit {limit[j]:.2f}; the controlling process stalled?)"
        )
        self._last_command = last
        return False

    # -- control (franky-sim's controllers, lean) -----------------------------------------------

    def _measured(self) -> tuple[F64, F64]:
        d = self.robot.data
        return d.qpos[self._qadr], d.qvel[self._dadr]

    def _control(self) -> None:
        rs = self.rs
        M = self._modes["M"]
        mode = rs._FrankaRobotServer__control_mode
        cc = rs._FrankaRobotServer__current_control_command
        has_new = bool(rs._FrankaRobotServer__has_new_command)
        self._elbow_explicit = None
        self._Oc_explicit = None
        if mode == M.POSITION:
            self._joint_position(np.array(cc.q_c, dtype=np.float64), has_new)
        elif mode == M.IDLE:
            hold = rs._FrankaRobotServer__holding_q
            if hold is not self._holding[0]:  # a new tuple when a motion stops
                self._holding = (hold, np.array(hold, dtype=np.float64))
            self._joint_position(self._holding[1], True)
        elif mode == M.CARTESIAN_POSITION:
            mat = np.array(cc.O_T_EE_c).reshape((4, 4), order="F")
            quat = pin.Quaternion(mat[:3, :3])
            pose = np.array([*mat[:3, 3], quat.x, quat.y, quat.z, quat.w])
            elbow = np.array(cc.elbow_c) if cc.valid_elbow else None
            self._cartesian_position(pose, elbow, has_new)
        else:
            rs.stop_motion()  # franky sees the motion preempted
            rs._FrankaRobotServer__holding_q = tuple(self._measured()[0])
            self._joint_position(np.array(rs._FrankaRobotServer__holding_q), True)

    def _joint_position(self, target: F64, call_observers: bool) -> None:
        self._qd_target = target
        self._qd_obs = call_observers
        q, dq = self._measured()
        model, data, r = self._pin_model, self._pin_data, self.robot
        nle = pin.nonLinearEffects(model, data, q, dq).copy()
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        ff = self._feedforward(target) if self._dq_ff_max is not None else self._no_ff
        tau_d, applied = np.empty(7), np.empty(7)
        joint_torques(
            target, q, dq, nle, g, self._kp, self._kv, ff, self._tau_lo, self._tau_hi,
            tau_d, applied,
        )  # fmt: skip
        self._tau_d, self._applied = tau_d, applied
        r._applied_torques = applied
        r.data.qfrc_applied[self._dadr] = applied

    def _feedforward(self, q: F64) -> F64:
        """``dq_d`` from successive *distinct* targets over the ticks between them (a repeated
        target keeps the estimate; three repeats mean the target stopped)."""
        self._ff_n += 1
        key = q.tobytes()
        if self._ff_q is None:
            self._ff_dq = np.zeros(7)
            self._ff_q, self._ff_key, self._ff_n = q.copy(), key, 0
        elif key != self._ff_key:
            dq = (q - self._ff_q) / (self._ff_n * 0.001)
            bound = self._dq_ff_max if self._dq_ff_max is not None else np.inf
            self._ff_dq = np.minimum(np.maximum(dq, -bound), bound)
            self._ff_q, self._ff_key, self._ff_n = q.copy(), key, 0
        elif self._ff_n >= 3:
            self._ff_dq = self._no_ff
        return self._ff_dq

    def _cartesian_position(self, pose: F64, elbow: F64 | None, has_new: bool) -> None:
        """franky-sim's ``cartesian_position_control``: 5 damped least-squares IK steps from the
        measured joints, the elbow joint pinned when commanded, then joint position control."""
        model, data = self._pin_model, self._pin_data
        if elbow is not None and has_new:
            self._elbow_explicit = elbow
        target_se3 = pin.XYZQUATToSE3(pose)
        self._Oc_explicit = target_se3
        self._Oc_obs = has_new
        fid = self.robot._BaseRobot__tcp_frame_id
        target_q = np.array(self._measured()[0])
        for _ in range(5):
            pin.forwardKinematics(model, data, target_q)
            pin.updateFramePlacement(model, data, fid)
            err = pin.log6(data.oMf[fid].inverse() * target_se3).vector
            if np.linalg.norm(err) < 1e-4:
                break
            J = pin.computeFrameJacobian(model, data, target_q, fid, pin.ReferenceFrame.LOCAL)
            J_pinv = J.T @ np.linalg.inv(J @ J.T + 1e-4 * np.eye(6))
            v = J_pinv @ err
            if elbow is not None:
                v_posture = np.zeros(model.nv)
                flip = 1 if elbow[1] > 0 else -1
                v_posture[3] = 0.5 * (flip * 1.57 - target_q[3])
                v = v + (np.eye(model.nv) - J_pinv @ J) @ v_posture
            target_q = pin.integrate(model, target_q, v)
            if elbow is not None:
                target_q[2] = elbow[0]
        self._joint_position(target_q, has_new)

    def _hand_pre_step(self) -> None:
        """franky-sim's finger PD with its velocity and force limits (two scalars each)."""
        r, d = self.robot, self.robot.data
        goal, vmax, fmax = r._hand_goal_width / 2, r._hand_goal_velocity, r._hand_goal_force
        lo, hi = max(-self._hand_force_limit, -fmax), min(self._hand_force_limit, fmax)
        for i in range(2):
            q, dq = float(d.qpos[self._fqadr[i]]), float(d.qvel[self._fdadr[i]])
            kp, kv = float(r._kp_hand[i]), float(r._kv_hand[i])
            tau = kp * (goal - q) - kv * dq
            if abs(dq) > vmax and np.sign(dq) == np.sign(tau):
                tau = -kv * dq
            d.qfrc_applied[self._fdadr[i]] = min(max(tau, lo), hi)

    # -- state (franky-sim's tracked components, in their evaluation order) --------------------

    def _post_step(self) -> None:
        """franky-sim's tracked state components after the step (:func:`update_state`)."""
        t = self.t
        q, dq = self._measured()
        q_d = np.ascontiguousarray(self._qd_target, dtype=np.float64)
        fid = self.robot._BaseRobot__tcp_frame_id
        J = pin.computeFrameJacobian(
            self._pin_model, self._pin_data, q_d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )  # also places the TCP frame at FK(q_d)
        T_d = np.ascontiguousarray(self._pin_data.oMf[fid].homogeneous)
        c = self._Oc_explicit
        T_c = T_d if c is None else np.ascontiguousarray(c.homogeneous)
        elbow = self._elbow_explicit
        f = self._filters
        update_state(
            f.fd, f.pose, t, q, dq, q_d, self._qd_obs,
            self._no_elbow if elbow is None else np.ascontiguousarray(elbow, dtype=np.float64),
            elbow is not None, self._applied, self._tau_d, np.ascontiguousarray(J), T_d, T_c,
            c is not None, self._Oc_obs, self._work, DYNAMIC_OFFSETS,
        )  # fmt: skip
        self.prev_t = t
        self.t += 0.001

    # -- packets -------------------------------------------------------------------------------

    def mode_bytes(self) -> tuple[int, int, int]:
        """(motion generator mode, controller mode, robot mode) as franky-sim reports them."""
        rs, tab = self.rs, self._modes
        mode = rs._FrankaRobotServer__control_mode
        if mode == tab["M"].TORQUE:
            ctrl = tab["ext"]
        else:
            ctrl = tab["ctrl"][rs._FrankaRobotServer__impedance_control_mode]
        move = rs._FrankaRobotServer__current_motion_id > 0
        return tab["gen"][mode], ctrl, self._robot_mode_move if move else self._robot_mode_idle

    def state_packet(self) -> bytes:
        """This tick's state as franky-sim's ``pack_state`` bytes (without the message id)."""
        self._fill_packet()
        return bytes(self._pkt[8:])

    def _fill_packet(self) -> None:
        self._floats[:] = self._work
        gen, ctrl, robot_mode = self.mode_bytes()
        pkt = self._pkt
        pkt[_TAIL] = gen
        pkt[_TAIL + 1] = ctrl
        pkt[_TAIL + 2 + 82] = robot_mode
        struct.pack_into("<f", pkt, _TAIL + 2 + 82 + 1, 1.0)

    def _send(self) -> None:
        rs, gs = self.rs, self.gs
        udp = rs._FrankaServer__udp_socket
        if udp is not None:
            self._fill_packet()
            mid = rs._FrankaServer__message_id
            struct.pack_into("<Q", self._pkt, 0, mid)
            udp.sendto(
                self._pkt, (rs._FrankaServer__client_address, rs._FrankaServer__client_udp_port)
            )
            rs._FrankaServer__message_id = mid + 1
        if gs is None or self.ticks % self._gripper_every_n:
            return
        gudp = gs._FrankaServer__udp_socket
        if gudp is not None:
            mid = gs._FrankaServer__message_id
            _GRIPPER.pack_into(
                self._gpkt, 0, mid, self.robot.hand_width, gs._max_width, gs._is_grasping, 20
            )
            gudp.sendto(
                self._gpkt, (gs._FrankaServer__client_address, gs._FrankaServer__client_udp_port)
            )
            gs._FrankaServer__message_id = mid + 1


#: FrankaRobotState fields that are tuples of floats (the rest are modes and scalars)
_TUPLE_FIELDS = frozenset(n for n, c in STATE_FLOATS if n not in ("m_ee", "m_load"))
