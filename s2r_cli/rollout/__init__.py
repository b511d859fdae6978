"""Rollouts on a robot backend: the entry points of ``s2r replay`` and ``s2r calibrate``
(an expert's scene, or the camera's table plane).

The CLI imports only what is listed here (``tests/test_architecture.py``); the episode path
behind them (``runner``, ``episode``, the pointer guide) is the engine's own.
"""

from s2r_cli.rollout.calibrate_episode import (
    CalibrateRequest,
    CalibrateResult,
    ObjectPlacement,
    calibrate_episode,
)
from s2r_cli.rollout.camera_calibration import (
    CalibrationPoint,
    CameraCalibrationRequest,
    CameraCalibrationResult,
    calibrate_camera,
)
from s2r_cli.rollout.replay import (
    PlannedEpisode,
    ReplayRequest,
    ReplayResult,
    replay_session,
)

__all__ = [
    "CalibrateRequest",
    "CalibrateResult",
    "CalibrationPoint",
    "CameraCalibrationRequest",
    "CameraCalibrationResult",
    "ObjectPlacement",
    "PlannedEpisode",
    "ReplayRequest",
    "ReplayResult",
    "calibrate_camera",
    "calibrate_episode",
    "replay_session",
]
