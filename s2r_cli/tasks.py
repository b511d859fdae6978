"""The four push tasks: names, instructions, feasible start regions, and the success rule.

Directions are in the robot base frame: "left" is +y, "right" is -y (seen from behind the robot,
looking along +x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2r_cli.config import SceneConfig, TasksConfig
from s2r_cli.errors import InputError, choices
from s2r_cli.geometry.arrays import F64

DIRECTIONS: dict[str, F64] = {
    "left": np.array([0.0, 1.0, 0.0]),
    "right": np.array([0.0, -1.0, 0.0]),
}
COLORS: tuple[str, ...] = ("red", "blue")


@dataclass(frozen=True)
class Task:
    """``push_<direction>_<color>``."""

    direction: str
    color: str

    @property
    def name(self) -> str:
        return f"push_{self.direction}_{self.color}"

    @property
    def instruction(self) -> str:
        return f"push the {self.color} cube to the {self.direction}"

    @property
    def direction_vec(self) -> F64:
        return DIRECTIONS[self.direction]

    @property
    def other_color(self) -> str:
        return next(c for c in COLORS if c != self.color)


ALL_TASKS: tuple[Task, ...] = tuple(Task(d, c) for d in ("left", "right") for c in COLORS)
TASK_NAMES: tuple[str, ...] = tuple(t.name for t in ALL_TASKS)


def find_task(name: str) -> Task | None:
    """The task named ``name``, ``None`` for a name that is none of :data:`TASK_NAMES` (a task
    name read from a session or an expert set: the readers decide what an unknown one means)."""
    return next((task for task in ALL_TASKS if task.name == name), None)


def task_by_name(name: str) -> Task:
    """The task named ``name``, else :class:`InputError` listing the valid names."""
    task = find_task(name)
    if task is None:
        raise InputError(f"unknown task {name!r}; valid tasks: {choices((*TASK_NAMES, 'all'))}")
    return task


def parse_tasks(spec: str) -> tuple[Task, ...]:
    """``"all"`` or a comma-separated list of task names, in canonical order, no duplicates."""
    if spec.strip() == "all":
        return ALL_TASKS
    wanted = [s.strip() for s in spec.split(",") if s.strip()]
    if not wanted:
        raise InputError(f"{{tasks}} {spec!r}: expected 'all' or task names: {choices(TASK_NAMES)}")
    picked = {task_by_name(n).name for n in wanted}
    return tuple(t for t in ALL_TASKS if t.name in picked)


def _cube_pose(xy: F64, cube_size_m: float) -> F64:
    return np.array([xy[0], xy[1], cube_size_m / 2, 0.0, 0.0, 0.0, 1.0])


def sample_scene(
    task: Task, rng: np.random.Generator, tasks_cfg: TasksConfig, scene: SceneConfig
) -> dict[str, F64]:
    """Initial ``T_base_object`` per cube: the target cube where the push fits inside the region,
    the other cube at least ``min_clearance_m`` from the push corridor (behind + swept path)."""
    # imported here: the metrics' kernels import numba, which the CLI does not load at start
    from s2r_cli.metrics import point_segment_distance

    (x0, x1), (y0, y1) = tasks_cfg.region_x_m, tasks_cfg.region_y_m
    d = task.direction_vec[:2]
    travel = tasks_cfg.push_distance_m
    # The target cube must end inside the region after the push.
    ty0, ty1 = (y0, y1 - travel) if d[1] > 0 else (y0 + travel, y1)
    target_xy = np.array([rng.uniform(x0, x1), rng.uniform(ty0, ty1)])
    corridor_a = target_xy - d * 0.08
    corridor_b = target_xy + d * (travel + 0.03)
    for _ in range(1000):
        other_xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if point_segment_distance(other_xy, corridor_a, corridor_b) >= tasks_cfg.min_clearance_m:
            break
    else:  # pragma: no cover - the region is large enough by construction
        raise InputError(
            "tasks.region_*: region too small to place the other cube clear of the push"
        )
    size = scene.cube_size_m
    return {task.color: _cube_pose(target_xy, size), task.other_color: _cube_pose(other_xy, size)}


@dataclass(frozen=True)
class SuccessResult:
    success: bool
    reason: str
    displacement_m: float  # target cube, along the commanded direction


def judge_success(
    task: Task,
    initial: dict[str, F64],
    final: dict[str, F64],
    tasks_cfg: TasksConfig,
    scene: SceneConfig,
) -> SuccessResult:
    """The success rule: the target cube moved the commanded way by at least
    ``success_distance_m`` without drifting sideways too much, is still on the table, and the
    other cube moved less than ``other_cube_max_motion_m``."""
    d = task.direction_vec
    move = final[task.color][:3] - initial[task.color][:3]
    along = float(np.dot(move, d))
    lateral = float(np.linalg.norm(move[:2] - along * d[:2]))
    pos = final[task.color][:3]
    (tx0, tx1), (ty0, ty1) = scene.table_x_m, scene.table_y_m
    on_table = tx0 <= pos[0] <= tx1 and ty0 <= pos[1] <= ty1 and pos[2] > 0.0
    other_motion = float(
        np.linalg.norm(final[task.other_color][:2] - initial[task.other_color][:2])
    )
    if not on_table:
        return SuccessResult(
            False, f"{task.color} cube left the table (at {np.round(pos, 3).tolist()})", along
        )
    if along < tasks_cfg.success_distance_m:
        # a policy that pushed the wrong cube is told apart from one that missed both
        instead = (
            f"; the {task.other_color} cube moved {other_motion * 100:.1f} cm instead"
            if other_motion > tasks_cfg.other_cube_max_motion_m
            else ""
        )
        return SuccessResult(
            False,
            f"{task.color} cube moved {along * 100:.1f} cm {task.direction}, needs "
            f"{tasks_cfg.success_distance_m * 100:.1f} cm{instead}",
            along,
        )
    if lateral > tasks_cfg.max_lateral_drift_m:
        return SuccessResult(
            False, f"{task.color} cube drifted {lateral * 100:.1f} cm sideways", along
        )
    if other_motion > tasks_cfg.other_cube_max_motion_m:
        return SuccessResult(
            False, f"{task.other_color} cube was disturbed ({other_motion * 100:.1f} cm)", along
        )
    return SuccessResult(
        True, f"{task.color} cube pushed {along * 100:.1f} cm {task.direction}", along
    )
