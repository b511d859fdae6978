"""The PyBullet client of the ``sim`` backend and its scene, shared by driver, camera and world."""

from __future__ import annotations

from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import SceneIds, SimSceneParams, build_scene
from s2r_cli.errors import BackendError
from s2r_cli.geometry.kinematics import Q_MAX_RAD, Q_MIN_RAD


class SimClient:
    """One PyBullet DIRECT client with the scene built in it, and the simulated clock."""

    def __init__(self, params: SimSceneParams) -> None:
        self.params = params
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise BackendError("sim: could not start a PyBullet DIRECT client")
        self.ids: SceneIds = build_scene(self.cid, params, Q_MIN_RAD, Q_MAX_RAD)
        self.steps = 0  # physics steps since the last reset: the simulated clock
        self.connected = True

    def disconnect(self) -> None:
        if self.connected:
            self.connected = False
            p.disconnect(self.cid)

    def require(self) -> None:
        if not self.connected:
            raise BackendError("sim: the backend is closed")
