"""FR3 kinematics: ready pose, fk/ik round trips, limits, errors, and agreement with PyBullet's Panda."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pybullet
import pybullet_data
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pybullet_utils import bullet_client

from s2r_cli.errors import PoseError, UnreachableError
from s2r_cli.geometry.kinematics import (
    JOINT_NAMES,
    Q_MAX_RAD,
    Q_MIN_RAD,
    READY_Q_RAD,
    FR3Kinematics,
    in_limits_violation,
)
from s2r_cli.geometry.pose import compose, normalize_quat, quat_from_axis_angle, quat_mul
from s2r_cli.geometry.pose import quat_to_matrix as q2R

# Hypothesis runs derandomized: the same examples every run, so CI cannot flake on a new draw.
PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

DOWN_XYZW = np.array([1.0, 0.0, 0.0, 0.0])  # TCP z axis pointing down, hand x along base x


@pytest.fixture(scope="module")
def kin() -> FR3Kinematics:
    return FR3Kinematics()


def rot_err_rad(qa: np.ndarray, qb: np.ndarray) -> float:
    """Rotation angle between two quaternions via log3 (precise for small angles, unlike arccos)."""
    return float(np.linalg.norm(pin.log3(q2R(normalize_quat(qa)).T @ q2R(normalize_quat(qb)))))


def q_in_limits() -> st.SearchStrategy[np.ndarray]:
    return st.tuples(
        *[st.floats(float(lo), float(hi)) for lo, hi in zip(Q_MIN_RAD, Q_MAX_RAD, strict=True)]
    ).map(np.array)


def perturbation(scale_rad: float) -> st.SearchStrategy[np.ndarray]:
    return st.lists(st.floats(-scale_rad, scale_rad), min_size=7, max_size=7).map(np.array)


def assert_reaches(kin: FR3Kinematics, q: np.ndarray, T_target: np.ndarray) -> None:
    T = kin.fk(q)
    assert np.linalg.norm(T[:3] - T_target[:3]) <= 1e-4 + 1e-9
    assert rot_err_rad(T[3:], T_target[3:]) <= 1e-3 + 1e-9


# --------------------------------------------------------------------------- forward kinematics
def test_ready_pose_tcp_position_and_pointing_down(kin: FR3Kinematics) -> None:
    T = kin.fk(READY_Q_RAD)
    assert np.linalg.norm(T[:3] - [0.3069, 0.0, 0.4869]) < 1e-3
    z_axis = q2R(T[3:])[:, 2]
    assert np.allclose(z_axis, [0.0, 0.0, -1.0], atol=1e-9)
    assert rot_err_rad(T[3:], DOWN_XYZW) < 1e-9  # hand x axis along base x: no yaw


def test_default_tcp_is_the_urdf_hand_tcp_frame(kin: FR3Kinematics) -> None:
    fid = kin.model.getFrameId("fr3_hand_tcp")
    rng = np.random.default_rng(3)
    for q in rng.uniform(Q_MIN_RAD, Q_MAX_RAD, (20, 7)):
        pin.framesForwardKinematics(kin.model, kin.data, q)
        M = kin.data.oMf[fid]
        T = kin.fk(q)
        assert np.allclose(T[:3], M.translation, atol=1e-12)
        assert np.allclose(q2R(T[3:]), M.rotation, atol=1e-12)


def test_tcp_offset_and_yaw_parameters_move_the_tcp_in_the_flange_frame() -> None:
    flange = FR3Kinematics(tcp_offset_m=0.0, tcp_yaw_rad=0.0)
    custom = FR3Kinematics(tcp_offset_m=0.2, tcp_yaw_rad=0.3)
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.9, -0.6])
    expected = compose(flange.fk(q), np.r_[0.0, 0.0, 0.2, quat_from_axis_angle([0, 0, 1], 0.3)])
    T = custom.fk(q)
    assert np.allclose(T[:3], expected[:3], atol=1e-12)
    assert rot_err_rad(T[3:], expected[3:]) < 1e-9


def test_fk_batch_matches_single(kin: FR3Kinematics) -> None:
    qs = np.random.default_rng(4).uniform(Q_MIN_RAD, Q_MAX_RAD, (5, 7))
    assert np.array_equal(kin.fk(qs), np.stack([kin.fk(q) for q in qs]))


@PROPERTY
@given(q=q_in_limits())
def test_jacobian_matches_finite_differences_in_base_frame(
    kin: FR3Kinematics, q: np.ndarray
) -> None:
    J = kin.jacobian(q)
    assert J.shape == (6, 7)
    h = 1e-6
    T0 = kin.fk(q)
    R0 = q2R(T0[3:])
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        T1 = kin.fk(q + dq)
        v = (T1[:3] - T0[:3]) / h
        w = pin.log3(q2R(T1[3:]) @ R0.T) / h  # base-frame angular velocity
        assert np.allclose(J[:3, i], v, atol=1e-5)
        assert np.allclose(J[3:, i], w, atol=1e-5)


# --------------------------------------------------------------------------- inverse kinematics
@PROPERTY
@given(q=q_in_limits(), dq=perturbation(0.15))
def test_ik_round_trip_from_perturbed_seed(
    kin: FR3Kinematics, q: np.ndarray, dq: np.ndarray
) -> None:
    T = kin.fk(q)
    q_ik = kin.ik(T, q + dq)
    assert kin.within_limits(q_ik)
    assert_reaches(kin, q_ik, T)


@PROPERTY
@given(
    q=st.tuples(
        *[
            st.floats(float(lo) - 0.4, float(hi) + 0.4)
            for lo, hi in zip(Q_MIN_RAD, Q_MAX_RAD, strict=True)
        ]
    ).map(np.array),
    dq=perturbation(0.3),
)
def test_ik_either_reaches_within_limits_or_raises(
    kin: FR3Kinematics, q: np.ndarray, dq: np.ndarray
) -> None:
    """Targets made from configurations up to 0.4 rad past the limits, and seeds outside them:
    the answer is a configuration within limits that reaches the target, or UnreachableError."""
    T = kin.fk(q)
    try:
        q_ik = kin.ik(T, q + dq)
    except UnreachableError as exc:
        assert "\n" not in str(exc) and "mm" in str(exc) and "deg" in str(exc)
        return
    assert kin.within_limits(q_ik), in_limits_violation(q_ik)
    assert_reaches(kin, q_ik, T)


@PROPERTY
@given(
    x=st.floats(0.30, 0.65),
    y=st.floats(-0.25, 0.25),
    z=st.floats(0.03, 0.40),
    yaw=st.floats(-math.pi / 4, math.pi / 4),
)
def test_tabletop_workspace_is_reachable_from_ready(
    kin: FR3Kinematics, x: float, y: float, z: float, yaw: float
) -> None:
    """TCP pointing down anywhere over the table in front of the robot: reachable from READY."""
    quat = quat_mul(quat_from_axis_angle([0, 0, 1], yaw), DOWN_XYZW)
    T = np.r_[x, y, z, quat]
    q_ik = kin.ik(T, READY_Q_RAD)
    assert kin.within_limits(q_ik)
    assert_reaches(kin, q_ik, T)


def test_ik_is_deterministic_across_instances() -> None:
    a, b = FR3Kinematics(), FR3Kinematics()
    rng = np.random.default_rng(5)
    for q in rng.uniform(Q_MIN_RAD, Q_MAX_RAD, (10, 7)):
        T = a.fk(q)
        assert np.array_equal(a.ik(T, READY_Q_RAD), b.ik(T, READY_Q_RAD))


def test_ik_returns_the_seed_when_it_already_reaches(kin: FR3Kinematics) -> None:
    assert np.array_equal(kin.ik(kin.fk(READY_Q_RAD), READY_Q_RAD), READY_Q_RAD)


def test_unreachable_target_raises_one_line_with_residual(kin: FR3Kinematics) -> None:
    with pytest.raises(UnreachableError) as info:
        kin.ik(np.r_[2.0, 0.0, 0.5, DOWN_XYZW], READY_Q_RAD)
    msg = str(info.value)
    assert "\n" not in msg
    assert "2.0000" in msg  # names the target
    residual_mm = float(msg.split("best residual ")[1].split(" mm")[0])
    assert residual_mm > 900  # the arm reaches ~1 m from its base: at least ~0.9 m short
    assert "deg" in msg


def test_ik_path_is_continuous_and_names_the_failing_index(kin: FR3Kinematics) -> None:
    T0 = kin.fk(READY_Q_RAD)
    steps = np.linspace(0.0, 0.15, 16)
    path = np.array([np.r_[T0[0] + s, T0[1] - s, T0[2] - 2 * s, T0[3:]] for s in steps])
    Q = kin.ik_path(path, READY_Q_RAD, max_joint_step_rad=0.1)
    assert Q.shape == (16, 7)
    for q, T in zip(Q, path, strict=True):
        assert kin.within_limits(q)
        assert_reaches(kin, q, T)
    bad = path.copy()
    bad[9, :3] = [2.0, 0.0, 0.5]
    with pytest.raises(UnreachableError, match=r"^IK path pose 9 of 16: "):
        kin.ik_path(bad, READY_Q_RAD)


@pytest.mark.parametrize(
    "target",
    [
        [0.4, 0.0, np.nan, 1.0, 0.0, 0.0, 0.0],
        [0.4, 0.0, 0.3, np.inf, 0.0, 0.0, 0.0],
        [0.4, 0.0, 0.3, 0.5, 0.0, 0.0, 0.0],  # norm 0.5
        [0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0],  # zero quaternion
        [0.4, 0.0, 0.3, 1.0, 0.0, 0.0],  # 6 values
    ],
)
def test_bad_target_raises_pose_error(kin: FR3Kinematics, target: list[float]) -> None:
    with pytest.raises(PoseError):
        kin.ik(target, READY_Q_RAD)


def test_bad_seed_or_q_raises_pose_error(kin: FR3Kinematics) -> None:
    T = kin.fk(READY_Q_RAD)
    with pytest.raises(PoseError, match="q_seed_rad"):
        kin.ik(T, np.r_[READY_Q_RAD[:6], np.nan])
    with pytest.raises(PoseError, match="shape"):
        kin.fk(READY_Q_RAD[:6])


def test_limits_helpers_name_the_joint(kin: FR3Kinematics) -> None:
    assert kin.within_limits(READY_Q_RAD)
    assert in_limits_violation(READY_Q_RAD) is None
    q = np.array(READY_Q_RAD)
    q[3] = -0.1
    assert not kin.within_limits(q)
    msg = in_limits_violation(q)
    assert msg is not None and msg.startswith(JOINT_NAMES[3])
    assert not kin.within_limits(Q_MAX_RAD, margin_rad=0.01)
    assert kin.within_limits(Q_MAX_RAD) and kin.within_limits(Q_MIN_RAD)
    assert not kin.within_limits(np.r_[READY_Q_RAD[:6], np.nan])


def test_limit_arrays_are_read_only() -> None:
    with pytest.raises(ValueError):
        Q_MIN_RAD[0] = 0.0


# --------------------------------------------------------------------------- PyBullet cross-check
@pytest.fixture(scope="module")
def panda():
    """PyBullet's Panda (pybullet_data), the sim backend's arm model, in DIRECT mode."""
    bc = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    rid = bc.loadURDF(pybullet_data.getDataPath() + "/franka_panda/panda.urdf", useFixedBase=True)
    joints = {bc.getJointInfo(rid, j)[1].decode(): j for j in range(bc.getNumJoints(rid))}
    links = {bc.getJointInfo(rid, j)[12].decode(): j for j in range(bc.getNumJoints(rid))}
    arm = [joints[f"panda_joint{i}"] for i in range(1, 8)]

    def link_pose(q: np.ndarray, link: str) -> np.ndarray:
        for j, a in zip(arm, q, strict=True):
            bc.resetJointState(rid, j, float(a))
        state = bc.getLinkState(rid, links[link], computeForwardKinematics=True)
        return np.r_[state[4], state[5]]  # URDF link frame ([0], [1] would be the centre of mass)

    yield link_pose
    bc.disconnect()


@settings(max_examples=200, deadline=None, derandomize=True)
@given(q=q_in_limits())
def test_pybullet_panda_agrees_with_fr3_model(kin: FR3Kinematics, panda, q: np.ndarray) -> None:
    """Panda and FR3 share DH parameters. PyBullet's panda_hand + 0.1034 m is our TCP; its
    panda_grasptarget is the same frame shifted +1.6 mm along the TCP z axis (0.105 vs 0.1034),
    with no rotation offset."""
    T = kin.fk(q)
    hand_tcp = compose(panda(q, "panda_hand"), [0.0, 0.0, 0.1034, 0.0, 0.0, 0.0, 1.0])
    assert np.linalg.norm(hand_tcp[:3] - T[:3]) < 1e-6
    assert rot_err_rad(hand_tcp[3:], T[3:]) < 1e-5

    grasp = panda(q, "panda_grasptarget")
    assert np.linalg.norm(grasp[:3] - T[:3]) < 2e-3
    assert math.degrees(rot_err_rad(grasp[3:], T[3:])) < 1.0
    expected = compose(T, [0.0, 0.0, 0.105 - 0.1034, 0.0, 0.0, 0.0, 1.0])
    assert np.linalg.norm(grasp[:3] - expected[:3]) < 1e-6
    assert rot_err_rad(grasp[3:], T[3:]) < 1e-5
