"""The lab robot's wire messages, in franky-sim's layout, built in place.

The state packet is one preallocated float32 buffer in franky-sim's ``pack_state`` layout
(:data:`~s2r_cli.backends.lab.state.STATE_FLOATS`): each tick writes the dynamic fields and
sends the buffer with one ``sendto`` (:class:`Packets`). The fields that change only through
TCP commands are written by :func:`write_static_fields`. franky-sim's TCP handlers read
``robot.state``; :func:`install_state_property` serves them the same values.
``tests/test_lab_tick.py`` checks the layout against franky-sim's own packets.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pinocchio as pin

from s2r_cli.backends.lab.state import N_FLOATS, STATE_FLOATS
from s2r_cli.geometry.arrays import F64

#: message id (uint64) + floats + motion generator mode, controller mode (uint8) + 41 errors +
#: 41 reflex reasons + robot mode (uint8) + control command success rate (float32)
PACKET_BYTES = 8 + 4 * N_FLOATS + 2 + 41 + 41 + 1 + 4
_TAIL = 8 + 4 * N_FLOATS  # offset of the mode bytes
#: the gripper state: message id, width, max width, is grasping, temperature
_GRIPPER = struct.Struct("<I dd?H")
#: the id (uint64) at the start of every message
MESSAGE_ID = struct.Struct("<Q")
#: franky-sim's UDPCommand.STRUCT (checked in tests/test_lab_tick.py)
UDP_COMMAND_BYTES = 371
#: offset of ``motion_generation_finished`` in a UDP command
FINISHED_AT = 8 + 8 * (7 + 7 + 16 + 6 + 2) + 1

#: FrankaRobotState fields that are tuples of floats (the rest are modes and scalars)
_TUPLE_FIELDS = frozenset(n for n, c in STATE_FLOATS if n not in ("m_ee", "m_load"))


def franka_pose(pose: Any) -> F64:
    """SE3 -> libfranka's column-major 4x4 as 16 values."""
    return np.asarray(pose.homogeneous, dtype=np.float64).flatten(order="F")


def mode_tables() -> dict[str, Any]:
    """franky-sim's control modes (``"M"``) and the mode bytes it reports for each."""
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


def write_static_fields(robot: Any, views: dict[str, F64]) -> None:
    """Fields that change only through TCP commands (load, NE_T_EE, EE_T_K), into ``views``."""
    r = robot
    p = r._BaseRobot__robot_parameters
    tcp0 = r._BaseRobot__initial_tcp_placement
    ne_t_ee = np.asarray(r._BaseRobot__NE_T_EE, dtype=np.float64)
    v = views
    v["F_T_EE"][:] = franka_pose(tcp0 * pin.SE3(ne_t_ee.reshape((4, 4), order="F")))
    v["EE_T_K"][:] = r.EE_T_K
    v["F_T_NE"][:] = franka_pose(tcp0)
    v["NE_T_EE"][:] = ne_t_ee
    v["m_ee"][:] = p.ee_mass
    v["I_ee"][:] = p.ee_inertia
    v["F_x_Cee"][:] = p.ee_com[:3]
    v["m_load"][:] = r.m_load
    v["I_load"][:] = r.I_load
    v["F_x_Cload"][:] = r.F_x_Cload[:3]


def install_state_property(robot: Any, fields: dict[str, F64]) -> None:
    """franky-sim's TCP handlers read ``robot.state`` (start/stop motion, StopMove): serve
    them the values in ``fields`` (its own tracked components are no longer evaluated)."""
    from franky_sim.franka_robot_state import FrankaRobotState

    base = type(robot)

    class _Robot(base):  # type: ignore[misc, valid-type]
        @property
        def state(self) -> Any:
            f = fields
            return FrankaRobotState(
                **{k: tuple(float(x) for x in v) for k, v in f.items() if k in _TUPLE_FIELDS},
                m_ee=float(f["m_ee"][0]),
                m_load=float(f["m_load"][0]),
                control_command_success_rate=1.0,
            )

    _Robot.__name__ = base.__name__
    robot.__class__ = _Robot


class Packets:
    """The robot's state packet and the gripper's, preallocated; :meth:`send` per tick.

    ``work``: the float64 image of the state floats (written by the tick); ``modes``: from
    :func:`mode_tables`; ``gripper_every_n``: send the gripper state every n-th tick.
    """

    def __init__(
        self, rs: Any, gs: Any, robot: Any, work: F64, modes: dict[str, Any], gripper_every_n: int
    ) -> None:
        from franky_sim.franka_robot_protocol import RobotMode

        self.rs, self.gs, self.robot = rs, gs, robot
        self._work = work
        self._modes = modes
        self._gripper_every_n = max(1, int(gripper_every_n))
        self._robot_mode_move = int(RobotMode.kMove)
        self._robot_mode_idle = int(RobotMode.kIdle)
        self._pkt = bytearray(PACKET_BYTES)
        self._floats = np.frombuffer(self._pkt, dtype="<f4", count=N_FLOATS, offset=8)
        self._gpkt = bytearray(_GRIPPER.size)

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
        self._fill()
        return bytes(self._pkt[8:])

    def _fill(self) -> None:
        self._floats[:] = self._work
        gen, ctrl, robot_mode = self.mode_bytes()
        pkt = self._pkt
        pkt[_TAIL] = gen
        pkt[_TAIL + 1] = ctrl
        pkt[_TAIL + 2 + 82] = robot_mode
        struct.pack_into("<f", pkt, _TAIL + 2 + 82 + 1, 1.0)

    def resend(self) -> None:
        """The last robot state packet again, unchanged (same message id)."""
        rs = self.rs
        udp = rs._FrankaServer__udp_socket
        if udp is not None:
            udp.sendto(
                self._pkt, (rs._FrankaServer__client_address, rs._FrankaServer__client_udp_port)
            )

    def send(self, tick: int) -> None:
        """The robot state to its client; the gripper state too on every n-th ``tick``."""
        rs, gs = self.rs, self.gs
        udp = rs._FrankaServer__udp_socket
        if udp is not None:
            self._fill()
            mid = rs._FrankaServer__message_id
            struct.pack_into("<Q", self._pkt, 0, mid)
            udp.sendto(
                self._pkt, (rs._FrankaServer__client_address, rs._FrankaServer__client_udp_port)
            )
            rs._FrankaServer__message_id = mid + 1
        if gs is None or tick % self._gripper_every_n:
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
