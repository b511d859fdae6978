"""The lab's robot cell: a franky-sim MuJoCo server in its own process, on a loopback address.

The child process runs the simulation at 1 kHz (real time) and speaks the libfranka protocol, so
the robot is driven through ``franky`` exactly like a real FR3 (see ``franky.driver``). Besides
the robot, the same process answers a small control channel (a ``multiprocessing`` pipe; only our
own child is on the other end) for what belongs to the *lab*, not to the robot path:

* ``poses``: ground-truth cube poses from ``sim.data`` (for success labels and recording);
* ``place``: the lab operator's hands — write a cube's free-joint ``qpos`` (teleport, at rest);
* ``time`` / ``qpos``: simulation time and the joint state a renderer needs;
* ``stats``: sim time vs wall time of the loop since start;
* ``rt_reset`` / ``rt``: start an episode's real-time account / read it
  (:class:`~s2r_cli.backends.realtime.RealtimeFigures`);
* ``advance`` / ``clock`` (``lab.clock=lockstep`` only): grant the held simulation time up to a
  tick, or read where it is held (:mod:`~s2r_cli.backends.lab.lockstep`).

This module is the parent's side (:class:`LabServer`); the process runs
:mod:`~s2r_cli.backends.lab.server_loop` (the tick, 1 ms deadlines, the real-time bound: when the
loop cannot keep real time during a robot motion it stops the motion as a real FR3's
communication-constraints reflex would, and the parent learns why through ``rt``).

Rendering is *not* done here: a render thread in this process halves the server's speed through
the GIL (docs/ARCHITECTURE.md, "The lab"); see ``lab.render``.

World origin = robot base; table top at ``z = 0``; initial joints = the ready pose.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import subprocess
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from s2r_cli.backends.clock import EXPECT_TIMEOUT_S, Activity, HeldStatus
from s2r_cli.backends.lab.child_process import spawn_child, stop_child
from s2r_cli.backends.lab.scene import LabSceneExtras
from s2r_cli.backends.realtime import RealtimeBound, RealtimeFigures
from s2r_cli.config import CameraConfig, LabPhysicsConfig, SceneConfig
from s2r_cli.errors import BackendError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import check_pose

#: The module the server process runs (``python -m``): the loop, with its ``__main__`` guard.
LOOP_MODULE = "s2r_cli.backends.lab.server_loop"


@dataclass(frozen=True)
class LabServerOptions:
    """How the server process runs.

    ``hosts``: loopback addresses to try in order (ports are libfranka's fixed 1337/1338, so a
    free *address* is chosen). ``clock``: ``wall`` (1 ms ticks at the wall rate, as a real FR3)
    or ``lockstep`` (held until the client grants simulated time, one tick per libfranka
    exchange: ``lab.lockstep``); ``lockstep_command_timeout_s``: wall seconds a lockstep tick
    waits for the client's command before the motion is stopped (a dead client). ``realtime_factor``: 1.0 = real time. ``max_lag_s``: the loop
    catches up on late ticks (absolute deadlines) up to this lag, then resynchronises, so a
    stall does not make the robot sprint afterwards. ``start_timeout_s``: for the child to come up.
    ``gripper_state_every_n_ticks``: franky-sim streams the gripper state at 1 kHz like the arm's;
    n > 1 sends it every n-th tick (each UDP send is ~0.25 ms of the 1 ms tick under load; no
    clear gain measured here, hence 1; a gripper read then waits up to n ms).
    ``velocity_feedforward``: franky-sim's joint controller is
    ``kp (q_d - q) - kv dq``, which lags a moving target by ``kv/kp * v`` (0.1 s: the TCP trails
    the command by ~1 cm per 0.1 m/s and is still travelling when franky reports the motion done);
    this adds ``kv dq_d`` (``dq_d`` from the commanded joint positions), i.e. ``kp (q_d - q) +
    kv (dq_d - dq)``, the structure of the real FR3's joint impedance controller.
    ``fast_tick``: :class:`LabTick` (default) or franky-sim's own ``run_once`` (the baseline of
    ``bench/bench_lab.py``). ``joint_velocity_reflex``: refuse joint commands that step faster
    than the FR3's velocity limits and stop the motion, as the real robot does. ``realtime``: the bound (``None``: the default; ``LabBackend`` takes it from ``lab.realtime_*``); ``abort_on_violation``: stop a robot
    motion that breaks it (off: only record the figures).
    ``joint_kp`` / ``joint_kv``: franky-sim's gains, except joint 7's damping, halved: its PD runs
    explicitly at 1 ms and with ``kv = 200`` the light wrist (~0.08 kg m^2 with armature) is past
    the explicit-damping bound ``kv dt / I < 2``; after a motion it chattered at 500 Hz
    (|dq7| = 0.077 rad/s with q7 still to 1e-4 rad, measured here). ``kv = 100`` is still
    overdamped (damping ratio ~4).
    """

    hosts: tuple[str, ...] = ()
    clock: str = "wall"
    lockstep_command_timeout_s: float = 2.0
    realtime_factor: float = 1.0
    max_lag_s: float = 0.02
    start_timeout_s: float = 60.0
    request_timeout_s: float = 10.0
    gripper_state_every_n_ticks: int = 1
    velocity_feedforward: bool = True
    fast_tick: bool = True
    joint_velocity_reflex: bool = True
    realtime: RealtimeBound | None = None
    abort_on_violation: bool = True
    joint_kp: tuple[float, ...] = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
    joint_kv: tuple[float, ...] = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 100.0)


def loopback_candidates(preferred: str = "127.0.0.1", n: int = 254) -> tuple[str, ...]:
    """``preferred`` first, then ``127.0.0.2`` ... (every 127/8 address is loopback on Linux)."""
    rest = [f"127.0.0.{i}" for i in range(1, n + 1) if f"127.0.0.{i}" != preferred]
    return (preferred, *rest)


@dataclass(frozen=True)
class ServerStats:
    """Loop statistics since start: ``sim_time_s`` vs ``wall_time_s``; ``ratio`` = sim / wall."""

    sim_time_s: float
    wall_time_s: float
    ticks: int
    late_ticks: int
    resyncs: int
    busy_s: float

    @property
    def ratio(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")


def _shutdown(proc: subprocess.Popen[bytes], conn: Connection, lock: threading.Lock) -> None:
    with contextlib.suppress(Exception), lock:
        conn.send(("stop",))
        if conn.poll(2.0):
            conn.recv()
    with contextlib.suppress(Exception):
        conn.close()
    stop_child(proc)


class LabServer:
    """Starts the franky-sim server process; ``host`` is where franky connects.

    Closed by :meth:`close`, by the context manager, by garbage collection, and at interpreter
    exit; the child also exits by itself when this process dies.
    """

    def __init__(
        self,
        scene_cfg: SceneConfig,
        camera_cfg: CameraConfig,
        initial_q: Sequence[float],
        initial_width_m: float = 0.08,
        extras: LabSceneExtras = LabSceneExtras(),
        options: LabServerOptions = LabServerOptions(),
        physics: LabPhysicsConfig = LabPhysicsConfig(),
    ) -> None:
        if not options.hosts:
            options = dataclasses.replace(options, hosts=loopback_candidates())
        self.options = options
        self.object_names: tuple[str, ...] = tuple(c.name for c in scene_cfg.cubes)
        self._lock = threading.Lock()
        self.host: str = "(starting)"
        self._held_ticks = 0
        t_start = time.perf_counter()
        self._proc, self._conn = spawn_child(LOOP_MODULE)
        self._finalizer = weakref.finalize(self, _shutdown, self._proc, self._conn, self._lock)
        atexit.register(self._finalizer)
        try:
            self._conn.send(
                (
                    scene_cfg,
                    camera_cfg,
                    physics,
                    extras,
                    tuple(float(v) for v in initial_q),
                    float(initial_width_m),
                    options,
                )
            )
            info = self._wait_ready(options.start_timeout_s)
        except BaseException:
            self.close()
            raise
        self.host = str(info["host"])
        self.xml: str = info["xml"]
        self.nq: int = info["nq"]
        self.start_s = time.perf_counter() - t_start

    def _wait_ready(self, timeout_s: float) -> dict[str, Any]:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self._conn.poll(0.05):
                try:
                    kind, payload = self._conn.recv()
                except EOFError:
                    break
                if kind == "ready":
                    return dict(payload)
                raise BackendError(f"lab server failed to start: {payload}")
            if self._proc.poll() is not None:
                break
        if self._proc.poll() is None:
            raise BackendError(f"lab server did not start within {timeout_s:.0f} s")
        raise BackendError(
            f"lab server process exited during start (exit code {self._proc.returncode})"
        )

    # -- requests ------------------------------------------------------------------------------

    def _request(self, *msg: Any, timeout_s: float | None = None) -> Any:
        timeout_s = self.options.request_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            if self._conn.closed:
                raise BackendError("lab server is closed")
            try:
                self._conn.send(msg)
                if not self._conn.poll(timeout_s):
                    raise BackendError(
                        f"lab server at {self.host} did not answer {msg[0]!r} within "
                        f"{timeout_s:.0f} s"
                    )
                kind, payload = self._conn.recv()
            except (EOFError, BrokenPipeError, ConnectionResetError, OSError) as exc:
                raise BackendError(
                    f"lab server at {self.host} is gone ({type(exc).__name__})"
                ) from None
        if kind != "ok":
            raise BackendError(f"lab server at {self.host}: {payload}")
        return payload

    # -- the lockstep clock (lab.clock=lockstep; see backends/lab/lockstep.py) -----------------

    def advance(self, until_tick: int, expect: Activity | None = None) -> HeldStatus:
        """Let a lockstep server step to tick ``until_tick`` (once ``expect``, a robot motion or
        a gripper action, has started) and hold there; returns where it is held."""
        n = max(0, until_tick - self._held_ticks)
        timeout_s = self.options.request_timeout_s + EXPECT_TIMEOUT_S + 0.02 * n
        status = HeldStatus(*self._request("advance", int(until_tick), expect, timeout_s=timeout_s))
        self._held_ticks = status.ticks
        return status

    def held(self) -> HeldStatus:
        """Where a lockstep server is held now."""
        status = HeldStatus(*self._request("clock"))
        self._held_ticks = status.ticks
        return status

    def object_poses(self) -> dict[str, F64]:
        """Ground-truth ``T_base_object`` of every cube (lab knowledge, not the robot's)."""
        raw = self._request("poses")
        return {name: np.asarray(p, dtype=np.float64) for name, p in raw.items()}

    def place(self, name: str, T_base_object: F64) -> F64:
        """Teleport cube ``name`` to the pose, at rest; returns the pose read back."""
        if name not in self.object_names:
            raise BackendError(
                f"lab has no object {name!r}; objects: {', '.join(self.object_names)}"
            )
        pose = check_pose(T_base_object, f"placement of {name}")
        return np.asarray(self._request("place", name, pose.tolist()), dtype=np.float64)

    def sim_time_s(self) -> float:
        return float(self._request("time"))

    def qpos(self) -> tuple[float, F64]:
        """``(sim time, full MuJoCo qpos)`` — what the renderer needs to draw the current scene."""
        t, q = self._request("qpos")
        return float(t), np.asarray(q, dtype=np.float64)

    def stats(self) -> ServerStats:
        return ServerStats(*self._request("stats"))

    def realtime_reset(self) -> None:
        """Start a new real-time account (at an episode's start)."""
        self._request("rt_reset")

    def realtime(self) -> RealtimeFigures:
        """The loop's real-time figures since :meth:`realtime_reset`."""
        return RealtimeFigures.from_json(self._request("rt"))

    # -- lifecycle ------------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def is_alive(self) -> bool:
        return self._proc.poll() is None

    def close(self) -> None:
        """Stop the server process (idempotent)."""
        self._finalizer()
        with contextlib.suppress(Exception):
            atexit.unregister(self._finalizer)

    def __enter__(self) -> LabServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
