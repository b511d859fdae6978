"""``lab``: the embedded stand-in for the real cell (franky -> franky-sim / MuJoCo).

Two clearly separate halves:

* **The robot path** — :attr:`LabBackend.driver` is a :class:`FrankyDriver` connected to the
  server's loopback address, the very class and code path ``fr3`` uses on a real arm.
* **The lab's own knowledge and hands** — :attr:`LabBackend.world` (:class:`LabWorld`) reads
  ground-truth cube poses from the simulation, plays the operator who places cubes (with a
  seeded, recorded placement error) and labels success automatically;
  :attr:`LabBackend.camera` renders the fixed MuJoCo camera. Nothing here is visible to the
  executor except through these two objects, as on the real cell.

Usage::

    with LabBackend(load_config()) as lab:
        lab.driver.move_joints(q_path, listener)
        img = lab.camera.frame()
        lab.world.place_object("red", T_base_red)

The server, the renderer and every connection are shut down by ``close()`` / the ``with`` block,
also on exceptions and Ctrl-C; the helper processes exit by themselves if this process dies.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from s2r_cli.backends.clock import Clock, LockstepClock, WallClock
from s2r_cli.backends.franky.config import FrankyDriverConfig
from s2r_cli.backends.franky.driver import FrankyDriver
from s2r_cli.backends.lab.operator import LabOperator
from s2r_cli.backends.lab.operator import draw_placement_error as draw_placement_error
from s2r_cli.backends.lab.render import LabCamera, LabRenderer, LabRenderOptions
from s2r_cli.backends.lab.scene import LabSceneExtras
from s2r_cli.backends.lab.server import (
    LabServer,
    LabServerOptions,
    ServerStats,
    loopback_candidates,
)
from s2r_cli.backends.realtime import RealtimeBound, RealtimeFigures
from s2r_cli.config import Config
from s2r_cli.errors import BackendError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import check_pose
from s2r_cli.tasks import judge_success, task_by_name

#: ``success_fn(task, initial_poses, final_poses) -> (success, one-line reason)``
SuccessFn = Callable[[str, dict[str, F64], dict[str, F64]], tuple[bool, str]]


@dataclass(frozen=True)
class Placement:
    """One placement by the lab's operator: what was asked, where the cube really went."""

    name: str
    requested: F64
    placed: F64
    error_m: float  # horizontal distance requested -> placed


class LabWorld:
    """:class:`~s2r_cli.backends.base.World` of the lab: ground truth and the operator's hands.

    ``place_object`` puts the cube, at rest, on the table at the requested ``(x, y)`` plus the
    operator's error (:class:`~s2r_cli.backends.lab.operator.LabOperator`, seeded by ``lab.seed``
    or :meth:`reseed`); its orientation is the requested one. ``centre_object`` is the careful
    placement between lowered fingertips, ``move_object`` a move by a told correction (guided
    placement). Every placement is kept in :attr:`placements`.
    """

    def __init__(self, server: LabServer, cfg: Config, success_fn: SuccessFn | None = None) -> None:
        self._server = server
        self._cfg = cfg
        self._success_fn = success_fn
        self.object_names: tuple[str, ...] = server.object_names
        self.operator = LabOperator(cfg.lab)
        self.placements: list[Placement] = []

    def reseed(self, seed: int) -> None:
        """Restart the operator's error sequence (e.g. per episode, so a resumed run matches)."""
        self.operator.reseed(seed)

    def object_poses(self) -> dict[str, F64]:
        return self._server.object_poses()

    def place_object(self, name: str, T_base_object: F64) -> F64:
        return self._put(name, T_base_object, self.operator.placement_error())

    def centre_object(self, name: str, T_base_object: F64) -> F64:
        """The operator centres ``name`` between the lowered fingertips (camera calibration):
        the careful placement, ``lab.centring_error_std_m``."""
        return self._put(name, T_base_object, self.operator.centring_error())

    def move_object(self, name: str, correction_xy_m: F64, message: str) -> F64 | None:
        """The operator moves ``name`` as the guide says (``message``, by ``correction_xy_m``),
        with the error of :meth:`LabOperator.correction_move`; returns where it went."""
        pose = self.object_poses()[name].copy()
        pose[:2] += self.operator.correction_move(correction_xy_m)
        return self._put(name, pose, np.zeros(2))

    def _put(self, name: str, T_base_object: F64, error_xy_m: F64) -> F64:
        if name not in self.object_names:
            raise BackendError(
                f"lab has no object {name!r}; objects: {', '.join(self.object_names)}"
            )
        requested = check_pose(T_base_object, f"placement of {name}")
        target = requested.copy()
        target[:2] += error_xy_m
        target[2] = self._cfg.scene.cube_size_m / 2  # the operator puts it down on the table
        placed = self._server.place(name, target)
        self.placements.append(
            Placement(name, requested, placed, float(np.linalg.norm(placed[:2] - requested[:2])))
        )
        return placed

    def teleport(self, name: str, T_base_object: F64) -> F64:
        """Put ``name`` exactly at the pose, at rest (no operator error, not recorded); returns
        the pose read back. For scripted scenes and tests."""
        return self._server.place(name, T_base_object)

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        """Automatic, from the simulation's object poses (the rule of :mod:`s2r_cli.tasks`)."""
        final = self.object_poses()
        if self._success_fn is not None:
            return self._success_fn(task, initial_poses, final)
        verdict = judge_success(
            task_by_name(task), initial_poses, final, self._cfg.tasks, self._cfg.scene
        )
        return verdict.success, verdict.reason

    def sim_time_s(self) -> float:
        """Simulation time of the lab (compare with wall time: the lab is real time only if the
        CPU keeps up)."""
        return self._server.sim_time_s()

    def stats(self) -> ServerStats:
        return self._server.stats()


def realtime_bound(cfg: Config) -> RealtimeBound:
    """The lab's real-time bound from the run's config (``lab.realtime_*``)."""
    return RealtimeBound(
        window_ticks=cfg.lab.realtime_window_ms,
        min_sim_wall=cfg.lab.realtime_min_sim_wall,
        max_missed_commands=cfg.lab.max_missed_commands,
    )


class LabRealtime:
    """The lab loop's real-time account (:class:`~s2r_cli.backends.realtime.RealtimeAccount`):
    the server keeps it per tick, this reads and resets it."""

    def __init__(self, server: LabServer) -> None:
        self._server = server

    @property
    def bound(self) -> RealtimeBound:
        return self._server.options.realtime or RealtimeBound()

    def reset(self) -> None:
        self._server.realtime_reset()

    def figures(self) -> RealtimeFigures:
        return self._server.realtime()

    def violation(self) -> str | None:
        """The bound's first violation since :meth:`reset` (why the server stopped a motion)."""
        return self.figures().violation


class LabBackend:
    """The ``lab`` backend: ``driver`` (robot path), ``camera``, ``world`` (lab only).

    Knobs: the run's :class:`Config` (``scene``, ``camera``, ``robot`` gripper widths/force/speed,
    ``executor.dynamics_factor``, ``lab.host`` = first loopback address tried, ``lab.placement_*``,
    ``lab.seed``, ``recording.state_rate_hz``, ``tasks`` for the success rule), plus lab-only
    ``extras`` (table height, cube parking spots), ``server_options`` (real-time factor, gripper
    state rate, timeouts), ``render_options`` (shadows, anti-aliasing) and ``driver_overrides``
    (any :class:`FrankyDriverConfig` field). ``success_fn`` replaces the default success rule.
    """

    name = "lab"

    def __init__(
        self,
        cfg: Config,
        success_fn: SuccessFn | None = None,
        *,
        extras: LabSceneExtras = LabSceneExtras(),
        server_options: LabServerOptions = LabServerOptions(),
        render_options: LabRenderOptions = LabRenderOptions(),
        driver_overrides: dict[str, Any] | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.config = cfg
        self._server: LabServer | None = None
        self._renderer: LabRenderer | None = None
        self._driver: FrankyDriver | None = None
        try:
            # the renderer's imports and EGL set-up overlap the server's start
            self._renderer = LabRenderer(cfg.camera.width, cfg.camera.height, render_options)
            if not server_options.hosts:
                server_options = dataclasses.replace(
                    server_options, hosts=loopback_candidates(cfg.lab.host)
                )
            if server_options.realtime is None:  # not set by the caller: the config's
                server_options = dataclasses.replace(server_options, realtime=realtime_bound(cfg))
            server_options = dataclasses.replace(server_options, clock=cfg.lab.clock)
            self._server = LabServer(
                cfg.scene,
                cfg.camera,
                cfg.robot.ready_q_rad,
                initial_width_m=cfg.robot.gripper_open_width_m,
                extras=extras,
                options=server_options,
                physics=cfg.lab.physics,
            )
            self.server_start_s = self._server.start_s
            self._renderer.init(self._server.xml)
            #: the lab's clock: the wall's, or the server's own simulated one (lab.clock)
            self.clock: Clock = (
                LockstepClock(self._server) if server_options.clock == "lockstep" else WallClock()
            )
            # --- the robot path: identical to fr3 ---
            self._driver = FrankyDriver(
                FrankyDriverConfig.from_config(cfg, self._server.host, **(driver_overrides or {})),
                name="lab",
                clock=self.clock,
            )
        except BaseException:
            self.close()
            raise
        self.host = self._server.host
        self.driver: FrankyDriver = self._driver
        # --- the lab's camera, ground truth and operator ---
        self.camera = LabCamera(self._server, self._renderer, name=cfg.camera.name)
        self.world = LabWorld(self._server, cfg, success_fn)
        self.realtime = LabRealtime(self._server)
        # a motion the server stopped for its real-time bound says so (like libfranka's reflex)
        self.driver.abort_reason = self.realtime.violation
        self.start_s = time.perf_counter() - t0

    @property
    def pids(self) -> tuple[int, ...]:
        """Process ids of the helper processes (server, renderer) — for tests and diagnostics."""
        out = []
        for part in (self._server, self._renderer):
            if part is not None and part.pid is not None:
                out.append(part.pid)
        return tuple(out)

    def close(self) -> None:
        """Disconnect the robot, stop the renderer and the server. Idempotent."""
        if self._driver is not None:
            with contextlib.suppress(Exception):
                self._driver.close()
            self._driver = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._server is not None:
            self._server.close()
            self._server = None

    def __enter__(self) -> LabBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
