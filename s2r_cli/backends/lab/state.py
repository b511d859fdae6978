"""The lab robot's published state: franky-sim's wire layout and its filters, compiled.

franky-sim derives the velocity-like fields of the robot state (``dq_d``, ``ddq_d``,
``dtau_J``, ``O_dP_EE_c``, ...) with exponential finite differences (``d = a d + (1 - a)
(v - v_prev) / dt``, ``a = 0.95``) evaluated per 1 ms tick by ~17 Python objects. Here the same
filters, in franky-sim's evaluation order, are one numba function over preallocated arrays
(:func:`update_state`), writing straight into the float64 image of the state packet.

The layout :data:`STATE_FLOATS` is ``FrankaRobotState.pack_state``'s (float32 on the wire).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from s2r_cli.geometry.arrays import F64

#: The robot state's float32 fields in franky-sim's wire order (``FrankaRobotState.pack_state``).
STATE_FLOATS: tuple[tuple[str, int], ...] = (
    ("O_T_EE", 16),
    ("O_T_EE_d", 16),
    ("F_T_EE", 16),
    ("EE_T_K", 16),
    ("F_T_NE", 16),
    ("NE_T_EE", 16),
    ("m_ee", 1),
    ("I_ee", 9),
    ("F_x_Cee", 3),
    ("m_load", 1),
    ("I_load", 9),
    ("F_x_Cload", 3),
    ("elbow", 2),
    ("elbow_d", 2),
    ("tau_J", 7),
    ("tau_J_d", 7),
    ("dtau_J", 7),
    ("q", 7),
    ("q_d", 7),
    ("dq", 7),
    ("dq_d", 7),
    ("ddq_d", 7),
    ("joint_contact", 7),
    ("cartesian_contact", 6),
    ("joint_collision", 7),
    ("cartesian_collision", 6),
    ("tau_ext_hat_filtered", 7),
    ("O_F_ext_hat_K", 6),
    ("K_F_ext_hat_K", 6),
    ("O_dP_EE_d", 6),
    ("O_ddP_O", 3),
    ("elbow_c", 2),
    ("delbow_c", 2),
    ("ddelbow_c", 2),
    ("O_T_EE_c", 16),
    ("O_dP_EE_c", 6),
    ("O_ddP_EE_c", 6),
    ("theta", 7),
    ("dtheta", 7),
    ("accelerometer_top", 18),
    ("accelerometer_bottom", 18),
)
N_FLOATS = sum(n for _, n in STATE_FLOATS)
OFFSETS: dict[str, int] = {}
_o = 0
for _name, _n in STATE_FLOATS:
    OFFSETS[_name] = _o
    _o += _n
del _o, _name, _n

#: the fields :func:`update_state` writes, in the order of its ``offsets`` argument
DYNAMIC = (
    "O_T_EE",
    "O_T_EE_d",
    "elbow",
    "elbow_d",
    "tau_J",
    "tau_J_d",
    "dtau_J",
    "q",
    "q_d",
    "dq",
    "dq_d",
    "ddq_d",
    "tau_ext_hat_filtered",
    "O_dP_EE_d",
    "elbow_c",
    "delbow_c",
    "ddelbow_c",
    "O_T_EE_c",
    "O_dP_EE_c",
    "O_ddP_EE_c",
)
DYNAMIC_OFFSETS = np.array([OFFSETS[n] for n in DYNAMIC], dtype=np.int64)

#: filter rows of :class:`StateFilters.fd` (each: started, t, value[7], derivative[7])
FD_DQ, FD_ELBOW, FD_DELBOW, FD_DDELBOW, FD_QD, FD_DQD, FD_TAU, FD_ODP, FD_ODPC = range(9)
_ALPHA = 0.95


@njit(cache=True)
def _fd(F: F64, row: int, n: int, t: float, v: F64) -> None:
    """franky-sim's ``FiniteDifferenceTracker.update`` on row ``row`` of ``F``."""
    if F[row, 0] == 0.0:
        for i in range(n):
            F[row, 9 + i] = 0.0
        F[row, 0] = 1.0
    else:
        dt = t - F[row, 1]
        for i in range(n):
            if dt > 1e-6:
                F[row, 9 + i] = _ALPHA * F[row, 9 + i] + (1.0 - _ALPHA) * (
                    (v[i] - F[row, 2 + i]) / dt
                )
            else:
                F[row, 9 + i] = _ALPHA * F[row, 9 + i]
    for i in range(n):
        F[row, 2 + i] = v[i]
    F[row, 1] = t


@njit(cache=True)
def _log3(R: F64) -> F64:
    """The rotation vector of ``R`` (Pinocchio's ``log3``; a 1 ms step rotates by ~1e-4 rad)."""
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    theta = np.arccos(c)
    w = np.empty(3)
    w[0] = R[2, 1] - R[1, 2]
    w[1] = R[0, 2] - R[2, 0]
    w[2] = R[1, 0] - R[0, 1]
    k = 0.5 * (1.0 + theta * theta / 6.0) if theta < 1e-4 else 0.5 * theta / np.sin(theta)
    return w * k


@njit(cache=True)
def _pose_fd(P: F64, t: float, T: F64) -> None:
    """franky-sim's ``PoseDerivativeTracker.update``. ``P``: [started, t, twist 6, pose 4x4]."""
    if P[0] == 0.0:
        for i in range(6):
            P[2 + i] = 0.0
        P[0] = 1.0
    else:
        dt = t - P[1]
        if dt > 1e-6:
            prev = P[8:24].reshape(4, 4)
            dR = np.empty((3, 3))  # R_now R_prev^T
            for r in range(3):
                for c in range(3):
                    dR[r, c] = T[r, 0] * prev[c, 0] + T[r, 1] * prev[c, 1] + T[r, 2] * prev[c, 2]
            w = _log3(dR) / dt
            for i in range(3):
                v = (T[i, 3] - prev[i, 3]) / dt
                P[2 + i] = _ALPHA * P[2 + i] + (1.0 - _ALPHA) * v
                P[5 + i] = _ALPHA * P[5 + i] + (1.0 - _ALPHA) * w[i]
    P[8:24] = T.ravel()
    P[1] = t


@njit(cache=True)
def _put_pose(work: F64, at: int, T: F64) -> None:
    """A 4x4 pose as libfranka's column-major 16 values."""
    for c in range(4):
        for r in range(4):
            work[at + 4 * c + r] = T[r, c]


@njit(cache=True)
def update_state(
    F: F64,
    P: F64,
    t: float,
    q: F64,
    dq: F64,
    q_d: F64,
    qd_observed: bool,
    elbow: F64,
    elbow_explicit: bool,
    applied: F64,
    tau_d: F64,
    J: F64,
    T_d: F64,
    T_c: F64,
    c_explicit: bool,
    c_observed: bool,
    work: F64,
    at: NDArray[np.int64],
) -> None:
    """One tick of franky-sim's tracked state components (``BaseRobot._post_step`` and its
    ``state`` property), in their order, into ``work`` at the offsets ``at`` (see
    :data:`DYNAMIC`). ``J``: the TCP Jacobian at ``q_d`` (local-world-aligned), ``T_d``:
    FK(``q_d``), ``T_c``: the commanded Cartesian pose where ``c_explicit``."""
    _fd(F, FD_DQ, 7, t, dq)
    elbow_c = np.empty(2)
    if elbow_explicit:
        elbow_c[:] = elbow
    else:
        elbow_c[0] = q[2]
        elbow_c[1] = np.sign(q[3])
    _fd(F, FD_ELBOW, 2, t, elbow_c)
    delbow_c = np.zeros(2)
    delbow_c[0] = F[FD_ELBOW, 9] if elbow_explicit else F[FD_DQ, 9 + 2]
    _fd(F, FD_DELBOW, 2, t, delbow_c)
    ddelbow_c = np.zeros(2)
    ddelbow_c[0] = dq[2]
    _fd(F, FD_DDELBOW, 2, t, ddelbow_c)
    if qd_observed:
        _fd(F, FD_QD, 7, t, q_d)
    dq_d = F[FD_QD, 9:16].copy()
    _fd(F, FD_DQD, 7, t, dq_d)
    ddq_d = F[FD_DQ, 9:16].copy()
    _fd(F, FD_TAU, 7, t, applied)
    dP_d = J @ dq_d
    _fd(F, FD_ODP, 6, t, dP_d)
    if not c_explicit:
        _pose_fd(P, t, T_d)
        dP_c = dP_d
    else:
        if c_observed:
            _pose_fd(P, t, T_c)
        dP_c = P[2:8].copy()
    _fd(F, FD_ODPC, 6, t, dP_c)

    _put_pose(work, at[0], T_d)  # franky-sim reports FK(q_d) as O_T_EE (an aliased frame)
    _put_pose(work, at[1], T_d)
    work[at[2]] = q[2]
    work[at[2] + 1] = 1.0 if q[3] > 0.0 else -1.0
    work[at[3]] = q_d[2]
    work[at[3] + 1] = 1.0 if q_d[3] > 0.0 else -1.0
    for i in range(7):
        work[at[4] + i] = applied[i]
        work[at[5] + i] = tau_d[i]
        work[at[6] + i] = F[FD_TAU, 9 + i]
        work[at[7] + i] = q[i]
        work[at[8] + i] = q_d[i]
        work[at[9] + i] = dq[i]
        work[at[10] + i] = dq_d[i]
        work[at[11] + i] = ddq_d[i]
        work[at[12] + i] = applied[i]
    for i in range(6):
        work[at[13] + i] = dP_d[i]
        work[at[18] + i] = dP_c[i]
        work[at[19] + i] = F[FD_ODP, 9 + i]
    for i in range(2):
        work[at[14] + i] = elbow_c[i]
        work[at[15] + i] = delbow_c[i]
        work[at[16] + i] = ddelbow_c[i]
    _put_pose(work, at[17], T_c if c_explicit else T_d)


@njit(cache=True)
def joint_torques(
    target: F64,
    q: F64,
    dq: F64,
    nle: F64,
    g: F64,
    kp: F64,
    kv: F64,
    ff: F64,
    lo: F64,
    hi: F64,
    tau_d: F64,
    applied: F64,
) -> None:
    """franky-sim's joint position controller ``kp (q_d - q) - kv dq + (nle - g)`` plus the
    feed-forward ``kv ff``, clipped to the torque limits (``tau_d``, what it reports as
    ``tau_J_d``), then with gravity added and clipped again (``applied``)."""
    for i in range(7):
        tau = kp[i] * (target[i] - q[i]) - kv[i] * dq[i] + (nle[i] - g[i]) + kv[i] * ff[i]
        tau = min(max(tau, lo[i]), hi[i])
        tau_d[i] = tau
        applied[i] = min(max(tau + g[i], lo[i]), hi[i])


class StateFilters:
    """The filter memory of one robot: ``fd`` rows (see ``FD_*``) and the pose tracker."""

    def __init__(self) -> None:
        self.fd = np.zeros((9, 16))
        self.pose = np.zeros(24)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel now, on dummy data, with the argument
    types of the tick. The first call of an uncompiled kernel takes seconds: made inside the
    1 kHz loop it stalled the server past franky's connect timeout (seen on a fresh clone)."""
    v7, v2, z = np.zeros(7), np.zeros(2), np.eye(4)
    update_state(
        np.zeros((9, 16)),
        np.zeros(24),
        0.0,
        v7,
        v7,
        v7,
        True,
        v2,
        False,
        v7,
        v7,
        np.zeros((6, 7)),
        z,
        z,
        False,
        True,
        np.zeros(N_FLOATS),
        DYNAMIC_OFFSETS,
    )
    joint_torques(v7, v7, v7, v7, v7, v7, v7, v7, v7, v7, np.empty(7), np.empty(7))
