"""The scripted pushing expert, as chunks of actions.

The motion is a fixed schedule of segments over the ``m * k`` actions of an episode: reach above
a point behind the cube, descend to pushing height, close the gripper (two still actions: the
executor pauses there), push through the cube along the task direction, retract upwards. The
orientation stays that of the start pose (pointing down).

:class:`ScriptedPusher` produces the same schedule from any action index and the *current* TCP
and cube poses, so it serves both as the open-loop expert (``plan_episode``: everything from the
start pose) and as the closed-loop ``scripted`` policy (one chunk at a time from measured poses).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2r_cli.config import ExpertConfig, SceneConfig, TasksConfig
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.chunks import actions_from_path
from s2r_cli.geometry.pose import check_pose
from s2r_cli.tasks import Task

#: Half the thickness of the closed fingers along the push direction, metres.
FINGER_HALF_M = 0.01

#: Fractions of the episode spent per segment: (name, fraction, gripper closed).
SCHEDULE: tuple[tuple[str, float, bool], ...] = (
    ("reach", 20 / 64, False),
    ("descend", 6 / 64, False),
    ("close", 2 / 64, True),
    ("push", 24 / 64, True),
    ("retract", 12 / 64, True),
)


@dataclass(frozen=True)
class Segment:
    name: str
    start_index: int  # first action of the segment
    n_actions: int
    end_position_m: F64  # (3,) TCP position at the end of the segment
    gripper_closed: bool


def segment_counts(n_actions: int) -> tuple[int, ...]:
    """Actions per segment for an episode of ``n_actions`` (every segment gets at least one)."""
    if n_actions < len(SCHEDULE):
        raise ValueError(
            f"an expert episode needs at least {len(SCHEDULE)} actions, got {n_actions}"
        )
    counts = [max(1, round(f * n_actions)) for _, f, _ in SCHEDULE[:-1]]
    rest = n_actions - sum(counts)
    while rest < 1:  # shave the longest segment for tiny episodes
        counts[int(np.argmax(counts))] -= 1
        rest += 1
    return (*counts, rest)


class ScriptedPusher:
    """Plans push actions for one task from the cube's pose at the start of the episode."""

    def __init__(self, expert: ExpertConfig, tasks: TasksConfig, scene: SceneConfig) -> None:
        self.expert = expert
        self.tasks = tasks
        self.scene = scene
        self.n_actions = expert.m_chunks * expert.k_actions

    def segments(self, task: Task, cube_position_m: F64) -> tuple[Segment, ...]:
        """The key positions for pushing a cube currently at ``cube_position_m``."""
        d = task.direction_vec
        c = np.array([cube_position_m[0], cube_position_m[1], 0.0])
        standoff = self.expert.standoff_m
        behind = c - d * standoff + np.array([0.0, 0.0, self.expert.push_z_m])
        travel = self.tasks.push_distance_m + standoff - self.scene.cube_size_m / 2 - FINGER_HALF_M
        push_end = behind + d * travel
        ends = {
            "reach": np.array([behind[0], behind[1], self.expert.approach_z_m]),
            "descend": behind,
            "close": behind,
            "push": push_end,
            "retract": np.array([push_end[0], push_end[1], self.expert.retract_z_m]),
        }
        out, start = [], 0
        for (name, _, closed), n in zip(SCHEDULE, segment_counts(self.n_actions), strict=True):
            out.append(Segment(name, start, n, ends[name], closed))
            start += n
        return tuple(out)

    def targets(
        self, task: Task, cube_position_m: F64, T_base_now: F64, from_index: int, n: int
    ) -> tuple[F64, F64]:
        """Targets ``(n, 7)`` and gripper states ``(n,)`` for actions ``from_index ..`` starting at
        ``T_base_now`` (the pose before action ``from_index``). The current segment is re-planned
        from ``T_base_now``; later segments follow the schedule."""
        now = check_pose(T_base_now, "current TCP pose")
        quat = now[3:]
        poses, grips = [], []
        pos = now[:3]
        for seg in self.segments(task, cube_position_m):
            seg_end = seg.start_index + seg.n_actions
            if seg_end <= from_index:
                continue
            first = max(seg.start_index, from_index)
            remaining = seg_end - first
            for j in range(1, remaining + 1):
                p = pos + (seg.end_position_m - pos) * (j / remaining)
                poses.append(np.concatenate([p, quat]))
                grips.append(1.0 if seg.gripper_closed else 0.0)
            pos = seg.end_position_m
            if len(poses) >= n:
                break
        poses_arr = np.array(poses[:n])
        grips_arr = np.array(grips[:n])
        if len(poses_arr) < n:  # past the schedule: hold still
            hold = np.repeat(
                (poses_arr[-1:] if len(poses_arr) else now[None]), n - len(poses_arr), axis=0
            )
            g = grips_arr[-1] if len(grips_arr) else 1.0
            poses_arr = np.vstack([poses_arr.reshape(-1, 7), hold])
            grips_arr = np.concatenate([grips_arr, np.full(len(hold), g)])
        return poses_arr, grips_arr

    def plan_episode(self, task: Task, cube_position_m: F64, T_base_start: F64) -> F64:
        """The open-loop expert: chunks ``(m, k, 8)`` whose ``chain_open_loop`` from
        ``T_base_start`` gives the scheduled path."""
        poses, grips = self.targets(task, cube_position_m, T_base_start, 0, self.n_actions)
        actions = actions_from_path(T_base_start, poses, grips)
        return actions.reshape(self.expert.m_chunks, self.expert.k_actions, 8)

    def next_chunk(
        self, task: Task, cube_position_m: F64, T_base_now: F64, chunk_index: int
    ) -> F64:
        """The closed-loop ``scripted`` policy: chunk ``chunk_index`` ``(k, 8)`` from the measured
        pose ``T_base_now``."""
        k = self.expert.k_actions
        poses, grips = self.targets(task, cube_position_m, T_base_now, chunk_index * k, k)
        return actions_from_path(T_base_now, poses, grips)
