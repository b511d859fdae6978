"""Poses and quaternions.

A pose is a 7-vector ``(x, y, z, qx, qy, qz, qw)``: position in metres, orientation as a unit
quaternion in ROS / PyBullet / scipy order (``w`` last). Arrays of poses are ``(N, 7)``.
``T_a_b`` names the pose of frame ``b`` expressed in frame ``a``; ``compose(T_a_b, T_b_c)`` is
``T_a_c``. Every function refuses NaN/inf and zero quaternions with :class:`PoseError`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from s2r_cli.errors import PoseError
from s2r_cli.geometry.arrays import F64

#: A quaternion whose norm differs from 1 by more than this is refused where unit input is required.
UNIT_TOLERANCE = 1e-3


def _finite(a: ArrayLike, what: str, shape_tail: tuple[int, ...]) -> F64:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape[-len(shape_tail) :] != shape_tail:
        raise PoseError(
            f"{what}: expected shape (..., {', '.join(map(str, shape_tail))}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise PoseError(f"{what}: contains NaN or inf: {arr.tolist()}")
    return arr


def normalize_quat(q: ArrayLike, what: str = "quaternion") -> F64:
    """Unit quaternion(s) ``(..., 4)``, sign chosen with ``w >= 0``; refuses zero or non-finite input."""
    arr = _finite(q, what, (4,))
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise PoseError(f"{what}: zero quaternion cannot be normalised")
    out = arr / norm
    return np.where(out[..., 3:4] < 0.0, -out, out)


def check_unit_quat(q: ArrayLike, what: str = "quaternion", tol: float = UNIT_TOLERANCE) -> F64:
    """Return ``q`` normalised if its norm is within ``tol`` of 1, else raise :class:`PoseError`."""
    arr = _finite(q, what, (4,))
    norm = np.linalg.norm(arr, axis=-1)
    if np.any(np.abs(norm - 1.0) > tol):
        worst = float(np.ravel(norm)[np.argmax(np.abs(np.ravel(norm) - 1.0))])
        raise PoseError(f"{what}: not a unit quaternion (norm {worst:.6g}, expected 1 ± {tol})")
    return normalize_quat(arr, what)


def check_pose(pose: ArrayLike, what: str = "pose") -> F64:
    """Validate a pose 7-vector (or ``(N, 7)`` array): finite, unit quaternion. Returns it normalised."""
    arr = _finite(pose, what, (7,))
    out = arr.copy()
    out[..., 3:] = check_unit_quat(arr[..., 3:], f"{what} quaternion")
    return out


def quat_mul(q1: ArrayLike, q2: ArrayLike) -> F64:
    """Hamilton product ``q1 * q2`` (apply ``q2`` first, then ``q1``), ``(x, y, z, w)`` order."""
    a = np.asarray(q1, dtype=np.float64)
    b = np.asarray(q2, dtype=np.float64)
    x1, y1, z1, w1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    x2, y2, z2, w2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_conj(q: ArrayLike) -> F64:
    """Conjugate (the inverse of a unit quaternion)."""
    arr = np.asarray(q, dtype=np.float64).copy()
    arr[..., :3] *= -1.0
    return arr


def quat_rotate(q: ArrayLike, v: ArrayLike) -> F64:
    """Rotate vector(s) ``v`` ``(..., 3)`` by unit quaternion(s) ``q``."""
    qa = np.asarray(q, dtype=np.float64)
    va = np.asarray(v, dtype=np.float64)
    u = qa[..., :3]
    w = qa[..., 3:4]
    t = 2.0 * np.cross(u, va)
    return va + w * t + np.cross(u, t)


def quat_angle(q1: ArrayLike, q2: ArrayLike) -> F64:
    """Rotation angle in radians between two unit quaternions, in ``[0, pi]``."""
    d = np.abs(np.sum(np.asarray(q1) * np.asarray(q2), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def quat_to_matrix(q: ArrayLike) -> F64:
    """3x3 rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(q, dtype=np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: ArrayLike) -> F64:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    return normalize_quat(q)


def quat_from_axis_angle(axis: ArrayLike, angle_rad: float) -> F64:
    """Unit quaternion rotating by ``angle_rad`` about ``axis`` (need not be unit)."""
    ax = np.asarray(axis, dtype=np.float64)
    ax = ax / np.linalg.norm(ax)
    return np.concatenate([ax * math.sin(angle_rad / 2.0), [math.cos(angle_rad / 2.0)]])


def slerp(q0: ArrayLike, q1: ArrayLike, s: float | ArrayLike) -> F64:
    """Spherical linear interpolation from ``q0`` (``s=0``) to ``q1`` (``s=1``) along the short arc."""
    a = normalize_quat(q0)
    b = normalize_quat(q1)
    dot = float(np.dot(a, b))
    if dot < 0.0:
        b, dot = -b, -dot
    s_arr = np.asarray(s, dtype=np.float64)[..., None]
    if dot > 0.9995:
        out = a + s_arr * (b - a)
    else:
        theta = math.acos(min(dot, 1.0))
        out = (np.sin((1.0 - s_arr) * theta) * a + np.sin(s_arr * theta) * b) / math.sin(theta)
    return normalize_quat(out)


def compose(T_a_b: ArrayLike, T_b_c: ArrayLike) -> F64:
    """``T_a_c = T_a_b * T_b_c``."""
    ab = check_pose(T_a_b, "T_a_b")
    bc = check_pose(T_b_c, "T_b_c")
    p = ab[..., :3] + quat_rotate(ab[..., 3:], bc[..., :3])
    q = normalize_quat(quat_mul(ab[..., 3:], bc[..., 3:]))
    return np.concatenate([p, q], axis=-1)


def inverse(T_a_b: ArrayLike) -> F64:
    """``T_b_a``, the inverse of ``T_a_b``."""
    ab = check_pose(T_a_b, "T_a_b")
    qi = quat_conj(ab[..., 3:])
    p = -quat_rotate(qi, ab[..., :3])
    return np.concatenate([p, normalize_quat(qi)], axis=-1)


def apply_delta(T_base_prev: ArrayLike, delta7: ArrayLike) -> F64:
    """Apply an action delta ``(dx, dy, dz, dqx, dqy, dqz, dqw)`` in the base frame.

    ``p_next = p_prev + dp`` and ``q_next = dq * q_prev`` (rotation applied in the base frame), the
    convention of s2r's action space.
    """
    prev = check_pose(T_base_prev, "pose")
    d = _finite(delta7, "action delta", (7,)).copy()
    d[..., 3:] = check_unit_quat(d[..., 3:], "action rotation delta")
    return apply_delta_unchecked(prev, d)


def apply_delta_unchecked(prev: F64, d: F64) -> F64:
    """:func:`apply_delta` for inputs already validated (hot loops)."""
    q = quat_mul(d[..., 3:], prev[..., 3:])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    return np.concatenate([prev[..., :3] + d[..., :3], q], axis=-1)


def delta(T_base_prev: ArrayLike, T_base_next: ArrayLike) -> F64:
    """The action delta taking ``T_base_prev`` to ``T_base_next`` (inverse of :func:`apply_delta`)."""
    prev = check_pose(T_base_prev, "pose")
    nxt = check_pose(T_base_next, "pose")
    dp = nxt[..., :3] - prev[..., :3]
    dq = normalize_quat(quat_mul(nxt[..., 3:], quat_conj(prev[..., 3:])))
    return np.concatenate([dp, dq], axis=-1)


def interpolate(
    T_base_a: ArrayLike, T_base_b: ArrayLike, max_step_m: float, max_step_rad: float = 0.1
) -> F64:
    """Poses from ``a`` (excluded) to ``b`` (included), no step longer than ``max_step_m`` metres
    in position nor ``max_step_rad`` in orientation. Position is linear, orientation slerped.

    Returns an ``(n, 7)`` array with ``n >= 1``; ``n = 1`` (just ``b``) when the poses are close.
    """
    if not max_step_m > 0 or not max_step_rad > 0:
        raise PoseError(
            f"interpolation step must be positive, got {max_step_m} m / {max_step_rad} rad"
        )
    a = check_pose(T_base_a, "interpolation start")
    b = check_pose(T_base_b, "interpolation end")
    return interpolate_unchecked(a, b, max_step_m, max_step_rad)


def interpolate_unchecked(a: F64, b: F64, max_step_m: float, max_step_rad: float) -> F64:
    """:func:`interpolate` for validated unit-quaternion poses (hot loops)."""
    dist_m = math.sqrt(float(np.dot(b[:3] - a[:3], b[:3] - a[:3])))
    dot = abs(float(np.dot(a[3:], b[3:])))
    ang_rad = 2.0 * math.acos(min(dot, 1.0))
    n = max(1, math.ceil(dist_m / max_step_m - 1e-9), math.ceil(ang_rad / max_step_rad - 1e-9))
    if n == 1:
        return b[None].copy()
    s = np.arange(1, n + 1, dtype=np.float64) / n
    p = a[:3] + s[:, None] * (b[:3] - a[:3])
    q = slerp(a[3:], b[3:], s) if ang_rad > 1e-9 else np.repeat(b[None, 3:], n, axis=0)
    return np.concatenate([p, q], axis=-1)


def interpolate_path(path: ArrayLike, max_step_m: float, max_step_rad: float = 0.1) -> F64:
    """Densify an ``(N, 7)`` path so no step exceeds the limits; keeps every original pose."""
    arr = check_pose(path, "path")
    if arr.ndim != 2 or len(arr) == 0:
        raise PoseError(f"path: expected (N, 7) with N >= 1, got {arr.shape}")
    out = [arr[:1]]
    for i in range(1, len(arr)):
        out.append(interpolate(arr[i - 1], arr[i], max_step_m, max_step_rad))
    return np.concatenate(out, axis=0)
