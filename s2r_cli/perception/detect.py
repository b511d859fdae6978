"""Cube poses from one RGB frame: :func:`perceive`.

For each configured cube: its colour's pixels (:mod:`~s2r_cli.perception.colour`), the largest
connected blob of them, and in it the **top face** (the brighter of the blob's two brightness
classes, Otsu's split: the light falls on the top, the sides are in shade). The top face lies on
the plane ``z = cube size``, so its sub-pixel centroid (image moments) maps through a table
plane at that height (:func:`~s2r_cli.perception.plane.configured_table_plane`) to the cube's
``(x, y)`` without the perspective bias of the whole blob (which holds the front faces too), and
its outline, mapped to the table, is a square whose orientation is the cube's yaw. The choice
and the measured errors are in docs/ARCHITECTURE.md, "Perception".

Yaw: about the base z axis, in ``(-pi/4, pi/4]``: a cube looks the same every quarter turn.
Visibility: the top face's pixel area over the area an unoccluded top face has at that place
and yaw; below ``PerceptionConfig.min_visible_fraction`` the cube is missing, with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from s2r_cli.config import CubeConfig, PerceptionConfig, SceneConfig
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception.colour import U8, check_frame, colour_mask, hue_of, to_hsv
from s2r_cli.perception.plane import TablePlane

#: fewest pixels of a cube's colour that count as a sighting
MIN_BLOB_PX = 4
#: the top face must be this much brighter than the sides (mean value ratio) to be split off
MIN_SHADE_RATIO = 1.08


@dataclass(frozen=True)
class CubeSighting:
    """One cube in one frame. Missing (``xy_m is None``) with ``reason`` when it was not found
    or too little of it was visible; never a guess below the visibility threshold."""

    name: str
    xy_m: tuple[float, float] | None
    yaw_rad: float | None
    visible_fraction: float
    uv_px: tuple[float, float] | None
    reason: str | None = None

    @property
    def found(self) -> bool:
        return self.xy_m is not None

    def T_base_object(self, z_m: float) -> F64 | None:
        """The pose ``(x, y, z_m, qx, qy, qz, qw)`` (``w >= 0``, yaw about z), or None if missing."""
        if self.xy_m is None:
            return None
        half = 0.5 * (self.yaw_rad or 0.0)
        return np.array([self.xy_m[0], self.xy_m[1], z_m, 0.0, 0.0, math.sin(half), math.cos(half)])


def wrap_quarter_turn(yaw_rad: float | F64) -> F64:
    """Yaw reduced to ``(-pi/4, pi/4]`` (a cube's 4-fold symmetry)."""
    q = math.pi / 2
    return np.asarray(-((-np.asarray(yaw_rad) + q / 2) % q) + q / 2, dtype=np.float64)


def top_face_area_px(
    plane: TablePlane, xy_m: tuple[float, float], yaw_rad: float, size_m: float
) -> float:
    """Pixel area of an unoccluded top face (a square of side ``size_m``) at ``xy_m``, ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    h = size_m / 2
    local = np.array([[h, h], [-h, h], [-h, -h], [h, -h]])
    corners = local @ np.array([[c, s], [-s, c]]) + np.asarray(xy_m)
    uv = plane.to_pixel(corners)
    x, y = uv[:, 0], uv[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _largest(mask: U8) -> tuple[U8, int, tuple[int, int, int, int]] | None:
    """The largest 8-connected blob of ``mask``: its mask (cropped to its box), area, box."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h, area = (int(v) for v in stats[k])
    crop = (labels[y : y + h, x : x + w] == k).astype(np.uint8) * 255
    return crop, area, (x, y, w, h)


def _top_face(blob: U8, value: U8) -> U8:
    """The top face of a cube blob: its brighter pixels (Otsu), the largest connected part."""
    vals = value[blob > 0]
    thr, _ = cv2.threshold(vals.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    bright, dark = vals[vals > thr], vals[vals <= thr]
    if len(bright) == 0 or len(dark) == 0 or bright.mean() < MIN_SHADE_RATIO * dark.mean():
        return blob  # one shade: the whole blob is the top face (seen from above, or all lit)
    top = np.where((value > thr) & (blob > 0), 255, 0).astype(np.uint8)
    part = _largest(top)
    if part is None:
        return blob
    crop, _, (x, y, w, h) = part
    out = np.zeros_like(blob)
    out[y : y + h, x : x + w] = crop
    return out


def _yaw_of(plane: TablePlane, face: U8, x0: int, y0: int) -> float:
    """The top face's yaw: its outline mapped to the table, the orientation of the smallest
    rectangle around it, reduced to a quarter turn."""
    contours, _ = cv2.findContours(face, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    xy = plane.to_table(pts + np.array([x0 + 0.5, y0 + 0.5]))
    (_, _), (_, _), angle_deg = cv2.minAreaRect((xy * 1000.0).astype(np.float32))
    return float(wrap_quarter_turn(math.radians(angle_deg)))


def _sight(
    name: str, hsv: U8, hue: int, plane: TablePlane, size_m: float, cfg: PerceptionConfig
) -> CubeSighting:
    mask = colour_mask(hsv, hue, cfg.hue_tolerance_deg, cfg.min_saturation, cfg.min_value)
    part = _largest(mask)
    if part is None or part[1] < MIN_BLOB_PX:
        n = 0 if part is None else part[1]
        return CubeSighting(name, None, None, 0.0, None, f"not found ({n} px of its colour)")
    blob, _, (x0, y0, w, h) = part
    face = _top_face(blob, hsv[y0 : y0 + h, x0 : x0 + w, 2])
    m = cv2.moments(face, binaryImage=True)
    area_px = float(m["m00"])
    uv = (x0 + m["m10"] / area_px + 0.5, y0 + m["m01"] / area_px + 0.5)
    xy = plane.to_table(np.array(uv))[0]
    yaw = _yaw_of(plane, face, x0, y0)
    expected_px = top_face_area_px(plane, (float(xy[0]), float(xy[1])), yaw, size_m)
    fraction = min(area_px / expected_px, 1.0) if expected_px > 0 else 0.0
    if fraction < cfg.min_visible_fraction:
        return CubeSighting(
            name,
            None,
            None,
            fraction,
            None,
            f"{fraction:.0%} of its top face visible ({area_px:.0f} of {expected_px:.0f} px), "
            f"below perception.min_visible_fraction={cfg.min_visible_fraction:g}",
        )
    return CubeSighting(
        name, (float(xy[0]), float(xy[1])), yaw, fraction, (float(uv[0]), float(uv[1]))
    )


def perceive(
    rgb: U8,
    plane: TablePlane,
    cubes: Sequence[CubeConfig],
    config: PerceptionConfig,
    *,
    cube_size_m: float = SceneConfig().cube_size_m,
) -> dict[str, CubeSighting]:
    """Every cube of ``cubes`` in the RGB frame ``rgb`` (``(H, W, 3)`` uint8, the plane's size),
    by name. ``plane`` should map to the cube-top height ``cube_size_m``
    (:func:`~s2r_cli.perception.plane.configured_table_plane`, or a calibration at that height)."""
    frame = check_frame(rgb, plane.width, plane.height)
    hsv = to_hsv(frame)
    return {c.name: _sight(c.name, hsv, hue_of(c.rgba), plane, cube_size_m, config) for c in cubes}
