"""Typed configuration of a run: the section models, their checks, and loading from YAML files
and ``--set`` overrides.

- :mod:`~s2r_cli.config.sections`: the pydantic models, one per section, and :class:`Config`;
- :mod:`~s2r_cli.config.perception`: the ``perception`` section (its own module: the size cap);
- :mod:`~s2r_cli.config.calibrate`: the ``calibrate`` section (the pointer guide's tolerance);
- :mod:`~s2r_cli.config.randomize`: the ``randomize`` section (generate-experts' ranges);
- :mod:`~s2r_cli.config.checks`: the combinations that cannot work, one line per problem;
- :mod:`~s2r_cli.config.loading`: ``configs/*.yaml``, ``--config FILE``, ``--set key=value``.
"""

from s2r_cli.config.calibrate import CalibrateConfig
from s2r_cli.config.checks import EXPERT_SEGMENTS, TASK_COLORS
from s2r_cli.config.loading import REPO_CONFIG_DIR, config_from_dict, load_config
from s2r_cli.config.perception import PerceptionConfig, TablePlaneConfig
from s2r_cli.config.randomize import RandomizeConfig
from s2r_cli.config.sections import (
    SECTIONS,
    CameraConfig,
    Config,
    CubeConfig,
    ExecutorConfig,
    ExpertConfig,
    ExportConfig,
    LabConfig,
    LabPhysicsConfig,
    MetricsConfig,
    RecordingConfig,
    RobotConfig,
    SafetyConfig,
    SceneConfig,
    SimConfig,
    SimPhysicsConfig,
    TasksConfig,
    Vec3,
)

__all__ = [
    "EXPERT_SEGMENTS",
    "REPO_CONFIG_DIR",
    "SECTIONS",
    "TASK_COLORS",
    "CalibrateConfig",
    "CameraConfig",
    "Config",
    "CubeConfig",
    "ExecutorConfig",
    "ExpertConfig",
    "ExportConfig",
    "LabConfig",
    "LabPhysicsConfig",
    "MetricsConfig",
    "PerceptionConfig",
    "RandomizeConfig",
    "RecordingConfig",
    "RobotConfig",
    "SafetyConfig",
    "SceneConfig",
    "SimConfig",
    "SimPhysicsConfig",
    "TablePlaneConfig",
    "TasksConfig",
    "Vec3",
    "config_from_dict",
    "load_config",
]
