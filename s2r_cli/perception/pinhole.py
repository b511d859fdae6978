"""The pinhole camera behind a table-plane homography: focal length, orientation, centre.

A homography from the table plane ``z = z_m`` to pixels is ``K [r1 r2 t']`` up to scale
(``t' = t + z_m r3``). With square pixels and the principal point at the image centre (both
renderers, and an undistorted real camera to a few pixels), ``K`` has one unknown, the focal
length: the columns ``r1``, ``r2`` of a rotation are orthogonal and of equal length, two
equations for ``1 / f**2`` (Zhang's constraints, solved in least squares). The rest follows.
Perception uses it to know how large an unoccluded cube looks at a place (its silhouette: the
convex hull of its 8 projected corners), which a plane alone cannot say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from s2r_cli.errors import PerceptionError
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception.plane import TablePlane


@dataclass(frozen=True, eq=False)
class Pinhole:
    """``uv = f_px * (x_c / z_c, y_c / z_c) + (cu, cv)`` with camera-frame ``p_c = R (p - eye)``
    (``x_c`` right, ``y_c`` down, ``z_c`` forward), ``p`` in the base frame (m)."""

    f_px: float
    R_cam_base: F64
    eye_m: F64
    cu_px: float
    cv_px: float

    def project(self, points_base_m: F64) -> F64:
        """``(N, 3)`` base-frame points to ``(N, 2)`` pixels (``i + 0.5`` at pixel centres)."""
        pc = (np.asarray(points_base_m, dtype=np.float64) - self.eye_m) @ self.R_cam_base.T
        return np.c_[
            self.f_px * pc[:, 0] / pc[:, 2] + self.cu_px,
            self.f_px * pc[:, 1] / pc[:, 2] + self.cv_px,
        ]


@lru_cache(maxsize=32)
def pinhole_of(plane: TablePlane) -> Pinhole:
    """The camera of ``plane`` (cached per plane); a one-line error if none fits."""
    cu, cv = plane.width / 2.0, plane.height / 2.0
    shift = np.array([[1.0, 0.0, -cu], [0.0, 1.0, -cv], [0.0, 0.0, 1.0]])
    G = shift @ np.linalg.inv(plane.H_px_to_table)  # table (x, y, 1) -> centred pixels
    g = G
    a = np.array(
        [
            g[0, 0] * g[0, 1] + g[1, 0] * g[1, 1],
            g[0, 0] ** 2 + g[1, 0] ** 2 - g[0, 1] ** 2 - g[1, 1] ** 2,
        ]
    )
    b = np.array([g[2, 0] * g[2, 1], g[2, 0] ** 2 - g[2, 1] ** 2])
    inv_f2 = -float(a @ b) / float(a @ a) if float(a @ a) > 0 else -1.0
    if not inv_f2 > 0:
        raise PerceptionError("table plane: no pinhole camera with square pixels fits the model")
    f = 1.0 / math.sqrt(inv_f2)
    A = np.diag([1.0 / f, 1.0 / f, 1.0]) @ G
    lam = 2.0 / (np.linalg.norm(A[:, 0]) + np.linalg.norm(A[:, 1]))
    centre_xy = plane.to_table(np.array([[cu, cv]]))[0]
    if float(A[2] @ np.r_[centre_xy, 1.0]) * lam < 0:  # what the image shows: positive depth
        lam = -lam
    r1, r2 = lam * A[:, 0], lam * A[:, 1]
    # the nearest rotation to (r1, r2, r1 x r2)
    U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    R = U @ Vt
    t_plane = lam * A[:, 2]  # camera-frame position of the plane's origin (0, 0, z_m)
    eye = -R.T @ t_plane + np.array([0.0, 0.0, plane.z_m])
    return Pinhole(f, R, eye, cu, cv)


def cube_silhouette_px(
    pinhole: Pinhole, xy_m: tuple[float, float], z_centre_m: float, yaw_rad: float, size_m: float
) -> float:
    """Pixel area of an unoccluded cube's silhouette (centre ``(x, y, z_centre_m)``, yaw)."""
    h = size_m / 2.0
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    corners = np.array(
        [[sx * h, sy * h, sz * h] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pts = corners @ rot.T + np.array([xy_m[0], xy_m[1], z_centre_m])
    uv = pinhole.project(pts).astype(np.float32)
    return float(cv2.contourArea(cv2.convexHull(uv)))
