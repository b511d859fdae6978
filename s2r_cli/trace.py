"""In-memory recording of an episode's measured path (the sim expert's counterpart of a bag)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.base import RobotState

F64 = NDArray[np.float64]


class TraceRecorder:
    """A :class:`~s2r_cli.backends.base.StateListener` that keeps every sample, plus the object
    poses of the world at the same instant when ``object_poses`` is given."""

    def __init__(
        self,
        object_poses: Callable[[], dict[str, F64] | None] | None,
        object_names: tuple[str, ...],
    ) -> None:
        self._object_poses = object_poses
        self.object_names = object_names
        self.t_s: list[float] = []
        self.q_rad: list[F64] = []
        self.T_base_tcp: list[F64] = []
        self.gripper_width_m: list[float] = []
        self.objects: list[F64] = []

    def on_state(self, state: RobotState) -> None:
        if self.t_s and state.t_s <= self.t_s[-1]:
            return  # one sample per instant
        self.t_s.append(state.t_s)
        self.q_rad.append(np.asarray(state.q_rad, dtype=np.float64))
        self.T_base_tcp.append(np.asarray(state.T_base_tcp, dtype=np.float64))
        self.gripper_width_m.append(float(state.gripper_width_m))
        if self._object_poses is not None:
            poses = self._object_poses() or {}
            self.objects.append(np.array([poses[n] for n in self.object_names]))

    def arrays(self, t0_s: float) -> dict[str, F64]:
        return {
            "t_s": np.asarray(self.t_s) - t0_s,
            "q_rad": np.asarray(self.q_rad),
            "T_base_tcp": np.asarray(self.T_base_tcp),
            "gripper_width_m": np.asarray(self.gripper_width_m),
            "object_poses": np.asarray(self.objects),
        }
