"""Cube poses from one RGB frame: :func:`perceive`.

For each configured cube: its colour's pixels (:mod:`~s2r_cli.perception.colour`), the largest
connected blob of them whose centre lies over the table (``perception.search_*``), and in it
the **top face**, the brighter of the blob's two brightness classes (Otsu's split: the light
falls on the top, the sides are in shade).

- ``(x, y)`` (``perception.feature``): ``blob`` (the default) maps the sub-pixel centroid
  (image moments) of the whole blob through a table plane at the cube-centre height: a cube is
  centrally symmetric, so its silhouette is, about the image of its centre (exactly so in an
  orthographic view, to a small fraction of a pixel at this camera's distance). ``top_face``
  maps the top face's centroid through a plane at the cube-top height instead. Measured on
  both renderers, ``blob`` is the more accurate (docs/ARCHITECTURE.md, "Perception").
- A partly hidden cube (visible below ``perception.occlusion_fit_below`` and something other
  than the table next to its blob): its ``(x, y)`` is where its silhouette best explains the
  pixels the occluder leaves (:mod:`~s2r_cli.perception.occlusion`), not the centroid of what
  is left, which moves towards the visible part. ``uv_px`` stays the blob's centroid (the
  measured image point, which ``s2r calibrate --table-plane`` fits).
- Yaw: the top face's outline mapped to the table is a square; the smallest rectangle around
  it gives the yaw. Any horizontal plane's homography serves: two parallel planes map onto each
  other through the eye by a homothety, which keeps angles. Yaw is about the base z axis, in
  ``(-pi/4, pi/4]``: a cube looks the same every quarter turn.
- Visibility: the blob's pixel area over the silhouette an unoccluded cube has at that place
  and yaw (:mod:`~s2r_cli.perception.pinhole`). Below ``perception.min_visible_fraction`` the
  cube is missing, with the reason, never a guess.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from s2r_cli.config import Config, CubeConfig, PerceptionConfig, SceneConfig
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception.colour import U8, check_frame, colour_mask, hue_of, to_hsv
from s2r_cli.perception.occlusion import refine_xy
from s2r_cli.perception.pinhole import cube_silhouette_px, pinhole_of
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


def _blob_on_table(
    mask: U8, plane: TablePlane, cfg: PerceptionConfig
) -> tuple[U8, int, tuple[int, int, int, int]] | None:
    """The largest 8-connected blob of ``mask`` whose centroid maps onto the search region:
    its mask (cropped to its box), area (px), box ``(x, y, w, h)``."""
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    xy = plane.to_table(np.asarray(cents[1:], dtype=np.float64) + 0.5)
    (x0, x1), (y0, y1) = cfg.search_x_m, cfg.search_y_m
    inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    if not inside.any():
        return None
    areas = np.where(inside, stats[1:, cv2.CC_STAT_AREA], -1)
    k = 1 + int(np.argmax(areas))
    x, y, w, h, area = (int(v) for v in stats[k])
    crop = (labels[y : y + h, x : x + w] == k).astype(np.uint8) * 255
    return crop, area, (x, y, w, h)


def _largest(mask: U8) -> tuple[U8, tuple[int, int, int, int]] | None:
    """The largest 8-connected part of ``mask``: its mask (cropped to its box), its box."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h, _ = (int(v) for v in stats[k])
    return (labels[y : y + h, x : x + w] == k).astype(np.uint8) * 255, (x, y, w, h)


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
    crop, (x, y, w, h) = part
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


def _centroid_px(mask: U8, x0: int, y0: int) -> tuple[float, float]:
    m = cv2.moments(mask, binaryImage=True)
    return (x0 + m["m10"] / m["m00"] + 0.5, y0 + m["m01"] / m["m00"] + 0.5)


def _sight(
    name: str,
    rgb: U8,
    hsv: U8,
    hue: int,
    plane: TablePlane,
    size_m: float,
    cfg: PerceptionConfig,
) -> CubeSighting:
    mask = colour_mask(hsv, hue, cfg.hue_tolerance_deg, cfg.min_saturation, cfg.min_value)
    part = _blob_on_table(mask, plane, cfg)
    if part is None or part[1] < MIN_BLOB_PX:
        n = 0 if part is None else part[1]
        return CubeSighting(name, None, None, 0.0, None, f"not found ({n} px of its colour)")
    blob, area_px, (x0, y0, w, h) = part
    face = _top_face(blob, hsv[y0 : y0 + h, x0 : x0 + w, 2])
    uv = _centroid_px(blob if cfg.feature == "blob" else face, x0, y0)
    xy = plane.to_table(np.array(uv))[0]
    yaw = _yaw_of(plane, face, x0, y0)
    z_centre_m = plane.z_m if cfg.feature == "blob" else plane.z_m - size_m / 2
    xy_t = (float(xy[0]), float(xy[1]))
    camera = pinhole_of(plane)
    expected_px = cube_silhouette_px(camera, xy_t, z_centre_m, yaw, size_m)
    fraction = min(area_px / expected_px, 1.0) if expected_px > 0 else 0.0
    if cfg.min_visible_fraction <= fraction < cfg.occlusion_fit_below:
        box = (x0, y0, w, h)
        fitted = refine_xy(rgb, mask, box, camera, xy_t, z_centre_m, yaw, size_m)
        xy_t = xy_t if fitted is None else fitted
    if fraction < cfg.min_visible_fraction:
        return CubeSighting(
            name,
            None,
            None,
            fraction,
            None,
            f"{fraction:.0%} visible ({area_px:.0f} of {expected_px:.0f} px), "
            f"below perception.min_visible_fraction={cfg.min_visible_fraction:g}",
        )
    return CubeSighting(name, xy_t, yaw, fraction, (float(uv[0]), float(uv[1])))


def perceive(
    rgb: U8,
    plane: TablePlane,
    cubes: Sequence[CubeConfig],
    config: PerceptionConfig,
    *,
    cube_size_m: float = SceneConfig().cube_size_m,
) -> dict[str, CubeSighting]:
    """Every cube of ``cubes`` in the RGB frame ``rgb`` (``(H, W, 3)`` uint8, the plane's size),
    by name. ``plane`` maps to the height of ``config.feature`` (:func:`feature_height_m`:
    the cube centre for ``blob``), as :func:`~s2r_cli.perception.plane.configured_table_plane`
    and a calibration at that height do."""
    frame = check_frame(rgb, plane.width, plane.height)
    hsv = to_hsv(frame)
    return {
        c.name: _sight(c.name, frame, hsv, hue_of(c.rgba), plane, cube_size_m, config)
        for c in cubes
    }


def perceive_scene(rgb: U8, plane: TablePlane, config: Config) -> dict[str, CubeSighting]:
    """:func:`perceive` of ``config``'s cubes (``scene.cubes``, ``scene.cube_size_m``)."""
    return perceive(
        rgb, plane, config.scene.cubes, config.perception, cube_size_m=config.scene.cube_size_m
    )
