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
  torque clips, plus s2r's velocity feed-forward ``kv dq_d`` (see ``server_loop``), with one
  ``nonLinearEffects`` and one ``computeGeneralizedGravity`` call instead of ``computeAllTerms``.
  Cartesian position targets go through franky-sim's own 5-step damped least-squares IK
  (the control laws: ``lab/control.py``).
* **State**: the same fields with the same filters (exponential finite differences, alpha 0.95)
  as franky-sim's tracked components, kept in preallocated arrays, including its quirks: the
  reported ``O_T_EE`` is FK(``q_d``) (its Pinocchio frame placement is aliased), ``ddq_d`` is the
  filtered derivative of the *measured* ``dq``.
* **Packets**: one preallocated float32 buffer in franky-sim's wire layout; each tick writes
  the dynamic fields and sends the buffer with one ``sendto`` (``lab.packets``).

``tests/test_lab_tick.py`` runs franky-sim's own tick and this one side by side on identical
command sequences and compares the state packets field by field.

Only the motion modes s2r uses are accelerated: joint position, Cartesian position and idle.
A velocity or torque motion is refused (the motion is stopped, franky raises on the client).
"""

from __future__ import annotations

import select
import socket
from typing import Any

import numpy as np
import pinocchio as pin

from s2r_cli.backends.lab.commands import CommandGate
from s2r_cli.backends.lab.control import VelocityFeedforward, apply_finger_pd, cartesian_target_q
from s2r_cli.backends.lab.packets import (
    MESSAGE_ID,
    PACKET_BYTES,
    UDP_COMMAND_BYTES,
    Packets,
    install_state_property,
    mode_tables,
    write_static_fields,
)
from s2r_cli.backends.lab.state import (
    DYNAMIC_OFFSETS,
    N_FLOATS,
    STATE_FLOATS,
    StateFilters,
    compile_kernels,
    joint_torques,
    update_state,
)
from s2r_cli.geometry.arrays import F64

_TCP_WINDOW_TICKS = 50  # keep reading a TCP socket this long after it was readable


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
        #: the velocity feed-forward estimate (server_loop.add_velocity_feedforward)
        self._ff = None if dq_ff_max is None else VelocityFeedforward(dq_ff_max)
        self._extra = tuple(extra_fds)
        self._modes = mode_tables()

        self.t = float(r._BaseRobot__t)  # the robot's clock: += 0.001 per tick, as franky-sim
        self.ticks = 0
        self._tcp_window = {id(self.rs): 0, id(self.gs): 0}
        # -- filters (franky-sim's tracked components) --
        self._filters = StateFilters()
        compile_kernels()  # before the server reports ready, not in its first tick
        self._no_elbow = np.zeros(2)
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
        # -- the published state (views of the packet's float64 image, by field name) --
        self._work = np.zeros(N_FLOATS)
        self._views: dict[str, F64] = {}
        o = 0
        for name, n in STATE_FLOATS:
            self._views[name] = self._work[o : o + n]
            o += n
        self._packets = Packets(self.rs, self.gs, r, self._work, self._modes, gripper_every_n)
        self._ubuf = bytearray(2048)
        #: what a real FR3 refuses of the UDP commands (stale ones, the joint velocity reflex)
        self.gate = CommandGate(self.rs, self._modes["M"].POSITION, dq_limit)
        self.refresh_static()
        install_state_property(self.robot, self._views)

    # -- franky-sim internals (pinned franky-sim==1.0.4; see tests/test_lab_tick.py) ----------

    @property
    def _pin_model(self) -> Any:
        return self.robot._BaseRobot__model

    @property
    def _pin_data(self) -> Any:
        return self.robot._BaseRobot__data  # replaced by set_load / set_NE_T_EE: never cache

    def refresh_static(self) -> None:
        """Fields that change only through TCP commands (load, NE_T_EE, EE_T_K)."""
        write_static_fields(self.robot, self._views)

    # -- one tick -------------------------------------------------------------------------------

    def run_once(self) -> list[Any]:
        """Commands, control, one MuJoCo step, state, packets. Returns the readable extra fds."""
        ready = self.poll()
        self.step({id(x) for x in ready})
        return [x for x in ready if any(x is e for e in self._extra)]

    def poll(self, timeout_s: float = 0.0) -> list[Any]:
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
        if not watch:
            return []
        return select.select(watch, [], [], timeout_s)[0]

    # -- held (the lockstep loop between its grants of simulated time) -------------------------

    def serve_tcp_held(self, ready_ids: set[int]) -> None:
        """The TCP commands of a held server (a Move, a gripper action), without a step."""
        self.note_motion_start()
        self._serve_tcp(self.rs, ready_ids)
        self.note_motion_start()
        if self.gs is not None:
            self._serve_tcp(self.gs, ready_ids)

    def drop_stale_commands(self) -> bool:
        """Drop the UDP commands that answer a state from before the current motion (the
        :attr:`gate`'s rule); True when a command of the current motion waits on the socket."""
        udp = self.rs._FrankaServer__udp_socket
        self.gate.note_motion_start()
        while udp is not None:
            try:
                head = udp.recv(MESSAGE_ID.size, socket.MSG_PEEK)
            except (BlockingIOError, InterruptedError):
                return False
            except OSError:
                return False
            if len(head) < MESSAGE_ID.size or not self.gate.is_stale(head):
                return True
            udp.recv_into(self._ubuf)
            self.gate.stale_commands += 1
        return False

    def resend_last(self) -> None:
        """The last robot state again, with its message id (libfranka waits on: keep-alive)."""
        self._packets.resend()

    def send_held_state(self) -> None:
        """The held state (robot and gripper) under fresh message ids, without a step."""
        self._packets.send(self.ticks)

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
        self._packets.send(self.ticks)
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
            if n != UDP_COMMAND_BYTES:
                self.gate.malformed_commands += 1
                continue
            self.accept_command(bytes(buf[:n]))

    def note_motion_start(self) -> None:
        """Remember the first state message id of a motion that has just started."""
        self.gate.note_motion_start()

    def accept_command(self, data: bytes) -> bool:
        """Hand one UDP command to franky-sim's handler unless the :attr:`gate` refuses it."""
        return self.gate.accept(data)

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
        ff = self._ff.update(target) if self._ff is not None else self._no_ff
        tau_d, applied = np.empty(7), np.empty(7)
        joint_torques(
            target,
            q,
            dq,
            nle,
            g,
            self._kp,
            self._kv,
            ff,
            self._tau_lo,
            self._tau_hi,
            tau_d,
            applied,
        )
        self._tau_d, self._applied = tau_d, applied
        r._applied_torques = applied
        r.data.qfrc_applied[self._dadr] = applied

    def _cartesian_position(self, pose: F64, elbow: F64 | None, has_new: bool) -> None:
        """franky-sim's ``cartesian_position_control``: its IK (:func:`cartesian_target_q`),
        then joint position control."""
        if elbow is not None and has_new:
            self._elbow_explicit = elbow
        target_se3 = pin.XYZQUATToSE3(pose)
        self._Oc_explicit = target_se3
        self._Oc_obs = has_new
        fid = self.robot._BaseRobot__tcp_frame_id
        q = self._measured()[0]
        target_q = cartesian_target_q(self._pin_model, self._pin_data, fid, q, target_se3, elbow)
        self._joint_position(target_q, has_new)

    def _hand_pre_step(self) -> None:
        apply_finger_pd(self.robot, self._fqadr, self._fdadr, self._hand_force_limit)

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
            f.fd,
            f.pose,
            t,
            q,
            dq,
            q_d,
            self._qd_obs,
            self._no_elbow if elbow is None else np.ascontiguousarray(elbow, dtype=np.float64),
            elbow is not None,
            self._applied,
            self._tau_d,
            np.ascontiguousarray(J),
            T_d,
            T_c,
            c is not None,
            self._Oc_obs,
            self._work,
            DYNAMIC_OFFSETS,
        )
        self.t += 0.001

    # -- packets -------------------------------------------------------------------------------

    def mode_bytes(self) -> tuple[int, int, int]:
        """(motion generator mode, controller mode, robot mode) as franky-sim reports them."""
        return self._packets.mode_bytes()

    def state_packet(self) -> bytes:
        """This tick's state as franky-sim's ``pack_state`` bytes (without the message id)."""
        return self._packets.state_packet()


__all__ = ["PACKET_BYTES", "LabTick"]
