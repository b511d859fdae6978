"""Open a backend by name: the one place that knows which classes make ``sim``, ``lab``, ``fr3``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from s2r_cli.backends.base import Camera, RobotDriver, World
from s2r_cli.backends.realtime import RealtimeAccount
from s2r_cli.config import Config
from s2r_cli.errors import InputError, RequestError, choices
from s2r_cli.geometry.arrays import F64
from s2r_cli.tasks import judge_success, task_by_name

if TYPE_CHECKING:  # the sim package imports PyBullet; the alias is only a type
    from s2r_cli.backends.sim.world import SuccessFn

BACKENDS: tuple[str, ...] = ("sim", "lab", "fr3")


class Backend(Protocol):
    """A started backend: the robot path, its camera and its world (see ``backends.base``)."""

    @property
    def name(self) -> str: ...
    @property
    def driver(self) -> RobotDriver: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def world(self) -> World: ...
    @property
    def realtime(self) -> RealtimeAccount | None:
        """The loop's real-time account where it can be lost (lab), else ``None``."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class BackendOptions:
    """Where the real side is: ``robot_ip`` and ``camera`` (OpenCV device index or path), fr3 only."""

    robot_ip: str | None = None
    camera: str | None = None


def success_fn(config: Config) -> SuccessFn:
    """The automatic success label of simulated worlds (the task rule of :mod:`s2r_cli.tasks`)."""

    def label(task: str, initial: dict[str, F64], final: dict[str, F64]) -> tuple[bool, str]:
        verdict = judge_success(task_by_name(task), initial, final, config.tasks, config.scene)
        return verdict.success, verdict.reason

    return label


def open_backend(name: str, config: Config, options: BackendOptions | None = None) -> Backend:
    """Start/connect the backend ``name``; the caller must ``close()`` it."""
    options = options or BackendOptions()
    if name == "sim":
        from s2r_cli.backends.sim.backend import SimBackend
        from s2r_cli.backends.sim.params import sim_params_from_config
        from s2r_cli.geometry.kinematics import FR3Kinematics

        kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
        return SimBackend(
            sim_params_from_config(config), success_fn(config), kin, config.camera.name
        )
    if name == "lab":
        from s2r_cli.backends.lab.backend import LabBackend

        return LabBackend(config, success_fn(config))
    if name == "fr3":
        from s2r_cli.backends.franky.fr3 import FR3Backend

        if not options.robot_ip:
            raise RequestError("{backend} fr3 needs {robot_ip} (the FR3's FCI address)")
        if options.camera is None:
            raise RequestError(
                "{backend} fr3 needs {camera} (an OpenCV device index such as 0, or a device path)"
            )
        return FR3Backend(config, options.robot_ip, options.camera)
    raise InputError(f"unknown backend {name!r}; valid backends: {choices(BACKENDS)}")
