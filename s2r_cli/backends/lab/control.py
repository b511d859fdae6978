"""The control laws of the lean tick (:class:`~s2r_cli.backends.lab.tick.LabTick`), apart from
its sockets, state and packets: franky-sim's Cartesian-position IK and finger PD (pinned
franky-sim==1.0.4, compared with its own tick by ``tests/test_lab_tick.py``), and s2r's
velocity feed-forward estimate (the rule of ``server_loop.add_velocity_feedforward``). The
joint PD law itself is a numba kernel (``lab/state.py``, :func:`joint_torques`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from s2r_cli.geometry.arrays import F64

#: franky-sim's tick, s
TICK_S = 0.001


class VelocityFeedforward:
    """``dq_d`` from successive *distinct* joint targets over the ticks between them, bounded by
    ``dq_max`` (rad/s per joint): a repeated target keeps the estimate, three repeats mean the
    target stopped (zero)."""

    def __init__(self, dq_max: F64) -> None:
        self._dq_max = np.asarray(dq_max, dtype=np.float64)
        self._q: F64 | None = None
        self._key = b""
        self._n = 0
        self._dq = np.zeros(7)
        self._zero = np.zeros(7)

    def update(self, q: F64) -> F64:
        """The estimate after this tick's target ``q``."""
        self._n += 1
        key = q.tobytes()
        if self._q is None:
            self._dq = np.zeros(7)
            self._q, self._key, self._n = q.copy(), key, 0
        elif key != self._key:
            dq = (q - self._q) / (self._n * TICK_S)
            self._dq = np.minimum(np.maximum(dq, -self._dq_max), self._dq_max)
            self._q, self._key, self._n = q.copy(), key, 0
        elif self._n >= 3:
            self._dq = self._zero
        return self._dq


def cartesian_target_q(
    model: Any, data: Any, fid: int, q_measured: F64, target: Any, elbow: F64 | None
) -> F64:
    """franky-sim's ``cartesian_position_control`` IK: 5 damped least-squares steps towards the
    TCP placement ``target`` (``pin.SE3``) from the measured joints, the elbow joint pinned when
    commanded. The joint target for joint position control."""
    target_q = np.array(q_measured)
    for _ in range(5):
        pin.forwardKinematics(model, data, target_q)
        pin.updateFramePlacement(model, data, fid)
        err = pin.log6(data.oMf[fid].inverse() * target).vector
        if np.linalg.norm(err) < 1e-4:
            break
        J = pin.computeFrameJacobian(model, data, target_q, fid, pin.ReferenceFrame.LOCAL)
        J_pinv = J.T @ np.linalg.inv(J @ J.T + 1e-4 * np.eye(6))
        v = J_pinv @ err
        if elbow is not None:
            v_posture = np.zeros(model.nv)
            flip = 1 if elbow[1] > 0 else -1
            v_posture[3] = 0.5 * (flip * 1.57 - target_q[3])
            v = v + (np.eye(model.nv) - J_pinv @ J) @ v_posture
        target_q = pin.integrate(model, target_q, v)
        if elbow is not None:
            target_q[2] = elbow[0]
    return target_q


def apply_finger_pd(robot: Any, qpos_addrs: Any, dof_addrs: Any, force_limit: float) -> None:
    """franky-sim's finger PD with its velocity and force limits (two scalars each), applied to
    the fingers' generalised forces."""
    r, d = robot, robot.data
    goal, vmax, fmax = r._hand_goal_width / 2, r._hand_goal_velocity, r._hand_goal_force
    lo, hi = max(-force_limit, -fmax), min(force_limit, fmax)
    for i in range(2):
        q, dq = float(d.qpos[qpos_addrs[i]]), float(d.qvel[dof_addrs[i]])
        kp, kv = float(r._kp_hand[i]), float(r._kv_hand[i])
        tau = kp * (goal - q) - kv * dq
        if abs(dq) > vmax and np.sign(dq) == np.sign(tau):
            tau = -kv * dq
        d.qfrc_applied[dof_addrs[i]] = min(max(tau, lo), hi)
