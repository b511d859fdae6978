"""``s2r replay``: the paper's collection loop, per episode of an expert set.

calibrate (place the objects where the expert had them) -> go to the expert's initial joints ->
open-loop replay of its chunks, chained on targets, recorded to one rosbag2 -> success label ->
save. The whole episode is planned and checked against the safety envelope before the arm
moves. The session index is rewritten after every episode, so an interrupted run resumes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2r_cli.backends.factory import BackendOptions, open_backend
from s2r_cli.backends.realtime import RealtimeViolation
from s2r_cli.config import Config
from s2r_cli.errors import InputError, S2RError
from s2r_cli.execution.executor import Executor, Plan, plan_open_loop
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import ExpertSet, load_expert_set
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import EpisodeRunner, EventFn, episode_metadata, mark_aborted
from s2r_cli.storage.session import Session

__all__ = [
    "EpisodeResult",
    "EpisodeRunner",
    "ReplaySummary",
    "parse_episode_spec",
    "replay_session",
]


@dataclass(frozen=True)
class EpisodeResult:
    episode_id: int
    task: str
    status: str  # success / failure / aborted / skipped
    reason: str
    duration_s: float
    motion_s: float
    placement_error_m: float | None


@dataclass(frozen=True)
class ReplaySummary:
    session: Path
    results: tuple[EpisodeResult, ...]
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
    calibrate: bool = True,
    dry_run: bool = False,
    options: BackendOptions | None = None,
    on_event: EventFn | None = None,
    on_episode: Callable[[EpisodeResult], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> ReplaySummary:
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
    session = Session.create(
        out,
        kind="replay",
        experts=experts.root,
        backend=backend_name,
        executor=config.executor.kind,
        config=config.model_dump(mode="json"),
    )
    todo = session.pending(ids)
    skipped = tuple(i for i in ids if i not in todo)
    if on_start is not None:
        on_start(len(ids), len(skipped))
    results: list[EpisodeResult] = []
    if not todo:
        return ReplaySummary(out, (), skipped)
    backend = open_backend(backend_name, config, options)
    try:
        runner = EpisodeRunner(backend, config, on_event)
        for i in todo:
            result = _replay_one(
                runner, session, experts, loaded[i], plans[i], backend_name, calibrate
            )
            results.append(result)
            if on_episode is not None:
                on_episode(result)
    finally:
        backend.close()
    return ReplaySummary(out, tuple(results), skipped)


def _replay_one(
    runner: EpisodeRunner,
    session: Session,
    experts: ExpertSet,
    ep: ExpertEpisode,
    plan: Plan,
    backend_name: str,
    calibrate: bool,
) -> EpisodeResult:
    t_unix, t_wall = time.time(), time.perf_counter()
    driver, world = runner.backend.driver, runner.backend.world
    runner.begin_episode(operator_seed(runner.config.lab.seed, ep.episode_id))
    try:
        scene = runner.prepare(ep, calibrate)
        initial = world.object_poses() or {
            n: T for n, T in zip(ep.object_names, ep.init_object_poses, strict=True)
        }
        bag = session.prepare_bag(ep.episode_id)
        meta = episode_metadata(
            episode_id=ep.episode_id,
            task=ep.task,
            instruction=ep.instruction,
            experts=experts.root,
            expert_seed=ep.seed,
            backend=backend_name,
            config=runner.config,
            init_T_base_tcp=ep.init_T_base_tcp,
            init_q_rad=ep.init_q_rad,
            calibration=scene.calibration,
        )
        recorder = EpisodeRecorder(
            bag, meta, t_start_s=driver.now_s(), object_names=world.object_names
        )
        with recorder:
            motion_s = runner.execute(ep, plan, recorder)
            realtime = runner.end_episode()
            success, reason = world.label_success(ep.task, initial)
    except KeyboardInterrupt:
        mark_aborted(
            session,
            ep.episode_id,
            ep.task,
            ep.instruction,
            driver,
            "interrupted (Ctrl-C)",
            t_unix,
            t_wall,
        )
        raise
    except RealtimeViolation as exc:  # the lab stopped the motion, like a real FR3's reflex
        mark_aborted(
            session, ep.episode_id, ep.task, ep.instruction, driver, str(exc), t_unix, t_wall
        )
        runner.say(f"episode {ep.episode_id}: aborted ({exc}); the next run redoes it")
        duration = time.perf_counter() - t_wall
        return EpisodeResult(ep.episode_id, ep.task, "aborted", str(exc), duration, 0.0, None)
    except S2RError as exc:
        mark_aborted(
            session, ep.episode_id, ep.task, ep.instruction, driver, str(exc), t_unix, t_wall
        )
        raise
    status = "success" if success else "failure"
    err = scene.placement_error_m
    duration = time.perf_counter() - t_wall
    session.mark(
        ep.episode_id,
        status,  # type: ignore[arg-type]
        task=ep.task,
        instruction=ep.instruction,
        t_start_unix=t_unix,
        bag=recorder.result_path,
        reason=reason,
        duration_s=duration,
        motion_s=motion_s,
        calibration=None if scene.calibration is None else scene.calibration.to_json(),
        placement_error_m=err,
        realtime=None if realtime is None else realtime.to_json(),
    )
    runner.say(f"episode {ep.episode_id}: {status} ({reason})")
    return EpisodeResult(ep.episode_id, ep.task, status, reason, duration, motion_s, err)
