"""The ``sim`` backend's world: ground-truth cube poses, exact placement, the success label."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from s2r_cli.backends.sim.client import SimClient
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.errors import BackendError, choices
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import check_pose

#: ``success_fn(task, initial_poses, final_poses) -> (success, one-line reason)``; the rule lives
#: in ``s2r_cli.tasks``.
SuccessFn = Callable[[str, dict[str, F64], dict[str, F64]], tuple[bool, str]]


class SimWorld:
    """:class:`~s2r_cli.backends.base.World`: ground-truth cube poses, exact placement, and the
    success label from ``success_fn`` (the task rule, owned by ``s2r_cli.tasks``)."""

    def __init__(self, sim: SimClient, success_fn: SuccessFn | None = None) -> None:
        self._sim = sim
        self._bodies = dict(sim.ids.cubes)
        self.object_names: tuple[str, ...] = tuple(self._bodies)
        self.success_fn = success_fn

    def _body(self, name: str) -> int:
        try:
            return self._bodies[name]
        except KeyError:
            raise BackendError(
                f"sim: unknown object {name!r}; objects: {choices(self.object_names)}"
            ) from None

    def object_pose(self, name: str) -> F64:
        self._sim.require()
        pos, quat = p.getBasePositionAndOrientation(self._body(name), physicsClientId=self._sim.cid)
        x, y, z, w = quat
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        return np.array([pos[0], pos[1], pos[2], x, y, z, w])

    def object_poses(self) -> dict[str, F64]:
        return {name: self.object_pose(name) for name in self.object_names}

    def place_object(self, name: str, T_base_object: F64) -> F64:
        """Teleport ``name`` to the pose exactly, at rest; returns the pose read back."""
        self._sim.require()
        body = self._body(name)
        T = check_pose(T_base_object, f"placement of {name!r}")
        cid = self._sim.cid
        p.resetBasePositionAndOrientation(body, T[:3].tolist(), T[3:].tolist(), physicsClientId=cid)
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)
        return self.object_pose(name)

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        if self.success_fn is None:
            raise BackendError("sim: no success rule configured (pass success_fn to SimBackend)")
        return self.success_fn(task, initial_poses, self.object_poses())
