"""The combinations a configuration cannot work with, one line per problem.

Each function takes a validated section (or the whole :class:`~s2r_cli.config.sections.Config`)
and returns every problem it finds, naming the keys, their values and what is expected; the
models' validators raise them together with :func:`raise_problems`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from s2r_cli.errors import choices

if TYPE_CHECKING:
    from s2r_cli.config.sections import (
        CameraConfig,
        Config,
        ExpertConfig,
        RobotConfig,
        SafetyConfig,
        SceneConfig,
        SimConfig,
        TasksConfig,
    )

#: The cube colours the tasks name (``push_<direction>_<colour>``; ``s2r_cli.tasks.COLORS``).
TASK_COLORS: tuple[str, ...] = ("red", "blue")
#: The scripted expert's segments, one action each at least (``s2r_cli.experts.scripted.SCHEDULE``).
EXPERT_SEGMENTS: tuple[str, ...] = ("reach", "descend", "close", "push", "retract")


def raise_problems(problems: Sequence[str]) -> None:
    """One ``ValueError`` for every problem of a model (rendered by ``loading.describe``)."""
    if problems:
        raise ValueError("; ".join(problems))


def _interval_problem(key: str, lo_hi: tuple[float, float]) -> str | None:
    lo, hi = lo_hi
    return None if lo < hi else f"{key}={lo_hi!r}: expected (min, max) with min < max"


def robot_problems(robot: RobotConfig) -> list[str]:
    if robot.gripper_closed_width_m < robot.gripper_open_width_m:
        return []
    return [
        f"robot.gripper_closed_width_m={robot.gripper_closed_width_m!r}: expected "
        f"below robot.gripper_open_width_m={robot.gripper_open_width_m!r}"
    ]


def safety_problems(safety: SafetyConfig) -> list[str]:
    lo, hi = safety.workspace_min_m, safety.workspace_max_m
    problems = []
    bad = [f"{a}: {lo[i]!r} >= {hi[i]!r}" for i, a in enumerate("xyz") if not lo[i] < hi[i]]
    if bad:
        problems.append(
            f"safety.workspace_min_m={lo!r}, safety.workspace_max_m={hi!r}: expected min < "
            f"max on every axis ({', '.join(bad)})"
        )
    if not safety.min_height_above_table_m < hi[2]:
        problems.append(
            f"safety.min_height_above_table_m={safety.min_height_above_table_m!r}: expected "
            f"below the workspace top safety.workspace_max_m z={hi[2]!r}"
        )
    return problems


def scene_problems(scene: SceneConfig) -> list[str]:
    problems = []
    for key, axis in (("table_x_m", "x"), ("table_y_m", "y")):
        lo, hi = getattr(scene, key)
        if not lo < 0.0 < hi:
            problems.append(
                f"scene.{key}={(lo, hi)!r}: expected (min, max) with min < 0 < max (the "
                f"table extends on both sides of the robot base at {axis} = 0)"
            )
    names = [c.name for c in scene.cubes]
    if sorted(names) != sorted(TASK_COLORS):
        problems.append(
            f"scene.cubes: names {names!r}: expected one cube per task colour, "
            f"{choices(TASK_COLORS).replace(' or ', ' and ')} (the tasks push those)"
        )
    for c in scene.cubes:
        if not all(0.0 <= v <= 1.0 for v in c.rgba):
            problems.append(f"scene.cubes {c.name!r} rgba={c.rgba!r}: expected values in [0, 1]")
    return problems


def camera_problems(camera: CameraConfig) -> list[str]:
    view = [t - e for e, t in zip(camera.eye_m, camera.target_m, strict=True)]
    up = camera.up
    cross = (
        view[1] * up[2] - view[2] * up[1],
        view[2] * up[0] - view[0] * up[2],
        view[0] * up[1] - view[1] * up[0],
    )
    if math.hypot(*view) < 1e-9:
        return [
            f"camera.eye_m={camera.eye_m!r}: expected away from camera.target_m (the same point)"
        ]
    if math.hypot(*cross) <= 1e-9 * math.hypot(*view) * math.hypot(*up):
        return [
            f"camera.up={up!r}: expected a non-zero direction not parallel to the view "
            f"camera.target_m - camera.eye_m = {tuple(round(v, 6) for v in view)!r}"
        ]
    return []


def tasks_problems(tasks: TasksConfig) -> list[str]:
    problems = [
        p
        for p in (
            _interval_problem("tasks.region_x_m", tasks.region_x_m),
            _interval_problem("tasks.region_y_m", tasks.region_y_m),
        )
        if p
    ]
    y0, y1 = tasks.region_y_m
    if not problems and not y1 - y0 > tasks.push_distance_m:
        problems.append(
            f"tasks.region_y_m={tasks.region_y_m!r} is {y1 - y0:.4g} m wide: expected wider "
            f"than tasks.push_distance_m={tasks.push_distance_m!r} (a pushed cube ends inside "
            "the region)"
        )
    if not tasks.success_distance_m <= tasks.push_distance_m:
        problems.append(
            f"tasks.success_distance_m={tasks.success_distance_m!r}: expected at most "
            f"tasks.push_distance_m={tasks.push_distance_m!r} (the commanded push)"
        )
    return problems


def expert_problems(expert: ExpertConfig) -> list[str]:
    n = expert.m_chunks * expert.k_actions
    if n >= len(EXPERT_SEGMENTS):
        return []
    return [
        f"expert.m_chunks={expert.m_chunks} x expert.k_actions={expert.k_actions} = {n} "
        f"actions: expected at least {len(EXPERT_SEGMENTS)} (one per segment: "
        f"{', '.join(EXPERT_SEGMENTS)})"
    ]


def sim_problems(sim: SimConfig) -> list[str]:
    if sim.control_rate_hz * sim.time_step_s <= 1.0:
        return []
    return [
        f"sim.control_rate_hz={sim.control_rate_hz!r}: expected at most 1 / "
        f"sim.time_step_s = {1.0 / sim.time_step_s:.6g} Hz (one physics step per "
        "control tick at least)"
    ]


def config_problems(config: Config) -> list[str]:
    """Combinations across sections (each section has checked its own keys)."""
    problems = []
    tasks, scene, safety, expert = config.tasks, config.scene, config.safety, config.expert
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
    return problems
