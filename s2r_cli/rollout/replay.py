"""``s2r replay``: the paper's collection loop, per episode of an expert set.

calibrate (place the objects where the expert had them) -> go to the expert's initial joints ->
open-loop replay of its chunks, chained on targets, recorded to one rosbag2 -> success label ->
save (:func:`s2r_cli.rollout.episode.record_episode`, the path ``evaluate`` records through too).
The whole episode is planned and checked against the safety envelope before the arm moves. The
session index is rewritten after every episode, so an interrupted run resumes (``--resume``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2r_cli.backends.factory import BackendOptions, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import InputError, S2RError
from s2r_cli.execution.executor import Executor, Plan, plan_open_loop
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.episode import (
    EpisodeSpec,
    Label,
    SessionKey,
    open_session,
    record_episode,
)
from s2r_cli.rollout.runner import EpisodeRunner, EventFn
from s2r_cli.storage.session import EpisodeEntry

__all__ = [
    "EpisodeRunner",
    "ReplaySummary",
    "operator_seed",
    "parse_episode_spec",
    "replay_session",
]


@dataclass(frozen=True)
class ReplaySummary:
    """``results``: the session entries of the episodes run now; ``skipped``: ids already done."""

    session: Path
    results: tuple[EpisodeEntry, ...]
    skipped: tuple[int, ...]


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
        raise InputError(
            f"--episodes {spec!r}: expected 'all', ids and ranges such as 0,2,5-7"
        ) from None
    missing = sorted(set(ids) - set(available))
    if missing:
        lo, hi = (available[0], available[-1]) if available else (None, None)
        raise InputError(
            f"--episodes {spec!r}: ids {missing} not in the expert set (it holds {len(available)} episodes, ids {lo}..{hi})"
        )
    return sorted(set(ids))


def replay_session(
    experts_dir: Path,
    out: Path,
    backend_name: str,
    config: Config,
    episodes: str | None = None,
    *,
    calibrate: bool = True,
    dry_run: bool = False,
    resume: bool = False,
    options: BackendOptions | None = None,
    on_event: EventFn | None = None,
    on_episode: Callable[[EpisodeEntry], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> ReplaySummary:
    """Replay ``episodes`` of the expert set into the session ``out``. ``calibrate``: place the
    objects with the pointer guide (``--guide``); ``resume``: continue the session in ``out``
    (without it, one that already lists episodes is refused)."""
    experts = load_expert_set(experts_dir)
    ids = parse_episode_spec(episodes, experts.episode_ids)
    kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
    executor = Executor(kin, config.executor, config.safety)
    loaded = {i: experts.load(i, with_images=False) for i in ids}
    plans = {}
    for i, ep in loaded.items():  # the envelope of every episode, before anything moves
        try:
            plans[i] = plan_open_loop(executor, ep.init_T_base_tcp, ep.init_q_rad, ep.chunks)
        except S2RError as exc:
            raise type(exc)(f"{experts.path(i)}: {exc}") from None
    if dry_run:
        for i, plan in plans.items():
            ep = loaded[i]
            (on_event or print)(
                f"episode {i} ({ep.task}): {len(plan.actions)} actions, {plan.n_waypoints} waypoints, "
                f"{sum(a.gripper_change for a in plan.actions)} gripper changes: within the envelope"
            )
        return ReplaySummary(out, (), ())
    key = SessionKey(
        "replay", experts.root, backend_name, config.executor.kind, config.model_dump(mode="json")
    )
    session = open_session(out, resume, key)
    todo = session.pending(ids)
    skipped = tuple(i for i in ids if i not in todo)
    if on_start is not None:
        on_start(len(ids), len(skipped))
    results: list[EpisodeEntry] = []
    if not todo:
        return ReplaySummary(out, (), skipped)
    backend = open_backend(backend_name, config, options)
    try:
        runner = EpisodeRunner(backend, config, on_event)
        for i in todo:
            ep = loaded[i]
            spec = EpisodeSpec(
                episode_id=i,
                task=ep.task,
                instruction=ep.instruction,
                object_poses=dict(zip(ep.object_names, ep.init_object_poses, strict=True)),
                q_start_rad=np.asarray(ep.init_q_rad, dtype=np.float64),
                T_base_start=np.asarray(ep.init_T_base_tcp, dtype=np.float64),
                operator_seed=operator_seed(config.lab.seed, i),
                guide=calibrate,
                backend=backend_name,
                experts=experts.root,
                expert_seed=ep.seed,
                start_label="the expert's initial configuration",
            )
            entry = record_episode(runner, session, spec, _open_loop(runner, ep, plans[i])).entry
            results.append(entry)
            if on_episode is not None:
                on_episode(entry)
    finally:
        backend.close()
    return ReplaySummary(out, tuple(results), skipped)


def _open_loop(
    runner: EpisodeRunner, ep: ExpertEpisode, plan: Plan
) -> Callable[[EpisodeRecorder, Mapping[str, np.ndarray]], Label]:
    """The open-loop replay of ``plan``, then the world's success label."""

    def run(recorder: EpisodeRecorder, initial: Mapping[str, np.ndarray]) -> Label:
        motion_s = runner.execute(ep, plan, recorder)
        success, reason = runner.backend.world.label_success(ep.task, dict(initial))
        return Label("success" if success else "failure", reason, motion_s)

    return run
