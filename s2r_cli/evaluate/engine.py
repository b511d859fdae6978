"""``s2r evaluate``: closed-loop rollouts of a chunk policy on a robot backend, recorded like a replay.

One :class:`EvaluateRequest` says what to evaluate; :func:`evaluate_policy` runs it:

* the trials (:mod:`s2r_cli.evaluate.trials`): sampled feasible scenes from the seed, or the
  episodes of an expert set (``--experts``, required by ``--policy expert``, which then
  reproduces the replay of each episode through the closed loop);
* per trial, the closed loop (:mod:`s2r_cli.evaluate.closed_loop`) recorded through the one
  episode path replay uses too (:func:`s2r_cli.rollout.episode.record_episode`): one bag per
  trial with replay's topics and metadata keys (plus ``policy``, ``trial``, ``seed``), the
  session entry in ``session.json`` of kind ``evaluate``;
* ``evaluation.json`` (:mod:`s2r_cli.evaluate.report`): the policy, the seed and the plan, per
  trial what its loop did, and the per-task success rates with Wilson 95 % intervals.

Objects are placed by the world directly on ``sim`` (exactly) and ``lab`` (with the lab
operator's placement error, reseeded per trial so a resumed run places the same way), and with
the pointer guide on ``fr3`` (``guide``). ``resume`` continues the session in ``out`` (finished
trials are skipped, aborted ones redone); without it a session there that lists trials already
is refused, and so is, either way, one of another experiment, policy or seed.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from s2r_cli.backends.factory import BACKENDS, BackendOptions, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import PolicyError, RequestError, choices
from s2r_cli.evaluate.closed_loop import ClosedLoop, LoopOutcome
from s2r_cli.evaluate.report import (
    EvaluatedTrial,
    EvaluationIndex,
    EvaluationReport,
    TaskSummary,
    TrialRecord,
    reconcile,
)
from s2r_cli.evaluate.trials import ScenePlanner, TrialSpec, plan_trials, sample_trial_scene
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.policy.base import Policy, reads_object_poses
from s2r_cli.policy.spec import (
    ENSEMBLE_SEPARATOR,
    PolicyResources,
    ensemble_members,
    make_policy,
    parse_spec,
)
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.rollout.camera_world import (
    object_source,
    require_object_poses,
    with_objects,
)
from s2r_cli.rollout.episode import (
    EpisodeSpec,
    SessionKey,
    check_session,
    claim_session,
    record_episode,
)
from s2r_cli.rollout.runner import EpisodeRunner, EventFn
from s2r_cli.storage.jsonable import plain_metadata
from s2r_cli.storage.session import Session
from s2r_cli.tasks import Task, parse_tasks

TrialFn = Callable[[EvaluatedTrial], None]


@dataclass(frozen=True)
class EvaluateRequest:
    """Everything ``s2r evaluate`` is asked (one field per CLI option, named as it).

    ``policy``: a SPEC (``expert``, ``scripted``, ``lerobot:DIR``, ``ws://HOST:PORT``) or a
    :class:`Policy` object; ``tasks``: ``"all"``, comma-separated names, or tasks; ``trials``: per
    task; ``experts``: run the scenes of this expert set; ``stop_on_success``: end a trial as soon
    as the world reports success (``None``: yes, except for ``--policy expert``, which runs its
    whole episode as a replay does); ``guide``: place objects with the pointer guide (``None``:
    on ``fr3`` only); ``device`` / ``api_key``: for a ``lerobot:`` / ``ws://`` policy;
    ``resume`` / ``overwrite``: the ``out`` policy
    (:func:`~s2r_cli.rollout.episode.claim_session`); ``robot_ip`` / ``camera``: fr3 only;
    ``objects``: where the object poses the policy and the success label read come from
    (:func:`~s2r_cli.rollout.camera_world.object_source`). Validated when built (errors name
    the fields).
    """

    policy: str | Policy
    backend: str
    config: Config
    out: Path
    tasks: str | Sequence[Task] = "all"
    trials: int = 5
    seed: int = 0
    experts: Path | None = None
    stop_on_success: bool | None = None
    guide: bool | None = None
    device: str | None = None
    api_key: str | None = None
    resume: bool = False
    overwrite: bool = False
    robot_ip: str | None = None
    camera: str | None = None
    objects: str | None = None

    def __post_init__(self) -> None:
        object_source(self.backend, self.objects, self.config)
        if self.backend not in BACKENDS:
            raise RequestError(f"{{backend}} {self.backend!r}: expected {choices(BACKENDS)}")
        if self.trials < 1:
            raise RequestError(f"{{trials}} {self.trials}: expected at least 1 trial per task")
        if self.resume and self.overwrite:
            raise RequestError("{resume} and {overwrite} exclude each other")
        if self.is_expert and self.experts is None:
            raise RequestError(
                "{policy} expert needs {experts} DIR (the expert set whose episodes it replays)"
            )
        object.__setattr__(self, "out", Path(self.out))

    @property
    def source(self) -> str | None:
        """Where the object poses come from (:func:`object_source`)."""
        return object_source(self.backend, self.objects, self.config)

    @property
    def is_expert(self) -> bool:
        return isinstance(self.policy, str) and parse_spec(self.policy).kind == "expert"

    @property
    def stops_on_success(self) -> bool:
        return (not self.is_expert) if self.stop_on_success is None else self.stop_on_success

    @property
    def guides(self) -> bool:
        return (self.backend == "fr3") if self.guide is None else self.guide

    def task_list(self) -> tuple[Task, ...]:
        return parse_tasks(self.tasks) if isinstance(self.tasks, str) else tuple(self.tasks)


@dataclass(frozen=True)
class EvaluateResult:
    """What :func:`evaluate_policy` did.

    ``per_task`` / ``overall`` count every finished trial of the requested set (this run's and
    those of earlier runs of the session), with their means and medians (as ``evaluation.json``
    holds them), ``trials`` lists them; ``results``: the trials run now (aborted ones
    included); ``skipped``: ids already finished; ``pending``: ids still to run (aborted), empty
    after a complete run; ``clipped_targets`` targets were clipped into the envelope in
    ``clipped_trials`` finished trials (``safety.clip_policy_targets``)."""

    session: Path
    report: Path
    policy: str
    backend: str
    seed: int
    per_task: tuple[TaskSummary, ...]
    overall: TaskSummary
    results: tuple[EvaluatedTrial, ...]
    trials: tuple[EvaluatedTrial, ...]
    skipped: tuple[int, ...]
    pending: tuple[int, ...]
    wall_s: float

    @property
    def clipped_targets(self) -> int:
        return sum(r.record.clipped_targets for r in self.trials if r.record is not None)

    @property
    def clipped_trials(self) -> int:
        return sum(r.record.clipped_targets > 0 for r in self.trials if r.record is not None)

    @property
    def failures(self) -> tuple[EvaluatedTrial, ...]:
        """The trials run now that did not succeed."""
        return tuple(r for r in self.results if r.status != "success")


def evaluate_policy(request: EvaluateRequest, progress: ProgressFn = no_progress) -> EvaluateResult:
    """Run ``request`` (see the module doc). Progress: stage ``"evaluate"``, one value at the
    start, one per finished trial (its status as ``outcome``), the set-up steps as
    ``message``."""
    t_wall = time.perf_counter()
    config = request.config
    task_list = request.task_list()
    identity = _policy_identity(request.policy)
    total, done = 0, 0

    def say(message: str) -> None:
        progress(Progress("evaluate", done, total or None, message=message))

    expert_set = load_expert_set(Path(request.experts)) if request.experts is not None else None
    specs = plan_trials(
        task_list, request.trials, request.seed, config, expert_set, request.is_expert, say
    )
    ids = [s.episode_id for s in specs]
    total = len(ids)
    key = SessionKey(
        kind="evaluate",
        experts=None if expert_set is None else expert_set.root,
        backend=request.backend,
        executor=config.executor.kind,
        config=config.model_dump(mode="json"),
    )
    # before the policy loads or connects: a refused folder costs no model load
    check_session(request.out, key, resume=request.resume, overwrite=request.overwrite)

    if isinstance(request.policy, str) and parse_spec(request.policy).kind == "scripted":
        require_object_poses(request.source, f"{{policy}} {request.policy}")
    policy = _open_policy(request)
    try:
        meta = plain_metadata(policy.metadata)  # numpy converted, NaN null, other objects text
        if reads_object_poses(meta):  # before the robot connects: fr3 without a calibration
            require_object_poses(request.source, f"{{policy}} {identity}")
        size = meta.get("chunk_size")
        k = config.expert.k_actions
        if isinstance(size, int) and not isinstance(size, bool) and size < k:
            raise PolicyError(
                f"policy {identity} returns chunks of {size} actions, the evaluation executes "
                f"expert.k_actions={k} per chunk; pass --set expert.k_actions={size}"
            )
        session = claim_session(
            request.out, key, resume=request.resume, overwrite=request.overwrite
        )
        plan = EvaluationIndex(
            policy=identity,
            policy_metadata=meta,
            seed=int(request.seed),
            scenes="expert set" if expert_set is not None else "sampled",
            stop_on_success=request.stops_on_success,
            guide=request.guides,
            tasks=tuple(t.name for t in task_list),
            trials_per_task=request.trials,
            requested_ids=tuple(ids),
        )
        report = EvaluationReport(Path(request.out), plan)
        report.write(session)
        todo_ids = set(session.pending(ids))
        skipped = tuple(i for i in ids if i not in todo_ids)
        done = len(skipped)
        progress(Progress("evaluate", done, total, f"{done} already done" if done else ""))
        results: list[EvaluatedTrial] = []

        def on_trial(trial: EvaluatedTrial) -> None:
            nonlocal done
            done += 1
            status = f"trial {trial.task} {trial.episode_id} {trial.status}"
            progress(Progress("evaluate", done, total, status, outcome=trial.status))

        if todo_ids:
            todo = [s for s in specs if s.episode_id in todo_ids]
            results = _run_trials(request, policy, session, report, todo, say, on_trial)
    finally:
        if isinstance(request.policy, str):  # built here: closed here
            policy.close()
    per_task, overall = report.write(session)
    return EvaluateResult(
        session=Path(request.out),
        report=report.path,
        policy=identity,
        backend=request.backend,
        seed=request.seed,
        per_task=per_task,
        overall=overall,
        results=tuple(results),
        trials=reconcile(ids, session, report.records),
        skipped=skipped,
        pending=tuple(session.pending(ids)),
        wall_s=time.perf_counter() - t_wall,
    )


def _open_policy(request: EvaluateRequest) -> Policy:
    if not isinstance(request.policy, str):
        return request.policy
    resources = PolicyResources(
        expert_set=request.experts,
        config=request.config,
        device=request.device,
        api_key=request.api_key,
    )
    return make_policy(request.policy, resources)


def _policy_identity(spec: str | Policy) -> str:
    if not isinstance(spec, str):
        return f"python:{spec.metadata.get('policy', type(spec).__name__)}"
    parsed = parse_spec(spec)
    if parsed.kind == "lerobot":
        return f"lerobot:{Path(parsed.arg).expanduser().resolve()}"
    if parsed.kind == "ensemble":
        members = ensemble_members(spec, parsed.arg)
        return "ensemble:" + ENSEMBLE_SEPARATOR.join(_policy_identity(str(m)) for m in members)
    return str(parsed)


def _run_trials(
    request: EvaluateRequest,
    policy: Policy,
    session: Session,
    report: EvaluationReport,
    todo: Sequence[TrialSpec],
    say: EventFn,
    on_trial: TrialFn,
) -> list[EvaluatedTrial]:
    """Open the backend, run ``todo`` in order, rewrite ``evaluation.json`` after each."""
    config, plan = request.config, report.plan
    results: list[EvaluatedTrial] = []
    options = BackendOptions(request.robot_ip, request.camera)
    backend = with_objects(open_backend(request.backend, config, options), request.source, config)
    try:
        runner = EpisodeRunner(backend, config, say)
        scenes = None
        if plan.scenes == "sampled":
            q_ready = np.asarray(config.robot.ready_q_rad, dtype=np.float64)
            scenes = ScenePlanner(config, runner.executor, runner.kin.fk(q_ready), q_ready)
        loop = ClosedLoop(runner, policy, plan.policy, plan.stop_on_success)
        experts = None if session.info.experts is None else Path(session.info.experts)
        for spec in todo:
            if scenes is not None:
                spec = sample_trial_scene(spec, plan.seed, scenes)
            say(f"trial {spec.episode_id} ({spec.task.name}, #{spec.trial}): setting the scene")
            episode = _episode_spec(spec, plan, request.backend, experts)
            done = record_episode(runner, session, episode, partial(loop.run, spec))
            trial = EvaluatedTrial(
                done.entry, None if done.run is None else _record(spec, done.run)
            )
            report.put(spec.episode_id, trial.record)
            report.write(session)
            results.append(trial)
            on_trial(trial)
    finally:
        backend.close()
    return results


def _episode_spec(
    spec: TrialSpec, plan: EvaluationIndex, backend: str, experts: Path | None
) -> EpisodeSpec:
    """The recorded episode of a trial (``/s2r/episode`` adds the policy, trial and seed)."""
    from_expert = spec.expert_episode_id is not None
    return EpisodeSpec(
        episode_id=spec.episode_id,
        task=spec.task.name,
        instruction=spec.task.instruction,
        object_poses=spec.object_poses,
        q_start_rad=spec.q_start_rad,
        T_base_start=spec.T_base_start,
        operator_seed=spec.operator_seed,
        guide=plan.guide,
        backend=backend,
        experts=experts,
        expert_seed=spec.expert_seed,
        start_label="the expert's initial configuration" if from_expert else "the ready pose",
        metadata={
            "policy": plan.policy,
            "policy_metadata": plan.policy_metadata,
            "trial": spec.trial,
            "seed": plan.seed,
            "requested_object_poses": {
                n: np.asarray(T).tolist() for n, T in spec.object_poses.items()
            },
        },
        noun="trial",
    )


def _record(spec: TrialSpec, outcome: LoopOutcome) -> TrialRecord:
    return TrialRecord(
        episode_id=spec.episode_id,
        trial=spec.trial,
        stop=outcome.stop,
        chunks=outcome.chunks,
        infer_ms_median=statistics.median(outcome.infer_ms) if outcome.infer_ms else None,
        clipped_targets=outcome.clipped_targets,
    )
