"""The trials of ``s2r evaluate``, fully determined before the backend opens.

Trial ids: ``trial * 4 + task_index`` (``task_index`` in :data:`s2r_cli.tasks.ALL_TASKS`), so
adding trials or tasks to a session later never renumbers the finished ones; with an expert set,
the expert episode ids (``gap-report`` pairs by id).

Scenes. Without an expert set, each trial samples its own scene from
``SeedSequence([seed, task_index, trial])`` (:func:`s2r_cli.tasks.sample_scene`), resampled until
the scripted expert's plan from the ready pose passes the safety envelope (so every trial is
feasible for a competent policy, whatever the policy under test), and starts at the ready pose.
With an expert set (required by ``--policy expert``), the trials are its episodes: cubes at
``init_object_poses``, the arm at ``init_q_rad``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from s2r_cli.config import Config
from s2r_cli.errors import InputError, RequestError, S2RError
from s2r_cli.execution.executor import Executor, plan_open_loop
from s2r_cli.experts.expert_set import ExpertSet
from s2r_cli.experts.scripted import ScriptedPusher
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.rollout.runner import EventFn
from s2r_cli.tasks import ALL_TASKS, Task, sample_scene


@dataclass(frozen=True)
class TrialSpec:
    """One trial, fully determined before the backend opens.

    ``object_poses``: requested ``T_base_object`` per cube; ``q_start_rad`` / ``T_base_start``:
    the commanded start configuration and its TCP pose; ``n_chunks``: the chunk budget;
    ``expert_episode_id`` / ``expert_seed``: the expert episode whose scene it is (``None`` for
    a sampled scene); ``operator_seed``: the lab operator's placement-error seed.
    """

    episode_id: int
    task: Task
    trial: int
    object_poses: Mapping[str, F64]
    q_start_rad: F64
    T_base_start: F64
    n_chunks: int
    expert_episode_id: int | None
    expert_seed: int | None
    operator_seed: int

    @property
    def context(self) -> EpisodeContext:
        return EpisodeContext(self.task.name, self.task.instruction, self.expert_episode_id)


def trial_episode_id(task: Task, trial: int) -> int:
    """``trial * len(ALL_TASKS) + task_index``: stable when trials or tasks are added later."""
    return trial * len(ALL_TASKS) + ALL_TASKS.index(task)


class ScenePlanner:
    """Samples feasible scenes: the scripted expert's open-loop plan from the start pose must
    pass the safety envelope (IK within limits included)."""

    def __init__(self, config: Config, executor: Executor, T_start: F64, q_start: F64) -> None:
        self.config = config
        self.executor = executor
        self.pusher = ScriptedPusher(config.expert, config.tasks, config.scene)
        self.T_start, self.q_start = T_start, q_start

    def sample(self, task: Task, rng: np.random.Generator) -> dict[str, F64]:
        attempts = self.config.expert.max_attempts
        last = ""
        for _ in range(attempts):
            poses = sample_scene(task, rng, self.config.tasks, self.config.scene)
            chunks = self.pusher.plan_episode(task, poses[task.color][:3], self.T_start)
            try:
                plan_open_loop(self.executor, self.T_start, self.q_start, chunks)
            except S2RError as exc:
                last = str(exc)
                continue
            return poses
        raise InputError(
            f"task {task.name}: no scene in {attempts} samples (expert.max_attempts) where the "
            f"scripted push fits the safety envelope; last: {last}; check tasks.region_x_m/region_y_m"
        )


def plan_trials(
    tasks: Sequence[Task],
    trials: int,
    seed: int,
    config: Config,
    expert_set: ExpertSet | None,
    expert_chunks: bool,
    on_event: EventFn,
) -> list[TrialSpec]:
    """The requested trials in run order (task by task). Scenes are sampled lazily per trial by
    :func:`sample_trial_scene` — here only ids, tasks, seeds and start configurations."""
    if expert_set is not None:
        return _expert_trials(tasks, trials, seed, config, expert_set, expert_chunks, on_event)
    kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
    q_ready = np.asarray(config.robot.ready_q_rad, dtype=np.float64)
    T_ready = kin.fk(q_ready)
    out = []
    for task in tasks:
        for j in range(trials):
            out.append(
                TrialSpec(
                    episode_id=trial_episode_id(task, j),
                    task=task,
                    trial=j,
                    object_poses={},  # sampled by sample_trial_scene
                    q_start_rad=q_ready,
                    T_base_start=T_ready,
                    n_chunks=config.expert.m_chunks,
                    expert_episode_id=None,
                    expert_seed=None,
                    operator_seed=0,
                )
            )
    return out


def _trial_rng(seed: int, task: Task, trial: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, ALL_TASKS.index(task), trial]))


def sample_trial_scene(spec: TrialSpec, seed: int, scenes: ScenePlanner) -> TrialSpec:
    """``spec`` with its scene and operator seed, drawn from ``SeedSequence([seed, task_index,
    trial])`` (the scene does not depend on which other trials run)."""
    rng = _trial_rng(seed, spec.task, spec.trial)
    poses = scenes.sample(spec.task, rng)
    return replace(spec, object_poses=poses, operator_seed=int(rng.integers(2**63 - 1)))


def _expert_trials(
    tasks: Sequence[Task],
    trials: int,
    seed: int,
    config: Config,
    expert_set: ExpertSet,
    expert_chunks: bool,
    on_event: EventFn,
) -> list[TrialSpec]:
    by_task: dict[str, list[int]] = {}
    for eid, (_, entry) in sorted(expert_set.entries.items()):
        by_task.setdefault(entry.task, []).append(eid)
    out = []
    k = config.expert.k_actions
    for task in tasks:
        ids = by_task.get(task.name, [])
        if not ids:
            raise RequestError(
                f"{{experts}} {expert_set.root}: holds no episode of task {task.name} "
                f"(it has {sorted(by_task)}); choose {{tasks}} among them"
            )
        if len(ids) < trials:
            on_event(
                f"{task.name}: the expert set has {len(ids)} episodes, fewer than the {trials} "
                "trials asked per task"
            )
        for j, eid in enumerate(ids[:trials]):
            ep = expert_set.load(eid, with_images=False)
            m, ep_k = ep.chunks.shape[:2]
            if expert_chunks and ep_k != k:
                raise InputError(
                    f"{expert_set.path(eid)}: chunks of {ep_k} actions, the run executes "
                    f"expert.k_actions={k} per chunk; pass --set expert.k_actions={ep_k}"
                )
            rng = _trial_rng(seed, task, j)
            out.append(
                TrialSpec(
                    episode_id=eid,
                    task=task,
                    trial=j,
                    object_poses=dict(zip(ep.object_names, ep.init_object_poses, strict=True)),
                    q_start_rad=np.asarray(ep.init_q_rad, dtype=np.float64),
                    T_base_start=np.asarray(ep.init_T_base_tcp, dtype=np.float64),
                    n_chunks=m if expert_chunks else config.expert.m_chunks,
                    expert_episode_id=eid,
                    expert_seed=ep.seed,
                    operator_seed=int(rng.integers(2**63 - 1)),
                )
            )
    return out
