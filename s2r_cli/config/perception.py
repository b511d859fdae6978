"""The ``perception`` section: how cubes are found in a camera frame, and the calibrated
table-plane model of the camera (``s2r_cli.perception``; docs/ARCHITECTURE.md, "Perception")."""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from s2r_cli.config import checks

Row3 = tuple[float, float, float]


class TablePlaneConfig(BaseModel):
    """A calibrated table-plane model (``s2r calibrate --table-plane`` writes it): the homography
    from pixels ``(u, v)`` (pixel centres at ``i + 0.5``) to base-frame ``(x, y)`` metres on
    the plane ``z = z_m``, valid for ``width x height`` images."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    H_px_to_table: tuple[Row3, Row3, Row3]
    z_m: float = Field(allow_inf_nan=False)
    width: int = Field(ge=1)
    height: int = Field(ge=1)

    @model_validator(mode="after")
    def _check(self) -> Self:
        flat = [v for row in self.H_px_to_table for v in row]
        if not all(math.isfinite(v) for v in flat):
            checks.raise_problems(["perception.table_plane.H_px_to_table: expected finite numbers"])
        return self


class PerceptionConfig(BaseModel):
    """Cube segmentation by colour (HSV, from each cube's ``scene.cubes[i].rgba``), the
    visibility below which a cube is reported missing, and the camera's calibrated model."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @model_validator(mode="after")
    def _check(self) -> Self:
        bad = [
            f"perception.{key}={value!r}: expected (low, high) with low < high"
            for key in ("search_x_m", "search_y_m")
            if not (value := getattr(self, key))[0] < value[1]
        ]
        checks.raise_problems(bad)
        return self

    feature: Literal["blob", "top_face"] = Field(
        "blob",
        description="what marks a cube's (x, y): blob, the centroid of all its visible pixels, "
        "which is its centre's image (table plane at the cube-centre height); top_face, the "
        "centroid of its brighter top face (table plane at the cube-top height)",
    )
    hue_tolerance_deg: float = Field(
        20.0, gt=0, le=90, description="a pixel's hue within this of the cube colour's hue"
    )
    min_saturation: float = Field(
        0.5, ge=0, le=1, description="HSV saturation (0-1) below which a pixel is not a cube's"
    )
    min_value: float = Field(
        0.08, ge=0, le=1, description="HSV value (0-1) below which a pixel is too dark to judge"
    )
    min_visible_fraction: float = Field(
        0.5,
        ge=0,
        le=1,
        description="detected top-face area / an unoccluded top face's at that place: below it "
        "the cube is reported missing, not guessed",
    )
    occlusion_fit_below: float = Field(
        0.97,
        ge=0,
        le=1,
        description="a cube less visible than this (and not missing) has its (x, y) from its "
        "silhouette fitted to the pixels the occluder leaves, not its blob's centroid; 0: never",
    )
    search_x_m: tuple[float, float] = Field(
        (-0.2, 1.0), description="cubes are looked for where they can be: the table (base x)"
    )
    search_y_m: tuple[float, float] = Field((-0.7, 0.7), description="and base y")
    table_plane: TablePlaneConfig | None = Field(
        None,
        description="the calibrated camera (s2r calibrate --table-plane); None: on sim and lab the "
        "model follows from the configured camera, on fr3 it is required",
    )
