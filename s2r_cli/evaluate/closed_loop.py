"""The closed loop of one ``s2r evaluate`` trial (paper Sec. III-B: "closed loop: ``F_start`` is
the *measured* pose when the chunk starts"):

    observe (camera frame, measured state, object poses where the world knows them)
    -> policy chunk -> validate (reply form, finite values, unit rotations, gripper in {0, 1})
    -> ``chunk2traj`` from the measured pose -> ``Executor.plan`` (safety envelope)
    -> ``Executor.run``

for up to ``n_chunks`` chunks, or until the world reports success (checked after every chunk
where the world knows object poses: sim, lab). A reply that is not a valid chunk, a policy that
raises, or a chunk whose targets leave the envelope stops the trial *before anything of that
chunk moves*; the trial is a failure with the reason. A policy server that cannot be reached any
more (:class:`~s2r_cli.errors.PolicyConnectionError`) is not the policy's failure: it propagates,
and :func:`~s2r_cli.rollout.episode.record_episode` marks the trial aborted.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal, TypeVar

from s2r_cli.errors import PolicyConnectionError, PolicyError, PoseError, S2RError, SafetyError
from s2r_cli.evaluate.trials import TrialSpec
from s2r_cli.execution.executor import ActionPlan, Plan
from s2r_cli.execution.safety import clip_to_workspace
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.chunks import TargetChunk, check_chunk, chunk2traj
from s2r_cli.policy.base import Policy
from s2r_cli.policy.protocol import check_reply, make_observation
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import EpisodeRunner, EpisodeTape

T = TypeVar("T")
#: Why a trial's loop ended: ``success`` (the world reported success after a chunk), ``budget``
#: (all chunks ran, then the success label), ``policy`` (the policy failed or returned an invalid
#: chunk), ``envelope`` (a chunk left the safety envelope).
Stop = Literal["success", "budget", "policy", "envelope"]
STOPS: tuple[str, ...] = ("success", "budget", "policy", "envelope")


class _TrialStop(Exception):
    """The trial ends as a failure before the current chunk moves (``kind``: policy/envelope)."""

    def __init__(self, kind: Stop, reason: str) -> None:
        super().__init__(reason)
        self.kind, self.reason = kind, reason


@dataclass(frozen=True)
class LoopOutcome:
    """What the loop of one trial did: its label (``status``, ``reason``), the seconds in motion,
    why it stopped, the chunks executed, each policy round trip in ms and how many targets
    ``safety.clip_policy_targets`` moved into the envelope."""

    status: Literal["success", "failure"]
    reason: str
    motion_s: float
    stop: Stop
    chunks: int
    infer_ms: tuple[float, ...]
    clipped_targets: int = 0


class ClosedLoop:
    """Runs the chunks of one trial on an :class:`EpisodeRunner`, recording into a bag."""

    def __init__(
        self, runner: EpisodeRunner, policy: Policy, policy_name: str, stop_on_success: bool
    ) -> None:
        self.runner = runner
        self.policy = policy
        self.policy_name = policy_name
        self.stop_on_success = stop_on_success
        self.k = runner.config.expert.k_actions

    def _call(self, what: str, fn: Callable[[], T]) -> T:
        """A call into the policy: its failures stop the trial; a lost server stops the run."""
        try:
            return fn()
        except PolicyConnectionError:
            raise  # a ws:// server refused, dropped or timed out: not the policy's failure
        except PolicyError as exc:
            raise _TrialStop("policy", f"{what}: {exc}") from None
        except S2RError as exc:
            raise _TrialStop("policy", f"{what}: {exc}") from None
        except Exception as exc:  # the policy's own bug fails the trial, not the evaluation
            raise _TrialStop(
                "policy", f"{what}: policy failed: {type(exc).__name__}: {exc}"
            ) from None

    def _next_plan(
        self,
        spec: TrialSpec,
        t: int,
        closed: bool,
        tape: EpisodeTape,
        infer_ms: list[float],
        clipped: list[int],
    ) -> tuple[F64, Plan]:
        """Observe (recorded), ask the policy, validate, plan from the measured pose; nothing
        moves. With ``safety.clip_policy_targets`` the targets are first projected into the
        workspace box and above the table (the count goes to ``clipped``)."""
        backend = self.runner.backend
        state = backend.driver.state()
        image = backend.camera.frame()
        poses = backend.world.object_poses()
        tape.snapshot(state, image, poses)
        obs = make_observation(
            image,
            state.T_base_tcp,
            state.gripper_width_m,
            state.q_rad,
            spec.task.instruction,
            object_poses=poses,
        )
        t0 = time.perf_counter()
        reply = self._call(f"chunk {t}", lambda: self.policy.infer(obs))
        infer_ms.append((time.perf_counter() - t0) * 1000.0)
        try:
            actions = check_reply(reply, source=f"policy {self.policy_name}")
            if len(actions) < self.k:
                raise PolicyError(
                    f"policy {self.policy_name} returned {len(actions)} actions, the evaluation "
                    f"executes {self.k} per chunk (expert.k_actions)"
                )
            chunk = check_chunk(actions[: self.k], f"chunk {t}")
        except (PolicyError, PoseError) as exc:
            raise _TrialStop("policy", str(exc)) from None
        try:
            targets = chunk2traj(state.T_base_tcp, chunk)
            safety = self.runner.config.safety
            if safety.clip_policy_targets:
                inside, moved = clip_to_workspace(targets.T_base_tcp, safety)
                targets = TargetChunk(inside, targets.gripper)
                clipped.append(moved)
            plan = self.runner.executor.plan(
                state.T_base_tcp,
                state.q_rad,
                targets,
                closed,
                first_index=t * self.k,
                label=f"chunk {t} target",
            )
        except (SafetyError, PoseError) as exc:
            raise _TrialStop("envelope", f"chunk {t}: {exc}") from None
        return chunk, plan

    def run(
        self, spec: TrialSpec, recorder: EpisodeRecorder, initial: Mapping[str, F64]
    ) -> LoopOutcome:
        """The loop of ``spec`` into the open ``recorder`` (``initial``: the object poses the
        success label compares with); the caller owns the recorder and the session entry."""
        with EpisodeTape(recorder, self.runner.backend) as tape:
            return self._loop(spec, recorder, tape, initial)

    def _loop(
        self,
        spec: TrialSpec,
        recorder: EpisodeRecorder,
        tape: EpisodeTape,
        initial: Mapping[str, F64],
    ) -> LoopOutcome:
        driver, world = self.runner.backend.driver, self.runner.backend.world
        knows_poses = world.object_poses() is not None
        infer_ms: list[float] = []
        clipped: list[int] = []
        motion_s = 0.0
        executed = 0
        closed = False  # the scene set-up opened the gripper

        def outcome(status: Literal["success", "failure"], reason: str, stop: Stop) -> LoopOutcome:
            return LoopOutcome(
                status, reason, motion_s, stop, executed, tuple(infer_ms), sum(clipped)
            )

        try:
            self._call("reset", lambda: self.policy.reset(spec.context))
            for t in range(spec.n_chunks):
                chunk, plan = self._next_plan(spec, t, closed, tape, infer_ms, clipped)
                first = plan.actions[0].index

                def on_action(action: ActionPlan, chunk: F64 = chunk, first: int = first) -> None:
                    if action.index != first:
                        tape.action_start(action)
                        return
                    # The arm waited for the policy since the observation: a measured sample at
                    # the chunk's start keeps the state as fresh as in a replay (export-lerobot
                    # reads the state as of each action start).
                    recorder.on_state(driver.state())
                    tape.action_start(action, chunk)

                t_run = driver.now_s()
                self.runner.executor.run(driver, plan, recorder, on_action)
                motion_s += driver.now_s() - t_run
                executed += 1
                closed = plan.actions[-1].gripper_closed
                if self.stop_on_success and knows_poses:
                    # measured by the camera: the world's label (fr3: the operator) is asked
                    # only once the camera's verdict is success
                    judge = getattr(world, "camera_success", None)
                    seen = judge(spec.task.name, dict(initial)) if judge is not None else None
                    success, reason = (
                        world.label_success(spec.task.name, dict(initial))
                        if judge is None or (seen is not None and seen[0])
                        else (False, "")
                    )
                    if success:
                        tape.snapshot()
                        return outcome("success", reason, "success")
        except _TrialStop as stop:
            tape.snapshot()
            return outcome("failure", stop.reason, stop.kind)
        tape.snapshot()
        success, reason = world.label_success(spec.task.name, dict(initial))
        return outcome("success" if success else "failure", reason, "budget")
