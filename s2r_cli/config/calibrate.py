"""The ``calibrate`` section: the pointer guide's placement tolerance and the camera
calibration's pointing geometry (``s2r calibrate``; docs/ARCHITECTURE.md, "Camera calibration"
and "Guided placement")."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

#: what ``fr3`` lacks without a camera calibration, said once by every refusal of something
#: that reads object poses there (``--objects camera``, a pose-reading policy, identification)
NO_CAMERA_CALIBRATION = (
    "fr3 has no camera calibration (perception.table_plane): run `s2r calibrate "
    "--table-plane --backend fr3 --out camera.yaml` and pass --config camera.yaml"
)


class CalibrateConfig(BaseModel):
    """How the pointer guide places and checks the objects."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    placement_tolerance_m: float = Field(
        0.005,
        gt=0,
        description="guided placement: a cube the camera measures within this of its target "
        "is in place",
    )
    max_guide_rounds: int = Field(
        6,
        ge=0,
        description="guided placement: corrections asked of the operator before the placement "
        "is taken as it is (0: no guidance; fr3: the operator may accept it sooner)",
    )
    centring_clearance_m: float = Field(
        0.01,
        gt=0,
        description="camera calibration: the pointer's fingertips this far above the cube's "
        "top, so that the operator centres the cube between them",
    )
    park_back_m: float = Field(
        0.15,
        ge=0,
        description="camera calibration: the pointer retracts this far towards the robot, "
        "out of the camera's view of the cube, before the frame",
    )
    park_z_m: float = Field(
        0.30, gt=0, description="camera calibration: ... and up to this height (TCP z)"
    )
    ransac_threshold_m: float = Field(
        0.01,
        gt=0,
        description="camera calibration: a point farther than this from the robust fit is an "
        "outlier (a misdetection, a cube knocked off); the placements' own noise stays in",
    )
