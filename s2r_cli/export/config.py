"""Settings of ``s2r export-lerobot``.

A pydantic model with the same conventions as the sections of :mod:`s2r_cli.config` (frozen,
unknown keys refused), so it can be added there as an ``export`` section and set with
``--set export.KEY=VALUE``.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ExportConfig(BaseModel):
    """How sources become LeRobot frames."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    fps: int | None = Field(
        default=None,
        ge=1,
        description="dataset fps; None = the action rate measured on the first exported episode "
        "(1 / median interval between action starts), rounded to an integer",
    )
    max_state_staleness_s: float = Field(
        default=0.05,
        gt=0,
        description="as-of bound for /joint_states, /tcp_pose, /gripper/width (>= 100 Hz)",
    )
    max_image_staleness_s: float = Field(
        default=0.25, gt=0, description="as-of bound for camera images at an action start"
    )
    camera_name: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9_]+$",
        description="feature observation.images.<name>; None = camera.name of the source's config",
    )
    vcodec: str = Field(
        default="libsvtav1", description="LeRobot video codec (libsvtav1 is its default)"
    )
    image_writer_threads: int = Field(
        default=4,
        ge=0,
        description="LeRobot's asynchronous PNG writer threads (0 = write in add_frame)",
    )
