"""The lab's simulated operator: how far from where it is asked its hands put a cube.

Three kinds of placement, each with its own configurable error (``lab.*``; docs/ARCHITECTURE.md,
"Camera calibration" and "Guided placement"):

* **under the pointer** (:meth:`LabOperator.placement_error`): the cube put down under the
  gripper held at pointing height, as quickly as the paper's operator does: an isotropic
  Gaussian of ``lab.placement_error_std_m`` per axis, truncated to the disc of
  ``lab.placement_error_max_m`` (the paper's ~3.4 cm bound);
* **centred between the fingertips** (:meth:`LabOperator.centring_error`): the camera
  calibration lowers the open fingers to just above the cube's top, and the operator centres
  the cube between them by eye (the gaps on either side are equal): a Gaussian of
  ``lab.centring_error_std_m`` per axis;
* **moved by a told correction** (:meth:`LabOperator.correction_move`): the guide says "move it
  1.2 cm towards the robot and 0.7 cm left"; the operator moves it by that much scaled by
  ``1 + N(0, lab.correction_scale_error)`` (it over- or undershoots in proportion), plus a
  fresh Gaussian of ``lab.correction_error_std_m`` per axis.

All draws come from one seeded stream (``lab.seed`` or the episode's operator seed), in the
order the placements happen, so a rerun places alike.
"""

from __future__ import annotations

import numpy as np

from s2r_cli.config import LabConfig
from s2r_cli.geometry.arrays import F64

#: Attempts to draw a placement error inside the bound before falling back to scaling.
_MAX_DRAWS = 1000


def draw_placement_error(rng: np.random.Generator, std_m: float, max_m: float) -> F64:
    """A horizontal ``(dx, dy)`` error: isotropic Gaussian (``std_m`` per axis) truncated to the
    disc of radius ``max_m`` (the paper's Cartesian-pointer bound, ~3.4 cm)."""
    if std_m <= 0:
        return np.zeros(2)
    for _ in range(_MAX_DRAWS):
        e = rng.normal(0.0, std_m, size=2)
        if max_m <= 0 or float(np.linalg.norm(e)) <= max_m:
            return e
    return e * (max_m / float(np.linalg.norm(e)))


class LabOperator:
    """The operator's hands: every error it makes, drawn from one seeded stream."""

    def __init__(self, cfg: LabConfig, seed: int | None = None) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed if seed is None else seed)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def placement_error(self) -> F64:
        """Put down under the pointer at pointing height (quick, the paper's operator)."""
        return draw_placement_error(
            self.rng, self.cfg.placement_error_std_m, self.cfg.placement_error_max_m
        )

    def centring_error(self) -> F64:
        """Centred between the lowered fingertips (careful, by eye)."""
        return draw_placement_error(
            self.rng, self.cfg.centring_error_std_m, self.cfg.placement_error_max_m
        )

    def correction_move(self, correction_xy_m: F64) -> F64:
        """How far the cube really moves when the operator is told to move it by
        ``correction_xy_m``."""
        c = np.asarray(correction_xy_m, dtype=np.float64)[:2]
        scale = 1.0 + (
            self.rng.normal(0.0, self.cfg.correction_scale_error)
            if self.cfg.correction_scale_error > 0
            else 0.0
        )
        fresh = draw_placement_error(self.rng, self.cfg.correction_error_std_m, 0.0)
        return np.asarray(c * scale + fresh, dtype=np.float64)
