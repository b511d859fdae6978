"""One recorded episode, the one path of ``replay`` and ``evaluate``: scene -> bag -> run -> entry.

:func:`record_episode` is the only code that turns an episode into a session entry:

    runner.begin_episode (the lab operator's seed, the real-time account) -> scene set-up
    -> ``session.prepare_bag`` -> ``/s2r/episode`` metadata -> recorder
    -> ``run(recorder, initial_poses)`` (open loop or closed loop) -> ``runner.end_episode``
    -> ``session.put(entry)``

The result is the session's own :class:`~s2r_cli.storage.session.EpisodeEntry` (what
``session.json`` holds); what a command adds on top (``evaluate``: the stop, chunks and
inference times) comes back as the value ``run`` returned.

Interruptions, the same for both commands:

* :class:`RealtimeViolation` (the lab lost real time and stopped the motion, like a real FR3's
  reflex): the episode is redone at once, from its scene set-up, up to ``lab.realtime_retries``
  times (a lost cycle is the machine's fault, not the episode's: an operator would simply rerun
  it); if every attempt is stopped it stays ``aborted`` (no bag, redone by the next run) and
  the run goes on;
* any other :class:`S2RError` (backend, safety, a lost policy server): ``aborted``, re-raised;
* Ctrl-C: ``aborted`` with reason ``interrupted (Ctrl-C)``, re-raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Literal, Protocol, TypeVar

import numpy as np

from s2r_cli.backends.realtime import RealtimeViolation
from s2r_cli.errors import RequestError, S2RError
from s2r_cli.geometry.arrays import F64
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import EpisodeRunner, episode_metadata
from s2r_cli.storage.out_dir import OutMode, claim_out
from s2r_cli.storage.session import INDEX_NAME, EpisodeEntry, Kind, Session

INTERRUPTED = "interrupted (Ctrl-C)"


class Labelled(Protocol):
    """What a run function returns: the label and the seconds in motion (plus its own extras)."""

    @property
    def status(self) -> Literal["success", "failure"]: ...

    @property
    def reason(self) -> str: ...

    @property
    def motion_s(self) -> float: ...


R = TypeVar("R", bound=Labelled)
#: ``run(recorder, initial_object_poses)``: executes the episode into the open recorder.
RunFn = Callable[[EpisodeRecorder, Mapping[str, F64]], R]


@dataclass(frozen=True)
class Label:
    """The plain result of a run (``replay``): the success label and the seconds in motion."""

    status: Literal["success", "failure"]
    reason: str
    motion_s: float


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything about one episode that is known before it runs.

    ``object_poses``: the requested ``T_base_object`` per object; ``q_start_rad`` /
    ``T_base_start``: the start configuration and its TCP pose (its orientation points the
    guide); ``guide``: place the objects with the pointer guide; ``experts`` / ``expert_seed``:
    the expert set and episode seed it comes from (``None``: a sampled scene); ``metadata``:
    command-specific ``/s2r/episode`` keys; ``noun``: how messages name it (episode, trial).
    """

    episode_id: int
    task: str
    instruction: str
    object_poses: Mapping[str, F64]
    q_start_rad: F64
    T_base_start: F64
    operator_seed: int
    guide: bool
    backend: str
    experts: Path | None
    expert_seed: int | None
    start_label: str = "the start configuration"
    metadata: Mapping[str, Any] = field(default_factory=dict)
    noun: str = "episode"


@dataclass(frozen=True)
class RecordedEpisode(Generic[R]):
    """The session entry of an episode and, unless it was aborted, what its run returned."""

    entry: EpisodeEntry
    run: R | None


def record_episode(
    runner: EpisodeRunner, session: Session, spec: EpisodeSpec, run: RunFn[R]
) -> RecordedEpisode[R]:
    """Set the scene, record ``run`` into the episode's bag and put its entry into ``session``
    (see the module doc for what an interruption does)."""
    # On the lab's own clock (lab.clock=lockstep) no load stops an episode: what does is a
    # client silent for seconds or a reflex, not the machine's fault to be retried away.
    lab = runner.config.lab
    retries, attempt = (lab.realtime_retries if lab.clock == "wall" else 0), 0
    while True:
        done = _record_once(runner, session, spec, run)
        if done.run is not None:
            return done
        attempt += 1
        what = f"{spec.noun} {spec.episode_id}: aborted ({done.entry.reason})"
        if attempt > retries:
            runner.say(f"{what}; the next run redoes it")
            return done
        runner.say(f"{what}; redoing it now (retry {attempt}/{retries})")


def _record_once(
    runner: EpisodeRunner, session: Session, spec: EpisodeSpec, run: RunFn[R]
) -> RecordedEpisode[R]:
    """One attempt: ``run`` is ``None`` when the lab stopped it for real time."""
    t_unix, t_wall = time.time(), time.perf_counter()
    driver, world = runner.backend.driver, runner.backend.world
    runner.begin_episode(spec.operator_seed)
    try:
        scene = runner.set_scene(
            spec.object_poses, spec.q_start_rad, spec.guide, spec.T_base_start[3:], spec.start_label
        )
        initial = world.object_poses() or {
            n: np.asarray(T, dtype=np.float64) for n, T in spec.object_poses.items()
        }
        bag = session.prepare_bag(spec.episode_id)
        meta = episode_metadata(
            episode_id=spec.episode_id,
            task=spec.task,
            instruction=spec.instruction,
            experts=spec.experts,
            expert_seed=spec.expert_seed,
            backend=spec.backend,
            config=runner.config,
            init_T_base_tcp=spec.T_base_start,
            init_q_rad=spec.q_start_rad,
            calibration=scene.calibration,
            extra=spec.metadata,
        )
        recorder = EpisodeRecorder(
            bag, meta, t_start_s=driver.now_s(), object_names=world.object_names
        )
        with recorder:
            result = run(recorder, initial)
            realtime = runner.end_episode()
    except KeyboardInterrupt:
        _abort(runner, session, spec, INTERRUPTED, t_unix, t_wall)
        raise
    except RealtimeViolation as exc:
        return RecordedEpisode(_abort(runner, session, spec, str(exc), t_unix, t_wall), None)
    except S2RError as exc:
        _abort(runner, session, spec, str(exc), t_unix, t_wall)
        raise
    calibration = scene.calibration
    entry = session.put(
        EpisodeEntry(
            episode_id=spec.episode_id,
            task=spec.task,
            instruction=spec.instruction,
            bag=None if recorder.result_path is None else str(recorder.result_path),
            status=result.status,
            reason=result.reason,
            t_start_unix=t_unix,
            duration_s=time.perf_counter() - t_wall,
            motion_s=result.motion_s,
            calibration=None if calibration is None else calibration.to_json(),
            placement_error_m=scene.placement_error_m,
            realtime=None if realtime is None else realtime.to_json(),
        )
    )
    runner.say(f"{spec.noun} {spec.episode_id}: {entry.status} ({entry.reason})")
    return RecordedEpisode(entry, result)


def _abort(
    runner: EpisodeRunner,
    session: Session,
    spec: EpisodeSpec,
    reason: str,
    t_unix: float,
    t_wall: float,
) -> EpisodeEntry:
    """Stop the arm and mark the episode aborted (no bag: it is redone on the next run)."""
    runner.backend.driver.stop()
    return session.put(
        EpisodeEntry(
            episode_id=spec.episode_id,
            task=spec.task,
            instruction=spec.instruction,
            bag=None,
            status="aborted",
            reason=reason,
            t_start_unix=t_unix,
            duration_s=time.perf_counter() - t_wall,
        )
    )


@dataclass(frozen=True)
class SessionKey:
    """What makes a session folder one experiment (:meth:`Session.create`'s arguments)."""

    kind: Kind
    experts: Path | None
    backend: str
    executor: str
    config: Mapping[str, Any]

    def create(self, out: Path) -> Session:
        return Session.create(
            out,
            kind=self.kind,
            experts=self.experts,
            backend=self.backend,
            executor=self.executor,
            config=self.config,
        )


def claim_session(out: Path, key: SessionKey, *, resume: bool, overwrite: bool) -> Session:
    """The session in ``out`` under the one ``--out`` policy
    (:func:`~s2r_cli.storage.out_dir.claim_out`, marker ``session.json``): a folder that is not
    empty is refused unless ``resume`` (continue the session there: one of another experiment
    is refused) or ``overwrite`` (replace it, only if it is a session). A session that lists no
    episode yet (a run stopped before its first) is continued without ``resume``: nothing of it
    would be lost."""
    _claim(Path(out), key, resume, overwrite, check_only=False)
    return key.create(out)


def check_session(out: Path, key: SessionKey, *, resume: bool, overwrite: bool) -> None:
    """What :func:`claim_session` would refuse, refused now, writing nothing (``evaluate``
    checks before its policy loads or connects)."""
    if resume and overwrite:
        raise RequestError("{resume} and {overwrite} exclude each other")
    if Path(out).exists():
        _claim(Path(out), key, resume, overwrite, check_only=True)


def _claim(out: Path, key: SessionKey, resume: bool, overwrite: bool, check_only: bool) -> None:
    if not (resume or overwrite) and (out / INDEX_NAME).is_file():
        resume = not Session.open(out).entries
    mode = claim_out(
        out,
        marker=INDEX_NAME,
        what="a session",
        resume=resume,
        overwrite=overwrite,
        clear=not check_only,
    )
    if check_only and mode is OutMode.RESUME:
        key.create(out)  # on an existing index: reads it and compares the experiment only
