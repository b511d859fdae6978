"""Waypoint velocities for continuous franky motions, and waypoint progress tracking."""

from __future__ import annotations

import numpy as np

from s2r_cli.backends.franky.waypoint_timing import (
    WaypointProgress,
    cartesian_features,
    cartesian_twists,
    joint_velocities,
    rotation_vectors,
    speed_profile,
)
from s2r_cli.geometry.pose import quat_from_axis_angle, quat_mul

V_LIM = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
A_LIM = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


def test_speed_profile_starts_accelerates_cruises_brakes() -> None:
    seg = np.full(100, 0.01)
    v = speed_profile(seg, cruise=0.2, accel=1.0)
    assert v[-1] == 0.0 and v.max() <= 0.2 + 1e-12
    assert v[0] == np.sqrt(2 * 1.0 * 0.01)  # from rest
    assert np.isclose(v[50], 0.2)  # cruise in the middle
    assert np.all(np.diff(v[:10]) >= 0) and np.all(np.diff(v[-10:]) <= 0)
    assert len(speed_profile(np.zeros(0), 0.2, 1.0)) == 0


def test_joint_velocities_follow_path_within_scaled_limits() -> None:
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    Q = q0 + np.linspace(0, 1, 41)[:, None] * np.array([0.4, -0.2, 0.1, 0.3, 0.0, -0.1, 0.5])
    df = 0.3
    V = joint_velocities(Q, V_LIM, A_LIM, df, speed_fraction=0.5, accel_fraction=0.5)
    assert V.shape == (40, 7)
    assert np.all(V[-1] == 0)
    assert np.all(np.abs(V) <= 0.5 * df * V_LIM + 1e-9)
    direction = Q[-1] - Q[0]
    assert np.all(V[:-1] @ direction > 0)  # along the path
    cos = (V[20] @ direction) / (np.linalg.norm(V[20]) * np.linalg.norm(direction))
    assert cos > 0.999
    # a zero-length path gives zero velocities, not NaN
    assert np.all(joint_velocities(np.vstack([q0, q0, q0]), V_LIM, A_LIM, df) == 0)


def test_rotation_vectors_and_twists() -> None:
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    dq = quat_from_axis_angle([0, 0, 1], 0.1)
    quats = np.array([q0, quat_mul(dq, q0), quat_mul(dq, quat_mul(dq, q0))])
    rv = rotation_vectors(quats)
    assert np.allclose(rv, [[0, 0, 0.1], [0, 0, 0.1]], atol=1e-9)
    # sign flips of equivalent quaternions do not create spurious rotation
    assert np.allclose(rotation_vectors(np.array([q0, -q0])), 0.0)
    P = np.array([[0.3 + 0.01 * i, 0.0, 0.4, *q0] for i in range(31)])
    tw = cartesian_twists(P, 1.7, 13.0, 2.5, 25.0, 0.3)
    assert tw.shape == (30, 6) and np.all(tw[-1] == 0)
    assert np.all(tw[:-1, 0] > 0) and np.allclose(tw[:, 1:], 0.0)
    assert tw[:, 0].max() <= 0.5 * 0.3 * 1.7 + 1e-9


def test_progress_is_monotone_and_reaches_the_end() -> None:
    pts = np.array([[0.01 * i, 0.0] for i in range(11)])
    prog = WaypointProgress(pts)
    assert prog.update(np.array([0.0, 0.0])) == 0
    assert prog.update(np.array([0.025, 0.001])) == 2
    assert prog.update(np.array([0.005, 0.0])) == 2  # never back
    assert prog.update(np.array([0.2, 0.0])) <= 2 + prog.window + 1  # bounded jump per update
    for _ in range(3):
        prog.update(np.array([0.2, 0.0]))
    assert prog.segment == prog.n_segments - 1
    # a path that doubles back: the tracker stays on the current pass
    back = np.array([[0.0, 0.0], [0.01, 0.0], [0.02, 0.0], [0.01, 0.0001], [0.0, 0.0001]])
    p2 = WaypointProgress(back)
    assert p2.update(np.array([0.011, 0.0])) == 1
    feats = cartesian_features(np.array([[0, 0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, 0, -1.0]]))
    assert np.allclose(feats[0], feats[1])
