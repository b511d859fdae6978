"""The executor every backend shares: targets -> checked plan -> motion (paper Sec. III-B).

:meth:`Executor.plan` does all the thinking before anything moves: Cartesian interpolation at
``<= max_step_m`` between consecutive targets, IK for every interpolated pose (warm-started,
within joint limits), and the safety envelope. :meth:`Executor.run` then only sends motions:
per action, a gripper change first if ``g`` differs from the current state (the arm pauses while
the gripper moves), then the motion to the action's target, either as joint waypoints
(``kind="joint"``: IK + joint position control) or as absolute Cartesian waypoints
(``kind="cartesian"``: the robot's own Cartesian controller, e.g. franky's).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from s2r_cli.backends.base import RobotDriver, StateListener
from s2r_cli.config import ExecutorConfig, SafetyConfig
from s2r_cli.errors import SafetyError
from s2r_cli.execution.safety import check_action_steps, check_poses_in_workspace, check_speed
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.chunks import TargetChunk, chain_open_loop
from s2r_cli.geometry.kinematics import FR3Kinematics, check_joint_limits
from s2r_cli.geometry.pose import check_pose, interpolate_unchecked

#: Largest joint change between two consecutive interpolated poses before we call it an IK jump.
MAX_JOINT_JUMP_RAD = 0.5


@dataclass(frozen=True, eq=False)
class ActionPlan:
    """One action, ready to send: its target, gripper state and the dense path to it."""

    index: int
    T_base_target: F64  # (7,)
    gripper_closed: bool
    gripper_change: bool
    T_base_path: F64  # (n, 7) interpolated poses, ending at the target
    q_path_rad: F64  # (n, 7) IK of T_base_path


@dataclass(frozen=True, eq=False)
class Plan:
    actions: tuple[ActionPlan, ...]
    q_end_rad: F64

    @property
    def n_waypoints(self) -> int:
        return sum(len(a.q_path_rad) for a in self.actions)


ActionHook = Callable[[ActionPlan], None]


class Executor:
    """Shared by ``sim``, ``lab`` and ``fr3``; only the driver changes."""

    def __init__(self, kin: FR3Kinematics, config: ExecutorConfig, safety: SafetyConfig) -> None:
        self.kin = kin
        self.config = config
        self.safety = safety
        check_speed(config, safety)

    @property
    def name(self) -> str:
        return self.config.kind

    def plan(
        self,
        T_base_start: F64,
        q_start_rad: F64,
        targets: TargetChunk,
        gripper_closed_start: bool,
        first_index: int = 0,
        label: str = "target",
    ) -> Plan:
        """Interpolate, solve IK and check the envelope for all ``targets``; raises
        :class:`SafetyError` (or its subclass ``UnreachableError``) before anything moves."""
        start = check_pose(T_base_start, "start pose")
        goal = check_pose(targets.T_base_tcp, label)
        check_action_steps(start, goal, self.safety)
        check_poses_in_workspace(goal, self.safety, label)
        actions: list[ActionPlan] = []
        prev_T, q = start, np.asarray(q_start_rad, dtype=np.float64)
        closed = gripper_closed_start
        paths = []
        for T_goal in goal:
            paths.append(
                interpolate_unchecked(
                    prev_T, T_goal, self.config.max_step_m, self.config.max_step_rad
                )
            )
            prev_T = T_goal
        check_poses_in_workspace(np.concatenate(paths), self.safety, "interpolated path")
        for i, (path, T_goal, g) in enumerate(zip(paths, goal, targets.gripper, strict=True)):
            idx = first_index + i
            try:
                q_path = self.kin.ik_path(path, q)
            except SafetyError as exc:
                raise type(exc)(f"action {idx}: {exc}") from None
            jumps = np.abs(np.diff(np.vstack([q[None], q_path]), axis=0)).max()
            if jumps > MAX_JOINT_JUMP_RAD:
                raise SafetyError(
                    f"action {idx}: IK jumps {jumps:.2f} rad between waypoints (> {MAX_JOINT_JUMP_RAD})"
                )
            check_joint_limits(q_path, f"action {idx}", self.safety.joint_margin_rad)
            want_closed = bool(g >= 0.5)
            actions.append(
                ActionPlan(idx, T_goal.copy(), want_closed, want_closed != closed, path, q_path)
            )
            closed, q = want_closed, q_path[-1]
        return Plan(tuple(actions), q)

    def run(
        self,
        driver: RobotDriver,
        plan: Plan,
        listener: StateListener | None = None,
        on_action_start: ActionHook | None = None,
    ) -> None:
        """Send the plan to ``driver``. Actions between two gripper changes form one continuous
        motion (the arm pauses only where the gripper moves, as in the paper);
        ``on_action_start`` runs as the robot starts towards each action's target (the
        recorder logs the target and captures a camera frame there)."""
        for run in _runs(plan.actions):
            first = run[0]
            if on_action_start is not None:
                on_action_start(first)
            if first.gripper_change:
                driver.set_gripper(first.gripper_closed, listener)
            if self.config.kind == "joint":
                lengths = [len(a.q_path_rad) for a in run]
                path = np.concatenate([a.q_path_rad for a in run])
            else:
                lengths = [1] * len(run)
                path = np.stack([a.T_base_target for a in run])
            starts = dict(zip(np.cumsum([0, *lengths[:-1]]).tolist(), run, strict=True))
            del starts[0]  # the first action's hook already ran

            def on_waypoint(j: int, starts: dict[int, ActionPlan] = starts) -> None:
                action = starts.get(j)
                if action is None:
                    return
                if on_action_start is not None:
                    on_action_start(action)

            if self.config.kind == "joint":
                driver.move_joints(path, listener, on_waypoint)
            else:
                driver.move_cartesian(path, listener, on_waypoint)


def _runs(actions: tuple[ActionPlan, ...]) -> list[list[ActionPlan]]:
    """Split at every gripper change: each run starts with the action that changes it."""
    runs: list[list[ActionPlan]] = []
    for a in actions:
        if not runs or a.gripper_change:
            runs.append([a])
        else:
            runs[-1].append(a)
    return runs


def plan_open_loop(
    executor: Executor,
    T_base_start: F64,
    q_start_rad: F64,
    chunks: F64,
    gripper_closed_start: bool = False,
) -> Plan:
    """Chain the chunks on their targets (paper eq. 5) and plan the whole episode."""
    targets = chain_open_loop(T_base_start, chunks)
    return executor.plan(
        T_base_start, q_start_rad, targets, gripper_closed_start, label="expert target"
    )
