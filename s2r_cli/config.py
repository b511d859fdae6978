"""Typed configuration: defaults in code, ``configs/*.yaml``, ``--config FILE``, ``--set key=value``.

Precedence, lowest first: the defaults of these models; the YAML files of the repository's
``configs/`` folder (one file per section, e.g. ``configs/executor.yaml``, when run from a
checkout); a ``--config FILE`` holding any sections; ``--set dotted.key=value`` overrides.
Every model forbids unknown keys, and the error lists the valid ones. Combinations that cannot
work (a gripper closing wider than it opens, an empty workspace box, an expert episode too short
for its segments, ...) are rejected here too, by the models' validators: every problem found is
reported at once, in one line naming the keys, their values and what is expected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, Self

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from s2r_cli.errors import ConfigError, choices

Vec3 = tuple[float, float, float]

#: The repository's configuration folder (present in a source checkout / editable install).
REPO_CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

#: The cube colours the tasks name (``push_<direction>_<colour>``; ``s2r_cli.tasks.COLORS``).
TASK_COLORS: tuple[str, ...] = ("red", "blue")
#: The scripted expert's segments, one action each at least (``s2r_cli.experts.scripted.SCHEDULE``).
EXPERT_SEGMENTS: tuple[str, ...] = ("reach", "descend", "close", "push", "retract")


def _raise_problems(problems: Sequence[str]) -> None:
    """One ``ValueError`` for every problem of a model (rendered by :func:`_describe`)."""
    if problems:
        raise ValueError("; ".join(problems))


def _interval_problem(key: str, lo_hi: tuple[float, float]) -> str | None:
    lo, hi = lo_hi
    return None if lo < hi else f"{key}={lo_hi!r}: expected (min, max) with min < max"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class RobotConfig(_Section):
    """The FR3 and its hand. Joint limits are the franka_description values in ``kinematics``."""

    tcp_offset_m: float = Field(0.1034, gt=0, description="hand TCP along flange z")
    tcp_yaw_rad: float = -math.pi / 4
    ready_q_rad: tuple[float, float, float, float, float, float, float] = (
        0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4,
    )  # fmt: skip
    gripper_open_width_m: float = Field(0.08, ge=0, le=0.08)
    gripper_closed_width_m: float = Field(0.0, ge=0, le=0.08)
    gripper_force_n: float = Field(20.0, gt=0)
    gripper_speed_m_s: float = Field(0.1, gt=0)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not self.gripper_closed_width_m < self.gripper_open_width_m:
            _raise_problems(
                [
                    f"robot.gripper_closed_width_m={self.gripper_closed_width_m!r}: expected "
                    f"below robot.gripper_open_width_m={self.gripper_open_width_m!r}"
                ]
            )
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

    @model_validator(mode="after")
    def _check(self) -> Self:
        lo, hi = self.workspace_min_m, self.workspace_max_m
        problems = []
        bad = [f"{a}: {lo[i]!r} >= {hi[i]!r}" for i, a in enumerate("xyz") if not lo[i] < hi[i]]
        if bad:
            problems.append(
                f"safety.workspace_min_m={lo!r}, safety.workspace_max_m={hi!r}: expected min < "
                f"max on every axis ({', '.join(bad)})"
            )
        if not self.min_height_above_table_m < hi[2]:
            problems.append(
                f"safety.min_height_above_table_m={self.min_height_above_table_m!r}: expected "
                f"below the workspace top safety.workspace_max_m z={hi[2]!r}"
            )
        _raise_problems(problems)
        return self


class CubeConfig(_Section):
    name: str
    rgba: tuple[float, float, float, float]


class SceneConfig(_Section):
    """Table, cubes. World origin = robot base on the table top (z = 0)."""

    table_x_m: tuple[float, float] = (-0.2, 1.0)
    table_y_m: tuple[float, float] = (-0.7, 0.7)
    table_friction: float = Field(0.5, gt=0)
    cube_size_m: float = Field(0.05, gt=0)
    cube_mass_kg: float = Field(0.1, gt=0)
    cube_friction: float = Field(0.5, gt=0)
    cubes: tuple[CubeConfig, ...] = (
        CubeConfig(name="red", rgba=(0.85, 0.1, 0.1, 1.0)),
        CubeConfig(name="blue", rgba=(0.1, 0.2, 0.85, 1.0)),
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        problems = []
        for key, axis in (("table_x_m", "x"), ("table_y_m", "y")):
            lo, hi = getattr(self, key)
            if not lo < 0.0 < hi:
                problems.append(
                    f"scene.{key}={(lo, hi)!r}: expected (min, max) with min < 0 < max (the "
                    f"table extends on both sides of the robot base at {axis} = 0)"
                )
        names = [c.name for c in self.cubes]
        if sorted(names) != sorted(TASK_COLORS):
            problems.append(
                f"scene.cubes: names {names!r}: expected one cube per task colour, "
                f"{choices(TASK_COLORS).replace(' or ', ' and ')} (the tasks push those)"
            )
        for c in self.cubes:
            if not all(0.0 <= v <= 1.0 for v in c.rgba):
                problems.append(
                    f"scene.cubes {c.name!r} rgba={c.rgba!r}: expected values in [0, 1]"
                )
        _raise_problems(problems)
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
        view = [t - e for e, t in zip(self.eye_m, self.target_m, strict=True)]
        up = self.up
        cross = (
            view[1] * up[2] - view[2] * up[1],
            view[2] * up[0] - view[0] * up[2],
            view[0] * up[1] - view[1] * up[0],
        )
        problems = []
        if math.hypot(*view) < 1e-9:
            problems.append(
                f"camera.eye_m={self.eye_m!r}: expected away from camera.target_m (the same point)"
            )
        elif math.hypot(*cross) <= 1e-9 * math.hypot(*view) * math.hypot(*up):
            problems.append(
                f"camera.up={up!r}: expected a non-zero direction not parallel to the view "
                f"camera.target_m - camera.eye_m = {tuple(round(v, 6) for v in view)!r}"
            )
        _raise_problems(problems)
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
        problems = [
            p
            for p in (
                _interval_problem("tasks.region_x_m", self.region_x_m),
                _interval_problem("tasks.region_y_m", self.region_y_m),
            )
            if p
        ]
        y0, y1 = self.region_y_m
        if not problems and not y1 - y0 > self.push_distance_m:
            problems.append(
                f"tasks.region_y_m={self.region_y_m!r} is {y1 - y0:.4g} m wide: expected wider "
                f"than tasks.push_distance_m={self.push_distance_m!r} (a pushed cube ends inside "
                "the region)"
            )
        if not self.success_distance_m <= self.push_distance_m:
            problems.append(
                f"tasks.success_distance_m={self.success_distance_m!r}: expected at most "
                f"tasks.push_distance_m={self.push_distance_m!r} (the commanded push)"
            )
        _raise_problems(problems)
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
        n = self.m_chunks * self.k_actions
        if n < len(EXPERT_SEGMENTS):
            _raise_problems(
                [
                    f"expert.m_chunks={self.m_chunks} x expert.k_actions={self.k_actions} = {n} "
                    f"actions: expected at least {len(EXPERT_SEGMENTS)} (one per segment: "
                    f"{', '.join(EXPERT_SEGMENTS)})"
                ]
            )
        return self


class SimConfig(_Section):
    """PyBullet physics and control."""

    time_step_s: float = Field(1.0 / 240.0, gt=0)
    control_rate_hz: float = Field(100.0, gt=0)
    solver_iterations: int = Field(50, ge=1)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not self.control_rate_hz * self.time_step_s <= 1.0:
            _raise_problems(
                [
                    f"sim.control_rate_hz={self.control_rate_hz!r}: expected at most 1 / "
                    f"sim.time_step_s = {1.0 / self.time_step_s:.6g} Hz (one physics step per "
                    "control tick at least)"
                ]
            )
        return self


class LabConfig(_Section):
    """The embedded lab (franky-sim / MuJoCo) and its operator."""

    host: str = "127.0.0.1"
    placement_error_std_m: float = Field(0.012, ge=0, description="per-axis operator error")
    placement_error_max_m: float = Field(0.034, ge=0, description="paper's bound")
    pointing_height_m: float = Field(0.08, gt=0)
    seed: int = 0
    # the real-time bound of the lab's 1 kHz loop (s2r_cli.backends.realtime.RealtimeBound)
    realtime_min_sim_wall: float = Field(
        0.5, gt=0, le=1, description="sim/wall over a window below this aborts a motion"
    )
    realtime_window_ms: int = Field(500, ge=10, description="sliding window of the ratio")
    max_missed_commands: int = Field(
        20, ge=1, description="consecutive 1 ms cycles without a client command"
    )


class RecordingConfig(_Section):
    state_rate_hz: float = Field(100.0, ge=100.0)
    image_every_action: bool = True


class MetricsConfig(_Section):
    spacing_m: float = Field(0.002, gt=0, description="arc-length resampling step")
    contact_z_m: float = Field(0.05, description="z threshold: reaching above, contact below")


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

    @model_validator(mode="after")
    def _check(self) -> Self:
        """Combinations across sections (each section has checked its own keys)."""
        problems = []
        tasks, scene, safety, expert = self.tasks, self.scene, self.safety, self.expert
        for axis, region, table in (
            ("x", tasks.region_x_m, scene.table_x_m),
            ("y", tasks.region_y_m, scene.table_y_m),
        ):
            if not (table[0] <= region[0] and region[1] <= table[1]):
                problems.append(
                    f"tasks.region_{axis}_m={region!r}: expected inside the table "
                    f"scene.table_{axis}_m={table!r}"
                )
        for axis, i, region in (("x", 0, tasks.region_x_m), ("y", 1, tasks.region_y_m)):
            lo, hi = safety.workspace_min_m[i], safety.workspace_max_m[i]
            if not (lo <= region[0] and region[1] <= hi):
                problems.append(
                    f"tasks.region_{axis}_m={region!r}: expected inside the workspace "
                    f"safety.workspace_min_m/max_m {axis} = {(lo, hi)!r}"
                )
        if not expert.push_z_m < scene.cube_size_m:
            problems.append(
                f"expert.push_z_m={expert.push_z_m!r}: expected below the cube top "
                f"scene.cube_size_m={scene.cube_size_m!r} (the fingers would pass over the cube)"
            )
        z_lo = max(safety.workspace_min_m[2], safety.min_height_above_table_m)
        z_hi = safety.workspace_max_m[2]
        for key in ("push_z_m", "approach_z_m", "retract_z_m"):
            z = getattr(expert, key)
            if not z_lo <= z <= z_hi:
                problems.append(
                    f"expert.{key}={z!r}: expected within the safety envelope's heights "
                    f"[{z_lo!r}, {z_hi!r}] m (safety.workspace_min_m/max_m z, "
                    "safety.min_height_above_table_m)"
                )
        _raise_problems(problems)
        return self


SECTIONS: tuple[str, ...] = tuple(Config.model_fields)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(
            f"--set {item!r}: expected dotted.key=value, e.g. executor.max_step_m=0.005"
        )
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(
            f"--set {item!r}: expected section.key=value with section one of {choices(SECTIONS)}"
        )
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return parts, value


def _check_keys(data: dict[str, Any], model: type[BaseModel], where: str, prefix: str = "") -> None:
    """Reject unknown keys with the valid ones listed (before pydantic, for a better message)."""
    for key, value in data.items():
        fields = model.model_fields
        if key not in fields:
            raise ConfigError(
                f"{where}: unknown key {prefix + key!r}; valid keys: {choices(fields)}"
            )
        ann = fields[key].annotation
        if isinstance(value, dict) and isinstance(ann, type) and issubclass(ann, BaseModel):
            _check_keys(value, ann, where, f"{prefix}{key}.")


def load_config(
    config_file: Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    config_dir: Path | None = REPO_CONFIG_DIR,
) -> Config:
    """Build the validated :class:`Config` (see the module docstring for the precedence)."""
    data: dict[str, Any] = {}
    if config_dir is not None and config_dir.is_dir():
        for section in SECTIONS:
            path = config_dir / f"{section}.yaml"
            if path.exists():
                data = _merge(data, {section: _read_yaml(path)})
                _check_keys(data, Config, str(path))
    if config_file is not None:
        file_data = _read_yaml(Path(config_file))
        _check_keys(file_data, Config, str(config_file))
        data = _merge(data, file_data)
    for item in overrides:
        parts, value = _parse_override(item)
        nested: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            nested = {part: nested}
        _check_keys(nested, Config, f"--set {item}")
        data = _merge(data, nested)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc)) from None


def config_from_dict(data: dict[str, Any], where: str) -> Config:
    """Rebuild a saved config (manifest, session); errors name ``where``."""
    try:
        _check_keys(data, Config, where)
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{where}: {_describe(exc, with_input=False)}") from None


def _describe(exc: ValidationError, with_input: bool = True) -> str:
    """Every error of ``exc`` in one line: a value's own error names its key (and the value);
    the models' combination checks name their keys themselves."""
    parts = []
    for err in exc.errors():
        if err["type"] == "value_error" and "error" in err.get("ctx", {}):
            parts.append(str(err["ctx"]["error"]))
            continue
        text = f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}"
        if with_input:
            text += f" (got {err.get('input')!r})"
        parts.append(text)
    return "config: " + "; ".join(" ".join(p.split()) for p in parts)


def dump_section_yaml(config: Config, section: str) -> str:
    """YAML text of one section (used to write ``configs/*.yaml`` and in docs)."""
    return yaml.safe_dump(config.model_dump(mode="json")[section], sort_keys=False)
