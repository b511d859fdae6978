"""``s2r calibrate --table-plane``: the camera's table-plane model, with the robot as a pointer.

The robot points at ``points`` table positions spread over the tasks' region
(:func:`pointer_targets`: seeded farthest-point sampling of a grid, so any number spreads to
the corners first). At each one the open fingertips stop ``calibrate.centring_clearance_m``
above a cube's top, the operator centres the cube between them (the lab's simulated operator
with ``lab.centring_error_std_m``; a person on ``fr3``), the arm rises and backs off
``calibrate.park_back_m`` towards the robot, out of the camera's view of the cube, and the
camera finds the cube's top-face centroid. A robust homography fit
(:meth:`~s2r_cli.perception.TablePlane.fit`) maps those pixels to the pointer positions, which
a real cell knows (its kinematics), and the model is written as a ``--config`` overlay
(``perception.table_plane``). Every point's error is reported: its fit residual, its held-out
error (leave-one-out: the model fitted without it), and on ``sim``/``lab`` both against the
true placement too; and there the fitted model is compared with the configured camera's exact
one (docs/ARCHITECTURE.md, "Camera calibration").
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from s2r_cli.backends.base import World
from s2r_cli.backends.factory import BACKENDS, BackendOptions, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import PerceptionError, RequestError, choices
from s2r_cli.execution.moves import move_tcp_through
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception import TablePlane, configured_table_plane, perceive
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.rollout.runner import EpisodeRunner
from s2r_cli.storage.atomic import write_text_atomic

__all__ = [
    "CalibrationPoint",
    "CameraCalibrationRequest",
    "CameraCalibrationResult",
    "calibrate_camera",
    "pointer_targets",
]

SayFn = Callable[..., None]

#: fewest pointer positions a calibration takes
MIN_POINTS = 6
#: grid the targets are drawn from, per axis
_GRID = 21


@dataclass(frozen=True)
class CameraCalibrationRequest:
    """What ``s2r calibrate --table-plane`` is asked (one field per CLI option, named as it):
    ``points`` pointer positions drawn with ``seed``, the overlay written to ``out`` (refused if
    it exists, unless ``overwrite``)."""

    out: Path | None
    backend: str = "lab"
    config: Config = field(default_factory=Config)
    points: int = 9
    seed: int = 0
    overwrite: bool = False
    robot_ip: str | None = None
    camera: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise RequestError(f"{{backend}} {self.backend!r}: expected {choices(BACKENDS)}")
        if self.points < MIN_POINTS:
            raise RequestError(
                f"{{points}} {self.points}: expected at least {MIN_POINTS} pointer positions"
            )
        if self.out is None:
            raise RequestError("{table_plane} needs {out} FILE (the --config overlay to write)")
        out = Path(self.out)
        object.__setattr__(self, "out", out)
        if out.is_dir():
            raise RequestError(f"{{out}} {out}: is a folder; expected a YAML file to write")
        if out.exists() and not self.overwrite:
            raise RequestError(f"{{out}} {out}: exists; pass {{overwrite}} to replace it")


@dataclass(frozen=True)
class CalibrationPoint:
    """One pointer position: where the pointer was, where the camera saw the cube's top face
    (``None``: not seen, ``reason``), where the cube truly was (sim/lab, else ``None``), and
    the errors (m, table plane): ``residual_m`` / ``held_out_m`` of the fitted / the
    leave-one-out model against the pointer, ``true_error_m`` / ``held_out_true_m`` the same
    against the true placement."""

    index: int
    pointer_xy_m: tuple[float, float]
    uv_px: tuple[float, float] | None
    placed_xy_m: tuple[float, float] | None
    visible_fraction: float
    reason: str | None = None
    inlier: bool = False
    residual_m: float | None = None
    held_out_m: float | None = None
    true_error_m: float | None = None
    held_out_true_m: float | None = None


@dataclass(frozen=True)
class CameraCalibrationResult:
    """The fitted ``plane`` (written to ``out``), every point, and on sim/lab the fitted model
    against the configured camera's exact one over the tasks' region and over the region
    widened by the push distance (``(median, max)`` m, else ``None``)."""

    out: Path
    backend: str
    plane: TablePlane
    points: tuple[CalibrationPoint, ...]
    vs_configured_region_m: tuple[float, float] | None
    vs_configured_pushed_m: tuple[float, float] | None

    def _values(self, attr: str) -> F64:
        vals = [getattr(p, attr) for p in self.points if getattr(p, attr) is not None]
        return np.asarray(vals, dtype=np.float64)

    def summary(self, attr: str) -> tuple[float, float] | None:
        """``(median, max)`` of one error over the points that have it, else ``None``."""
        v = self._values(attr)
        return None if v.size == 0 else (float(np.median(v)), float(np.max(v)))


def pointer_targets(config: Config, n: int, seed: int) -> F64:
    """``(n, 2)`` table positions spread over ``tasks.region_x_m`` x ``region_y_m``: seeded
    farthest-point sampling of a grid (the first point drawn, then each the farthest from those
    already taken), so the corners and edges come first, whatever ``n``."""
    (x0, x1), (y0, y1) = config.tasks.region_x_m, config.tasks.region_y_m
    gx, gy = np.meshgrid(np.linspace(x0, x1, _GRID), np.linspace(y0, y1, _GRID), indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(len(grid)))]
    dist = np.linalg.norm(grid - grid[chosen[0]], axis=1)
    while len(chosen) < min(n, len(grid)):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(grid - grid[nxt], axis=1))
    return np.asarray(grid[chosen], dtype=np.float64)


def calibrate_camera(
    request: CameraCalibrationRequest, progress: ProgressFn = no_progress
) -> CameraCalibrationResult:
    """Point, place, look, fit, write (see the module doc). Progress: stage ``"calibrate"``,
    one value per pointer position, every step as ``message``."""
    config = request.config
    targets = pointer_targets(config, request.points, request.seed)
    total = len(targets)

    def say(message: str, done: int = 0) -> None:
        progress(Progress("calibrate", done, total, message=message))

    say(f"calibrating the camera on {request.backend}: {total} pointer positions")
    backend = open_backend(
        request.backend, config, BackendOptions(request.robot_ip, request.camera)
    )
    try:
        runner = EpisodeRunner(backend, config, say)
        looks = _point_and_look(runner, targets, say)
    finally:
        backend.close()
    plane, points = _fit(config, targets, looks)
    cmp = None if request.backend == "fr3" else _vs_configured(config, plane, request.backend)
    _write(request, plane, points)
    progress(Progress("calibrate", total, total, "fitted"))
    return CameraCalibrationResult(
        Path(str(request.out)),
        request.backend,
        plane,
        points,
        None if cmp is None else cmp[0],
        None if cmp is None else cmp[1],
    )


@dataclass(frozen=True)
class _Look:
    uv_px: tuple[float, float] | None
    placed_xy_m: tuple[float, float] | None
    visible_fraction: float
    reason: str | None


def _point_and_look(runner: EpisodeRunner, targets: F64, say: SayFn) -> list[_Look]:
    backend, config = runner.backend, runner.config
    driver, world, executor = backend.driver, backend.world, runner.executor
    cube = config.scene.cubes[0]
    size = config.scene.cube_size_m
    quat = runner.kin.fk(np.asarray(config.robot.ready_q_rad, dtype=np.float64))[3:]
    above_z = config.expert.retract_z_m
    centre_z = size + config.calibrate.centring_clearance_m
    configured = configured_table_plane(config, backend.name)
    runner.lift_clear()
    driver.set_gripper(False)
    _clear_table(world, cube.name, config, say)
    looks = []
    for i, (x, y) in enumerate(targets):
        above = np.array([x, y, above_z, *quat])
        centre = np.array([x, y, centre_z, *quat])
        park = np.array([x - config.calibrate.park_back_m, y, config.calibrate.park_z_m, *quat])
        say(f"point {i + 1}/{len(targets)}: pointing at ({x:.3f}, {y:.3f}) m", i)
        move_tcp_through(driver, executor, above[None], False, f"camera calibration point {i}")
        move_tcp_through(driver, executor, centre[None], False, f"camera calibration point {i}")
        T = np.array([x, y, size / 2, 0.0, 0.0, 0.0, 1.0])
        centre_object = getattr(world, "centre_object", None)
        placed = (centre_object or world.place_object)(cube.name, T)
        move_tcp_through(driver, executor, np.stack([above, park]), False, "calibration retract")
        sighting = perceive(
            backend.camera.frame(), configured, (cube,), config.perception, cube_size_m=size
        )[cube.name]
        placed_xy = None if placed is None else (float(placed[0]), float(placed[1]))
        if sighting.uv_px is None:
            say(f"point {i + 1}: the camera does not see the {cube.name} cube ({sighting.reason})")
        looks.append(_Look(sighting.uv_px, placed_xy, sighting.visible_fraction, sighting.reason))
    return looks


def _clear_table(world: World, keep: str, config: Config, say: SayFn) -> None:
    """The other cubes go off the pointer's positions: set aside by the lab's (or sim's)
    hands, taken off the table by the person on a real cell (a world that knows no poses)."""
    names = [n for n in world.object_names if n != keep]
    simulated = world.object_poses() is not None
    put = getattr(world, "teleport", world.place_object) if simulated else None
    x = config.tasks.region_x_m[0] - 0.1
    y = config.tasks.region_y_m[1] + 0.25
    for j, name in enumerate(names):
        if put is None:
            say(f"take the {name} cube off the table")
            continue
        pose = np.array([x + 0.08 * j, y, config.scene.cube_size_m / 2, 0.0, 0.0, 0.0, 1.0])
        put(name, pose)


def _fit(
    config: Config, targets: F64, looks: list[_Look]
) -> tuple[TablePlane, tuple[CalibrationPoint, ...]]:
    seen = [i for i, look in enumerate(looks) if look.uv_px is not None]
    if len(seen) < MIN_POINTS:
        raise PerceptionError(
            f"camera calibration: the camera saw the cube at {len(seen)} of {len(looks)} "
            f"pointer positions, expected at least {MIN_POINTS}"
        )
    # the plane perception maps its feature on (perception.feature_height_m)
    z, w, h = configured_table_plane(config).z_m, config.camera.width, config.camera.height
    uv = np.array([looks[i].uv_px for i in seen], dtype=np.float64)
    xy = targets[seen]
    threshold = config.calibrate.ransac_threshold_m
    plane, residuals, inliers = TablePlane.fit(uv, xy, z, w, h, ransac_threshold_m=threshold)
    held_out = np.empty(len(seen))
    loo_xy = np.empty((len(seen), 2))
    for k in range(len(seen)):
        rest = np.arange(len(seen)) != k
        loo, _, _ = TablePlane.fit(uv[rest], xy[rest], z, w, h, ransac_threshold_m=threshold)
        loo_xy[k] = loo.to_table(uv[k : k + 1])[0]
        held_out[k] = float(np.linalg.norm(loo_xy[k] - xy[k]))
    fitted_xy = plane.to_table(uv)
    points = []
    for i, look in enumerate(looks):
        base = CalibrationPoint(
            i,
            (float(targets[i, 0]), float(targets[i, 1])),
            look.uv_px,
            look.placed_xy_m,
            look.visible_fraction,
            look.reason,
        )
        if i in seen:
            k = seen.index(i)
            true = None if look.placed_xy_m is None else np.asarray(look.placed_xy_m)
            base = dataclasses.replace(
                base,
                inlier=bool(inliers[k]),
                residual_m=float(residuals[k]),
                held_out_m=float(held_out[k]),
                true_error_m=None if true is None else float(np.linalg.norm(fitted_xy[k] - true)),
                held_out_true_m=None if true is None else float(np.linalg.norm(loo_xy[k] - true)),
            )
        points.append(base)
    return plane, tuple(points)


def _vs_configured(
    config: Config, plane: TablePlane, backend: str
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(median, max)`` of ``|fitted(uv) - configured(uv)|`` over the tasks' region, and over
    the region widened by the push distance, for the pixels of a 5 mm grid."""
    configured = configured_table_plane(config, backend)  # with its renderer's pixel offset
    out = []
    for margin in (0.0, config.tasks.push_distance_m):
        (x0, x1), (y0, y1) = config.tasks.region_x_m, config.tasks.region_y_m
        xs = np.arange(x0 - margin, x1 + margin + 1e-9, 0.005)
        ys = np.arange(y0 - margin, y1 + margin + 1e-9, 0.005)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
        d = np.linalg.norm(plane.to_table(configured.to_pixel(xy)) - xy, axis=1)
        out.append((float(np.median(d)), float(np.max(d))))
    return out[0], out[1]


def _write(
    request: CameraCalibrationRequest, plane: TablePlane, points: tuple[CalibrationPoint, ...]
) -> None:
    res = [p.residual_m for p in points if p.residual_m is not None]
    loo = [p.held_out_m for p in points if p.held_out_m is not None]
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    header = (
        f"# s2r calibrate --table-plane on {request.backend}, {stamp}: {len(res)} of "
        f"{len(points)} pointer positions seen (seed {request.seed})\n"
        f"# fit residual median {np.median(res) * 1000:.1f} mm, held-out (leave-one-out) "
        f"median {np.median(loo) * 1000:.1f} mm, max {np.max(loo) * 1000:.1f} mm\n"
        '# use it with --config FILE (docs/ARCHITECTURE.md, "Camera calibration")\n'
    )
    body = yaml.safe_dump({"perception": {"table_plane": plane.to_yaml_dict()}}, sort_keys=False)
    write_text_atomic(Path(str(request.out)), header + body)
