"""The shared executor and the safety envelope.

A recording fake driver checks what the executor sends (the layer above the driver); the real
PyBullet driver checks that the motion follows the targets.
"""

import numpy as np
import pytest

from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.config import Config, ExecutorConfig, SafetyConfig
from s2r_cli.errors import SafetyError, UnreachableError
from s2r_cli.execution.executor import Executor
from s2r_cli.execution.safety import check_speed
from s2r_cli.geometry.chunks import TargetChunk, actions_from_path, chain_open_loop
from s2r_cli.geometry.kinematics import READY_Q_RAD, FR3Kinematics

KIN = FR3Kinematics()
T0 = KIN.fk(READY_Q_RAD)


class FakeDriver:
    """Logs every call; the robot "arrives" instantly."""

    name = "fake"

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def set_gripper(self, closed, listener=None):
        self.calls.append(("gripper", closed))

    def move_joints(self, q_path, listener=None, on_waypoint=None):
        for j in range(len(q_path)):
            if on_waypoint is not None:
                on_waypoint(j)
        self.calls.append(("joints", np.asarray(q_path)))

    def move_cartesian(self, poses, listener=None, on_waypoint=None):
        for j in range(len(poses)):
            if on_waypoint is not None:
                on_waypoint(j)
        self.calls.append(("cartesian", np.asarray(poses)))


def straight_targets(n: int, step: np.ndarray, close_at: int | None = None) -> TargetChunk:
    poses = np.array([np.concatenate([T0[:3] + (i + 1) * step, T0[3:]]) for i in range(n)])
    grip = np.zeros(n)
    if close_at is not None:
        grip[close_at:] = 1.0
    return TargetChunk(poses, grip)


def test_interpolation_step_and_ik_stay_within_limits():
    ex = Executor(KIN, ExecutorConfig(max_step_m=0.005), SafetyConfig())
    targets = straight_targets(6, np.array([0.0, 0.0, -0.03]))
    plan = ex.plan(T0, READY_Q_RAD, targets, False)
    dense = np.vstack([T0[None], *[a.T_base_path for a in plan.actions]])
    assert np.all(np.linalg.norm(np.diff(dense[:, :3], axis=0), axis=1) <= 0.005 + 1e-9)
    for a in plan.actions:
        assert np.allclose(a.T_base_path[-1], a.T_base_target)
        for q in a.q_path_rad:
            assert KIN.within_limits(q)
            # IK really reaches every interpolated pose
        assert np.allclose(KIN.fk(a.q_path_rad[-1])[:3], a.T_base_target[:3], atol=2e-4)


def test_gripper_change_pauses_the_motion_and_actions_are_announced_in_order():
    ex = Executor(KIN, ExecutorConfig(), SafetyConfig())
    plan = ex.plan(
        T0, READY_Q_RAD, straight_targets(6, np.array([0.0, 0.01, -0.02]), close_at=3), False
    )
    driver, seen = FakeDriver(), []
    ex.run(driver, plan, on_action_start=lambda a: seen.append(a.index))
    assert seen == list(range(6))
    kinds = [c[0] for c in driver.calls]
    assert kinds == ["joints", "gripper", "joints"]  # one motion per run, a pause at the change
    assert driver.calls[1] == ("gripper", True)


def test_cartesian_executor_sends_absolute_targets():
    ex = Executor(KIN, ExecutorConfig(kind="cartesian"), SafetyConfig())
    targets = straight_targets(4, np.array([0.02, 0.0, -0.02]))
    plan = ex.plan(T0, READY_Q_RAD, targets, False)
    driver = FakeDriver()
    ex.run(driver, plan)
    assert driver.calls[0][0] == "cartesian"
    assert np.allclose(driver.calls[0][1], targets.T_base_tcp)


@pytest.mark.parametrize(
    ("step", "n", "message"),
    [
        (np.array([0.0, 0.0, -0.0795]), 6, "below the minimum height above the table"),
        (np.array([0.0, 0.08, 0.0]), 6, "outside the workspace box"),
        (np.array([0.06, 0.0, 0.0]), 1, "above safety.max_step_per_action_m"),
    ],
)
def test_envelope_violations_are_refused_before_anything_moves(step, n, message):
    ex = Executor(KIN, ExecutorConfig(), SafetyConfig(max_step_per_action_m=0.1 if n > 1 else 0.05))
    with pytest.raises(SafetyError, match=message):
        ex.plan(T0, READY_Q_RAD, straight_targets(n, step), False)


def test_unreachable_target_names_the_action():
    ex = Executor(
        KIN,
        ExecutorConfig(),
        SafetyConfig(workspace_max_m=(3.0, 3.0, 3.0), max_step_per_action_m=5.0),
    )
    far = TargetChunk(np.array([[1.5, 0.0, 0.5, *T0[3:]]]), np.zeros(1))
    with pytest.raises(UnreachableError, match="action 0"):
        ex.plan(T0, READY_Q_RAD, far, False)


def test_speed_bound():
    with pytest.raises(SafetyError, match="above safety.max_speed_m_s"):
        check_speed(ExecutorConfig(dynamics_factor=0.9), SafetyConfig(max_speed_m_s=1.0))


def test_the_real_sim_driver_follows_the_targets():
    cfg = Config()
    ex = Executor(KIN, cfg.executor, cfg.safety)
    with SimBackend() as sim:
        sim.reset(READY_Q_RAD)
        path = np.array(
            [
                np.concatenate([T0[:3] + np.array([0.01 * i, 0.005 * i, -0.02 * i]), T0[3:]])
                for i in range(1, 9)
            ]
        )
        chunks = actions_from_path(T0, path, np.zeros(8)).reshape(1, 8, 8)
        targets = chain_open_loop(T0, chunks)
        plan = ex.plan(T0, READY_Q_RAD, targets, False)
        reached = []
        ex.run(
            sim.driver,
            plan,
            on_action_start=lambda a: reached.append(sim.driver.state().T_base_tcp[:3]),
        )
        end = sim.driver.state().T_base_tcp
    assert np.linalg.norm(end[:3] - path[-1, :3]) < 2e-3
    # each action starts where the previous target was (within tracking error)
    assert np.all(np.linalg.norm(np.array(reached[1:]) - path[:-1, :3], axis=1) < 0.01)
