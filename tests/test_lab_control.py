"""The lean tick's velocity feed-forward estimate against the rule franky-sim's own tick gets
(``server_loop.add_velocity_feedforward``), on the same target sequences. No lab server: the
controllers that need franky-sim's robot are compared with its tick in ``test_lab_tick.py``."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from s2r_cli.backends.lab.control import VelocityFeedforward
from s2r_cli.backends.lab.server_loop import DQ_MAX, add_velocity_feedforward

PROPERTY = settings(max_examples=100, deadline=None, derandomize=True)


class _Robot:
    """What ``add_velocity_feedforward`` wraps: a joint position controller that calls the
    torque controller; the torques it adds are kept."""

    def __init__(self) -> None:
        self.kv = np.ones(7)
        self.extra: list[np.ndarray] = []

    def _joint_position_control(self, target_q: Any) -> None:
        self.torque_control(np.zeros(7))

    def torque_control(self, torques: Any, has_new_command: bool = True) -> None:
        self.extra.append(np.asarray(torques, dtype=np.float64))


@PROPERTY
@given(st.lists(st.tuples(st.integers(0, 3), st.floats(-0.01, 0.01)), min_size=1, max_size=40))
def test_the_estimate_is_the_rule_of_franky_sims_tick(steps: list[tuple[int, float]]) -> None:
    robot = _Robot()
    add_velocity_feedforward(robot)
    lean = VelocityFeedforward(DQ_MAX)
    q = np.linspace(-0.5, 0.5, 7)
    for repeats, dq in steps:
        q = q + dq  # a new target, then held for ``repeats`` ticks
        for _ in range(1 + repeats):
            robot._joint_position_control(q.copy())
            np.testing.assert_array_equal(lean.update(q.copy()), robot.extra[-1])


def test_a_held_target_stops_the_estimate_and_a_jump_is_bounded() -> None:
    ff = VelocityFeedforward(DQ_MAX)
    q = np.zeros(7)
    assert not ff.update(q).any()
    np.testing.assert_allclose(ff.update(q + 0.001), np.full(7, 1.0))  # 1 mrad per 1 ms tick
    np.testing.assert_allclose(ff.update(q + 0.001), np.full(7, 1.0))  # kept while repeated
    ff.update(q + 0.001)
    assert not ff.update(q + 0.001).any()  # the third repeat: stopped
    np.testing.assert_array_equal(ff.update(q + 1.0), DQ_MAX)
