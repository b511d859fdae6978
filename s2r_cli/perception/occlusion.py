"""A partly hidden cube's position: the silhouette fitted to the pixels the occluder leaves.

When the hand hides part of a cube, the centroid of what is left moves towards it (6-7 mm at
5-25 % hidden: docs/ARCHITECTURE.md, "Perception"). The cube's silhouette at a candidate
position is known (the pinhole behind the plane, :mod:`~s2r_cli.perception.pinhole`), and an
occluder only removes pixels, so the candidate that explains the frame best is the one whose
silhouette covers every visible cube pixel and shows the table nowhere: the cost counts cube
pixels outside the silhouette plus silhouette pixels that show the table (neither the cube nor
an occluder). The occluder is what differs from the table around the cube: the median colour
of the search window's border. The search is a coarse-to-fine grid over ``(x, y)``; the yaw
stays the top face's.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from s2r_cli.geometry.arrays import F64
from s2r_cli.perception.colour import U8
from s2r_cli.perception.pinhole import Pinhole

#: a pixel farther than this from the table's colour (max over RGB, 0-255) is an occluder's
TABLE_COLOUR_TOLERANCE = 28
#: (half width, step) of each grid, metres: coarse to fine around the best so far
GRIDS_M = ((0.016, 0.004), (0.003, 0.0015), (0.001, 0.0005))
#: occluder pixels 2 px from the blob (past its antialiased edge) that make it partly hidden
MIN_OCCLUDER_PX = 3
#: sub-pixel bits of the rasterised silhouette
SHIFT = 3


def _corners(yaw_rad: float, size_m: float) -> np.ndarray:
    h = size_m / 2.0
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    local = np.array(
        [[sx * h, sy * h, sz * h] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    return local @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def refine_xy(
    rgb: U8,
    cube_mask: U8,
    box: tuple[int, int, int, int],
    pinhole: Pinhole,
    xy_m: tuple[float, float],
    z_centre_m: float,
    yaw_rad: float,
    size_m: float,
) -> tuple[float, float] | None:
    """The ``(x, y)`` whose unoccluded silhouette best explains the cube's visible pixels
    ``cube_mask`` (full frame, 255 = the cube's colour) near its blob's ``box``; None when
    nothing but the table touches the blob (nothing hides it: its centroid stands)."""
    x0, y0, w, h = box
    m = max(w, h)
    H, W = cube_mask.shape
    ax, ay, bx, by = max(0, x0 - m), max(0, y0 - m), min(W, x0 + w + m), min(H, y0 + h + m)
    cube = cube_mask[ay:by, ax:bx] > 0
    crop = rgb[ay:by, ax:bx].astype(np.int16)
    border = np.concatenate([crop[0], crop[-1], crop[:, 0], crop[:, -1]])
    table = np.median(border, axis=0)
    shows_table = (np.abs(crop - table).max(axis=2) <= TABLE_COLOUR_TOLERANCE) & ~cube
    near = cv2.dilate(cube.astype(np.uint8), np.ones((3, 3), np.uint8))
    ring = cv2.dilate(near, np.ones((3, 3), np.uint8)).astype(bool) & ~near.astype(bool)
    if int((ring & ~shows_table).sum()) < MIN_OCCLUDER_PX:
        return None
    corners = _corners(yaw_rad, size_m)
    canvas = np.zeros(cube.shape, dtype=np.float32)
    # cost = cube pixels outside the silhouette + silhouette pixels showing the table
    #      = |cube| + sum over the silhouette of (shows_table - cube)
    weight = (shows_table.astype(np.float32) - cube.astype(np.float32)).ravel()
    n_cube = int(cube.sum())
    scale = float(1 << SHIFT)
    origin = np.array([ax + 0.5, ay + 0.5])  # pixel centres at i + 0.5

    def costs(centres: F64) -> list[int]:
        pts = (corners[None, :, :] + centres[:, None, :]).reshape(-1, 3)
        uv = np.round((pinhole.project(pts) - origin) * scale).astype(np.int32)
        out = []
        for quad in uv.reshape(len(centres), 8, 2):
            canvas.fill(0.0)
            cv2.fillConvexPoly(canvas, cv2.convexHull(quad), 1.0, lineType=cv2.LINE_8, shift=SHIFT)
            out.append(n_cube + round(float(canvas.ravel() @ weight)))
        return out

    best = xy_m
    for half, step in GRIDS_M:
        offsets = np.arange(-half, half + step / 2, step)
        d = np.array([(dx, dy) for dx in offsets for dy in offsets])
        centres = np.c_[best[0] + d[:, 0], best[1] + d[:, 1], np.full(len(d), z_centre_m)]
        scores = np.array(costs(centres))
        ties = d[scores == scores.min()]
        best = (best[0] + float(ties[:, 0].mean()), best[1] + float(ties[:, 1].mean()))
    return best
