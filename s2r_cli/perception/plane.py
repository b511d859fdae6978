"""The camera's table-plane model: a homography from pixels to base-frame ``(x, y)`` on a plane.

Pixel convention (every ``uv_px`` in s2r): continuous image coordinates, ``u`` to the right
(column), ``v`` down (row); pixel ``(row j, column i)`` covers ``[i, i + 1) x [j, j + 1)``, so
its centre is ``(i + 0.5, j + 0.5)`` (the convention of ``SimCamera.project``; OpenCV's moments
put a pixel's centre at integers: add 0.5). The plane is horizontal, ``z = z_m`` in the base
frame; a point seen at ``uv_px`` that lies on that plane is at ``to_table(uv_px)``.

:meth:`TablePlane.from_camera` is exact for the configured pinhole camera, as both renderers
build it from :class:`~s2r_cli.config.CameraConfig`: PyBullet's ``computeViewMatrix`` /
``computeProjectionMatrixFOV`` and MuJoCo's ``xyaxes`` / ``fovy`` (a look-at frame, the vertical
field of view ``fov_deg``, square pixels, the principal point at the image centre).
:meth:`TablePlane.fit` is the calibrated model of a real cell: a robust homography fit of
detected pixels to known table positions (docs/ARCHITECTURE.md, "Perception").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from s2r_cli.config import CameraConfig, Config
from s2r_cli.errors import PerceptionError
from s2r_cli.geometry.arrays import F64

NDArrayBool = np.ndarray[Any, np.dtype[np.bool_]]

#: Where a backend's renderer draws the ideal pinhole point ``(u, v)``: at ``(u + du, v + dv)``.
#: MuJoCo (``lab``) follows the pinhole to < 0.1 px; PyBullet's TinyRenderer (``sim``) draws
#: about half a pixel right and up (measured on rendered cubes and flat squares:
#: docs/ARCHITECTURE.md, "Perception"), 2-3 mm on the table at 256x256.
RENDERER_PIXEL_OFFSET_PX: dict[str, tuple[float, float]] = {"sim": (0.5, -0.5), "lab": (0.0, 0.0)}

#: fewest points a homography fit takes (8 unknowns, 2 equations per point)
MIN_FIT_POINTS = 4


def _points(a: object, what: str) -> F64:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PerceptionError(f"{what}: expected an (N, 2) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PerceptionError(f"{what}: expected finite values")
    return arr


def _apply(H: F64, pts: F64) -> F64:
    h = np.c_[pts, np.ones(len(pts))] @ H.T
    return h[:, :2] / h[:, 2:3]


def camera_rays(camera: CameraConfig) -> tuple[F64, F64]:
    """``(eye_m, M)``: the camera centre and the 3x3 matrix taking ``(u, v, 1)`` (pixels) to
    the base-frame direction of that pixel's ray (not normalised)."""
    eye = np.asarray(camera.eye_m, dtype=np.float64)
    forward = np.asarray(camera.target_m, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(camera.up, dtype=np.float64))
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    f_px = (camera.height / 2.0) / math.tan(math.radians(camera.fov_deg) / 2.0)
    cu, cv = camera.width / 2.0, camera.height / 2.0
    M = np.column_stack(
        [right / f_px, -image_up / f_px, forward - cu / f_px * right + cv / f_px * image_up]
    )
    return eye, M


@dataclass(frozen=True, eq=False)
class TablePlane:
    """Pixels ``(u, v)`` to base-frame ``(x, y)`` metres on the plane ``z = z_m``, for an image
    of ``width x height`` pixels: ``[x, y, 1] ~ H_px_to_table @ [u, v, 1]``."""

    H_px_to_table: F64
    z_m: float
    width: int
    height: int

    def __post_init__(self) -> None:
        H = np.asarray(self.H_px_to_table, dtype=np.float64)
        if H.shape != (3, 3) or not np.all(np.isfinite(H)):
            raise PerceptionError(
                f"table plane H_px_to_table: expected a finite 3x3 matrix, got shape {H.shape}"
            )
        if abs(np.linalg.det(H)) < 1e-300:
            raise PerceptionError("table plane H_px_to_table: the matrix is singular")
        if self.width < 1 or self.height < 1:
            raise PerceptionError(
                f"table plane: width/height must be >= 1, got {self.width}x{self.height}"
            )
        H = H / H[2, 2] if abs(H[2, 2]) > 1e-12 else H
        H.setflags(write=False)
        object.__setattr__(self, "H_px_to_table", H)
        object.__setattr__(self, "z_m", float(self.z_m))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TablePlane):
            return NotImplemented
        return (self.z_m, self.width, self.height) == (other.z_m, other.width, other.height) and (
            bool(np.array_equal(self.H_px_to_table, other.H_px_to_table))
        )

    def __hash__(self) -> int:
        return hash((self.H_px_to_table.tobytes(), self.z_m, self.width, self.height))

    @classmethod
    def from_camera(
        cls,
        camera: CameraConfig,
        z_m: float,
        *,
        pixel_offset_px: tuple[float, float] = (0.0, 0.0),
    ) -> TablePlane:
        """The exact model of the configured pinhole camera on the plane ``z = z_m``, for a
        renderer that draws the pinhole's point ``(u, v)`` at ``(u, v) + pixel_offset_px``
        (:data:`RENDERER_PIXEL_OFFSET_PX`)."""
        eye, M = camera_rays(camera)
        dz = z_m - eye[2]
        if abs(dz) < 1e-9:
            raise PerceptionError(f"table plane z_m={z_m}: the camera's eye is on that plane")
        A = np.array([[dz, 0.0, eye[0]], [0.0, dz, eye[1]], [0.0, 0.0, 1.0]])
        du, dv = pixel_offset_px
        shift = np.array([[1.0, 0.0, -du], [0.0, 1.0, -dv], [0.0, 0.0, 1.0]])
        return cls(A @ M @ shift, z_m, camera.width, camera.height)

    @classmethod
    def fit(
        cls,
        uv_px: F64,
        xy_m: F64,
        z_m: float,
        width: int,
        height: int,
        *,
        ransac_threshold_m: float = 0.005,
    ) -> tuple[TablePlane, F64, NDArrayBool]:
        """Robust fit (RANSAC, threshold in metres on the table) of pixels to table positions.

        Fitted in metric units: the pixels are mapped to the table, so the threshold and the
        residuals are metres on the plane. Returns the model refined on the inliers, every
        point's residual ``|to_table(uv) - xy|`` (m) and the inlier mask."""
        uv, xy = _points(uv_px, "calibration pixels"), _points(xy_m, "calibration positions")
        if len(uv) != len(xy):
            raise PerceptionError(
                f"table plane fit: {len(uv)} pixels but {len(xy)} table positions"
            )
        if len(uv) < MIN_FIT_POINTS:
            raise PerceptionError(
                f"table plane fit: {len(uv)} points, expected at least {MIN_FIT_POINTS}"
            )
        H, mask = cv2.findHomography(
            uv, xy, cv2.RANSAC, ransacReprojThreshold=float(ransac_threshold_m), maxIters=5000
        )
        if H is None:
            raise PerceptionError(
                f"table plane fit: no homography fits the {len(uv)} points (collinear?)"
            )
        inliers = mask.ravel().astype(bool)
        if inliers.sum() >= MIN_FIT_POINTS:
            H_ref, _ = cv2.findHomography(uv[inliers], xy[inliers], 0)
            if H_ref is not None:
                H = H_ref
        plane = cls(np.asarray(H, dtype=np.float64), z_m, width, height)
        residuals_m = np.linalg.norm(plane.to_table(uv) - xy, axis=1)
        return plane, residuals_m, inliers

    def to_table(self, uv_px: F64) -> F64:
        """``(N, 2)`` pixels to ``(N, 2)`` base-frame ``(x, y)`` metres on the plane."""
        return _apply(self.H_px_to_table, _points(uv_px, "pixels"))

    def to_pixel(self, xy_m: F64) -> F64:
        """``(N, 2)`` base-frame ``(x, y)`` metres on the plane to ``(N, 2)`` pixels."""
        return _apply(
            np.asarray(np.linalg.inv(self.H_px_to_table), dtype=np.float64),
            _points(xy_m, "table positions"),
        )

    def to_yaml_dict(self) -> dict[str, Any]:
        """Plain lists and numbers: the ``perception.table_plane`` value of a config overlay."""
        return {
            "H_px_to_table": [[float(v) for v in row] for row in self.H_px_to_table],
            "z_m": float(self.z_m),
            "width": int(self.width),
            "height": int(self.height),
        }

    @classmethod
    def from_dict(cls, data: Any) -> TablePlane:
        """From :meth:`to_yaml_dict`'s form (or a config's ``perception.table_plane``)."""
        keys = ("H_px_to_table", "z_m", "width", "height")
        get = data.get if isinstance(data, dict) else lambda k: getattr(data, k, None)
        values: dict[str, Any] = {k: get(k) for k in keys}
        missing = [k for k in keys if values[k] is None]
        if missing:
            raise PerceptionError(f"table plane: missing {', '.join(missing)}")
        return cls(
            np.asarray(values["H_px_to_table"], dtype=np.float64),
            float(values["z_m"]),
            int(values["width"]),
            int(values["height"]),
        )


def feature_height_m(config: Config) -> float:
    """The height of the point a sighting's ``uv_px`` shows (``perception.feature``): the cube
    centre (``blob``) or its top face (``top_face``) of a cube resting on the table. A table
    plane for :func:`~s2r_cli.perception.detect.perceive` maps pixels at that height."""
    size = config.scene.cube_size_m
    return size / 2 if config.perception.feature == "blob" else size


def configured_table_plane(config: Config, backend: str | None = None) -> TablePlane:
    """The exact model of ``config.camera`` at :func:`feature_height_m` (the cube-centre height
    by default): the model of ``sim`` and ``lab``.
    ``backend``: whose renderer draws the frames (its :data:`RENDERER_PIXEL_OFFSET_PX`);
    None: the ideal pinhole."""
    offset = RENDERER_PIXEL_OFFSET_PX.get(backend or "", (0.0, 0.0))
    return TablePlane.from_camera(config.camera, feature_height_m(config), pixel_offset_px=offset)


def table_plane_of(config: Config) -> TablePlane | None:
    """The calibrated model ``perception.table_plane`` (``s2r calibrate --table-plane``), or None."""
    tp = config.perception.table_plane
    return None if tp is None else TablePlane.from_dict(tp)
