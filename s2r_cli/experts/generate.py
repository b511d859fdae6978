"""``s2r generate-experts``: scripted push experts executed in PyBullet, one file per episode.

Work is split by episode id (see :mod:`s2r_cli.experts.expert_set`) and run through
:mod:`s2r_cli.parallel` (this process, a local pool or a Ray cluster); each worker owns one
PyBullet world and returns finished episodes, and the parent alone writes them (atomically,
byte-deterministic) and keeps the manifest, so the files do not depend on where they ran.
An episode is planned, executed and judged; a failed attempt resamples the scene from the
episode's own random stream, up to ``expert.max_attempts`` times, and only successful episodes
are saved.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from s2r_cli import __version__
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.config import Config
from s2r_cli.errors import EpisodeFileError, RequestError, S2RError
from s2r_cli.execution.executor import Executor, plan_open_loop
from s2r_cli.experts.episodes import ExpertEpisode, episode_filename, load_episode, save_episode
from s2r_cli.experts.expert_set import (
    MANIFEST,
    EpisodeSpec,
    Manifest,
    ManifestEntry,
    ManifestFile,
    Shard,
    episode_specs,
    read_manifest,
)
from s2r_cli.experts.randomize import (
    Randomization,
    apply_randomization,
    draw_randomization,
    parse_randomize,
    seed_frame_noise,
)
from s2r_cli.experts.scripted import ScriptedPusher
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.parallel import ParallelSpec, prepare, run_unordered
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.recording.trace import TraceRecorder
from s2r_cli.storage.out_dir import OutMode, claim_out
from s2r_cli.tasks import Task, judge_success, parse_tasks, sample_scene


@dataclass(frozen=True)
class EpisodeOutcome:
    episode_id: int
    task: str
    success: bool
    attempts: int
    successes: int  # successful attempts (1 if kept)
    path_length_m: float
    wall_s: float
    reason: str


class ExpertGenerator:
    """One PyBullet world + executor + expert; generates episodes by spec."""

    def __init__(self, config: Config, images: bool, randomize: tuple[str, ...] = ()) -> None:
        self.config = config
        self.images = images
        self.randomize = randomize
        self.kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
        self.executor = Executor(self.kin, config.executor, config.safety)
        self.pusher = ScriptedPusher(config.expert, config.tasks, config.scene)
        self.backend = SimBackend(sim_params_from_config(config))
        self.q_ready = np.asarray(config.robot.ready_q_rad)
        self.names = tuple(c.name for c in config.scene.cubes)

    def close(self) -> None:
        self.backend.close()

    def attempt(
        self,
        spec: EpisodeSpec,
        rng: np.random.Generator,
        seed: int,
        attempt: int,
        draw: Randomization = Randomization(),
    ) -> ExpertEpisode:
        task: Task = spec.task
        cfg = self.config
        init_poses = sample_scene(task, rng, cfg.tasks, cfg.scene)
        self.backend.reset(self.q_ready, init_poses)
        seed_frame_noise(self.backend, draw, seed, spec.episode_id, attempt)
        driver, world = self.backend.driver, self.backend.world
        state = driver.state()
        T_start, q_start = state.T_base_tcp.copy(), state.q_rad.copy()
        chunks = self.pusher.plan_episode(task, init_poses[task.color][:3], T_start)
        plan = plan_open_loop(self.executor, T_start, q_start, chunks)
        trace = TraceRecorder(world.object_poses, self.names)
        t0 = driver.now_s()
        trace.on_state(driver.state())
        action_t: list[float] = []
        images: list[np.ndarray] = []

        def on_action(_action: object) -> None:
            action_t.append(driver.now_s() - t0)
            if self.images:
                images.append(self.backend.camera.frame())

        self.executor.run(driver, plan, trace, on_action)
        trace.on_state(driver.state())
        final = world.object_poses() or {}
        verdict = judge_success(task, init_poses, final, cfg.tasks, cfg.scene)
        arrays = trace.arrays(t0)
        targets = np.stack([a.T_base_target for a in plan.actions])
        grip = np.array([1.0 if a.gripper_closed else 0.0 for a in plan.actions])
        return ExpertEpisode(
            episode_id=spec.episode_id,
            task=task.name,
            instruction=task.instruction,
            seed=seed,
            success=verdict.success,
            executor=self.executor.name,
            object_names=self.names,
            init_object_poses=np.stack([init_poses[n] for n in self.names]),
            init_q_rad=q_start,
            init_T_base_tcp=T_start,
            chunks=chunks,
            target_T_base_tcp=targets,
            target_gripper=grip,
            action_t_s=np.asarray(action_t),
            images=np.stack(images) if self.images else None,
            extra={
                "attempt": attempt,
                "reason": verdict.reason,
                "displacement_m": round(verdict.displacement_m, 6),
                **({"randomization": draw.to_json()} if self.randomize else {}),
            },
            **arrays,
        )

    def generate(self, spec: EpisodeSpec, seed: int) -> tuple[ExpertEpisode | None, EpisodeOutcome]:
        t_wall = time.perf_counter()
        rng = spec.rng(seed)
        draw = draw_randomization(
            self.randomize, self.config.randomize, self.config, seed, spec.episode_id
        )
        apply_randomization(self.backend, draw, self.config)
        reason = ""
        for attempt in range(1, self.config.expert.max_attempts + 1):
            try:
                ep = self.attempt(spec, rng, seed, attempt, draw)
            except S2RError as exc:  # unreachable/unsafe sample: resample
                reason = str(exc)
                continue
            reason = (ep.extra or {}).get("reason", "")
            if ep.success:
                length = float(
                    np.sum(np.linalg.norm(np.diff(ep.T_base_tcp[:, :3], axis=0), axis=1))
                )
                return ep, EpisodeOutcome(
                    spec.episode_id,
                    spec.task.name,
                    True,
                    attempt,
                    1,
                    length,
                    time.perf_counter() - t_wall,
                    reason,
                )
        n = self.config.expert.max_attempts
        return None, EpisodeOutcome(
            spec.episode_id, spec.task.name, False, n, 0, 0.0, time.perf_counter() - t_wall, reason
        )


# --- workers (this process, a local pool, or Ray: s2r_cli.parallel) ---------------------------

_WORKER: ExpertGenerator | None = None
_WORKER_SEED: int | None = None

EpisodeResult = tuple[ExpertEpisode | None, EpisodeOutcome]


def _worker_init(config_json: str, images: bool, seed: int, randomize: tuple[str, ...]) -> None:
    global _WORKER, _WORKER_SEED
    _worker_close()
    _WORKER = ExpertGenerator(Config.model_validate_json(config_json), images, randomize)
    _WORKER_SEED = seed


def _worker_run(spec: EpisodeSpec) -> EpisodeResult:
    """One episode, returned to the parent (which writes it): no shared filesystem needed."""
    assert _WORKER is not None and _WORKER_SEED is not None
    return _WORKER.generate(spec, _WORKER_SEED)


def _worker_close() -> None:
    global _WORKER
    if _WORKER is not None:
        _WORKER.close()
        _WORKER = None


# --- the engine entry point ---------------------------------------------------------------------


@dataclass(frozen=True)
class GenerateRequest:
    """What ``s2r generate-experts`` is asked (one field per CLI option, named as it).

    ``tasks``: ``"all"``, comma-separated names, or tasks; ``shard``: ``"I/N"`` or a
    :class:`Shard`; ``workers`` local processes, or the Ray cluster at ``ray`` (``"auto"`` or
    HOST:PORT): the files are the same either way; ``resume`` / ``overwrite``: the ``--out``
    policy (:func:`s2r_cli.storage.out_dir.claim_out`). Validated when built."""

    out: Path
    config: Config = field(default_factory=Config)
    tasks: str | tuple[Task, ...] = "all"
    n_per_task: int = 50
    seed: int = 0
    workers: int = 1
    shard: str | Shard | None = None
    ray: str | None = None
    images: bool = False
    randomize: str | tuple[str, ...] = ()
    resume: bool = False
    overwrite: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.randomize, str):
            object.__setattr__(self, "randomize", parse_randomize(self.randomize))
        else:
            parse_randomize(",".join(self.randomize))
        if self.n_per_task < 1:
            raise RequestError(f"{{n_per_task}} {self.n_per_task}: expected a positive integer")
        if self.resume and self.overwrite:
            raise RequestError("{resume} and {overwrite} exclude each other")
        object.__setattr__(self, "out", Path(self.out))
        if isinstance(self.tasks, str):
            object.__setattr__(self, "tasks", parse_tasks(self.tasks))
        if isinstance(self.shard, str):
            object.__setattr__(self, "shard", Shard.parse(self.shard))
        ParallelSpec(self.workers, self.ray).check()

    @property
    def task_list(self) -> tuple[Task, ...]:
        assert not isinstance(self.tasks, str)  # parsed in __post_init__
        return self.tasks

    @property
    def randomize_kinds(self) -> tuple[str, ...]:
        assert not isinstance(self.randomize, str)  # parsed in __post_init__
        return self.randomize

    @property
    def shard_spec(self) -> Shard | None:
        assert not isinstance(self.shard, str)
        return self.shard


@dataclass(frozen=True)
class TaskTally:
    """One task's episodes run now: ``kept`` of ``run``, the simulated success rate over every
    attempt, the mean path length of the kept ones and the time spent."""

    task: str
    kept: int
    run: int
    sim_success_rate: float
    mean_path_length_m: float
    wall_s: float

    @classmethod
    def of(cls, task: str, rows: list[EpisodeOutcome]) -> TaskTally:
        kept = [o for o in rows if o.success]
        attempts = sum(o.attempts for o in rows)
        return cls(
            task,
            len(kept),
            len(rows),
            sum(o.successes for o in rows) / attempts if attempts else 0.0,
            sum(o.path_length_m for o in kept) / len(kept) if kept else 0.0,
            sum(o.wall_s for o in rows),
        )


@dataclass(frozen=True)
class GenerateResult:
    """``outcomes``: the episodes run now (kept or failed), by id; ``per_task``: their tallies
    (in order of first appearance); ``skipped``: already present (resume)."""

    out: Path
    outcomes: tuple[EpisodeOutcome, ...]
    skipped: int
    wall_s: float

    @property
    def per_task(self) -> tuple[TaskTally, ...]:
        tasks = dict.fromkeys(o.task for o in self.outcomes)
        return tuple(TaskTally.of(t, [o for o in self.outcomes if o.task == t]) for t in tasks)


def _prepare_out(request: GenerateRequest, manifest: Manifest) -> set[int]:
    """Claim ``out`` (:func:`claim_out`, marker: the manifest); returns the ids already done."""
    out = request.out
    mode = claim_out(
        out,
        marker=MANIFEST,
        what="an expert set",
        resume=request.resume,
        overwrite=request.overwrite,
    )
    done: set[int] = set()
    if mode is OutMode.RESUME:
        found = ManifestFile.load(out / MANIFEST)
        found.check_same(
            manifest.to_file(), out, hint="resume with the same arguments, or choose another folder"
        )
        for tmp in out.glob("*.tmp"):
            tmp.unlink()
        for entry in found.manifest().episodes:
            try:
                load_episode(out / entry.file, with_images=False)
                done.add(entry.episode_id)
            except EpisodeFileError:
                pass  # corrupt or missing: regenerate
    return done


def generate_expert_set(
    request: GenerateRequest, progress: ProgressFn = no_progress
) -> GenerateResult:
    """Generate (or continue) the expert set ``request.out``; one :class:`Progress` of stage
    ``"experts"`` at the start and after every episode (outcome ``"success"``: kept,
    ``"failure"``: no attempt succeeded)."""
    config, tasks, out, seed = request.config, request.task_list, request.out, request.seed
    engine = ParallelSpec(request.workers, request.ray)
    prepare(engine)  # an unreachable cluster fails before out is touched
    specs = episode_specs(tasks, request.n_per_task, request.shard_spec)
    base = Manifest(
        s2r_version=__version__,
        config=config.model_dump(mode="json"),
        seed=seed,
        tasks=tuple(t.name for t in tasks),
        n_per_task=request.n_per_task,
        images=request.images,
        shard=request.shard_spec,
        complete=False,
        episodes=(),
        randomize=request.randomize_kinds,
    )
    done = _prepare_out(request, base)
    old_entries = {e.episode_id: e for e in (read_manifest(out).episodes if done else ())}
    entries: dict[int, ManifestEntry] = {i: old_entries[i] for i in done if i in old_entries}
    todo = [s for s in specs if s.episode_id not in done]

    def write_manifest(complete: bool) -> None:
        ordered = tuple(entries[i] for i in sorted(entries))
        replace(base, episodes=ordered, complete=complete).write(out)

    write_manifest(False)
    total = len(specs)
    progress(Progress("experts", len(done), total, f"{len(done)} already done" if done else ""))
    t0 = time.perf_counter()
    outcomes: list[EpisodeOutcome] = []

    def record(ep: ExpertEpisode | None, outcome: EpisodeOutcome) -> None:
        if ep is not None:
            save_episode(out / episode_filename(outcome.episode_id), ep, __version__)
            entries[outcome.episode_id] = ManifestEntry(
                episode_id=outcome.episode_id,
                task=outcome.task,
                file=episode_filename(outcome.episode_id),
                success=True,
                attempts=outcome.attempts,
                randomization=(ep.extra or {}).get("randomization"),
            )
        outcomes.append(outcome)
        write_manifest(False)
        status = "success" if outcome.success else "failure"
        progress(
            Progress(
                "experts",
                len(done) + len(outcomes),
                total,
                f"episode {outcome.episode_id} {'kept' if outcome.success else 'failed'}",
                outcome=status,
            )
        )

    init_args = (config.model_dump_json(), request.images, seed, request.randomize_kinds)
    results = run_unordered(engine, _worker_init, init_args, _worker_run, todo)
    try:
        for ep, outcome in results:
            record(ep, outcome)
    finally:
        if isinstance(results, Generator):
            results.close()  # stops the workers now on an error or Ctrl-C
        _worker_close()  # the in-process engine's world, if it ran here
    write_manifest(True)
    return GenerateResult(
        out,
        tuple(sorted(outcomes, key=lambda o: o.episode_id)),
        len(done),
        time.perf_counter() - t0,
    )
