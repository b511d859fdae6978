"""``s2r replay``: the paper's collection loop, per episode of an expert set.

calibrate (place the objects where the expert had them) -> go to the expert's initial joints ->
open-loop replay of its chunks, chained on targets, recorded to one rosbag2 -> success label ->
save (:func:`s2r_cli.rollout.episode.record_episode`, the path ``evaluate`` records through too).
The whole episode is planned and checked against the safety envelope before the arm moves. The
session index is rewritten after every episode, so an interrupted run resumes (``--resume``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s2r_cli.backends.factory import BACKENDS, BackendOptions, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import RequestError, S2RError, choices
from s2r_cli.execution.executor import Executor, Plan, plan_open_loop
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.camera_world import object_source, with_objects
from s2r_cli.rollout.episode import (
    EpisodeSpec,
    Label,
    SessionKey,
    claim_session,
    record_episode,
)
from s2r_cli.rollout.runner import EpisodeRunner
from s2r_cli.storage.session import EpisodeEntry

__all__ = [
    "PlannedEpisode",
    "ReplayRequest",
    "ReplayResult",
    "operator_seed",
    "parse_episode_spec",
    "replay_session",
]


@dataclass(frozen=True)
class ReplayRequest:
    """What ``s2r replay`` is asked (one field per CLI option, named as it).

    ``episodes``: ``None``/``"all"``, ``"3"``, ``"0-7"``, ``"0,2,5-6"``; ``guide``: place the
    objects with the pointer guide (else by the world directly); ``dry_run``: plan and check
    every episode, move nothing; ``resume`` / ``overwrite``: the ``--out`` policy
    (:func:`~s2r_cli.rollout.episode.claim_session`); ``robot_ip`` / ``camera``: the fr3
    backend's real side; ``objects``: where the object poses come from
    (:func:`~s2r_cli.rollout.camera_world.object_source`; ``camera``: guided placement)."""

    experts: Path
    out: Path
    backend: str = "lab"
    config: Config = field(default_factory=Config)
    episodes: str | None = None
    guide: bool = True
    dry_run: bool = False
    resume: bool = False
    overwrite: bool = False
    robot_ip: str | None = None
    camera: str | None = None
    objects: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise RequestError(f"{{backend}} {self.backend!r}: expected {choices(BACKENDS)}")
        if self.resume and self.overwrite:
            raise RequestError("{resume} and {overwrite} exclude each other")
        object.__setattr__(self, "experts", Path(self.experts))
        object.__setattr__(self, "out", Path(self.out))
        object_source(self.backend, self.objects, self.config)

    @property
    def source(self) -> str | None:
        """Where the object poses come from (:func:`object_source`)."""
        return object_source(self.backend, self.objects, self.config)


@dataclass(frozen=True)
class PlannedEpisode:
    """An episode of a dry run: its plan, within the safety envelope."""

    episode_id: int
    task: str
    actions: int
    waypoints: int
    gripper_changes: int


@dataclass(frozen=True)
class ReplayResult:
    """``results``: the session entries of the episodes run now; ``skipped``: ids already done;
    ``entries``: every entry of the session afterwards, by id, and ``counts`` its entries per
    status; ``planned``: every requested episode's plan (a dry run: nothing else ran)."""

    session: Path
    results: tuple[EpisodeEntry, ...]
    skipped: tuple[int, ...]
    entries: tuple[EpisodeEntry, ...] = ()
    counts: Mapping[str, int] = field(default_factory=dict)
    planned: tuple[PlannedEpisode, ...] = ()
    dry_run: bool = False

    @property
    def aborted(self) -> tuple[int, ...]:
        """Ids of the episodes run now that were aborted (the next ``resume`` redoes them)."""
        return tuple(e.episode_id for e in self.results if e.status == "aborted")


def operator_seed(lab_seed: int, episode_id: int) -> int:
    """The lab operator's seed for one episode: from ``(lab.seed, episode_id)`` only, so an
    episode's placement errors do not depend on which episodes ran before it."""
    return int(np.random.SeedSequence([int(lab_seed), int(episode_id)]).generate_state(1)[0])


def parse_episode_spec(spec: str | None, available: list[int]) -> list[int]:
    """``None``/``all``, ``3``, ``0-7``, ``0,2,5-6``: ids that must exist in the set."""
    if spec is None or spec.strip() == "all":
        return list(available)
    ids: list[int] = []
    try:
        for part in spec.split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                ids.extend(range(a, b + 1))
            elif part:
                ids.append(int(part))
    except ValueError:
        raise RequestError(
            f"{{episodes}} {spec!r}: expected 'all', ids and ranges such as 0,2,5-7"
        ) from None
    missing = sorted(set(ids) - set(available))
    if missing:
        lo, hi = (available[0], available[-1]) if available else (None, None)
        raise RequestError(
            f"{{episodes}} {spec!r}: ids {missing} not in the expert set "
            f"(it holds {len(available)} episodes, ids {lo}..{hi})"
        )
    return sorted(set(ids))


def replay_session(request: ReplayRequest, progress: ProgressFn = no_progress) -> ReplayResult:
    """Replay the requested episodes of the expert set into the session ``request.out``.
    Progress: stage ``"replay"``, one value at the start, one per finished episode (its status
    as ``outcome``) and the steps of the episode under way as ``message``."""
    config, backend_name = request.config, request.backend
    experts = load_expert_set(request.experts)
    ids = parse_episode_spec(request.episodes, experts.episode_ids)
    kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
    executor = Executor(kin, config.executor, config.safety)
    loaded = {i: experts.load(i, with_images=False) for i in ids}
    plans = {}
    for i, ep in loaded.items():  # the envelope of every episode, before anything moves
        try:
            plans[i] = plan_open_loop(executor, ep.init_T_base_tcp, ep.init_q_rad, ep.chunks)
        except S2RError as exc:
            raise type(exc)(f"{experts.path(i)}: {exc}") from None
    if request.dry_run:
        planned = tuple(
            PlannedEpisode(
                i,
                loaded[i].task,
                len(plan.actions),
                plan.n_waypoints,
                sum(a.gripper_change for a in plan.actions),
            )
            for i, plan in plans.items()
        )
        return ReplayResult(request.out, (), (), planned=planned, dry_run=True)
    key = SessionKey(
        "replay", experts.root, backend_name, config.executor.kind, config.model_dump(mode="json")
    )
    session = claim_session(request.out, key, resume=request.resume, overwrite=request.overwrite)
    todo = session.pending(ids)
    skipped = tuple(i for i in ids if i not in todo)
    results: list[EpisodeEntry] = []

    def report(status: str = "", outcome: str | None = None, message: str | None = None) -> None:
        done = len(skipped) + len(results)
        progress(Progress("replay", done, len(ids), status, outcome, message))

    report(f"{len(skipped)} already done" if skipped else "")
    if todo:
        backend = open_backend(
            backend_name, config, BackendOptions(request.robot_ip, request.camera)
        )
        backend = with_objects(backend, request.source, config)
        try:
            runner = EpisodeRunner(backend, config, lambda m: report(message=m))
            for i in todo:
                ep = loaded[i]
                entry = record_episode(
                    runner,
                    session,
                    _episode_spec(request, experts.root, i, ep),
                    _open_loop(runner, ep, plans[i]),
                ).entry
                results.append(entry)
                report(f"episode {i} {entry.status}", outcome=entry.status)
        finally:
            backend.close()
    return ReplayResult(
        request.out,
        tuple(results),
        skipped,
        entries=tuple(e for _, e in sorted(session.entries.items())),
        counts=session.summary(),
    )


def _episode_spec(request: ReplayRequest, experts: Path, i: int, ep: ExpertEpisode) -> EpisodeSpec:
    """The recorded episode of expert episode ``i``."""
    return EpisodeSpec(
        episode_id=i,
        task=ep.task,
        instruction=ep.instruction,
        object_poses=dict(zip(ep.object_names, ep.init_object_poses, strict=True)),
        q_start_rad=np.asarray(ep.init_q_rad, dtype=np.float64),
        T_base_start=np.asarray(ep.init_T_base_tcp, dtype=np.float64),
        operator_seed=operator_seed(request.config.lab.seed, i),
        guide=request.guide,
        backend=request.backend,
        experts=experts,
        expert_seed=ep.seed,
        start_label="the expert's initial configuration",
    )


def _open_loop(
    runner: EpisodeRunner, ep: ExpertEpisode, plan: Plan
) -> Callable[[EpisodeRecorder, Mapping[str, np.ndarray]], Label]:
    """The open-loop replay of ``plan``, then the world's success label."""

    def run(recorder: EpisodeRecorder, initial: Mapping[str, np.ndarray]) -> Label:
        motion_s = runner.execute(ep, plan, recorder)
        success, reason = runner.backend.world.label_success(ep.task, dict(initial))
        return Label("success" if success else "failure", reason, motion_s)

    return run
