"""Continuous motion through dense waypoints with franky, and knowing which waypoint is next.

franky's waypoint motions plan to each waypoint in turn, with the waypoint's own target
velocity (zero unless given), and never look further ahead. Through the executor's dense paths
(<= 1 cm apart) zero-velocity waypoints make the arm crawl: each segment is planned so the arm
could stop at its end (measured: ~5 cm/s at dynamics 0.3 over a 26 cm path, vs 0.5 m/s for one
waypoint). So every waypoint gets the velocity of a simple time law along the path:

* a path parameter ``s`` = time the path would take with its slowest-limited joint (Cartesian:
  translation or rotation) at franky's velocity limit, segment by segment;
* a speed ``sdot(s) = min(cruise, sqrt(2 a s), sqrt(2 a (S - s)))`` — a cruise at
  ``speed_fraction`` of the dynamics-scaled limits, accelerating from rest at the start and
  braking to rest at the last waypoint within ``accel_fraction`` of the scaled acceleration
  limits (franky's own planner keeps jerk within limits between waypoints);
* the waypoint velocity = ``sdot`` times the path tangent (central differences).

:class:`WaypointProgress` follows the *commanded* configuration along the polyline so the driver
can call the executor's ``on_waypoint(j)`` as the robot starts towards waypoint ``j``.
"""

from __future__ import annotations

import numpy as np

from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import quat_conj, quat_mul


def speed_profile(seg_s: F64, cruise: float, accel: float) -> F64:
    """``sdot`` at the end of every segment (waypoints 1..N; the last is 0) for segment lengths
    ``seg_s`` in path-parameter units, starting from rest."""
    s = np.cumsum(seg_s)
    total = float(s[-1]) if len(s) else 0.0
    sdot = np.minimum.reduce(
        [
            np.full(len(s), cruise),
            np.sqrt(2.0 * accel * s),
            np.sqrt(2.0 * accel * np.maximum(total - s, 0.0)),
        ]
    )
    if len(sdot):
        sdot[-1] = 0.0
    return sdot


def _tangents(D: F64, seg_s: F64) -> F64:
    """Central-difference tangent ``d(value)/ds`` at waypoints 1..N-1 from per-segment deltas ``D``
    ``(N, k)``; zero where the neighbouring segments have no length."""
    span = seg_s[:-1] + seg_s[1:]
    out = np.zeros((len(seg_s), D.shape[1]))
    ok = span > 1e-12
    out[:-1][ok] = (D[:-1][ok] + D[1:][ok]) / span[ok, None]
    return out


def joint_velocities(
    Q: F64,
    v_limit: F64,
    a_limit: F64,
    dynamics_factor: float,
    speed_fraction: float = 0.5,
    accel_fraction: float = 0.5,
) -> F64:
    """Velocities ``(N, 7)`` for waypoints ``Q[1:]`` of a joint path ``Q`` ``(N+1, 7)`` starting at
    ``Q[0]`` (the commanded configuration when the motion starts)."""
    D = np.diff(Q, axis=0)
    seg_s = (np.abs(D) / v_limit).max(axis=1)
    cruise = speed_fraction * dynamics_factor
    accel = accel_fraction * dynamics_factor * float(np.min(a_limit / v_limit))
    return _tangents(D, seg_s) * speed_profile(seg_s, cruise, accel)[:, None]


def rotation_vectors(quats: F64) -> F64:
    """Rotation vectors ``(N-1, 3)`` (base frame) taking each quaternion of ``(N, 4)`` to the next."""
    dq = quat_mul(quats[1:], quat_conj(quats[:-1]))
    dq = np.where(dq[:, 3:4] < 0.0, -dq, dq)
    sin_half = np.linalg.norm(dq[:, :3], axis=1)
    angle = 2.0 * np.arctan2(sin_half, dq[:, 3])
    scale = np.where(sin_half > 1e-12, angle / np.maximum(sin_half, 1e-12), 2.0)
    return dq[:, :3] * scale[:, None]


def cartesian_twists(
    P: F64,
    v_lin: float,
    a_lin: float,
    v_rot: float,
    a_rot: float,
    dynamics_factor: float,
    speed_fraction: float = 0.5,
    accel_fraction: float = 0.5,
) -> F64:
    """Twists ``(N, 6)`` (linear m/s, angular rad/s, base frame) of the TCP at waypoints ``P[1:]``
    of a pose path ``P`` ``(N+1, 7)`` starting at ``P[0]``."""
    D = np.concatenate([np.diff(P[:, :3], axis=0), rotation_vectors(P[:, 3:])], axis=1)
    seg_s = np.maximum(
        np.linalg.norm(D[:, :3], axis=1) / v_lin, np.linalg.norm(D[:, 3:], axis=1) / v_rot
    )
    cruise = speed_fraction * dynamics_factor
    accel = accel_fraction * dynamics_factor * min(a_lin / v_lin, a_rot / v_rot)
    return _tangents(D, seg_s) * speed_profile(seg_s, cruise, accel)[:, None]


class WaypointProgress:
    """Which segment of a polyline ``points`` ``(N+1, k)`` (start + N waypoints) a moving point is
    on; monotone (never goes back), searching ``window`` segments ahead. On segment ``i`` the
    robot is heading for waypoint ``i`` (waypoint ``j`` = ``points[j + 1]``)."""

    def __init__(self, points: F64, window: int = 8) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.window = window
        self.segment = 0

    @property
    def n_segments(self) -> int:
        return len(self.points) - 1

    def update(self, x: F64) -> int:
        lo, hi = self.segment, min(self.n_segments, self.segment + self.window + 1)
        a = self.points[lo:hi]
        b = self.points[lo + 1 : hi + 1]
        ab = b - a
        den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
        t = np.clip(np.einsum("ij,ij->i", np.asarray(x) - a, ab) / den, 0.0, 1.0)
        dist = np.linalg.norm(a + t[:, None] * ab - x, axis=1)
        # past the end of a segment counts as being on the next one
        best = int(np.argmin(dist))
        if t[best] >= 1.0 - 1e-9 and lo + best + 1 < self.n_segments:
            best += 1
        self.segment = max(self.segment, lo + best)
        return self.segment


def cartesian_features(P: F64, rot_scale_m: float = 0.05) -> F64:
    """Pose path -> points for :class:`WaypointProgress`: position and ``rot_scale_m`` times a
    sign-continuous quaternion."""
    q = np.array(P[:, 3:], dtype=np.float64)
    for i in range(1, len(q)):
        if float(np.dot(q[i], q[i - 1])) < 0.0:
            q[i] = -q[i]
    return np.concatenate([P[:, :3], rot_scale_m * q], axis=1)


def align_feature(x_pose: F64, reference_quat: F64, rot_scale_m: float = 0.05) -> F64:
    """Feature of one pose with its quaternion sign matched to ``reference_quat``."""
    q = np.asarray(x_pose[3:], dtype=np.float64)
    if float(np.dot(q, reference_quat)) < 0.0:
        q = -q
    return np.concatenate([x_pose[:3], rot_scale_m * q])
