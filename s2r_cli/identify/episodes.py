"""The measured episodes identification works from: a real session paired with its expert set.

Each :class:`MeasuredEpisode` holds what the physics replay needs and nothing else: the measured
arm joints and gripper width at their recorded times, and the cubes' measured poses (the real
placements at the start, the trajectories to compare with). Times are seconds from the first
joint sample. Loading checks the pairing (expert set, task, targets) with the same checks as
``gap-report``, and leaves out, saying why, episodes that were aborted or not real time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2r_cli.backends.realtime import RealtimeBound
from s2r_cli.errors import InputError, S2RError, SessionError
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.gap.paths import target_object
from s2r_cli.gap.session_checks import (
    Skip,
    check_identity,
    check_same_experts,
    open_session,
    read_bag,
    realtime_problem,
)
from s2r_cli.geometry.arrays import F64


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
    experts_dir: Path,
    session_dir: Path,
    *,
    min_sim_wall: float = RealtimeBound().min_sim_wall,
    progress: Callable[[int, int], None] | None = None,
) -> MeasuredSet:
    """Every labelled, real-time episode of ``session_dir`` that pairs with ``experts_dir``.

    Raises :class:`InputError` / :class:`SessionError` in one line when the session cannot be
    used at all: not paired with the expert set, or no object poses (a real ``fr3`` cell has
    none unless they were measured)."""
    experts = load_expert_set(experts_dir)
    session = open_session(session_dir, "--session")
    entries = session.entries
    ids = set(experts.episode_ids)
    if not any(i in ids for i in entries):
        raise SessionError(
            f"--session {session_dir}: none of its {len(entries)} episode ids is in the expert "
            f"set {experts_dir}: pass the expert set the session replayed"
        )
    out: list[MeasuredEpisode] = []
    skipped: list[SkippedEpisode] = []
    for n, (eid, entry) in enumerate(entries.items()):
        if progress is not None:
            progress(n + 1, len(entries))
        try:
            if eid not in ids:
                raise Skip(f"no expert episode {eid} in {experts_dir}")
            if entry.status not in ("success", "failure"):
                raise Skip(f"{entry.status}: {entry.reason or 'no reason given'}")
            late = realtime_problem(entry, min_sim_wall)
            if late is not None:
                raise Skip(late)
            ep = experts.load(eid, with_images=False)
            check_same_experts(session, experts, entry, ep)
            bag = read_bag(session, entry)
            check_identity(session, experts, bag, ep, entry)
        except Skip as skip:
            skipped.append(SkippedEpisode(eid, str(skip)))
            continue
        except SessionError:
            raise
        except S2RError as exc:
            skipped.append(SkippedEpisode(eid, str(exc)))
            continue
        if len(bag.object_poses) < 2:
            raise InputError(
                f"--session {session_dir}: episode {eid}'s bag {entry.bag} has no object poses "
                "(/s2r/objects): identification compares simulated with measured cube motion; "
                f"record a session on the lab (or measure the cubes on the {session.info.backend} cell)"
            )
        pushed = target_object(ep.task, bag.object_names)
        if pushed is None:
            skipped.append(SkippedEpisode(eid, f"task {ep.task!r} pushes no recorded object"))
            continue
        t0 = float(bag.joint_t_s[0])
        keep = bag.object_t_s >= t0
        out.append(
            MeasuredEpisode(
                episode_id=eid,
                task=ep.task,
                object_names=bag.object_names,
                pushed=pushed,
                joint_t_s=np.asarray(bag.joint_t_s - t0),
                q_rad=np.asarray(bag.q_rad),
                gripper_t_s=np.asarray(bag.gripper_t_s - t0),
                gripper_width_m=np.asarray(bag.gripper_width_m),
                object_t_s=np.asarray(bag.object_t_s[keep] - t0),
                object_poses=np.asarray(bag.object_poses[keep]),
            )
        )
    if not out:
        first = f": episode {skipped[0].episode_id}: {skipped[0].reason}" if skipped else ""
        raise SessionError(f"--session {session_dir}: no episode can be used{first}")
    return MeasuredSet(tuple(out), tuple(skipped))
