"""Colour segmentation: which pixels of an RGB frame show a cube of a given colour (HSV).

A cube's faces share its hue and saturation and differ in brightness (the light falls on the
top face, the sides are in shade), so a pixel belongs to a cube when its hue is within
``hue_tolerance_deg`` of the cube colour's hue, its saturation is at least ``min_saturation``
and its value at least ``min_value`` (too dark a pixel has no reliable hue). The table and the
robot are far less saturated than the cubes (docs/ARCHITECTURE.md, "Perception").
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import PerceptionError

U8 = NDArray[np.uint8]


def check_frame(rgb: object, width: int, height: int) -> U8:
    """The frame as a ``(height, width, 3)`` uint8 array, or a one-line error."""
    if not isinstance(rgb, np.ndarray):
        raise PerceptionError(f"camera frame: expected a numpy array, got {type(rgb).__name__}")
    if rgb.dtype != np.uint8:
        raise PerceptionError(f"camera frame: expected dtype uint8, got {rgb.dtype}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PerceptionError(f"camera frame: expected shape (H, W, 3) RGB, got {rgb.shape}")
    if rgb.shape[:2] != (height, width):
        raise PerceptionError(
            f"camera frame: {rgb.shape[1]}x{rgb.shape[0]} px, but the table-plane model is "
            f"for {width}x{height} px"
        )
    return np.ascontiguousarray(rgb)


def hue_of(rgba: Sequence[float]) -> int:
    """OpenCV hue (0-179, 2 degrees a step) of a configured colour ``(r, g, b, a)`` in 0-1."""
    px = np.clip(np.round(np.asarray(rgba[:3], dtype=np.float64) * 255), 0, 255)
    hsv = cv2.cvtColor(px.astype(np.uint8).reshape(1, 1, 3), cv2.COLOR_RGB2HSV)
    return int(hsv[0, 0, 0])


def to_hsv(rgb: U8) -> U8:
    """The frame in OpenCV's HSV (hue 0-179, saturation and value 0-255)."""
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), dtype=np.uint8)


def colour_mask(
    hsv: U8, hue: int, hue_tolerance_deg: float, min_saturation: float, min_value: float
) -> U8:
    """255 where a pixel has the colour of hue ``hue`` (OpenCV units), else 0; the hue range
    wraps around red."""
    tol = round(hue_tolerance_deg / 2.0)  # OpenCV hue: 2 degrees a step
    s_min, v_min = int(np.ceil(min_saturation * 255)), int(np.ceil(min_value * 255))
    lo, hi = hue - tol, hue + tol
    ranges = [(max(lo, 0), min(hi, 179))]
    if lo < 0:
        ranges.append((180 + lo, 179))
    if hi > 179:
        ranges.append((0, hi - 180))
    mask = np.zeros(hsv.shape[:2], dtype=np.uint8)
    for a, b in ranges:
        lower = np.array([a, s_min, v_min], dtype=np.uint8)
        upper = np.array([b, 255, 255], dtype=np.uint8)
        mask |= np.asarray(cv2.inRange(hsv, lower, upper), dtype=np.uint8)
    return mask
