"""``--objects truth|camera``: where a run's object poses come from (docs/ARCHITECTURE.md,
"Object poses from the camera").

* ``truth``: the world's own (``sim`` and ``lab``: the simulation's ground truth);
* ``camera``: :class:`CameraWorld` wraps the backend's world and answers ``object_poses()``
  from :func:`~s2r_cli.perception.perceive` on a fresh frame, through the calibrated table
  plane (``perception.table_plane``) or, on ``sim``/``lab`` without one, the configured
  camera's exact model. On the lab the ground truth stays beside it (:meth:`truth_poses`).

On ``fr3`` the camera is the only source, and without a calibration nothing that needs object
poses runs: :func:`check_objects` refuses it up front, before anything connects or opens.
"""

from __future__ import annotations

import numpy as np

from s2r_cli.backends.base import Camera, RobotDriver, World
from s2r_cli.backends.factory import Backend
from s2r_cli.backends.realtime import RealtimeAccount
from s2r_cli.config import Config
from s2r_cli.config.calibrate import NO_CAMERA_CALIBRATION
from s2r_cli.errors import RequestError, choices
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception import (
    CubeSighting,
    TablePlane,
    configured_table_plane,
    perceive,
    table_plane_of,
)
from s2r_cli.tasks import judge_success, task_by_name

#: the values of ``--objects``
OBJECT_SOURCES: tuple[str, ...] = ("truth", "camera")

NO_CALIBRATION = NO_CAMERA_CALIBRATION


def object_source(backend: str, objects: str | None, config: Config) -> str | None:
    """The source a run's object poses come from: ``objects`` as asked, or by default
    ``truth`` on ``sim``/``lab`` and ``camera`` on a calibrated ``fr3`` (``None``: an
    uncalibrated ``fr3``, where nothing knows them). Refuses what cannot work (the field named
    ``objects``), before anything connects."""
    if objects is not None and objects not in OBJECT_SOURCES:
        raise RequestError(f"{{objects}} {objects!r}: expected {choices(OBJECT_SOURCES)}")
    if backend != "fr3":
        return objects or "truth"
    if objects == "truth":
        raise RequestError(
            "{objects} truth: fr3 knows no ground truth of its objects; the camera is the "
            "only source ({objects} camera)"
        )
    calibrated = config.perception.table_plane is not None
    if objects == "camera" and not calibrated:
        raise RequestError(f"{{objects}} camera: {NO_CALIBRATION}")
    return "camera" if calibrated else None


def require_object_poses(source: str | None, what: str) -> None:
    """Refuse ``what`` (something that reads object poses: a policy, identification) where the
    run has no source of them: an uncalibrated ``fr3``."""
    if source is None:
        raise RequestError(f"{what} reads object poses: {NO_CALIBRATION}")


def measuring_plane(config: Config, backend: str) -> TablePlane:
    """The table plane the camera measures through: the calibration, else (sim/lab) the
    configured camera's exact model."""
    plane = table_plane_of(config)
    if plane is not None:
        return plane
    if backend == "fr3":
        raise RequestError(f"{{objects}} camera: {NO_CALIBRATION}")
    return configured_table_plane(config, backend)


class CameraWorld:
    """A :class:`~s2r_cli.backends.base.World` whose object poses are the camera's.

    ``object_poses()`` perceives a fresh frame; a cube the camera does not see (hidden by the
    gripper mid-push, below ``perception.min_visible_fraction``) keeps its last measured pose
    (``missing`` names it), and before any sighting the poses are unknown (``None``).
    Placing, centring and moving cubes are the inner world's (its operator). The success
    label is judged from the measured poses by the rule of :mod:`s2r_cli.tasks`, and compared
    with the inner world's (the lab's ground truth, fr3's operator at the prompt): the inner
    answer is the label, and when the two disagree the reason records both."""

    def __init__(self, inner: World, camera: Camera, plane: TablePlane, config: Config) -> None:
        self.inner = inner
        self.camera = camera
        self.plane = plane
        self.config = config
        self.object_names: tuple[str, ...] = inner.object_names
        self._cubes = tuple(c for c in config.scene.cubes if c.name in self.object_names)
        self._last: dict[str, F64] = {}
        self._track: dict[str, F64] = {}  # measure_frame's: the recorded frames'
        self.missing: tuple[str, ...] = ()
        self._placed = True
        self._initial_truth: dict[str, F64] | None = None

    # --- what the camera sees ------------------------------------------------------------------

    def sightings(self, rgb: np.ndarray | None = None) -> dict[str, CubeSighting]:
        """Every cube in ``rgb`` (default: a fresh frame)."""
        frame = self.camera.frame() if rgb is None else rgb
        return perceive(
            frame,
            self.plane,
            self._cubes,
            self.config.perception,
            cube_size_m=self.config.scene.cube_size_m,
        )

    def object_poses(self) -> dict[str, F64] | None:
        sightings = self.sightings()
        z = self.config.scene.cube_size_m / 2
        missing = []
        for name, s in sightings.items():
            pose = s.T_base_object(z)
            if pose is None:
                missing.append(name)
            else:
                self._last[name] = pose
        self.missing = tuple(missing)
        if self._placed:  # the first look after a placement: the scene's initial poses
            self._placed = False
            self._initial_truth = self.truth_poses()
        if any(n not in self._last for n in self.object_names):
            return None
        return {n: self._last[n].copy() for n in self.object_names}

    def truth_poses(self) -> dict[str, F64] | None:
        """The inner world's ground truth (sim, lab), ``None`` on a real cell."""
        return self.inner.object_poses()

    def recorded_poses(self) -> dict[str, F64] | None:
        """What ``/s2r/objects`` records: the ground truth where the world knows it (sim, lab),
        nothing on a real cell (the camera's go to ``/s2r/objects/measured``,
        :meth:`measure_frame`)."""
        return self.truth_poses()

    def measure_frame(self, rgb: np.ndarray) -> dict[str, F64] | None:
        """What ``/s2r/objects/measured`` records for the camera frame ``rgb``: every cube's
        measured pose, a cube hidden in it at its last measured pose since the last placement;
        ``None`` until every cube has been seen. Called on the recorder's frame thread; it
        keeps its own track (the closed loop's :meth:`object_poses` keeps another)."""
        z = self.config.scene.cube_size_m / 2
        for name, s in self.sightings(rgb).items():
            pose = s.T_base_object(z)
            if pose is not None:
                self._track[name] = pose
        if any(n not in self._track for n in self.object_names):
            return None
        return {n: self._track[n].copy() for n in self.object_names}

    # --- the inner world's hands ---------------------------------------------------------------

    def place_object(self, name: str, T_base_object: F64) -> F64 | None:
        self._placed = True
        self._track = {}
        return self.inner.place_object(name, T_base_object)

    def centre_object(self, name: str, T_base_object: F64) -> F64 | None:
        self._placed = True
        self._track = {}
        centre = getattr(self.inner, "centre_object", None)
        return (centre or self.inner.place_object)(name, T_base_object)

    def move_object(self, name: str, correction_xy_m: F64, message: str) -> F64 | None:
        self._placed = True
        self._track = {}
        result: F64 | None = self.inner.move_object(name, correction_xy_m, message)  # type: ignore[attr-defined]
        return result

    def reseed(self, seed: int) -> None:
        reseed = getattr(self.inner, "reseed", None)
        if callable(reseed):
            reseed(seed)

    def camera_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str] | None:
        """The task rule of :mod:`s2r_cli.tasks` on the measured poses now (``None``: a cube
        never seen); asks nobody (the closed loop's stop-on-success)."""
        final = self.object_poses()
        if final is None or not all(n in initial_poses for n in final):
            return None
        verdict = judge_success(
            task_by_name(task), initial_poses, final, self.config.tasks, self.config.scene
        )
        return verdict.success, verdict.reason

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        camera = self.camera_success(task, initial_poses)
        console = getattr(self.inner, "console", None)  # a person confirms (fr3): show it first
        if camera is not None and console is not None:
            word = "success" if camera[0] else "failure"
            console.print(f"The camera judges: {word} ({camera[1]})", highlight=False)
        inner_initial = self._initial_truth if self._initial_truth is not None else initial_poses
        success, reason = self.inner.label_success(task, dict(inner_initial))
        if camera is None:
            return success, f"{reason}; camera: no measurement of every cube"
        if camera[0] != success:
            word = "success" if camera[0] else "failure"
            return success, f"{reason}; camera judged {word}: {camera[1]}"
        return success, reason


class CameraBackend:
    """A backend whose world is a :class:`CameraWorld` (the rest is the wrapped backend's)."""

    def __init__(self, backend: Backend, world: CameraWorld) -> None:
        self._backend = backend
        self._world = world

    @property
    def name(self) -> str:
        return self._backend.name

    @property
    def driver(self) -> RobotDriver:
        return self._backend.driver

    @property
    def camera(self) -> Camera:
        return self._backend.camera

    @property
    def world(self) -> CameraWorld:
        return self._world

    @property
    def realtime(self) -> RealtimeAccount | None:
        return self._backend.realtime

    def close(self) -> None:
        self._backend.close()


def with_objects(backend: Backend, source: str | None, config: Config) -> Backend:
    """``backend`` with its object poses from ``source`` (``camera``: a :class:`CameraWorld`
    over its world)."""
    if source != "camera":
        return backend
    plane = measuring_plane(config, backend.name)
    return CameraBackend(backend, CameraWorld(backend.world, backend.camera, plane, config))
