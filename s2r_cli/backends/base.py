"""The small interface every robot backend implements, and the trace it records.

A backend is split in three clearly separate parts, so that ``lab`` and ``fr3`` share the robot
path line for line:

* :class:`RobotDriver` — the robot: measured state, joint/Cartesian motions, gripper. This is
  the only part the executor talks to.
* :class:`Camera` — RGB frames.
* :class:`World` — what only a simulated world knows or does: ground-truth object poses and the
  "operator" (placing objects, labelling success). On ``fr3`` the operator is a human at a prompt
  and object poses are unknown (``None``).

During a motion the driver samples the measured state at ``>= 100 Hz`` into a
:class:`StateListener` (the recorder), with one clock for all stamps (:meth:`RobotDriver.now_s`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from s2r_cli.geometry.arrays import F64


@dataclass(frozen=True)
class RobotState:
    """One sample of the measured robot state.

    ``t_s``: seconds on the backend's clock; ``q_rad`` (7,); ``dq_rad_s`` (7,);
    ``T_base_tcp`` (7,) measured hand TCP pose; ``gripper_width_m``: finger opening.
    """

    t_s: float
    q_rad: F64
    dq_rad_s: F64
    T_base_tcp: F64
    gripper_width_m: float


#: Called with a waypoint index as the robot starts towards that waypoint.
WaypointHook = Callable[[int], None]


class StateListener(Protocol):
    """Receives state samples while the robot moves (the episode recorder implements it)."""

    def on_state(self, state: RobotState) -> None: ...


class RobotDriver(Protocol):
    """The robot path: what the executor and safety checks use."""

    name: str

    def now_s(self) -> float:
        """Seconds on the clock that stamps every state sample and recorded message."""
        ...

    def state(self) -> RobotState:
        """The latest measured state."""
        ...

    def move_joints(
        self,
        q_path_rad: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        """Follow the joint waypoints ``(N, 7)`` in one continuous motion (no stop at
        intermediate waypoints) by joint position control; blocks until done. Samples the state
        into ``listener`` at >= 100 Hz while moving, and calls ``on_waypoint(j)`` once per
        waypoint, in order, as the robot starts towards waypoint ``j`` (``j = 0`` at the start)."""
        ...

    def move_cartesian(
        self,
        T_base_tcp_path: F64,
        listener: StateListener | None = None,
        on_waypoint: WaypointHook | None = None,
    ) -> None:
        """Follow absolute TCP waypoints ``(N, 7)`` in the base frame in one motion; blocks until
        done. ``listener`` and ``on_waypoint`` as in :meth:`move_joints`."""
        ...

    def set_gripper(self, closed: bool, listener: StateListener | None = None) -> None:
        """Close (to the configured closed width, force-limited) or open the gripper; blocks."""
        ...

    def stop(self) -> None:
        """Stop any motion as soon as possible (Ctrl-C); safe to call from a signal handler path."""
        ...

    def close(self) -> None:
        """Release the connection / simulation. Idempotent."""
        ...


class Camera(Protocol):
    """A fixed RGB camera."""

    name: str
    width: int
    height: int

    def frame(self) -> NDArray[np.uint8]:
        """The current RGB image ``(height, width, 3)`` uint8."""
        ...

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        """Freeze the scene *now* (fast) and return a function that produces its image (maybe
        slow; callable from another thread). Lets the robot keep moving while a frame renders."""
        ...

    def close(self) -> None: ...


class World(Protocol):
    """What the world (not the robot) knows and does. ``None`` poses where unknown (real cell)."""

    object_names: tuple[str, ...]

    def object_poses(self) -> dict[str, F64] | None:
        """Ground-truth ``T_base_object`` per object, or ``None`` if the world cannot know."""
        ...

    def place_object(self, name: str, T_base_object: F64) -> F64 | None:
        """The operator places ``name`` at (about) the given pose; returns where it really went
        (the true placement; equal to the request in simulation without placement error), or
        ``None`` where nobody measures it (a human operator on the real cell)."""
        ...

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        """Success label for ``task`` and a one-line reason (automatic or asked of a human)."""
        ...
