"""In-memory recording of an episode's measured path (the sim expert's counterpart of a bag)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from s2r_cli.backends.base import RobotState
from s2r_cli.geometry.arrays import F64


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
        self.states: list[RobotState] = []
        self.objects: list[dict[str, F64]] = []

    def on_state(self, state: RobotState) -> None:
        """Keep the sample (drivers hand over fresh arrays; converted once in :meth:`arrays`)."""
        if self.states and state.t_s <= self.states[-1].t_s:
            return  # one sample per instant
        self.states.append(state)
        if self._object_poses is not None:
            self.objects.append(self._object_poses() or {})

    def arrays(self, t0_s: float) -> dict[str, F64]:
        st = self.states
        return {
            "t_s": np.array([s.t_s for s in st]) - t0_s,
            "q_rad": np.array([s.q_rad for s in st], dtype=np.float64),
            "T_base_tcp": np.array([s.T_base_tcp for s in st], dtype=np.float64),
            "gripper_width_m": np.array([s.gripper_width_m for s in st], dtype=np.float64),
            "object_poses": np.array(
                [[o[n] for n in self.object_names] for o in self.objects], dtype=np.float64
            ),
        }
