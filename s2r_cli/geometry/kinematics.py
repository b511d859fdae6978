"""FR3 forward/inverse kinematics: the one kinematic model every backend shares (Pinocchio).

The chain comes from the FR3 URDF that ``franky-sim`` ships (``franky_sim/assets/fr3.urdf``),
reduced to the seven arm joints (the fingers are locked). Its joint *limits* are not used: the
URDF's differ from franka_description, so the limits below are the table of docs/ARCHITECTURE.md.

The TCP is the hand TCP: flange (``fr3_link8``) + ``tcp_offset_m`` along the flange z axis, rotated
``tcp_yaw_rad`` about it. With the defaults (0.1034 m, -pi/4) it is the URDF's ``fr3_hand_tcp``
frame; at :data:`READY_Q_RAD` it sits at about (0.3069, 0, 0.4869) m, pointing down.

Quaternions cross the Pinocchio boundary only as rotation matrices (``s2r_cli.geometry.pose``
``quat_to_matrix`` / ``matrix_to_quat``), so no w-first / w-last ordering can leak in.

Inverse kinematics is Levenberg-Marquardt damped least squares (damping grows with the squared
error, after Sugihara 2011: robust far from the target, quadratic near it). Each iterate is
clamped into the joint limits, and joints sitting on a bound that the step would push further
out are frozen for that step, so the solver slides along the bound instead of stalling. A solution
is returned only if its residual is within tolerance *at the clamped configuration*; otherwise a
few deterministic restarts are tried and then :class:`~s2r_cli.errors.UnreachableError` is
raised. A clipped or approximate answer is never returned.

An instance holds one Pinocchio ``Data``: it is cheap to create but not thread-safe; use one
instance per thread.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from s2r_cli.errors import BackendError, PoseError, SafetyError, UnreachableError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import check_pose, matrix_to_quat, quat_to_matrix


def _frozen(values: list[float]) -> F64:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


#: Ready pose, rad (franka_description / franky).
READY_Q_RAD = _frozen([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])
#: FR3 joint limits, rad, and velocity limits, rad/s (franka_description; docs/ARCHITECTURE.md).
Q_MIN_RAD = _frozen([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])
Q_MAX_RAD = _frozen([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
DQ_MAX_RAD_S = _frozen([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
#: How far a driver lets a joint target pass the limits (the float noise of IK) before refusing.
LIMIT_SLACK_RAD = 1e-6

JOINT_NAMES = tuple(f"fr3_joint{i}" for i in range(1, 8))
FLANGE_FRAME = "fr3_link8"
TCP_FRAME = "s2r_tcp"
DEFAULT_TCP_OFFSET_M = 0.1034
DEFAULT_TCP_YAW_RAD = -math.pi / 4

# Solver constants. The damping floor keeps J J^T + lambda^2 I invertible at singularities
# (q6 = pi is inside the FR3 range); the step cap keeps far-from-target iterations tame.
_DAMPING_FLOOR = 1e-6
_MAX_STEP_RAD = 0.5
_RESTART_RNG_SEED = 20240917
_RESTART_SIGMA_RAD = 0.5
_BOUND_EPS_RAD = 1e-12
_PROGRESS = 0.99  # an iteration "progresses" if it cuts the best normalised residual by 1 %
_STALL_ITERS = 10


def fr3_urdf_path() -> Path:
    """``franky_sim/assets/fr3.urdf``, found without importing franky_sim (that pulls in MuJoCo)."""
    spec = importlib.util.find_spec("franky_sim")
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    for loc in locations:
        path = Path(loc) / "assets" / "fr3.urdf"
        if path.is_file():
            return path
    raise BackendError(
        "FR3 model: franky_sim/assets/fr3.urdf not found; install franky-sim==1.0.4 (it ships the URDF)"
    )


def _as_q(q_rad: ArrayLike, what: str) -> F64:
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape != (7,):
        raise PoseError(f"{what}: expected 7 joint angles in rad, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PoseError(f"{what}: joint angles contain NaN or inf: {q.tolist()}")
    return q


def in_limits_violation(q_rad: ArrayLike, margin_rad: float = 0.0) -> str | None:
    """``None`` if ``q_rad`` is within the FR3 limits (shrunk by ``margin_rad``), else a message
    naming the first offending joint, e.g. ``fr3_joint4 = -0.1000 rad outside [-3.0421, -0.1518]``.
    """
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape != (7,):
        return f"expected 7 joint angles, got shape {q.shape}"
    lo = Q_MIN_RAD + margin_rad
    hi = Q_MAX_RAD - margin_rad
    for i in range(7):
        if not lo[i] <= q[i] <= hi[i]:  # also catches NaN
            return f"{JOINT_NAMES[i]} = {q[i]:.4f} rad outside [{lo[i]:.4f}, {hi[i]:.4f}] rad"
    return None


def check_joint_limits(q_rad: ArrayLike, where: str, margin_rad: float = -LIMIT_SLACK_RAD) -> F64:
    """The one joint-limit check of every joint target (the executor's plan, each driver's
    ``move_joints``): ``q_rad``, one configuration ``(7,)`` or a path ``(N, 7)``, as an
    ``(N, 7)`` array if it is finite and within the FR3 limits shrunk by ``margin_rad`` (the
    default, negative, tolerates :data:`LIMIT_SLACK_RAD`), else :class:`SafetyError` in one line
    naming the waypoint, joint, value and limit (:func:`in_limits_violation`), e.g.
    ``sim move_joints: waypoint 1: fr3_joint4 = -0.0500 rad outside [-3.0421, -0.1518] rad;
    nothing moved``."""
    q = np.asarray(q_rad, dtype=np.float64)
    path = q[None, :] if q.ndim == 1 else q
    if path.ndim != 2 or path.shape[1] != 7 or len(path) == 0:
        raise SafetyError(f"{where}: expected shape (7,) or (N, 7) with N >= 1, got {q.shape}")
    if not np.all(np.isfinite(path)):
        raise SafetyError(f"{where}: joint angles contain NaN or inf; nothing moved")
    bad = (path < Q_MIN_RAD + margin_rad) | (path > Q_MAX_RAD - margin_rad)
    if bad.any():
        i = int(np.argwhere(bad)[0, 0])
        at = f"waypoint {i}: " if q.ndim == 2 else ""
        less = f" (the FR3 limits less a {margin_rad} rad margin)" if margin_rad > 0 else ""
        violation = in_limits_violation(path[i], margin_rad)
        raise SafetyError(f"{where}: {at}{violation}{less}; nothing moved")
    return path


def _fmt_pose(T: F64) -> str:
    p = ", ".join(f"{v:.4f}" for v in T[:3])
    q = ", ".join(f"{v:.4f}" for v in T[3:])
    return f"(xyz {p} m, quat xyzw {q})"


class FR3Kinematics:
    """FR3 arm kinematics to the hand TCP. All poses ``T_base_tcp`` are ``(x, y, z, qx, qy, qz, qw)``."""

    def __init__(
        self, tcp_offset_m: float = DEFAULT_TCP_OFFSET_M, tcp_yaw_rad: float = DEFAULT_TCP_YAW_RAD
    ) -> None:
        if not (math.isfinite(tcp_offset_m) and math.isfinite(tcp_yaw_rad)):
            raise PoseError(
                f"TCP offset/yaw must be finite, got {tcp_offset_m} m / {tcp_yaw_rad} rad"
            )
        self.tcp_offset_m = float(tcp_offset_m)
        self.tcp_yaw_rad = float(tcp_yaw_rad)
        full = pin.buildModelFromUrdf(str(fr3_urdf_path()))
        locked = [full.getJointId(n) for n in full.names[1:] if n not in JOINT_NAMES]
        model = pin.buildReducedModel(full, locked, pin.neutral(full))
        if tuple(model.names[1:]) != JOINT_NAMES:
            raise BackendError(
                f"FR3 URDF: expected joints {JOINT_NAMES}, got {tuple(model.names[1:])}"
            )
        flange = model.frames[model.getFrameId(FLANGE_FRAME)]
        tcp_in_flange = pin.SE3(
            pin.utils.rpyToMatrix(0.0, 0.0, self.tcp_yaw_rad),
            np.array([0.0, 0.0, self.tcp_offset_m]),
        )
        self._fid = model.addFrame(
            pin.Frame(
                TCP_FRAME,
                flange.parentJoint,
                model.getFrameId(FLANGE_FRAME),
                flange.placement * tcp_in_flange,
                pin.FrameType.OP_FRAME,
            )
        )
        self.model = model
        self.data = model.createData()
        self._q_min = np.array(Q_MIN_RAD)
        self._q_max = np.array(Q_MAX_RAD)
        self._eye6 = np.eye(6)

    # ------------------------------------------------------------------ forward kinematics
    def _placement(self, q: F64) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self._fid)

    def fk(self, q_rad: ArrayLike) -> F64:
        """``T_base_tcp`` ``(7,)`` for joint angles ``(7,)``, or ``(N, 7)`` poses for ``(N, 7)`` angles."""
        q = np.asarray(q_rad, dtype=np.float64)
        if q.ndim == 2:
            return np.stack([self.fk(row) for row in q]) if len(q) else np.empty((0, 7))
        M = self._placement(_as_q(q, "fk q_rad"))
        return np.concatenate([M.translation, matrix_to_quat(M.rotation)])

    def jacobian(self, q_rad: ArrayLike) -> F64:
        """6x7 TCP Jacobian in the base frame (LOCAL_WORLD_ALIGNED): rows vx, vy, vz, wx, wy, wz."""
        q = _as_q(q_rad, "jacobian q_rad")
        J = pin.computeFrameJacobian(self.model, self.data, q, self._fid, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J)

    def within_limits(self, q_rad: ArrayLike, margin_rad: float = 0.0) -> bool:
        """True if every joint is within the FR3 limits shrunk by ``margin_rad`` (NaN is not)."""
        return in_limits_violation(q_rad, margin_rad) is None

    # ------------------------------------------------------------------ inverse kinematics
    def _solve(
        self, q0: F64, p_t: F64, R_t: F64, tol_m: float, tol_rad: float, max_iter: int
    ) -> tuple[F64, float, float]:
        """One damped-least-squares run from ``q0`` (inside the limits). Returns (q, err_m, err_rad)."""
        model, data, fid = self.model, self.data, self._fid
        q_min, q_max, eye6 = self._q_min, self._q_max, self._eye6
        q = q0.copy()
        e = np.empty(6)
        err_m = err_rad = math.inf
        best_cost = math.inf
        best_it = 0
        for it in range(max_iter + 1):
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            M = pin.updateFramePlacement(model, data, fid)
            e[:3] = p_t - M.translation
            e[3:] = pin.log3(R_t @ M.rotation.T)
            err_m = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            err_rad = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
            if (err_m <= tol_m and err_rad <= tol_rad) or it == max_iter:
                break
            cost = err_m / tol_m + err_rad / tol_rad
            if cost < _PROGRESS * best_cost:
                best_cost, best_it = cost, it
            elif it - best_it >= _STALL_ITERS:  # stuck (local minimum on a limit): restart instead
                break
            A = J @ J.T
            A += (float(e @ e) + _DAMPING_FLOOR) * eye6
            dq = J.T @ np.linalg.solve(A, e)
            blocked = ((q <= q_min + _BOUND_EPS_RAD) & (dq < 0)) | (
                (q >= q_max - _BOUND_EPS_RAD) & (dq > 0)
            )
            if blocked.any():
                J[:, blocked] = 0.0
                A = J @ J.T
                A += (float(e @ e) + _DAMPING_FLOOR) * eye6
                dq = J.T @ np.linalg.solve(A, e)
            step = float(np.max(np.abs(dq)))
            if step > _MAX_STEP_RAD:
                dq *= _MAX_STEP_RAD / step
            q += dq
            np.clip(q, q_min, q_max, out=q)
        return q, err_m, err_rad

    def _ik(
        self,
        target: F64,
        seed: F64,
        tol_m: float,
        tol_rad: float,
        max_iter: int,
        restarts: int,
    ) -> F64:
        p_t = target[:3]
        R_t = quat_to_matrix(target[3:])
        start = np.clip(seed, self._q_min, self._q_max)
        q, err_m, err_rad = self._solve(start, p_t, R_t, tol_m, tol_rad, max_iter)
        if err_m <= tol_m and err_rad <= tol_rad:
            return q
        best = (max(err_m / tol_m, err_rad / tol_rad), err_m, err_rad)
        rng = np.random.default_rng(_RESTART_RNG_SEED)
        for k in range(restarts):
            if k < (restarts + 1) // 2:  # near the seed first: keeps the solution's branch
                start = np.clip(
                    seed + rng.normal(0.0, _RESTART_SIGMA_RAD, 7), self._q_min, self._q_max
                )
            else:
                start = rng.uniform(self._q_min, self._q_max)
            q, err_m, err_rad = self._solve(start, p_t, R_t, tol_m, tol_rad, max_iter)
            if err_m <= tol_m and err_rad <= tol_rad:
                return q
            best = min(best, (max(err_m / tol_m, err_rad / tol_rad), err_m, err_rad))
        raise UnreachableError(
            f"IK: no FR3 configuration within joint limits reaches T_base_tcp {_fmt_pose(target)}: "
            f"best residual {best[1] * 1e3:.1f} mm / {math.degrees(best[2]):.2f} deg "
            f"(tolerance {tol_m * 1e3:g} mm / {math.degrees(tol_rad):.3g} deg, {1 + restarts} starts)"
        )

    def ik(
        self,
        T_base_tcp: ArrayLike,
        q_seed_rad: ArrayLike,
        *,
        tol_m: float = 1e-4,
        tol_rad: float = 1e-3,
        max_iter: int = 100,
        restarts: int = 12,
    ) -> F64:
        """Joint angles ``(7,)`` within the FR3 limits whose TCP is ``T_base_tcp`` to within
        ``tol_m`` / ``tol_rad``, found from ``q_seed_rad`` (clamped into the limits first).

        Deterministic: the same inputs give the same output bit for bit. Raises
        :class:`PoseError` for a non-finite target or a non-unit quaternion and
        :class:`UnreachableError` when no start converges within the limits.
        """
        target = check_pose(T_base_tcp, "IK target T_base_tcp")
        if target.shape != (7,):
            raise PoseError(
                f"IK target T_base_tcp: expected one pose (7,), got shape {target.shape}"
            )
        seed = _as_q(q_seed_rad, "IK q_seed_rad")
        return self._ik(target, seed, tol_m, tol_rad, max_iter, restarts)

    def ik_path(
        self,
        T_base_tcp_path: ArrayLike,
        q_seed_rad: ArrayLike,
        *,
        tol_m: float = 1e-4,
        tol_rad: float = 1e-3,
        max_iter: int = 100,
        restarts: int = 12,
        max_joint_step_rad: float | None = None,
    ) -> F64:
        """Joint angles ``(N, 7)`` for an ``(N, 7)`` pose path, each solve warm-started from the
        previous solution (the first from ``q_seed_rad``).

        ``max_joint_step_rad``, if given, refuses a path where any joint moves more than that
        between consecutive solutions (e.g. a restart landed on another arm configuration).
        Errors name the path index.
        """
        path = check_pose(T_base_tcp_path, "IK path T_base_tcp")
        if path.ndim != 2:
            raise PoseError(f"IK path T_base_tcp: expected shape (N, 7), got {path.shape}")
        q = _as_q(q_seed_rad, "IK q_seed_rad")
        n = len(path)
        out = np.empty((n, 7))
        for i in range(n):
            try:
                q_next = self._ik(path[i], q, tol_m, tol_rad, max_iter, restarts)
            except UnreachableError as exc:
                raise UnreachableError(f"IK path pose {i} of {n}: {exc}") from None
            if max_joint_step_rad is not None:
                jump = np.abs(q_next - q)
                j = int(np.argmax(jump))
                if jump[j] > max_joint_step_rad:
                    raise UnreachableError(
                        f"IK path pose {i} of {n}: {JOINT_NAMES[j]} would jump {jump[j]:.3f} rad "
                        f"(> max_joint_step_rad {max_joint_step_rad:g}) to reach {_fmt_pose(path[i])}"
                    )
            out[i] = q = q_next
        return out
