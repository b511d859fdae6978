"""Guided placement: the camera measures a placed cube and tells the operator which way to move
it, until it is within ``calibrate.placement_tolerance_m`` of its target or the operator takes
it as it is (docs/ARCHITECTURE.md, "Guided placement").

The words are the base frame's, seen from the operator facing the robot across the table (the
camera's side): **towards the robot** is ``-x`` (towards the base), **away from the robot**
``+x``; **left** is ``+y`` and **right** ``-y``, as in the tasks (``push_left`` pushes to
``+y``). On the lab the simulated operator follows them with its own error
(:class:`~s2r_cli.backends.lab.operator.LabOperator`), on ``fr3`` a person does, at a prompt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from s2r_cli.config import Config
from s2r_cli.geometry.arrays import F64
from s2r_cli.rollout.camera_world import CameraWorld

StepFn = Callable[[str], None]

#: a correction component below this is not worth saying (m)
_SAY_MIN_M = 0.0005


@dataclass(frozen=True)
class GuidedPlacement:
    """How one guided placement ended: the camera's last measured pose (``None``: not seen),
    the corrections asked, and whether it ended ``within`` the tolerance (else it was taken as
    it is: the operator accepted it, or the rounds ran out, or the camera lost it)."""

    T_base_measured: F64 | None
    rounds: int
    within: bool


def correction_words(name: str, measured_xy_m: F64, target_xy_m: F64) -> str:
    """``"red: 1.4 cm off, move it 1.2 cm towards the robot and 0.7 cm left"``."""
    c = np.asarray(target_xy_m, dtype=np.float64)[:2] - np.asarray(measured_xy_m)[:2]
    parts = []
    if abs(c[0]) >= _SAY_MIN_M:
        way = "towards the robot" if c[0] < 0 else "away from the robot"
        parts.append(f"{abs(c[0]) * 100:.1f} cm {way}")
    if abs(c[1]) >= _SAY_MIN_M:
        parts.append(f"{abs(c[1]) * 100:.1f} cm {'left' if c[1] > 0 else 'right'}")
    off = float(np.linalg.norm(c)) * 100
    return f"{name}: {off:.1f} cm off, move it {' and '.join(parts) or 'a hair'}"


def guide_placement(
    world: CameraWorld,
    name: str,
    T_target: F64,
    config: Config,
    say: StepFn,
) -> GuidedPlacement:
    """Measure ``name``, tell the operator the correction, repeat (see the module doc)."""
    tolerance = config.calibrate.placement_tolerance_m
    max_rounds = config.calibrate.max_guide_rounds
    target = np.asarray(T_target, dtype=np.float64)
    z = config.scene.cube_size_m / 2
    accept = getattr(world.inner, "accept_placement", None)
    rounds = 0
    while True:
        sighting = world.sightings()[name]
        measured = sighting.T_base_object(z)
        if measured is None:
            say(f"{name}: the camera does not see it ({sighting.reason}); taken as it is")
            return GuidedPlacement(None, rounds, False)
        off = float(np.linalg.norm(measured[:2] - target[:2]))
        if off <= tolerance:
            say(f"{name}: in place, {off * 100:.1f} cm from its target (camera)")
            return GuidedPlacement(measured, rounds, True)
        words = correction_words(name, measured[:2], target[:2])
        if rounds >= max_rounds:
            say(f"{words}; taken as it is after {rounds} corrections")
            return GuidedPlacement(measured, rounds, False)
        if callable(accept) and accept(name, words):
            say(f"{words}; the operator takes it as it is")
            return GuidedPlacement(measured, rounds, False)
        say(words)
        world.move_object(name, target[:2] - measured[:2], words)
        rounds += 1
