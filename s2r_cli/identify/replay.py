"""Physics replay: the PyBullet cubes pushed by the *measured* arm, under candidate physics.

Identification must not confuse tracking error with physical mismatch, so the simulated arm is
not controlled at all: at every physics step its joints (and fingers) are set to the measured
trajectory, interpolated at the step's time, with the velocity that reaches the next step's
measured position (``resetJointState`` with a velocity, plus velocity motors that hold it
through the step, so contacts see the arm's real motion). The cubes start at their measured
poses (the real placements) and move only under the simulator's contact physics. What remains
between the simulated and the measured cube trajectories is physics.

Every physics step is simulated, the approach too: skipping the steps where the hand is out of
reach leaves the resting cubes' contacts in another state when the push starts, and changed
off-centre pushes by up to 3 cm (measured on the embedded lab's episodes).
"""

from __future__ import annotations

import numpy as np

from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import FR3_TAU_MAX_NM, apply_physics
from s2r_cli.config import Config, SimPhysicsConfig
from s2r_cli.geometry.arrays import F64
from s2r_cli.identify.episodes import MeasuredEpisode

#: force (N) the finger velocity motors may use to follow the measured width
FINGER_FORCE_N = 200.0


def _interp(t_s: F64, src_t_s: F64, values: F64) -> F64:
    """``values`` (N, d) at times ``t_s``, linearly interpolated, held beyond the ends."""
    return np.stack([np.interp(t_s, src_t_s, values[:, j]) for j in range(values.shape[1])], 1)


class PhysicsReplayer:
    """One PyBullet world; :meth:`simulate` replays a measured episode under given physics."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.backend = SimBackend(sim_params_from_config(config))
        self._sim = self.backend.client
        self.dt_s = self.backend.params.time_step_s
        self._phys: SimPhysicsConfig | None = None

    def close(self) -> None:
        self.backend.close()

    def set_physics(self, phys: SimPhysicsConfig) -> None:
        """Write ``phys`` into the engine (cubes, table, fingers); kept across resets."""
        if phys == self._phys:
            return
        apply_physics(self._sim.cid, self._sim.ids, phys)
        self._phys = phys

    def simulate(self, ep: MeasuredEpisode, phys: SimPhysicsConfig) -> F64:
        """The simulated cube poses ``(O, n_objects, 7)`` at the episode's object stamps."""
        self.set_physics(phys)
        names = ep.object_names
        self.backend.reset(ep.q_rad[0], {n: ep.object_poses[0, i] for i, n in enumerate(names)})
        cid, ids = self._sim.cid, self._sim.ids
        robot, arm, fingers = ids.robot, list(ids.arm_joints), list(ids.finger_joints)
        joints = arm + fingers
        n_steps = int(np.ceil(ep.object_t_s[-1] / self.dt_s)) + 1
        t: F64 = np.arange(n_steps + 1, dtype=np.float64) * self.dt_s
        q = _interp(t, ep.joint_t_s, ep.q_rad)
        half_width = _interp(t, ep.gripper_t_s, ep.gripper_width_m[:, None])[:, 0] / 2
        dq = np.diff(q, axis=0) / self.dt_s
        dw = np.diff(half_width) / self.dt_s
        sample_step = np.minimum(np.rint(ep.object_t_s / self.dt_s).astype(np.int64), n_steps)

        bodies = [ids.cubes[n] for n in names]
        out = np.empty((len(ep.object_t_s), len(names), 7))
        arm_forces = list(FR3_TAU_MAX_NM)
        finger_forces = [FINGER_FORCE_N] * len(fingers)
        k_sample = 0
        for k in range(n_steps + 1):
            while k_sample < len(sample_step) and sample_step[k_sample] == k:
                for i, body in enumerate(bodies):
                    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
                    out[k_sample, i, :3] = pos
                    out[k_sample, i, 3:] = quat if quat[3] >= 0 else [-v for v in quat]
                k_sample += 1
            if k == n_steps:
                break
            qk, dqk = q[k].tolist(), dq[k].tolist()
            hw, dhw = float(half_width[k]), float(dw[k])
            p.resetJointStatesMultiDof(
                robot,
                joints,
                targetValues=[[v] for v in (*qk, hw, hw)],
                targetVelocities=[[v] for v in (*dqk, dhw, dhw)],
                physicsClientId=cid,
            )
            p.setJointMotorControlArray(
                robot,
                arm,
                p.VELOCITY_CONTROL,
                targetVelocities=dqk,
                forces=arm_forces,
                physicsClientId=cid,
            )
            p.setJointMotorControlArray(
                robot,
                fingers,
                p.VELOCITY_CONTROL,
                targetVelocities=[float(dw[k])] * len(fingers),
                forces=finger_forces,
                physicsClientId=cid,
            )
            p.stepSimulation(physicsClientId=cid)
        return out
