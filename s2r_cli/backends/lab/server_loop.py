"""The lab server process: franky-sim's robot at 1 kHz in real time, and the control channel.

Run by :class:`~s2r_cli.backends.lab.server.LabServer` as ``python -m`` of this module (the
``__main__`` guard at the end). The tick is :class:`~s2r_cli.backends.lab.tick.LabTick`
(franky-sim's robot without its per-tick Python machinery; ``fast_tick=False``: franky-sim's own
``run_once``). The loop keeps absolute 1 ms deadlines and watches itself against a
:class:`~s2r_cli.backends.realtime.RealtimeBound`: when it cannot keep real time during a robot
motion, it stops the motion as a real FR3's communication-constraints reflex would, and the
parent learns why through ``rt``. Between ticks it answers the parent's requests (listed in
:mod:`~s2r_cli.backends.lab.server`'s docstring).
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from s2r_cli.backends.lab.child_process import ParentWatch, child_main
from s2r_cli.backends.lab.lockstep import LockstepLoop
from s2r_cli.backends.lab.scene import (
    add_lab_scene,
    joint_name,
    quat_wxyz_from_xyzw,
    quat_xyzw_from_wxyz,
)
from s2r_cli.backends.lab.tick import LabTick
from s2r_cli.backends.realtime import RealtimeBound, RealtimeMeter

#: Simulation step of franky-sim (its control loop runs one step per libfranka cycle).
SIM_DT_S = 0.001


def _throttle_gripper_state(server: Any, every_n: int) -> None:
    """Send the gripper's UDP state only every ``every_n``-th tick (instance-level override of
    franky-sim's ``FrankaGripperServer.send_state``; commands are still processed every tick)."""
    if every_n <= 1:
        return
    for rs in server.robot_servers:
        gs = rs.gripper_server
        if gs is None:
            continue
        send, ticks = gs.send_state, itertools.count()

        def throttled(send: Any = send, ticks: Any = ticks) -> None:
            if next(ticks) % every_n == 0:
                send()

        gs.send_state = throttled


#: joint velocity bound of the feed-forward estimate and the reflex (FR3 dq_max, docs/ARCHITECTURE.md)
DQ_MAX = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])


def add_velocity_feedforward(robot: Any) -> None:
    """Instance-level override of franky-sim's joint position controller: add ``kv * dq_d``.

    ``dq_d`` is the finite difference of successive *distinct* commanded targets over the ticks
    between them (a tick without a new UDP command repeats the target: keep the last estimate;
    three repeats mean the target stopped). franky-sim's own body of the controller stays; the
    extra torque goes through its ``torque_control`` (clipping, gravity)."""
    kv = np.asarray(robot.kv, dtype=np.float64)
    plain_jpc, plain_torque = robot._joint_position_control, robot.torque_control
    est: dict[str, Any] = {"q": None, "n": 0, "dq": np.zeros(7), "in_jpc": False}

    def joint_position_control(target_q: np.ndarray) -> None:
        q = np.asarray(target_q, dtype=np.float64)
        est["n"] += 1
        if est["q"] is None or q.shape != (7,):
            est["dq"] = np.zeros(7)
            est["q"], est["n"] = q.copy(), 0
        elif not np.array_equal(q, est["q"]):
            est["dq"] = np.clip((q - est["q"]) / (est["n"] * SIM_DT_S), -DQ_MAX, DQ_MAX)
            est["q"], est["n"] = q.copy(), 0
        elif est["n"] >= 3:
            est["dq"] = np.zeros(7)
        est["in_jpc"] = True
        try:
            plain_jpc(target_q)
        finally:
            est["in_jpc"] = False

    def torque_control(torques: Any, has_new_command: bool = True) -> None:
        if est["in_jpc"]:
            torques = np.asarray(torques, dtype=np.float64) + kv * est["dq"]
        plain_torque(torques, has_new_command)

    robot._joint_position_control = joint_position_control
    robot.torque_control = torque_control


def server_main(conn: Connection, watch: ParentWatch) -> None:
    logging.getLogger("franky_sim").setLevel(logging.ERROR)
    try:
        scene_cfg, camera_cfg, physics, extras, initial_q, initial_width_m, options = conn.recv()
        import mujoco
        from franky_sim import SimulationServer
        from franky_sim.mujoco_simulator import MujocoSimulator

        sim = MujocoSimulator()
        sim.init()
        robot = sim.add_robot(
            initial_q=initial_q,
            initial_hand_width=initial_width_m,
            kp=tuple(options.joint_kp),
            kv=tuple(options.joint_kv),
        )
        if options.velocity_feedforward and not options.fast_tick:
            add_velocity_feedforward(robot)
        add_lab_scene(sim.scene, sim.worldbody, scene_cfg, camera_cfg, extras, physics)
        xml = ET.tostring(sim.scene, encoding="unicode")
        server = SimulationServer(sim, hostname_candidates=list(options.hosts))
        server.init()
        if options.fast_tick:
            tick: LabTick | None = LabTick(
                sim,
                server,
                dq_ff_max=DQ_MAX if options.velocity_feedforward else None,
                gripper_every_n=options.gripper_state_every_n_ticks,
                extra_fds=(conn,),
                dq_limit=DQ_MAX if options.joint_velocity_reflex else None,
            )
        else:
            tick = None
            _throttle_gripper_state(server, options.gripper_state_every_n_ticks)
        rs = server.robot_servers[0]
        model, data = sim.model, sim.data
        cubes: dict[str, tuple[int, int, int]] = {}
        for cube in scene_cfg.cubes:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name(cube.name))
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cube.name)
            cubes[cube.name] = (bid, int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid]))
        conn.send(("ready", {"host": robot.hostname, "xml": xml, "nq": int(model.nq)}))
    except Exception as exc:  # reported to the parent as one line
        with contextlib.suppress(Exception):
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return

    def pose_of(name: str) -> list[float]:
        bid = cubes[name][0]
        quat = quat_xyzw_from_wxyz(data.xquat[bid])
        if quat[3] < 0.0:  # w >= 0, as everywhere in s2r
            quat = -quat
        return [*data.xpos[bid].tolist(), *quat.tolist()]

    def place(name: str, pose: Sequence[float]) -> list[float]:
        _, qadr, dadr = cubes[name]
        data.qpos[qadr : qadr + 3] = pose[:3]
        data.qpos[qadr + 3 : qadr + 7] = quat_wxyz_from_xyzw(np.asarray(pose[3:7]))
        data.qvel[dadr : dadr + 6] = 0.0
        mujoco.mj_forward(model, data)
        return pose_of(name)

    t0 = time.perf_counter()
    sim_t0 = float(data.time)
    ticks = late = resyncs = 0
    busy_s = 0.0
    lockstep = options.clock == "lockstep"
    meter = RealtimeMeter(options.realtime or RealtimeBound(), lockstep=lockstep)
    meter.reset(t0)
    stale0 = 0

    def answer(cmd: str, args: tuple[Any, ...]) -> Any:
        """The control requests (``server``'s docstring lists them)."""
        nonlocal stale0
        if cmd == "poses":
            return {name: pose_of(name) for name in cubes}
        if cmd == "place":
            return place(args[0], args[1])
        if cmd == "time":
            return float(data.time)
        if cmd == "qpos":
            return (float(data.time), data.qpos.copy())
        if cmd == "stats":
            n = tick.ticks if tick is not None and lockstep else ticks
            return (float(data.time) - sim_t0, time.perf_counter() - t0, n, late, resyncs, busy_s)
        if cmd == "rt_reset":
            meter.reset(time.perf_counter())
            stale0 = tick.gate.stale_commands if tick is not None else 0
            return None
        if cmd == "rt":
            stale = tick.gate.stale_commands - stale0 if tick is not None else 0
            return meter.figures(stale).to_json()
        raise ValueError(f"unknown lab request {cmd!r}")

    if lockstep:
        if tick is None:
            with contextlib.suppress(Exception):
                conn.send(("error", "lab.clock=lockstep needs the lean tick (fast_tick)"))
            return
        loop = LockstepLoop(
            tick,
            conn,
            watch,
            answer,
            meter,
            abort_on_violation=options.abort_on_violation,
            command_timeout_s=options.lockstep_command_timeout_s,
        )
        try:
            loop.run()
        except EOFError:
            return
        finally:
            with contextlib.suppress(Exception):
                server.cleanup()
            with contextlib.suppress(Exception):
                sim.cleanup()
        return

    dt_wall = SIM_DT_S / options.realtime_factor
    deadline = t0
    try:
        while True:
            t_tick = time.perf_counter()
            if tick is not None:
                pipe_ready = bool(tick.run_once())
            else:
                server.run_once(realtime=False)
                pipe_ready = conn.poll()
            ticks += 1
            in_motion = rs.current_motion_id > 0
            new_command = bool(rs._FrankaRobotServer__has_new_command)
            reflex = tick.gate.take_reflex() if tick is not None else None
            violation = meter.tick(t_tick, in_motion, new_command, reflex)
            if violation and options.abort_on_violation:
                rs.stop_motion()  # the Move is preempted: franky raises on the client
            while pipe_ready and conn.poll():
                try:
                    msg = conn.recv()
                except EOFError:  # the parent closed its end
                    return
                cmd, args = msg[0], tuple(msg[1:])
                try:
                    if cmd == "stop":
                        conn.send(("ok", None))
                        return
                    reply = answer(cmd, args)
                    conn.send(("ok", reply))
                except (EOFError, BrokenPipeError):
                    return
                except Exception as exc:
                    conn.send(("error", f"{type(exc).__name__}: {exc}"))
            if ticks % 100 == 0 and not watch.alive():
                return
            deadline += dt_wall
            now = time.perf_counter()
            busy_s += now - t_tick
            delay = deadline - now
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
                if -delay > options.max_lag_s:
                    deadline = time.perf_counter()
                    resyncs += 1
    finally:
        with contextlib.suppress(Exception):
            server.cleanup()
        with contextlib.suppress(Exception):
            sim.cleanup()


if __name__ == "__main__":
    child_main(server_main)
