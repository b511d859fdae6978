"""The one joint-limit check (``geometry.kinematics.check_joint_limits``) and its users: the
executor's plan and both drivers' ``move_joints`` (the sim driver's is also tested in
``tests/test_sim_backend.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2r_cli.backends.franky.driver import FrankyDriver
from s2r_cli.config import ExecutorConfig, SafetyConfig
from s2r_cli.errors import SafetyError
from s2r_cli.execution.executor import Executor
from s2r_cli.geometry.chunks import TargetChunk
from s2r_cli.geometry.kinematics import (
    LIMIT_SLACK_RAD,
    Q_MAX_RAD,
    Q_MIN_RAD,
    READY_Q_RAD,
    FR3Kinematics,
    check_joint_limits,
    in_limits_violation,
)

# Hypothesis runs derandomized: the same examples every run, so CI cannot flake on a new draw.
PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

fractions = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)


def inside(fraction: list[float]) -> np.ndarray:
    return Q_MIN_RAD + np.asarray(fraction) * (Q_MAX_RAD - Q_MIN_RAD)


@PROPERTY
@given(st.lists(fractions, min_size=1, max_size=6))
def test_a_path_within_the_limits_passes_unchanged(rows: list[list[float]]) -> None:
    path = np.array([inside(r) for r in rows])
    np.testing.assert_array_equal(check_joint_limits(path, "here"), path)
    np.testing.assert_array_equal(check_joint_limits(path[0], "here"), path[:1])


@PROPERTY
@given(
    fractions,
    st.integers(1, 6),
    st.data(),
    st.integers(0, 6),
    st.booleans(),
    st.floats(1e-5, 1.0),
)
def test_the_first_target_outside_is_named_in_one_line(
    fraction: list[float], n: int, data: st.DataObject, joint: int, above: bool, beyond: float
) -> None:
    path = np.tile(inside(fraction), (n, 1))
    at = data.draw(st.integers(0, n - 1))
    value = Q_MAX_RAD[joint] + beyond if above else Q_MIN_RAD[joint] - beyond
    path[at:, joint] = value  # every waypoint from ``at`` on is outside: the first is named
    with pytest.raises(SafetyError) as err:
        check_joint_limits(path, "fr3 move_joints")
    assert str(err.value) == (
        f"fr3 move_joints: waypoint {at}: fr3_joint{joint + 1} = {value:.4f} rad outside "
        f"[{Q_MIN_RAD[joint]:.4f}, {Q_MAX_RAD[joint]:.4f}] rad; nothing moved"
    )


@PROPERTY
@given(st.lists(st.floats(-0.3, 1.3), min_size=7, max_size=7), st.floats(0.0, 0.3))
def test_it_refuses_exactly_what_in_limits_violation_names(
    fraction: list[float], margin: float
) -> None:
    q = inside(fraction)
    violation = in_limits_violation(q, margin)
    if violation is None:
        check_joint_limits(q, "goal", margin)
    else:
        with pytest.raises(SafetyError, match="^goal: fr3_joint") as err:
            check_joint_limits(q, "goal", margin)
        assert violation in str(err.value)
        assert "\n" not in str(err.value)


def test_the_drivers_tolerate_float_noise_and_a_margin_shrinks_the_limits() -> None:
    check_joint_limits(Q_MAX_RAD + LIMIT_SLACK_RAD / 2, "driver")
    check_joint_limits(Q_MIN_RAD - LIMIT_SLACK_RAD / 2, "driver")
    with pytest.raises(SafetyError, match="fr3_joint1"):
        check_joint_limits(Q_MIN_RAD - 2 * LIMIT_SLACK_RAD, "driver")
    with pytest.raises(SafetyError, match="fr3_joint1"):
        check_joint_limits(Q_MAX_RAD + LIMIT_SLACK_RAD / 2, "goal", margin_rad=0.0)
    with pytest.raises(SafetyError, match=r"\(the FR3 limits less a 0.01 rad margin\)"):
        check_joint_limits(Q_MAX_RAD, "plan", margin_rad=0.01)


@pytest.mark.parametrize(
    ("q", "message"),
    [
        (np.zeros((3, 6)), r"here: expected shape \(7,\) or \(N, 7\) with N >= 1, got \(3, 6\)"),
        (np.zeros((0, 7)), r"got \(0, 7\)"),
        (np.zeros((2, 2, 7)), r"got \(2, 2, 7\)"),
        (np.full(7, np.nan), "here: joint angles contain NaN or inf; nothing moved"),
        (np.r_[READY_Q_RAD[:6], np.inf], "NaN or inf"),
    ],
)
def test_malformed_targets_are_refused(q: np.ndarray, message: str) -> None:
    with pytest.raises(SafetyError, match=message):
        check_joint_limits(q, "here")


def test_the_executor_plan_keeps_the_safety_margin() -> None:
    kin = FR3Kinematics()
    T0 = kin.fk(READY_Q_RAD)
    # the ready pose's joint 4 (-2.356) is within 0.8 rad of nothing the shrunk range allows
    ex = Executor(kin, ExecutorConfig(), SafetyConfig(joint_margin_rad=0.8))
    targets = TargetChunk(
        np.array([[*(T0[:3] + np.array([0.0, 0.0, -0.01])), *T0[3:]]]), np.zeros(1)
    )
    with pytest.raises(
        SafetyError,
        match=r"^action 0: waypoint 0: fr3_joint\d = .* rad outside .* rad "
        r"\(the FR3 limits less a 0.8 rad margin\); nothing moved$",
    ):
        ex.plan(T0, READY_Q_RAD, targets, False)


def test_the_franky_driver_refuses_an_out_of_limit_target_before_touching_the_robot() -> None:
    # A driver without a robot (its constructor connects to one): any robot access would raise
    # AttributeError, so a SafetyError shows the limits were checked first.
    driver = object.__new__(FrankyDriver)
    driver.name = "fr3"
    q = np.array(READY_Q_RAD)
    q[5] = 4.6  # joint 6 max 4.5169
    with pytest.raises(SafetyError, match=r"^fr3 move_joints: waypoint 1: fr3_joint6 = 4.6000"):
        driver.move_joints(np.stack([READY_Q_RAD, q]))
    with pytest.raises(SafetyError, match=r"^fr3 move_joints: expected shape"):
        driver.move_joints(np.zeros((2, 6)))
