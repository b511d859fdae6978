"""(sim, real) pairs from disk: an expert set (docs/FORMATS.md) and a replay or evaluation session.

Matching is by episode id. For each session episode with a label (``success`` / ``failure``)
and a bag: the sim target path is the expert's start pose followed by its ``chunk2traj`` targets
(the commanded path, motion to the first target included); the real path is the bag's
``/tcp_pose`` from the start of the first action (the last sample at or before the first
``/target_pose`` stamp) to the end. Pushed-cube positions come from the expert's object
trajectory and the bag's ``/s2r/objects`` (lab/sim only). The paths: :mod:`s2r_cli.gap.paths`.

Sessions of two kinds hold a real execution of the expert's chunks:

* ``replay`` (``s2r replay``): the expert's targets are sent unchanged, so the bag's
  ``/target_pose`` must equal them (within :data:`TARGET_TOLERANCE_M`);
* ``evaluate`` of the ``expert`` policy (``s2r evaluate --policy expert --experts DIR``, episode
  ids = expert ids): the closed loop starts every chunk from the *measured* pose, so the targets
  are the expert's shifted by the tracking error at each chunk start and cannot identify the
  episode; the recorded ``/action_chunk`` must equal the expert's chunks instead (within
  :data:`CHUNK_TOLERANCE`). The sim path stays the expert's open-loop target path. A trial that
  stopped before its last chunk is excluded (its path is a prefix).

An evaluation without an expert set (sampled scenes: ``scripted``, ``lerobot:``, ``ws://``
policies) has no sim path to compare with and is refused; so is an evaluation on an expert
set's scenes whose chunks are not the expert's (another policy).

Wrong input is one :class:`~s2r_cli.errors.S2RError` line: a session of neither kind, one that
holds no bag, or was recorded from another expert set (same id, different task, targets or
chunks); a baseline that was not recorded on ``sim``. An episode that cannot be compared
(unreadable bag, no ``/tcp_pose``, aborted, stopped early) is listed in the report as excluded,
unless ``strict``; if none can be compared, the first reasons are raised. Which episodes count
and why others are left out is the read side's one rule, shared with ``identify``,
``export-lerobot`` and ``rank-agreement``: :mod:`s2r_cli.recorded`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from s2r_cli.errors import RequestError, S2RError, SessionError
from s2r_cli.experts.expert_set import ExpertSet, load_expert_set
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.gap.paths import measured_path, object_positions, sim_target_path, target_object
from s2r_cli.geometry.arrays import F64
from s2r_cli.progress import ProgressFn, no_progress
from s2r_cli.recorded.camera_error import summarise_camera_errors
from s2r_cli.recorded.checks import (
    CHUNK_TOLERANCE,
    TARGET_TOLERANCE_M,
    Skip,
    check_identity,
    read_bag,
)
from s2r_cli.recorded.reader import RecordedEpisode, read_session, recorded_episodes
from s2r_cli.recorded.rule import EpisodeRule
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import BagEpisode
from s2r_cli.storage.session import Session

__all__ = [
    "CHUNK_TOLERANCE",
    "TARGET_TOLERANCE_M",
    "LoadedPairs",
    "load_pairs",
    "measured_path",
    "sim_target_path",
    "target_object",
]


@dataclass(frozen=True)
class LoadedPairs:
    """What :func:`load_pairs` found: the pairs, the episodes left out (and why), notes."""

    pairs: tuple[PairInput, ...]
    excluded: tuple[ExcludedEpisode, ...]
    notes: tuple[str, ...]
    sources: dict[str, str | None]


def load_pairs(
    experts_dir: Path | str,
    session_dir: Path | str,
    baseline_dir: Path | str | None = None,
    *,
    strict: bool = False,
    progress: ProgressFn = no_progress,
) -> LoadedPairs:
    """Pairs of every labelled session episode with its expert (see the module docstring).
    Episodes the read side's rule leaves out (:mod:`s2r_cli.recorded`) are excluded, saying
    why; the real-time bound is the one stored in the session."""
    experts = load_expert_set(Path(experts_dir))
    session = read_session(Path(session_dir), "session")
    baseline = None
    if baseline_dir is not None:
        baseline = read_session(Path(baseline_dir), "baseline")
        if baseline.info.backend != "sim":
            raise RequestError(
                f"{{baseline}} {baseline_dir}: recorded on {baseline.info.backend!r}; the "
                "baseline must be a 'sim' replay of the same experts (s2r replay --backend sim), "
                "the controller's tracking alone"
            )
    entries = session.entries
    expert_ids = set(experts.episode_ids)
    common = [i for i in entries if i in expert_ids]
    if not common:
        raise SessionError(
            f"{{session}} {session_dir}: none of its {len(entries)} episode ids ({min(entries)}..{max(entries)}) is in "
            f"the expert set {experts_dir} ({len(expert_ids)} episodes"
            + (f", ids {min(expert_ids)}..{max(expert_ids)})" if expert_ids else ")")
            + ": wrong {experts}?"
        )
    notes: list[str] = []
    evaluation = session.info.kind == "evaluate"
    if evaluation:
        notes.append(
            "the session is a closed-loop evaluation of the expert policy: each chunk started from "
            "the measured pose (its targets are the expert's shifted by the tracking error there); "
            "the sim path is the expert's open-loop target path, episodes are checked by their chunks"
        )
    if (
        session.info.experts is not None
        and Path(session.info.experts) != Path(experts_dir).resolve()
    ):
        notes.append(
            f"session.json names the expert set {session.info.experts}, compared with {experts_dir}: "
            "episodes matched by id and checked by task and "
            + ("chunks" if evaluation else "targets")
        )
    if baseline is not None and baseline.info.kind != session.info.kind:
        loop = {"evaluate": "an evaluation (closed loop)", "replay": "a replay (open loop)"}
        notes.append(
            f"the session is {loop[session.info.kind]}, the baseline {loop[baseline.info.kind]}: "
            "the decomposition compares the tracking of different loops"
        )
    not_replayed = sorted(expert_ids - set(entries))
    if not_replayed:
        notes.append(
            f"{len(not_replayed)} expert episode(s) not in the session "
            + ("(not evaluated)" if evaluation else "(not replayed)")
        )

    pairs: list[PairInput] = []
    excluded: list[ExcludedEpisode] = []
    no_baseline: list[int] = []
    baseline_problems: list[str] = []
    rule = EpisodeRule.of_session(session)
    bags: list[BagEpisode] = []
    for rec in recorded_episodes(
        session, rule, experts, strict=strict, progress=progress, stage="loading episodes"
    ):
        eid, entry = rec.episode_id, rec.entry
        if rec.excluded is not None or rec.bag is None or rec.expert is None:
            excluded.append(ExcludedEpisode(eid, entry.task, str(rec.excluded), rec.success))
            continue
        bag, ep = rec.bag, rec.expert
        bags.append(bag)
        try:
            t_s, T = measured_path(bag)
            sim, chunk = sim_target_path(ep)
            obj = target_object(ep.task, ep.object_names)
            init_real, final_real = object_positions(bag, ep.task)
        except SessionError:
            raise
        except S2RError as exc:
            if strict:
                raise
            excluded.append(ExcludedEpisode(eid, entry.task, str(exc), rec.success))
            continue
        b_t = b_T = b_success = None
        if baseline is not None:
            try:
                b_t, b_T, b_success = _baseline_path(baseline, experts, rec)
            except Skip as skip:
                baseline_problems.append(f"episode {eid}: {skip}")
            except SessionError:
                raise
            except S2RError as exc:
                if strict:
                    raise
                baseline_problems.append(f"episode {eid}: {exc}")
            if b_T is None:
                no_baseline.append(eid)
        pairs.append(
            PairInput(
                episode_id=eid,
                task=ep.task,
                instruction=ep.instruction,
                sim_T_base_tcp=sim,
                sim_chunk_index=chunk,
                real_t_s=t_s,
                real_T_base_tcp=T,
                success=bool(rec.success),
                placement_error_m=entry.placement_error_m,
                object_final_sim=None if obj is None else ep.object_poses[-1, obj, :3],
                object_final_real=final_real,
                object_init_sim=None if obj is None else ep.init_object_poses[obj, :3],
                object_init_real=init_real,
                baseline_t_s=b_t,
                baseline_T_base_tcp=b_T,
                baseline_success=b_success,
            )
        )
    if not pairs:
        reasons = "; ".join(f"episode {x.episode_id}: {x.reason}" for x in excluded[:2])
        more = f" (and {len(excluded) - 2} more)" if len(excluded) > 2 else ""
        raise SessionError(f"{session_dir}: no episode could be compared: {reasons}{more}")
    if any(b.objects().source == "camera" for b in bags):
        notes.append(
            f"object poses: the camera's ({tp.OBJECTS_MEASURED}), the session records no ground "
            "truth: the object gap holds the perception error"
        )
    camera = summarise_camera_errors(bags)
    if camera is not None:
        notes.append(camera.line())
    if baseline is not None and no_baseline:
        first = f" (first: {baseline_problems[0]})" if baseline_problems else ""
        notes.append(
            f"{len(no_baseline)} episode(s) have no usable sim baseline in {baseline_dir}: left out of "
            f"the decomposition{first}"
        )
    sources = {
        "experts": str(experts_dir),
        "session": str(session_dir),
        "baseline": None if baseline_dir is None else str(baseline_dir),
        "session_kind": session.info.kind,
        "backend": session.info.backend,
        "executor": session.info.executor,
    }
    return LoadedPairs(tuple(pairs), tuple(excluded), tuple(notes), sources)


def _baseline_path(
    baseline: Session, experts: ExpertSet, rec: RecordedEpisode
) -> tuple[F64 | None, F64 | None, bool | None]:
    """``(t_s, T_base_tcp, success)`` of the sim baseline's replay of ``rec``'s expert
    episode, all ``None`` where the baseline has no labelled, recorded one; :class:`Skip`
    where the read side's rule leaves it out."""
    entry = baseline.entry(rec.episode_id)
    if entry is None or not entry.finished or not entry.bag or rec.expert is None:
        return None, None, None
    rule = EpisodeRule.of_session(baseline)
    problem = rule.entry_problem(entry)
    bag = read_bag(baseline, entry) if problem is None else None
    if bag is not None:
        problem = rule.bag_problem(bag)
    if problem is not None or bag is None:
        raise Skip(problem)
    check_identity(baseline, experts, bag, rec.expert, entry)
    t_s, T = measured_path(bag)
    return t_s, T, entry.status == "success"
