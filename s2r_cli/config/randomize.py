"""The ``randomize`` section: the ranges ``s2r generate-experts --randomize physics,visual``
draws from, once per episode (docs/ARCHITECTURE.md, "Domain randomization")."""

from __future__ import annotations

from typing import Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from s2r_cli.config import checks

Range = tuple[float, float]


class RandomizeConfig(BaseModel):
    """Uniform ranges (``(low, high)``) and jitter bounds of the sim's domain randomization.

    ``physics``: the cube's mass and the cube's and table's sliding friction (Bullet multiplies
    the pair's coefficients). ``visual``: the light's direction (a jitter of the TinyRenderer's
    default, in degrees) and intensity (a factor on its diffuse light), the table's and each
    cube's colour (each RGB channel moved by up to ``colour_jitter``), the camera's eye and
    target (each axis by up to ``camera_position_jitter_m``, so the view turns by about
    ``camera_position_jitter_m / distance``), and Gaussian pixel noise (8-bit levels)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    cube_mass_kg: Range = (0.07, 0.14)
    cube_lateral_friction: Range = (0.35, 0.7)
    table_lateral_friction: Range = (0.35, 0.7)
    light_direction_jitter_deg: float = Field(30.0, ge=0, le=90)
    light_intensity: Range = (0.7, 1.3)
    colour_jitter: float = Field(0.08, ge=0, le=0.5)
    camera_position_jitter_m: float = Field(0.02, ge=0, le=0.2)
    image_noise_std: float = Field(3.0, ge=0, le=50)

    @model_validator(mode="after")
    def _check(self) -> Self:
        ranges = ("cube_mass_kg", "cube_lateral_friction", "table_lateral_friction")
        bad = [
            f"randomize.{key}={value!r}: expected (low, high) with 0 < low <= high"
            for key in (*ranges, "light_intensity")
            if not (0 < (value := getattr(self, key))[0] <= value[1])
        ]
        checks.raise_problems(bad)
        return self
