"""The lab's fast 1 kHz tick reproduces franky-sim's own tick, packet field by packet field.

Two identical MuJoCo lab scenes: one ticked by franky-sim (``process_commands`` + ``sim.step`` +
``pack_state``, the path the lab used before), one by :class:`LabTick`. Both get the same
command sequence (idle, a joint position motion with missed command ticks, a Cartesian position
motion with and without an elbow, a gripper move) and every tick's state packet is compared.
No sockets carry commands here: they are injected where franky-sim's UDP handler takes them.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from s2r_cli.backends.lab import server as lab_server
from s2r_cli.backends.lab import server_loop
from s2r_cli.backends.lab.packets import PACKET_BYTES, UDP_COMMAND_BYTES
from s2r_cli.backends.lab.scene import LabSceneExtras, add_lab_scene
from s2r_cli.backends.lab.state import N_FLOATS, STATE_FLOATS
from s2r_cli.backends.lab.tick import LabTick
from s2r_cli.config import Config

franky_sim = pytest.importorskip("franky_sim")
from franky_sim import SimulationServer  # noqa: E402
from franky_sim.franka_robot_protocol import (  # noqa: E402
    MoveCommandControllerMode,
    MoveCommandMotionGeneratorMode,
    UDPCommand,
)
from franky_sim.mujoco_simulator import MujocoSimulator  # noqa: E402


def _build(host: str):
    logging.getLogger("franky_sim").setLevel(logging.CRITICAL)
    cfg = Config()
    opts = lab_server.LabServerOptions()
    sim = MujocoSimulator()
    sim.init()
    robot = sim.add_robot(
        initial_q=cfg.robot.ready_q_rad,
        initial_hand_width=0.08,
        kp=opts.joint_kp,
        kv=opts.joint_kv,
    )
    add_lab_scene(sim.scene, sim.worldbody, cfg.scene, cfg.camera, LabSceneExtras())
    server = SimulationServer(sim, hostname_candidates=[host])
    server.init()
    return sim, server, robot


def _udp(mid: int, q_c=None, T=None, elbow=None, finished: bool = False) -> bytes:
    q_c = tuple(q_c) if q_c is not None else (0.0,) * 7
    T = tuple(T) if T is not None else (0.0,) * 16
    e = tuple(elbow) if elbow is not None else (0.0, 0.0)
    return UDPCommand.STRUCT.pack(
        mid, *q_c, *(0.0,) * 7, *T, *(0.0,) * 6, *e, elbow is not None, finished,
        *(0.0,) * 7, False,
    )  # fmt: skip


def _script(q0: np.ndarray, T0: np.ndarray):
    """(tick, event) list: events are ('move', mode) / ('udp', bytes) / ('grip', width)."""
    ev: dict[int, list] = {}
    t = 20
    ev.setdefault(t, []).append(("move", "joint"))
    for k in range(1, 301):
        if k % 7 == 0:
            continue  # a tick without a new command (the client was late)
        q = q0 + 0.05 * math.sin(k / 60.0) * np.array([1, -0.5, 0.3, 0.4, -0.6, 0.5, 1.0])
        ev.setdefault(t + k, []).append(("udp", _udp(k, q_c=q)))
    ev.setdefault(t + 301, []).append(("udp", _udp(302, q_c=q, finished=True)))
    ev.setdefault(t + 320, []).append(("grip", 0.03))
    t += 400
    ev.setdefault(t, []).append(("move", "cartesian"))
    for k in range(1, 201):
        if k % 5 == 0:
            continue
        T = T0.reshape(4, 4, order="F").copy()
        T[:3, 3] += 0.03 * math.sin(k / 50.0) * np.array([1.0, -0.6, 0.4])
        elbow = (q0[2], -1.0) if k > 100 else None
        ev.setdefault(t + k, []).append(("udp", _udp(k, T=T.flatten(order="F"), elbow=elbow)))
    ev.setdefault(t + 201, []).append(("udp", _udp(202, T=T.flatten(order="F"), finished=True)))
    return ev, t + 260


def _fields(packet: bytes) -> dict[str, np.ndarray]:
    f = np.frombuffer(packet, dtype="<f4", count=N_FLOATS)
    out, o = {}, 0
    for name, n in STATE_FLOATS:
        out[name] = f[o : o + n].astype(np.float64)
        o += n
    out["tail"] = np.frombuffer(packet[4 * N_FLOATS : 4 * N_FLOATS + 85], dtype=np.uint8)
    return out


def test_packet_layout_matches_franky_sim():
    from franky_sim.franka_robot_state import FrankaRobotState

    assert len(FrankaRobotState().pack_state()) + 8 == PACKET_BYTES


@pytest.mark.parametrize("clock", ["wall", "lockstep"])
def test_fast_tick_reproduces_franky_sim_tick(clock: str):
    """franky-sim's own tick against LabTick, packet field by packet field. On ``lockstep``
    LabTick is held between its ticks as the lockstep loop holds it (TCP served without a
    step, the held state re-sent and sent under fresh ids): nothing of that may move it."""
    sim_a, srv_a, robot_a = _build("127.0.0.201")
    sim_b, srv_b, robot_b = _build("127.0.0.202")
    try:
        server_loop.add_velocity_feedforward(robot_a)
        rs_a = srv_a.robot_servers[0]
        tick = LabTick(sim_b, srv_b, dq_ff_max=server_loop.DQ_MAX)
        rs_b = tick.rs
        pending: list[bytes] = []

        def inject(rs, ready_ids):  # where the socket reader hands over commands
            for data in pending:
                assert tick.accept_command(data)

        tick._serve_udp = inject  # type: ignore[method-assign]

        def tick_a() -> bytes:
            rs_a._pre_process_commands()
            for data in pending:
                rs_a._handle_udp_command(data)
            rs_a._post_process_commands()
            rs_a.gripper_server.process_commands()
            sim_a.step()
            return rs_a._get_state_bytes()

        def tick_b() -> bytes:
            if clock == "lockstep":
                for _ in range(3):
                    tick.serve_tcp_held(set())
                    tick.send_held_state()
                    tick.resend_last()
            tick.step(set())
            return tick.state_packet()

        q0 = np.asarray(Config().robot.ready_q_rad)
        tick_a(), tick_b()
        T0 = np.asarray(rs_a.robot_state.O_T_EE)
        events, n_ticks = _script(q0, T0)
        worst: dict[str, float] = {}
        moved_m = 0.0
        for i in range(1, n_ticks):
            pending = []
            for kind, arg in events.get(i, []):
                if kind == "move":
                    ctrl = (
                        MoveCommandControllerMode.kJointImpedance
                        if arg == "joint"
                        else MoveCommandControllerMode.kCartesianImpedance
                    )
                    gen = (
                        MoveCommandMotionGeneratorMode.kJointPosition
                        if arg == "joint"
                        else MoveCommandMotionGeneratorMode.kCartesianPosition
                    )
                    rs_a.start_motion(ctrl, gen, 7)
                    rs_b.start_motion(ctrl, gen, 7)
                elif kind == "grip":
                    rs_a.gripper_server.start_move(arg, 0.1, 3, None)
                    rs_b.gripper_server.start_move(arg, 0.1, 3, None)
                else:
                    pending.append(arg)
            fa, fb = _fields(tick_a()), _fields(tick_b())
            assert np.array_equal(fa["tail"], fb["tail"]), f"modes differ at tick {i}"
            for name, _ in STATE_FLOATS:
                err = float(np.max(np.abs(fa[name] - fb[name]), initial=0.0))
                scale = 1.0 + float(np.max(np.abs(fa[name]), initial=0.0))
                worst[name] = max(worst.get(name, 0.0), err / scale)
            moved_m = max(moved_m, float(np.linalg.norm(fb["O_T_EE"][12:15] - T0[12:15])))
        # the same physics to rounding: torques differ by ~1e-10 (Pinocchio's nonLinearEffects
        # vs computeAllTerms), everything else is equal to float32 resolution
        bad = {k: v for k, v in worst.items() if v > 1e-7}
        assert not bad, f"fields differ from franky-sim's tick: {bad}"
        # the motions really moved the arm and the fingers
        assert moved_m > 0.02
        assert robot_b.hand_width < 0.07  # closing from 0.08 towards 0.03
    finally:
        for srv, sim in ((srv_a, sim_a), (srv_b, sim_b)):
            srv.cleanup()
            sim.cleanup()


def test_udp_command_size_matches_franky_sim():
    assert UDPCommand.STRUCT.size == UDP_COMMAND_BYTES


def _start_second_motion_with_a_stale_finish(rs, take) -> None:
    """Motion 1 runs and finishes; libfranka, still seeing states of motion 1, sends one more
    ``motion_generation_finished`` command; the next Move is processed first (TCP before UDP in
    one tick), then that stale command (it answers state 41, motion 2 starts at state 50)."""
    q = tuple(Config().robot.ready_q_rad)
    ctrl, gen = (
        MoveCommandControllerMode.kJointImpedance,
        MoveCommandMotionGeneratorMode.kJointPosition,
    )
    rs._FrankaServer__message_id = 40
    rs.start_motion(ctrl, gen, 1)
    take(_udp(40, q_c=q))
    take(_udp(41, q_c=q, finished=True))  # the first finish: motion 1 done
    rs._FrankaServer__message_id = 50
    rs.start_motion(ctrl, gen, 2)  # the next Move
    take(_udp(41, q_c=q, finished=True))  # the stale finish, answering state 41


def test_a_stale_finish_does_not_end_the_next_motion():
    """The root cause of the bogus lab runs: franky-sim ends a motion it has just started when a
    stale ``motion_generation_finished`` command of the previous motion arrives after the Move;
    the arm skips the whole motion and franky is told it succeeded. The lab tick drops it."""
    sim_a, srv_a, _ = _build("127.0.0.203")
    sim_b, srv_b, _ = _build("127.0.0.204")
    try:
        rs_a = srv_a.robot_servers[0]
        rs_a.process_commands()  # one franky-sim tick: its state exists afterwards
        sim_a.step()
        _start_second_motion_with_a_stale_finish(rs_a, rs_a._handle_udp_command)
        assert rs_a.current_motion_id == 0  # franky-sim: motion 2 is over before it began

        tick = LabTick(sim_b, srv_b, dq_ff_max=server_loop.DQ_MAX)
        tick.step(set())
        taken = []
        _start_second_motion_with_a_stale_finish(
            tick.rs, lambda data: taken.append(tick.accept_command(data))
        )
        assert taken == [True, True, False] and tick.gate.stale_commands == 1
        assert tick.rs.current_motion_id == 2  # the lab: motion 2 runs
    finally:
        for srv, sim in ((srv_a, sim_a), (srv_b, sim_b)):
            srv.cleanup()
            sim.cleanup()


def test_a_command_faster_than_the_joint_limits_is_a_reflex():
    """A real FR3 refuses a joint command step above its velocity limits; franky-sim applies it
    (after a client stall one command moved joint 1 at 6 rad/s to its limit). The lab tick drops
    it and keeps the reason for the server, which stops the motion."""
    sim, srv, _ = _build("127.0.0.205")
    try:
        tick = LabTick(sim, srv, dq_ff_max=server_loop.DQ_MAX, dq_limit=server_loop.DQ_MAX)
        tick.step(set())
        rs = tick.rs
        q = np.asarray(Config().robot.ready_q_rad)
        rs._FrankaServer__message_id = 100
        rs.start_motion(
            MoveCommandControllerMode.kJointImpedance,
            MoveCommandMotionGeneratorMode.kJointPosition,
            3,
        )
        assert tick.accept_command(_udp(100, q_c=q))
        assert tick.accept_command(_udp(101, q_c=q + 0.002))  # 2 rad/s: within 2.62
        assert tick.gate.reflex is None
        assert tick.accept_command(_udp(111, q_c=q + 0.022))  # 2 rad/s over the 10 ms answered
        assert not tick.accept_command(_udp(112, q_c=q + 0.022 + np.r_[0.008, 0, 0, 0, 0, 0, 0]))
        assert tick.gate.reflex is not None
        assert "joint 1 at 8.00 rad/s (limit 2.62" in tick.gate.reflex
    finally:
        srv.cleanup()
        sim.cleanup()
