"""The measured episodes identification works from: a real session paired with its expert set.

Each :class:`MeasuredEpisode` holds what the physics replay needs and nothing else: the measured
arm joints and gripper width at their recorded times, and the cubes' measured poses (the real
placements at the start, the trajectories to compare with). Times are seconds from the first
joint sample. Loading checks the pairing (expert set, task, targets) with the same checks as
``gap-report``, and leaves out, saying why, episodes that were aborted or not real time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2r_cli.config.calibrate import NO_CAMERA_CALIBRATION
from s2r_cli.errors import RequestError, SessionError
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.gap.paths import target_object
from s2r_cli.geometry.arrays import F64
from s2r_cli.progress import ProgressFn, no_progress
from s2r_cli.recorded.reader import read_session, recorded_episodes
from s2r_cli.recorded.rule import EpisodeRule


@dataclass(frozen=True, eq=False)
class MeasuredEpisode:
    """One real episode as the physics replay uses it (SI units, base frame)."""

    episode_id: int
    task: str
    object_names: tuple[str, ...]
    #: index of the pushed cube in ``object_names``
    pushed: int
    joint_t_s: F64  # (N,)
    q_rad: F64  # (N, 7)
    gripper_t_s: F64  # (G,)
    gripper_width_m: F64  # (G,)
    object_t_s: F64  # (O,)
    object_poses: F64  # (O, n_objects, 7) measured T_base_object

    @property
    def duration_s(self) -> float:
        return float(self.object_t_s[-1])


@dataclass(frozen=True)
class SkippedEpisode:
    episode_id: int
    reason: str


@dataclass(frozen=True)
class MeasuredSet:
    episodes: tuple[MeasuredEpisode, ...]
    skipped: tuple[SkippedEpisode, ...]


def load_measured(
    experts_dir: Path, session_dir: Path, *, progress: ProgressFn = no_progress
) -> MeasuredSet:
    """Every episode of ``session_dir`` that pairs with ``experts_dir`` and counts by the read
    side's rule (:mod:`s2r_cli.recorded`: a label, real time by the session's own bound, and
    object poses in its bag); the others are skipped with the rule's reason.

    Raises :class:`RequestError` / :class:`SessionError` in one line when the session cannot
    be used at all: not paired with the expert set, or no episode with object poses (a real
    ``fr3`` cell has none unless it measured them)."""
    experts = load_expert_set(experts_dir)
    session = read_session(session_dir, "session")
    calibration = (session.info.config.get("perception") or {}).get("table_plane")
    if session.info.backend == "fr3" and calibration is None:
        raise RequestError(
            f"{{session}} {session_dir}: identification reads object poses: {NO_CAMERA_CALIBRATION} "
            "when recording the session"
        )
    entries = session.entries
    if not any(i in experts.entries for i in entries):
        raise SessionError(
            f"{{session}} {session_dir}: none of its {len(entries)} episode ids is in the "
            f"expert set {experts_dir}: pass the expert set the session replayed as {{experts}}"
        )
    rule = EpisodeRule.of_session(session, needs_objects=True)
    out: list[MeasuredEpisode] = []
    skipped: list[SkippedEpisode] = []
    for rec in recorded_episodes(
        session, rule, experts, progress=progress, stage="loading episodes"
    ):
        bag, ep = rec.bag, rec.expert
        if rec.excluded is not None or bag is None or ep is None:
            skipped.append(SkippedEpisode(rec.episode_id, str(rec.excluded)))
            continue
        pushed = target_object(ep.task, bag.object_names)
        if pushed is None:
            skipped.append(
                SkippedEpisode(rec.episode_id, f"task {ep.task!r} pushes no recorded object")
            )
            continue
        t0 = float(bag.joint_t_s[0])
        track = bag.objects()  # the ground truth (lab), else the camera's (a real cell)
        keep = track.t_s >= t0
        out.append(
            MeasuredEpisode(
                episode_id=rec.episode_id,
                task=ep.task,
                object_names=bag.object_names,
                pushed=pushed,
                joint_t_s=np.asarray(bag.joint_t_s - t0),
                q_rad=np.asarray(bag.q_rad),
                gripper_t_s=np.asarray(bag.gripper_t_s - t0),
                gripper_width_m=np.asarray(bag.gripper_width_m),
                object_t_s=np.asarray(track.t_s[keep] - t0),
                object_poses=np.asarray(track.poses[keep]),
            )
        )
    if not out:
        first = f": episode {skipped[0].episode_id}: {skipped[0].reason}" if skipped else ""
        no_poses = skipped and all("no object poses" in s.reason for s in skipped)
        raise SessionError(
            f"{session_dir}: no episode can be used{first}"
            + (
                "; identification compares simulated with measured cube motion: record a "
                f"session on the lab (or measure the cubes on the {session.info.backend} cell)"
                if no_poses
                else ""
            )
        )
    return MeasuredSet(tuple(out), tuple(skipped))
