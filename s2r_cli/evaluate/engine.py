"""``s2r evaluate``: closed-loop rollouts of a chunk policy on a robot backend, recorded like a replay.

Per trial: set the scene, go to the start configuration, then the closed loop (paper Sec. III-B,
"closed loop: ``F_start`` is the *measured* pose when the chunk starts"):

    observe (camera frame, measured state, object poses where the world knows them)
    -> policy chunk -> validate (reply form, finite values, unit rotations, gripper in {0, 1})
    -> ``chunk2traj`` from the measured pose -> ``Executor.plan`` (safety envelope)
    -> ``Executor.run``

for up to ``expert.m_chunks`` chunks, or until the world reports success (checked after every
chunk where the world knows object poses: sim, lab). A reply that is not a valid chunk, a policy
that raises, or a chunk whose targets leave the envelope stops the trial *before anything of that
chunk moves*; the trial is recorded as a failure with the reason. A policy server that cannot be
reached any more (connection refused, lost, timed out: the client raises
:class:`~s2r_cli.errors.PolicyConnectionError`) is not the policy's failure: the trial is marked
aborted and the run stops with the error, to be resumed once the server is back.

Scenes. Without an expert set, each trial samples its own scene from
``SeedSequence([seed, task_index, trial])`` (:func:`s2r_cli.tasks.sample_scene`), resampled until
the scripted expert's plan from the ready pose passes the safety envelope (so every trial is
feasible for a competent policy, whatever the policy under test), and starts at the ready pose.
With an expert set (required by ``--policy expert``), the trials are its episodes: cubes at
``init_object_poses``, the arm at ``init_q_rad``, and the ``expert`` policy then reproduces the
replay of that episode through the closed loop. Objects are placed by the world directly on
``sim`` (exactly) and ``lab`` (with the lab operator's placement error, reseeded per trial so a
resumed run places the same way), and with the pointer guide on ``fr3``.

Trial ids: ``trial * 4 + task_index`` (``task_index`` in :data:`s2r_cli.tasks.ALL_TASKS`), so
adding trials or tasks to a session later never renumbers the finished ones; with an expert set,
the expert episode ids (``gap-report`` pairs by id).

Recording and the session folder are exactly replay's (:mod:`s2r_cli.rollout.runner`): one bag per
trial with the same topics and metadata keys (plus ``policy``, ``trial``, ``seed``), and
``session.json`` of kind ``evaluate``. On top, ``evaluation.json`` holds the policy, the seed,
per-trial details (chunks run, inference times) and the per-task success rates with Wilson 95 %
intervals; it is rewritten atomically after every trial, and a rerun of the same evaluation
resumes (finished trials are skipped; a different policy or seed in the same folder is refused).
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.factory import BACKENDS, BackendOptions, open_backend
from s2r_cli.backends.realtime import RealtimeViolation
from s2r_cli.config import Config
from s2r_cli.errors import (
    InputError,
    PolicyConnectionError,
    PolicyError,
    PoseError,
    S2RError,
    SafetyError,
    SessionError,
    choices,
)
from s2r_cli.execution.executor import ActionPlan, Executor, Plan, plan_open_loop
from s2r_cli.experts.expert_set import ExpertSet, load_expert_set
from s2r_cli.experts.scripted import ScriptedPusher
from s2r_cli.geometry.chunks import check_chunk, chunk2traj
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.metrics.stats import wilson_interval
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.protocol import check_reply, make_observation
from s2r_cli.policy.spec import PolicyResources, make_policy, parse_spec
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import (
    EpisodeRunner,
    EpisodeTape,
    EventFn,
    SceneSetup,
    episode_metadata,
    mark_aborted,
)
from s2r_cli.storage.atomic import write_text_atomic
from s2r_cli.storage.session import Session
from s2r_cli.tasks import ALL_TASKS, Task, parse_tasks, sample_scene

F64 = NDArray[np.float64]

EVALUATION_FILE = "evaluation.json"
FORMAT = "s2r-evaluation"
FORMAT_VERSION = 1
CONFIDENCE = 0.95


# --- results ----------------------------------------------------------------------------------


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


@dataclass(frozen=True)
class TrialResult:
    """The outcome of one trial. ``status``: ``success`` / ``failure`` (``aborted`` trials are
    not reported: they are redone by the next run). ``chunks``: chunks executed; ``stop``: why
    the loop ended (``success``: the world reported success after a chunk, ``budget``: all
    chunks ran, then the success label; ``policy``: the policy failed or returned an invalid
    chunk; ``envelope``: a chunk left the safety envelope)."""

    episode_id: int
    task: str
    trial: int
    status: str
    reason: str
    stop: str
    chunks: int
    duration_s: float | None
    motion_s: float | None
    placement_error_m: float | None
    infer_ms_median: float | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TrialResult:
        return cls(**{k: d.get(k) for k in cls.__dataclass_fields__})  # type: ignore[arg-type]


@dataclass(frozen=True)
class TaskSummary:
    """``successes`` of ``trials`` finished trials of ``task`` (``"all"`` for the total), with
    the Wilson 95 % interval ``[ci_low, ci_high]`` (``None`` without trials)."""

    task: str
    successes: int
    trials: int
    rate: float | None
    ci_low: float | None
    ci_high: float | None

    @classmethod
    def of(cls, task: str, results: Sequence[TrialResult]) -> TaskSummary:
        n = len(results)
        k = sum(r.status == "success" for r in results)
        p = wilson_interval(k, n, CONFIDENCE)
        return cls(task, k, n, p.rate, p.low, p.high)

    def to_json(self) -> dict[str, Any]:
        return {
            "successes": self.successes,
            "trials": self.trials,
            "rate": self.rate,
            "ci95": None if self.ci_low is None else [self.ci_low, self.ci_high],
        }


@dataclass(frozen=True)
class EvaluationSummary:
    """What :func:`evaluate_policy` did.

    ``per_task`` / ``overall`` count every finished trial of the requested set (this run's and
    those of earlier runs of the session); ``results``: the trials run now; ``skipped``: ids
    already finished; ``pending``: ids still to run (aborted), empty after a complete run."""

    session: Path
    report: Path
    policy: str
    backend: str
    seed: int
    per_task: tuple[TaskSummary, ...]
    overall: TaskSummary
    results: tuple[TrialResult, ...]
    trials: tuple[TrialResult, ...]
    skipped: tuple[int, ...]
    pending: tuple[int, ...]
    wall_s: float


# --- trials -----------------------------------------------------------------------------------


def trial_episode_id(task: Task, trial: int) -> int:
    """``trial * len(ALL_TASKS) + task_index``: stable when trials or tasks are added later."""
    return trial * len(ALL_TASKS) + ALL_TASKS.index(task)


class _ScenePlanner:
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


def sample_trial_scene(spec: TrialSpec, seed: int, scenes: _ScenePlanner) -> TrialSpec:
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
            raise InputError(
                f"--experts {expert_set.root}: holds no episode of task {task.name} "
                f"(it has {sorted(by_task)}); choose --tasks among them"
            )
        if len(ids) < trials:
            on_event(
                f"{task.name}: the expert set has {len(ids)} episodes, fewer than --trials {trials}"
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


# --- the closed loop --------------------------------------------------------------------------


class _TrialStop(Exception):
    """The trial ends as a failure before the current chunk moves (``kind``: policy/envelope)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind, self.reason = kind, reason


@dataclass(frozen=True)
class _Outcome:
    status: str
    reason: str
    stop: str
    chunks: int
    motion_s: float
    infer_ms: tuple[float, ...]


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

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:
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
    ) -> tuple[F64, Plan]:
        """Observe (recorded), ask the policy, validate, plan from the measured pose; nothing
        moves."""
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

    def run(self, spec: TrialSpec, recorder: EpisodeRecorder, initial: dict[str, F64]) -> _Outcome:
        """The loop; the caller owns the recorder (and marks the session)."""
        with EpisodeTape(recorder, self.runner.backend) as tape:
            return self._loop(spec, recorder, tape, initial)

    def _loop(
        self,
        spec: TrialSpec,
        recorder: EpisodeRecorder,
        tape: EpisodeTape,
        initial: dict[str, F64],
    ) -> _Outcome:
        driver, world = self.runner.backend.driver, self.runner.backend.world
        knows_poses = world.object_poses() is not None
        infer_ms: list[float] = []
        motion_s = 0.0
        executed = 0
        closed = False  # the scene set-up opened the gripper

        def outcome(status: str, reason: str, stop: str) -> _Outcome:
            return _Outcome(status, reason, stop, executed, motion_s, tuple(infer_ms))

        try:
            self._call("reset", lambda: self.policy.reset(spec.context))
            for t in range(spec.n_chunks):
                chunk, plan = self._next_plan(spec, t, closed, tape, infer_ms)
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
                    success, reason = world.label_success(spec.task.name, initial)
                    if success:
                        tape.snapshot()
                        return outcome("success", reason, "success")
        except _TrialStop as stop:
            tape.snapshot()
            return outcome("failure", stop.reason, stop.kind)
        tape.snapshot()
        success, reason = world.label_success(spec.task.name, initial)
        return outcome("success" if success else "failure", reason, "budget")


# --- the engine -------------------------------------------------------------------------------


def _policy_identity(spec: str | Policy) -> str:
    if not isinstance(spec, str):
        return f"python:{spec.metadata.get('policy', type(spec).__name__)}"
    parsed = parse_spec(spec)
    if parsed.kind == "lerobot":
        return f"lerobot:{Path(parsed.arg).expanduser().resolve()}"
    return str(parsed)


class _EvaluationFile:
    """``evaluation.json``: identity (policy, seed), per-trial details, the summary."""

    def __init__(self, folder: Path, header: dict[str, Any]) -> None:
        self.path = folder / EVALUATION_FILE
        self.header = header
        self.trials: dict[int, TrialResult] = {}
        if self.path.is_file():
            try:
                old = json.loads(self.path.read_text(encoding="utf-8"))
                old_trials = [TrialResult.from_json(t) for t in old.get("trials", [])]
            except (OSError, ValueError, TypeError, AttributeError) as exc:
                raise SessionError(f"{self.path}: not a readable evaluation file ({exc})") from None
            for key in ("policy", "seed"):
                if old.get(key) != header[key]:
                    raise SessionError(
                        f"{folder} holds an evaluation with {key} {old.get(key)!r}, this run has "
                        f"{header[key]!r}; choose another --out folder"
                    )
            self.trials = {t.episode_id: t for t in old_trials}

    def write(
        self, ids: Sequence[int], per_task: Sequence[TaskSummary], overall: TaskSummary
    ) -> None:
        doc = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            **self.header,
            "per_task": {s.task: s.to_json() for s in per_task},
            "overall": overall.to_json(),
            "confidence": CONFIDENCE,
            "requested_ids": list(ids),
            "trials": [t.to_json() for _, t in sorted(self.trials.items())],
        }
        write_text_atomic(self.path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


def _summaries(
    tasks: Sequence[Task],
    specs: Sequence[TrialSpec],
    session: Session,
    details: Mapping[int, TrialResult],
) -> tuple[tuple[TaskSummary, ...], TaskSummary, tuple[TrialResult, ...]]:
    done: list[TrialResult] = []
    for s in specs:
        entry = session.entry(s.episode_id)
        if entry is None or not entry.finished:
            continue
        d = details.get(s.episode_id)
        done.append(
            d
            if d is not None and d.status == entry.status
            else TrialResult(
                s.episode_id,
                entry.task,
                s.trial,
                entry.status,
                entry.reason,
                "unknown",
                0,
                entry.duration_s,
                entry.motion_s,
                entry.placement_error_m,
                None,
            )
        )
    per_task = tuple(TaskSummary.of(t.name, [r for r in done if r.task == t.name]) for t in tasks)
    return per_task, TaskSummary.of("all", done), tuple(done)


def evaluate_policy(
    policy_spec: str | Policy,
    backend_name: str,
    config: Config,
    tasks: str | Sequence[Task] = "all",
    trials: int = 5,
    out: Path = Path("runs/eval"),
    seed: int = 0,
    options: BackendOptions | None = None,
    experts_dir: Path | None = None,
    on_event: EventFn | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    *,
    stop_on_success: bool | None = None,
    guide: bool | None = None,
    device: str | None = None,
    api_key: str | None = None,
) -> EvaluationSummary:
    """Evaluate a policy (a SPEC, or a :class:`Policy` object) closed-loop; see the module doc.

    ``stop_on_success``: end a trial as soon as the world reports success (default: yes, except
    for ``--policy expert``, which runs its whole episode as a replay does). ``guide``: place
    objects with the pointer guide (default: on ``fr3`` only). ``on_start(total, already_done)``,
    ``on_trial(result)`` after every trial, ``on_event(message)`` for set-up steps.
    """
    t_wall = time.perf_counter()
    say = on_event or (lambda _m: None)
    if backend_name not in BACKENDS:
        raise InputError(f"--backend {backend_name!r}: expected {choices(BACKENDS)}")
    if trials < 1:
        raise InputError(f"--trials {trials}: expected at least 1 trial per task")
    task_list = parse_tasks(tasks) if isinstance(tasks, str) else tuple(tasks)
    identity = _policy_identity(policy_spec)
    is_expert = isinstance(policy_spec, str) and parse_spec(policy_spec).kind == "expert"
    if is_expert and experts_dir is None:
        raise InputError(
            "--policy expert needs --experts DIR (the expert set whose episodes it replays)"
        )
    expert_set = load_expert_set(Path(experts_dir)) if experts_dir is not None else None
    specs = plan_trials(task_list, trials, seed, config, expert_set, is_expert, say)
    ids = [s.episode_id for s in specs]
    stop_early = (not is_expert) if stop_on_success is None else stop_on_success
    use_guide = (backend_name == "fr3") if guide is None else guide

    built = isinstance(policy_spec, str)
    policy: Policy = (
        make_policy(
            policy_spec,
            PolicyResources(expert_set=experts_dir, config=config, device=device, api_key=api_key),
        )
        if isinstance(policy_spec, str)
        else policy_spec
    )
    try:
        meta = dict(policy.metadata)
        size = meta.get("chunk_size")
        k = config.expert.k_actions
        if isinstance(size, int) and not isinstance(size, bool) and size < k:
            raise PolicyError(
                f"policy {identity} returns chunks of {size} actions, the evaluation executes "
                f"expert.k_actions={k} per chunk; pass --set expert.k_actions={size}"
            )
        session = Session.create(
            out,
            kind="evaluate",
            experts=None if expert_set is None else expert_set.root,
            backend=backend_name,
            executor=config.executor.kind,
            config=config.model_dump(mode="json"),
        )
        header = {
            "policy": identity,
            "policy_metadata": _plain(meta),
            "seed": int(seed),
            "backend": backend_name,
            "executor": config.executor.kind,
            "experts": session.info.experts,
            "scenes": "expert set" if expert_set is not None else "sampled",
            "stop_on_success": stop_early,
            "guide": use_guide,
        }
        report = _EvaluationFile(Path(out), header)
        todo_ids = set(session.pending(ids))
        skipped = tuple(i for i in ids if i not in todo_ids)
        per_task, overall, _ = _summaries(task_list, specs, session, report.trials)
        report.write(ids, per_task, overall)
        if on_start is not None:
            on_start(len(ids), len(skipped))
        results: list[TrialResult] = []
        if todo_ids:
            run = _Run(
                backend_name, config, policy, identity, _plain(meta), session, report, seed,
                stop_early, use_guide, expert_set, task_list, specs, say, on_trial,
            )  # fmt: skip
            results = run.trials_on_backend([s for s in specs if s.episode_id in todo_ids], options)
    finally:
        if built:
            policy.close()
    per_task, overall, done = _summaries(task_list, specs, session, report.trials)
    report.write(ids, per_task, overall)
    return EvaluationSummary(
        session=Path(out),
        report=report.path,
        policy=identity,
        backend=backend_name,
        seed=seed,
        per_task=per_task,
        overall=overall,
        results=tuple(results),
        trials=done,
        skipped=skipped,
        pending=tuple(session.pending(ids)),
        wall_s=time.perf_counter() - t_wall,
    )


def _plain(d: Mapping[str, Any]) -> dict[str, Any]:
    """JSON-safe copy of a policy's metadata (numpy values converted, others as strings)."""

    def conv(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, Mapping):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [conv(x) for x in v]
        if v is None or isinstance(v, bool | int | str):
            return v
        if isinstance(v, float):
            return v if math.isfinite(v) else None
        return str(v)

    return {str(k): conv(v) for k, v in d.items()}


@dataclass(frozen=True)
class _Run:
    """What every trial of one ``evaluate_policy`` call shares."""

    backend_name: str
    config: Config
    policy: Policy
    identity: str
    policy_meta: dict[str, Any]
    session: Session
    report: _EvaluationFile
    seed: int
    stop_early: bool
    guide: bool
    expert_set: ExpertSet | None
    tasks: Sequence[Task]
    specs: Sequence[TrialSpec]
    say: EventFn
    on_trial: Callable[[TrialResult], None] | None

    def trials_on_backend(
        self, todo: Sequence[TrialSpec], options: BackendOptions | None
    ) -> list[TrialResult]:
        """Open the backend, run ``todo`` in order, rewrite ``evaluation.json`` after each."""
        results: list[TrialResult] = []
        backend = open_backend(self.backend_name, self.config, options)
        try:
            runner = EpisodeRunner(backend, self.config, self.say)
            scenes = None
            if self.expert_set is None:
                q_ready = np.asarray(self.config.robot.ready_q_rad, dtype=np.float64)
                scenes = _ScenePlanner(
                    self.config, runner.executor, runner.kin.fk(q_ready), q_ready
                )
            loop = ClosedLoop(runner, self.policy, self.identity, self.stop_early)
            for spec in todo:
                if scenes is not None:
                    spec = sample_trial_scene(spec, self.seed, scenes)
                result = self.trial(runner, loop, spec)
                results.append(result)
                if result.status != "aborted":  # an aborted trial is redone by the next run
                    self.report.trials[result.episode_id] = result
                per_task, overall, _ = _summaries(
                    self.tasks, self.specs, self.session, self.report.trials
                )
                self.report.write([s.episode_id for s in self.specs], per_task, overall)
                if self.on_trial is not None:
                    self.on_trial(result)
        finally:
            backend.close()
        return results

    def trial(self, runner: EpisodeRunner, loop: ClosedLoop, spec: TrialSpec) -> TrialResult:
        """One trial: scene, recorded closed loop, session entry. Ctrl-C and backend errors mark
        it aborted (redone by the next run) and propagate."""
        session, expert_set = self.session, self.expert_set
        t_unix, t_wall = time.time(), time.perf_counter()
        backend = runner.backend
        driver, world = backend.driver, backend.world
        task = spec.task
        # the lab's operator draws its placement errors per trial: a resumed run places alike
        runner.begin_episode(spec.operator_seed)
        runner.say(f"trial {spec.episode_id} ({task.name}, #{spec.trial}): setting the scene")
        try:
            scene: SceneSetup = runner.set_scene(
                spec.object_poses,
                spec.q_start_rad,
                self.guide,
                spec.T_base_start[3:],
                "the expert's initial configuration"
                if spec.expert_episode_id is not None
                else "the ready pose",
            )
            initial = world.object_poses() or {
                n: np.asarray(T) for n, T in spec.object_poses.items()
            }
            bag = session.prepare_bag(spec.episode_id)
            meta = episode_metadata(
                episode_id=spec.episode_id,
                task=task.name,
                instruction=task.instruction,
                experts=None if expert_set is None else expert_set.root,
                expert_seed=spec.expert_seed,
                backend=self.backend_name,
                config=runner.config,
                init_T_base_tcp=spec.T_base_start,
                init_q_rad=spec.q_start_rad,
                calibration=scene.calibration,
                extra={
                    "policy": self.identity,
                    "policy_metadata": self.policy_meta,
                    "trial": spec.trial,
                    "seed": self.seed,
                    "requested_object_poses": {
                        n: np.asarray(T).tolist() for n, T in spec.object_poses.items()
                    },
                },
            )
            recorder = EpisodeRecorder(
                bag, meta, t_start_s=driver.now_s(), object_names=world.object_names
            )
            with recorder:
                outcome = loop.run(spec, recorder, initial)
                realtime = runner.end_episode()
        except KeyboardInterrupt:
            mark_aborted(session, spec.episode_id, task.name, task.instruction, driver,
                         "interrupted (Ctrl-C)", t_unix, t_wall)  # fmt: skip
            raise
        except RealtimeViolation as exc:  # the lab stopped the motion, like a real FR3's reflex
            mark_aborted(session, spec.episode_id, task.name, task.instruction, driver, str(exc),
                         t_unix, t_wall)  # fmt: skip
            runner.say(f"trial {spec.episode_id}: aborted ({exc}); the next run redoes it")
            return TrialResult(
                episode_id=spec.episode_id, task=task.name, trial=spec.trial, status="aborted",
                reason=str(exc), stop="aborted", chunks=0,
                duration_s=time.perf_counter() - t_wall, motion_s=0.0, placement_error_m=None,
                infer_ms_median=None,
            )  # fmt: skip
        except S2RError as exc:
            mark_aborted(session, spec.episode_id, task.name, task.instruction, driver, str(exc),
                         t_unix, t_wall)  # fmt: skip
            raise
        duration = time.perf_counter() - t_wall
        err = scene.placement_error_m
        session.mark(
            spec.episode_id,
            outcome.status,  # type: ignore[arg-type]
            task=task.name,
            instruction=task.instruction,
            t_start_unix=t_unix,
            bag=recorder.result_path,
            reason=outcome.reason,
            duration_s=duration,
            motion_s=outcome.motion_s,
            calibration=None if scene.calibration is None else scene.calibration.to_json(),
            placement_error_m=err,
            realtime=None if realtime is None else realtime.to_json(),
        )
        runner.say(f"trial {spec.episode_id}: {outcome.status} ({outcome.reason})")
        return TrialResult(
            episode_id=spec.episode_id,
            task=task.name,
            trial=spec.trial,
            status=outcome.status,
            reason=" ".join(outcome.reason.split()),
            stop=outcome.stop,
            chunks=outcome.chunks,
            duration_s=duration,
            motion_s=outcome.motion_s,
            placement_error_m=err,
            infer_ms_median=statistics.median(outcome.infer_ms) if outcome.infer_ms else None,
        )
