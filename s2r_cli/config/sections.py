"""The typed sections of a run's configuration and :class:`Config`, the whole of it.

Every model forbids unknown keys and is frozen; its validator reports the combinations it
cannot work with through :mod:`s2r_cli.config.checks`.
"""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from s2r_cli.config import checks
from s2r_cli.config.calibrate import CalibrateConfig
from s2r_cli.config.perception import PerceptionConfig
from s2r_cli.config.randomize import RandomizeConfig

Vec3 = tuple[float, float, float]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class RobotConfig(_Section):
    """The FR3 and its hand. Joint limits are the franka_description values in ``kinematics``."""

    tcp_offset_m: float = Field(0.1034, gt=0, description="hand TCP along flange z")
    tcp_yaw_rad: float = -math.pi / 4
    ready_q_rad: tuple[float, float, float, float, float, float, float] = (
        0.0,
        -math.pi / 4,
        0.0,
        -3 * math.pi / 4,
        0.0,
        math.pi / 2,
        math.pi / 4,
    )
    gripper_open_width_m: float = Field(0.08, ge=0, le=0.08)
    gripper_closed_width_m: float = Field(0.0, ge=0, le=0.08)
    gripper_force_n: float = Field(20.0, gt=0)
    gripper_speed_m_s: float = Field(0.1, gt=0)

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.robot_problems(self))
        return self


class ExecutorConfig(_Section):
    """How targets become motion (paper Sec. III-B)."""

    kind: Literal["joint", "cartesian"] = "joint"
    max_step_m: float = Field(0.01, gt=0, le=0.05, description="Cartesian interpolation step")
    max_step_rad: float = Field(0.1, gt=0, le=0.5)
    dynamics_factor: float = Field(0.3, gt=0, le=1.0, description="speed/acceleration scale")


class SafetyConfig(_Section):
    """The envelope checked for a whole episode before anything moves."""

    workspace_min_m: Vec3 = (0.15, -0.45, 0.0)
    workspace_max_m: Vec3 = (0.75, 0.45, 0.70)
    min_height_above_table_m: float = Field(0.012, ge=0)
    max_step_per_action_m: float = Field(0.05, gt=0)
    max_rotation_per_action_rad: float = Field(0.35, gt=0)
    max_speed_m_s: float = Field(1.0, gt=0)
    joint_margin_rad: float = Field(0.02, ge=0)
    clip_policy_targets: bool = Field(
        False,
        description="evaluate: project a policy chunk's targets into the workspace box and "
        "above the minimum table height instead of refusing the chunk (as SERL and DROID deploy "
        "learned policies); steps, rotations, speed, joints and reach are still refused",
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.safety_problems(self))
        return self


class CubeConfig(_Section):
    name: str
    rgba: tuple[float, float, float, float]


class SceneConfig(_Section):
    """Table, cubes: the geometry both worlds share. World origin = robot base on the table top
    (z = 0). Their physics is per world: ``sim.physics`` (PyBullet, what ``s2r identify`` fits)
    and ``lab.physics`` (MuJoCo, the stand-in for reality, never fitted)."""

    table_x_m: tuple[float, float] = (-0.2, 1.0)
    table_y_m: tuple[float, float] = (-0.7, 0.7)
    cube_size_m: float = Field(0.05, gt=0)
    cubes: tuple[CubeConfig, ...] = (
        CubeConfig(name="red", rgba=(0.85, 0.1, 0.1, 1.0)),
        CubeConfig(name="blue", rgba=(0.1, 0.2, 0.85, 1.0)),
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.scene_problems(self))
        return self


class CameraConfig(_Section):
    """The fixed RGB camera (base frame). The paper used 1000x1000."""

    name: str = "front"
    eye_m: Vec3 = (1.25, 0.0, 0.65)
    target_m: Vec3 = (0.45, 0.0, 0.0)
    up: Vec3 = (0.0, 0.0, 1.0)
    fov_deg: float = Field(50.0, gt=5, lt=170)
    width: int = Field(256, ge=16, le=4096)
    height: int = Field(256, ge=16, le=4096)

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.camera_problems(self))
        return self


class TasksConfig(_Section):
    """Sampling regions and the success rule of the push tasks ("left" is +y)."""

    region_x_m: tuple[float, float] = (0.40, 0.60)
    region_y_m: tuple[float, float] = (-0.20, 0.20)
    push_distance_m: float = Field(0.12, gt=0, description="commanded cube displacement")
    success_distance_m: float = Field(0.06, gt=0, description="min displacement the commanded way")
    max_lateral_drift_m: float = Field(0.05, gt=0)
    other_cube_max_motion_m: float = Field(0.01, gt=0)
    min_clearance_m: float = Field(0.10, gt=0, description="other cube to the push corridor")

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.tasks_problems(self))
        return self


class ExpertConfig(_Section):
    """The scripted expert: m chunks of k actions, and its key heights."""

    m_chunks: int = Field(8, ge=1)
    k_actions: int = Field(8, ge=1)
    approach_z_m: float = Field(0.12, gt=0)
    push_z_m: float = Field(0.025, gt=0)
    retract_z_m: float = Field(0.15, gt=0)
    standoff_m: float = Field(
        0.09, gt=0, description="TCP behind the cube centre before pushing (open fingers clear it)"
    )
    max_attempts: int = Field(20, ge=1, description="resamples per episode until sim success")

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.expert_problems(self))
        return self


class SimPhysicsConfig(_Section):
    """The PyBullet world's contact physics: what ``s2r identify`` fits.

    Bullet combines a contact pair's coefficients by multiplying them: cube-table sliding
    friction is ``cube_lateral_friction * table_lateral_friction`` (0.25 with the defaults),
    cube-finger ``cube_lateral_friction * finger_lateral_friction``. Spinning friction resists
    the cube's rotation about the contact normal (m, a torsional lever arm), rolling friction its
    rolling. ``contact_stiffness_n_m`` / ``contact_damping``: ``None`` = Bullet's rigid contact;
    set both for a soft contact. ``cube_*_damping``: Bullet's velocity damping of the cube
    body; ``None`` leaves Bullet's own default.
    """

    cube_lateral_friction: float = Field(0.5, ge=0, le=5)
    cube_spinning_friction: float = Field(0.0, ge=0, le=1)
    cube_rolling_friction: float = Field(0.0, ge=0, le=1)
    cube_restitution: float = Field(0.0, ge=0, le=1)
    cube_mass_kg: float = Field(0.1, gt=0, le=10)
    cube_linear_damping: float | None = Field(None, ge=0, le=10)
    cube_angular_damping: float | None = Field(None, ge=0, le=10)
    table_lateral_friction: float = Field(0.5, ge=0, le=5)
    finger_lateral_friction: float = Field(1.0, ge=0, le=5, description="the Panda URDF's value")
    contact_stiffness_n_m: float | None = Field(None, gt=0)
    contact_damping: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if (self.contact_stiffness_n_m is None) != (self.contact_damping is None):
            checks.raise_problems(
                [
                    "sim.physics.contact_stiffness_n_m and sim.physics.contact_damping: "
                    "expected both set (a soft contact) or both null (rigid)"
                ]
            )
        return self


class LabPhysicsConfig(_Section):
    """The lab's MuJoCo physics: the stand-in for the real cell, which identification never
    writes. Friction is MuJoCo's triple (sliding, torsional m, rolling m); MuJoCo combines a
    pair by taking the larger coefficient, so cube-table sliding friction is 0.5 with the
    defaults (PyBullet's product of the same numbers is 0.25)."""

    cube_friction: tuple[float, float, float] = (0.5, 0.005, 0.0001)
    table_friction: tuple[float, float, float] = (0.5, 0.005, 0.0001)
    cube_mass_kg: float = Field(0.1, gt=0, le=10)

    @model_validator(mode="after")
    def _check(self) -> Self:
        bad = [
            f"lab.physics.{key}={value!r}: expected (sliding, torsional, rolling), each >= 0"
            for key in ("cube_friction", "table_friction")
            if min(value := getattr(self, key)) < 0 or not all(math.isfinite(v) for v in value)
        ]
        checks.raise_problems(bad)
        return self


class SimConfig(_Section):
    """PyBullet physics and control."""

    time_step_s: float = Field(1.0 / 240.0, gt=0)
    control_rate_hz: float = Field(100.0, gt=0)
    solver_iterations: int = Field(50, ge=1)
    physics: SimPhysicsConfig = SimPhysicsConfig()

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.sim_problems(self))
        return self


class LabConfig(_Section):
    """The embedded lab (franky-sim / MuJoCo) and its operator."""

    host: str = "127.0.0.1"
    placement_error_std_m: float = Field(0.012, ge=0, description="per-axis operator error")
    placement_error_max_m: float = Field(0.034, ge=0, description="paper's bound")
    pointing_height_m: float = Field(0.08, gt=0)
    # the operator's hands (s2r_cli.backends.lab.operator): centring a cube between the lowered
    # fingertips (camera calibration), and following the guide's told correction
    centring_error_std_m: float = Field(0.0015, ge=0, description="per-axis, centred by eye")
    correction_error_std_m: float = Field(
        0.0015, ge=0, description="per-axis fresh error of a move by a told correction"
    )
    correction_scale_error: float = Field(
        0.1, ge=0, description="relative over/undershoot of a told correction (std)"
    )
    seed: int = 0
    clock: Literal["wall", "lockstep"] = Field(
        "wall",
        description="wall: the lab runs in real time, as a real cell; lockstep: it steps one 1 ms "
        "tick per libfranka exchange on its own simulated clock (repeatable, load-proof, faster "
        "than real time when the CPU has room)",
    )
    # the real-time bound of the lab's 1 kHz loop (s2r_cli.backends.realtime.RealtimeBound)
    realtime_min_sim_wall: float = Field(
        0.5, gt=0, le=1, description="sim/wall over a window below this aborts a motion"
    )
    realtime_window_ms: int = Field(500, ge=10, description="sliding window of the ratio")
    max_missed_commands: int = Field(
        20, ge=1, description="consecutive 1 ms cycles without a client command"
    )
    realtime_retries: int = Field(
        2,
        ge=0,
        description="an episode aborted for real time is redone at once this many times "
        "(same scene, same operator draw) before it is left to --resume; lab.clock=wall only",
    )
    physics: LabPhysicsConfig = LabPhysicsConfig()


class RecordingConfig(_Section):
    state_rate_hz: float = Field(100.0, ge=100.0)
    image_every_action: bool = True


class MetricsConfig(_Section):
    spacing_m: float = Field(0.002, gt=0, description="arc-length resampling step")
    contact_z_m: float = Field(
        0.05, allow_inf_nan=False, description="z threshold: reaching above, contact below"
    )
    confidence: float = Field(
        0.95,
        gt=0,
        lt=1,
        description="of every interval a report gives (gap-report's t and Wilson intervals, "
        "rank-agreement's bootstrap)",
    )


class ExportConfig(_Section):
    """How sources become LeRobot frames."""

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
    image_storage: Literal["video", "images"] = Field(
        default="video",
        description="how camera frames are stored: video (AV1-encoded MP4, LeRobot's default, "
        "small) or images (PNG frames inside the parquet files, LeRobot's use_videos=False: "
        "larger, no decoding when training)",
    )
    vcodec: str = Field(
        default="libsvtav1", description="LeRobot video codec (libsvtav1 is its default)"
    )
    image_writer_threads: int = Field(
        default=4,
        ge=0,
        description="LeRobot's asynchronous PNG writer threads (0 = write in add_frame)",
    )


class Config(_Section):
    """The whole configuration of a run; saved in every manifest, session and bag."""

    robot: RobotConfig = RobotConfig()
    executor: ExecutorConfig = ExecutorConfig()
    safety: SafetyConfig = SafetyConfig()
    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    tasks: TasksConfig = TasksConfig()
    expert: ExpertConfig = ExpertConfig()
    sim: SimConfig = SimConfig()
    lab: LabConfig = LabConfig()
    recording: RecordingConfig = RecordingConfig()
    metrics: MetricsConfig = MetricsConfig()
    export: ExportConfig = ExportConfig()
    perception: PerceptionConfig = PerceptionConfig()
    calibrate: CalibrateConfig = CalibrateConfig()
    randomize: RandomizeConfig = RandomizeConfig()

    @model_validator(mode="after")
    def _check(self) -> Self:
        checks.raise_problems(checks.config_problems(self))
        return self


#: The top-level keys of a configuration, one ``configs/<section>.yaml`` each.
SECTIONS: tuple[str, ...] = tuple(Config.model_fields)
