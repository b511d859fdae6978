"""The lab camera's frame of a given state, without a server: :class:`LabStill`.

The same scene text as the server's (franky-sim's robot and :func:`add_lab_scene`), the same
renderer process (:class:`~s2r_cli.backends.lab.render.LabRenderer`), the state written
here: arm joints, finger width and cube poses. Perception's tests and accuracy study draw lab
frames of known scenes this way (docs/ARCHITECTURE.md, "Perception").
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.lab.render import LabRenderer, LabRenderOptions
from s2r_cli.backends.lab.scene import add_lab_scene, joint_name, quat_wxyz_from_xyzw
from s2r_cli.config import Config
from s2r_cli.errors import BackendError, choices
from s2r_cli.geometry.arrays import F64

#: franky-sim's MJCF joint names of the arm (7) and the fingers (each half the width)
ARM_JOINTS = tuple(f"robot0_fr3_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot0_finger_joint1", "robot0_finger_joint2")


class LabStill:
    """Renders the lab scene of ``config`` at a state: ``frame(q_rad, width_m, poses)``."""

    def __init__(self, config: Config, options: LabRenderOptions = LabRenderOptions()) -> None:
        import mujoco
        from franky_sim.mujoco_simulator import MujocoSimulator

        logging.getLogger("franky_sim").setLevel(logging.ERROR)
        sim = MujocoSimulator()
        sim.init()
        sim.add_robot(initial_q=config.robot.ready_q_rad)
        add_lab_scene(sim.scene, sim.worldbody, config.scene, config.camera)
        xml = ET.tostring(sim.scene, encoding="unicode")
        self._model = mujoco.MjModel.from_xml_string(xml)
        self._qpos = mujoco.MjData(self._model).qpos.copy()

        def adr(name: str) -> int:
            jid = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise BackendError(f"lab still: the scene has no joint {name!r}")
            return int(self._model.jnt_qposadr[jid])

        self._arm = [adr(n) for n in ARM_JOINTS]
        self._fingers = [adr(n) for n in FINGER_JOINTS]
        self._cubes = {c.name: adr(joint_name(c.name)) for c in config.scene.cubes}
        self.width, self.height = config.camera.width, config.camera.height
        self._renderer = LabRenderer(self.width, self.height, options)
        try:
            self._renderer.init(xml)
        except BaseException:
            self._renderer.close()
            raise

    def frame(
        self,
        q_rad: Sequence[float] | F64,
        gripper_width_m: float,
        object_poses: Mapping[str, Sequence[float] | F64],
    ) -> NDArray[np.uint8]:
        """The ``(H, W, 3)`` RGB frame of the arm at ``q_rad``, the fingers ``gripper_width_m``
        apart and each cube at its ``T_base_object``; a cube not named keeps its last pose."""
        qpos = self._qpos
        qpos[self._arm] = np.asarray(q_rad, dtype=np.float64)
        qpos[self._fingers] = 0.5 * float(gripper_width_m)
        for name, T in object_poses.items():
            if name not in self._cubes:
                raise BackendError(
                    f"lab still: unknown cube {name!r}; cubes: {choices(self._cubes)}"
                )
            a = self._cubes[name]
            pose = np.asarray(T, dtype=np.float64)
            qpos[a : a + 3] = pose[:3]
            qpos[a + 3 : a + 7] = quat_wxyz_from_xyzw(pose[3:7])
        return self._renderer.render(qpos.copy())

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> LabStill:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
