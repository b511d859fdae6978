"""The Cartesian-pointer guide (paper Sec. III-A): the robot shows where each object goes.

For each object (of an expert episode, or of a sampled evaluation scene: :class:`PlacementTargets`):
the TCP moves above the object's target position, descends to pointing height, the operator places
the object under the gripper and confirms, and the robot retracts. In the lab the operator is simulated, with a placement error, and the
true placement is known and recorded; with a human operator it is not. Where the object poses
come from the camera (``--objects camera``), each placement is then guided
(:mod:`s2r_cli.rollout.guided_placement`): the camera measures the cube and the operator moves it
as told until it is within ``calibrate.placement_tolerance_m``; the measured pose is recorded.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from s2r_cli.backends.factory import Backend
from s2r_cli.config import Config
from s2r_cli.execution.executor import Executor
from s2r_cli.execution.moves import move_tcp_through
from s2r_cli.geometry.arrays import F64
from s2r_cli.rollout.camera_world import CameraWorld
from s2r_cli.rollout.guided_placement import guide_placement

StepFn = Callable[[str], None]


@dataclass(frozen=True)
class ObjectPlacement:
    name: str
    T_base_sim: F64  # where the expert's simulated object was (the target)
    T_base_placed: F64 | None  # where the operator really put it (None: unknown, human)
    T_base_measured: F64 | None = None  # where the camera saw it last (guided placement)
    guide_rounds: int | None = None  # corrections asked (None: not guided)
    guided_within: bool | None = None  # the guide ended within the tolerance

    @property
    def measured_error_m(self) -> float | None:
        """Target to the camera's measurement (guided placement), else ``None``."""
        if self.T_base_measured is None:
            return None
        return float(np.linalg.norm(self.T_base_measured[:2] - self.T_base_sim[:2]))

    @property
    def error_m(self) -> float | None:
        """Target to the true placement where the world knows it, else to the camera's
        measurement (a real cell with guided placement), else ``None``."""
        if self.T_base_placed is None:
            return self.measured_error_m
        return float(np.linalg.norm(self.T_base_placed[:2] - self.T_base_sim[:2]))


@dataclass(frozen=True)
class CalibrationResult:
    placements: tuple[ObjectPlacement, ...]

    @property
    def max_error_m(self) -> float | None:
        errors = [p.error_m for p in self.placements]
        return None if any(e is None for e in errors) else max(e for e in errors if e is not None)

    def to_json(self) -> dict[str, Any]:
        return {
            "objects": {
                p.name: {
                    "T_base_sim": np.round(p.T_base_sim, 6).tolist(),
                    "T_base_placed": None
                    if p.T_base_placed is None
                    else np.round(p.T_base_placed, 6).tolist(),
                    "error_m": p.error_m,
                    **(
                        {}
                        if p.guide_rounds is None
                        else {
                            "T_base_measured": None
                            if p.T_base_measured is None
                            else np.round(p.T_base_measured, 6).tolist(),
                            "measured_error_m": p.measured_error_m,
                            "guide_rounds": p.guide_rounds,
                            "guided_within": p.guided_within,
                        }
                    ),
                }
                for p in self.placements
            },
            "max_error_m": self.max_error_m,
        }


@dataclass(frozen=True)
class PlacementTargets:
    """Where the guide shows each object: ``T_base_object`` per object name (in placement order)
    and the TCP orientation ``quat_xyzw`` the pointer keeps while showing them."""

    object_names: tuple[str, ...]
    T_base_objects: F64  # (n_obj, 7)
    quat_xyzw: F64  # (4,)

    @classmethod
    def from_poses(cls, T_base_objects: Mapping[str, F64], quat_xyzw: F64) -> PlacementTargets:
        """Objects at the given poses (a sampled evaluation scene), in the mapping's order."""
        names = tuple(T_base_objects)
        return cls(
            names,
            np.stack([np.asarray(T_base_objects[n], dtype=np.float64) for n in names]),
            np.asarray(quat_xyzw, dtype=np.float64),
        )


def calibrate_scene(
    backend: Backend,
    executor: Executor,
    targets: PlacementTargets,
    config: Config,
    on_step: StepFn | None = None,
) -> CalibrationResult:
    """Guide the placement of every object of ``targets``; returns the placements."""
    say = on_step or (lambda _msg: None)
    driver = backend.driver
    quat = targets.quat_xyzw
    above_z = config.expert.retract_z_m
    point_z = config.lab.pointing_height_m
    placements = []
    for name, T_sim in zip(targets.object_names, targets.T_base_objects, strict=True):
        x, y = T_sim[0], T_sim[1]
        above = np.concatenate([[x, y, above_z], quat])
        point = np.concatenate([[x, y, point_z], quat])
        say(f"{name}: moving above its target position ({x:.3f}, {y:.3f}) m")
        move_tcp_through(driver, executor, above[None], False, f"calibration above {name}")
        say(f"{name}: descending to pointing height {point_z:.3f} m")
        move_tcp_through(driver, executor, point[None], False, f"calibration pointing at {name}")
        placed = backend.world.place_object(name, T_sim)
        placement = ObjectPlacement(
            name, T_sim.copy(), None if placed is None else np.asarray(placed, dtype=np.float64)
        )
        err = placement.error_m
        say(
            f"{name}: placed"
            + ("" if err is None else f" (true placement error {err * 100:.1f} cm)")
        )
        say(f"{name}: retracting")
        move_tcp_through(driver, executor, above[None], False, f"calibration retract from {name}")
        world = backend.world
        if isinstance(world, CameraWorld) and config.calibrate.max_guide_rounds > 0:
            guided = guide_placement(world, name, T_sim, config, say)
            true = world.truth_poses()
            placement = dataclasses.replace(
                placement,
                T_base_placed=None if true is None else true[name].copy(),
                T_base_measured=guided.T_base_measured,
                guide_rounds=guided.rounds,
                guided_within=guided.within,
            )
            if true is not None:
                say(f"{name}: true placement error {placement.error_m * 100:.1f} cm")  # type: ignore[operator]
        placements.append(placement)
    return CalibrationResult(tuple(placements))
