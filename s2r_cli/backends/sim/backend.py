"""The ``sim`` backend: PyBullet in DIRECT mode, deterministic, simulated clock.

:class:`SimBackend` loads the scene once (``scene.build_scene``) and snapshots it;
:meth:`SimBackend.reset` starts an episode by restoring that snapshot, flushing every cached
contact manifold, then setting joints and object poses. An episode's physics therefore depends
only on its own inputs, never on the episodes run before it in the same process (tested bit for
bit), and no URDF is reloaded (a reset costs well under a millisecond). The parts:
:class:`~s2r_cli.backends.sim.driver.SimDriver` (motion semantics there),
:class:`~s2r_cli.backends.sim.camera.SimCamera`, :class:`~s2r_cli.backends.sim.world.SimWorld`.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

from s2r_cli.backends.sim.camera import SimCamera
from s2r_cli.backends.sim.client import SimClient
from s2r_cli.backends.sim.driver import SimDriver
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import SimSceneParams
from s2r_cli.backends.sim.world import SimWorld, SuccessFn
from s2r_cli.errors import BackendError, choices
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import READY_Q_RAD, check_joint_limits

if TYPE_CHECKING:
    from s2r_cli.geometry.kinematics import FR3Kinematics


class SimBackend:
    """The ``sim`` backend: ``driver``, ``camera`` and ``world`` over one PyBullet client.

    ``with SimBackend(SimSceneParams()) as sim: sim.reset(q0, poses); sim.driver.move_joints(...)``
    """

    name = "sim"
    #: PyBullet steps as fast as it can: no real time to lose
    realtime = None

    def __init__(
        self,
        params: SimSceneParams | None = None,
        success_fn: SuccessFn | None = None,
        kinematics: FR3Kinematics | None = None,
        camera_name: str = "front",
    ) -> None:
        self.params = params if params is not None else SimSceneParams()
        self._sim = SimClient(self.params)
        try:
            self.driver = SimDriver(self._sim, kinematics)
            self.camera = SimCamera(self._sim, camera_name)
            self.world = SimWorld(self._sim, success_fn)
            self._base_state = p.saveState(physicsClientId=self._sim.cid)
            self.reset()
        except BaseException:
            self._sim.disconnect()
            raise

    @property
    def client(self) -> SimClient:
        """The PyBullet client, for what changes the world itself (identify's physics, domain
        randomization)."""
        return self._sim

    def reset(
        self,
        initial_q_rad: F64 | None = None,
        object_poses: Mapping[str, F64] | None = None,
        gripper_closed: bool = False,
    ) -> None:
        """Start an episode: the loaded scene's snapshot, then the arm at ``initial_q_rad``
        (default ready pose) at rest, holding it, the gripper open (or closed), cubes at
        ``object_poses`` (the others parked), the clock at 0. No URDF is reloaded."""
        self._sim.require()
        q0 = check_joint_limits(
            READY_Q_RAD if initial_q_rad is None else initial_q_rad, "sim reset initial_q_rad"
        )[0]
        poses = dict(object_poses or {})
        for name in poses:
            if name not in self.world.object_names:
                raise BackendError(
                    f"sim reset: unknown object {name!r}; objects: {choices(self.world.object_names)}"
                )
        p.restoreState(stateId=self._base_state, physicsClientId=self._sim.cid)
        self._flush_contacts()
        self.driver.reset(q0.tolist(), gripper_closed)
        prm = self.params
        h = prm.cube_size_m / 2
        for name, (x, y) in zip(prm.cube_names, prm.cube_park_xy_m, strict=True):
            self.world.place_object(name, poses.get(name, np.array([x, y, h, 0.0, 0.0, 0.0, 1.0])))
        self._sim.steps = 0

    def _flush_contacts(self) -> None:
        """Drop every cached contact manifold of the cubes and the table.

        ``restoreState`` restores body and joint states but keeps the persistent contact
        manifolds created since the snapshot (with their warm-start impulses). A manifold that
        survives a reset makes the next episode depend on the previous one (measured: 4 mm of
        cube position after a push). Moving cubes and table apart and running collision
        detection removes their broadphase pairs and with them the manifolds.
        """
        cid, ids = self._sim.cid, self._sim.ids
        far = 100.0
        for k, body in enumerate(ids.cubes.values()):
            p.resetBasePositionAndOrientation(
                body, [far + 2.0 * k, far, far], [0, 0, 0, 1], physicsClientId=cid
            )
        table_pos, table_orn = p.getBasePositionAndOrientation(ids.table, physicsClientId=cid)
        p.resetBasePositionAndOrientation(
            ids.table, [-far, -far, -far], table_orn, physicsClientId=cid
        )
        p.performCollisionDetection(physicsClientId=cid)
        p.resetBasePositionAndOrientation(ids.table, table_pos, table_orn, physicsClientId=cid)

    def close(self) -> None:
        """Disconnect PyBullet. Idempotent."""
        self._sim.disconnect()

    def __enter__(self) -> SimBackend:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
