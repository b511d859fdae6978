"""``s2r calibrate``: one expert episode's scene set with the robot as a Cartesian pointer.

The backend is opened, the arm lifted clear, the gripper opened, every object of the episode
placed with the pointer guide (:func:`s2r_cli.rollout.calibrate.calibrate_scene`) and the arm
brought to the expert's initial joints (:meth:`EpisodeRunner.prepare`); then the backend is
closed. Nothing is recorded: this is the guide on its own, to try a cell before a replay.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from s2r_cli.backends.factory import BACKENDS, BackendOptions, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import RequestError, choices
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.rollout.calibrate import CalibrationResult, ObjectPlacement
from s2r_cli.rollout.camera_world import object_source, with_objects
from s2r_cli.rollout.runner import EpisodeRunner

__all__ = ["CalibrateRequest", "CalibrateResult", "ObjectPlacement", "calibrate_episode"]


@dataclass(frozen=True)
class CalibrateRequest:
    """What ``s2r calibrate`` is asked (one field per CLI option, named as it): the scene of
    ``episode`` of the expert set ``experts``, on ``backend``; ``objects``: where the object
    poses come from (``camera``: every placement guided by the camera; see
    :func:`~s2r_cli.rollout.camera_world.object_source`)."""

    experts: Path | None
    episode: int | None
    backend: str = "lab"
    config: Config = field(default_factory=Config)
    robot_ip: str | None = None
    camera: str | None = None
    objects: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise RequestError(f"{{backend}} {self.backend!r}: expected {choices(BACKENDS)}")
        if self.experts is None or self.episode is None:
            raise RequestError(
                "{experts} DIR and {episode} ID: the scene to set (or {table_plane} to "
                "calibrate the camera)"
            )
        object.__setattr__(self, "experts", Path(self.experts))
        object_source(self.backend, self.objects, self.config)

    @property
    def source(self) -> str | None:
        """Where the object poses come from (:func:`object_source`)."""
        return object_source(self.backend, self.objects, self.config)


@dataclass(frozen=True)
class CalibrateResult:
    """The episode's ``instruction`` and every object's placement (simulated and, where
    measured, true pose)."""

    episode: int | None
    instruction: str
    backend: str
    placements: tuple[ObjectPlacement, ...]

    @property
    def max_error_m(self) -> float | None:
        return CalibrationResult(self.placements).max_error_m


def calibrate_episode(
    request: CalibrateRequest, progress: ProgressFn = no_progress
) -> CalibrateResult:
    """Set the scene of ``request.episode`` with the pointer guide; every step of the guide is
    a :class:`Progress` message (stage ``"calibrate"``)."""
    assert request.experts is not None and request.episode is not None  # the request checks
    experts = load_expert_set(request.experts)
    if request.episode not in experts.episode_ids:
        ids = experts.episode_ids
        raise RequestError(
            f"{{episode}} {request.episode}: not in the expert set (it holds {len(ids)} "
            f"episodes, ids {ids[0] if ids else None}..{ids[-1] if ids else None})"
        )
    ep = experts.load(request.episode, with_images=False)
    progress(
        Progress(
            "calibrate",
            0,
            1,
            message=f"calibrating episode {request.episode} ({ep.instruction}) "
            f"on {request.backend}",
        )
    )
    backend = open_backend(
        request.backend, request.config, BackendOptions(request.robot_ip, request.camera)
    )
    backend = with_objects(backend, request.source, request.config)
    try:

        def say(message: str) -> None:
            progress(Progress("calibrate", 0, 1, message=message))

        setup = EpisodeRunner(backend, request.config, say).prepare(ep, guide=True)
    finally:
        backend.close()
    progress(Progress("calibrate", 1, 1, "placed"))
    return CalibrateResult(
        request.episode, ep.instruction, request.backend, setup.placements.placements
    )
