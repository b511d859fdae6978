"""(sim, real) pairs from disk: an expert set (docs/FORMATS.md) and a replay session.

Matching is by episode id. For each session episode with a label (``success`` / ``failure``)
and a bag: the sim target path is the expert's start pose followed by its ``chunk2traj`` targets
(the commanded path, motion to the first target included); the real path is the bag's
``/tcp_pose`` from the start of the first action (the last sample at or before the first
``/target_pose`` stamp) to the end. Pushed-cube positions come from the expert's object
trajectory and the bag's ``/s2r/objects`` (lab/sim only).

Wrong input is one :class:`~s2r_cli.errors.S2RError` line: a session that is not a replay, holds
no bag, or was replayed from another expert set (same id, different task or targets); a baseline
that is not a ``sim`` replay. An episode that cannot be compared (unreadable bag, no ``/tcp_pose``,
aborted) is listed in the report as excluded, unless ``strict``; if none can be compared, the
first reasons are raised.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from s2r_cli.episodes import ExpertEpisode
from s2r_cli.errors import InputError, S2RError, SessionError
from s2r_cli.expert_set import ExpertSet, load_expert_set
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import BagEpisode, read_episode_bag
from s2r_cli.session import EpisodeEntry, Session

F64 = NDArray[np.float64]

#: A session's /target_pose and the expert's targets must agree to this (metres): the replay
#: sends the expert's targets unchanged, so anything larger means another expert set.
TARGET_TOLERANCE_M = 1e-6

ProgressFn = Callable[[int, int, str], None]


@dataclass(frozen=True)
class LoadedPairs:
    """What :func:`load_pairs` found: the pairs, the episodes left out (and why), notes."""

    pairs: tuple[PairInput, ...]
    excluded: tuple[ExcludedEpisode, ...]
    notes: tuple[str, ...]
    sources: dict[str, str | None]


class _Skip(Exception):
    """An episode that cannot be compared: becomes an :class:`ExcludedEpisode`."""


def sim_target_path(ep: ExpertEpisode) -> tuple[F64, NDArray[np.int64]]:
    """Start pose + targets ``(1 + m*k, 7)`` and the chunk of each vertex (start: chunk 0)."""
    m, k = ep.chunks.shape[:2]
    poses = np.vstack([ep.init_T_base_tcp[None, :], ep.target_T_base_tcp])
    chunk = np.concatenate([[0], np.repeat(np.arange(m), k)]).astype(np.int64)
    return poses, chunk


def measured_path(bag: BagEpisode) -> tuple[F64, F64]:
    """``(t_s, T_base_tcp)`` of the bag from the start of the first action (times from the
    episode start). Without ``/target_pose`` messages, the whole ``/tcp_pose`` record."""
    t, T = bag.tcp_t_s, bag.T_base_tcp
    i0 = 0
    if len(bag.target_t_s):
        i0 = max(0, int(np.searchsorted(t, bag.target_t_s[0] + 0.5e-9, side="right")) - 1)
    return t[i0:] - bag.t_start_s, T[i0:]


def target_object(task: str, object_names: tuple[str, ...]) -> int | None:
    """Index of the pushed cube in ``object_names`` (``push_left_red`` -> ``red`` or ``red_cube``)."""
    parts = task.split("_")
    if len(parts) < 3:
        return None
    color = parts[-1]
    for i, name in enumerate(object_names):
        if name == color:
            return i
    for i, name in enumerate(object_names):
        if color in name.replace("-", "_").split("_"):
            return i
    return None


def _open_session(path: Path, what: str) -> Session:
    session = Session.open(path)
    if session.info.kind != "replay":
        raise SessionError(
            f"{path}: a '{session.info.kind}' session; {what} must be a replay of an expert set "
            "(s2r replay), the gap is measured on replayed experts"
        )
    if not session.entries:
        raise SessionError(f"{path}: session holds no episodes (nothing was recorded)")
    if all(e.bag is None for e in session.entries.values()):
        raise SessionError(
            f"{path}: session has no bags ({len(session.entries)} episode(s), all aborted before recording)"
        )
    return session


def _check_same_experts(
    session: Session, experts: ExpertSet, entry: EpisodeEntry, ep: ExpertEpisode
) -> None:
    if entry.task != ep.task:
        raise SessionError(
            f"{session.index_path}: episode {entry.episode_id} is {entry.task!r} but expert episode "
            f"{ep.episode_id} in {experts.root} is {ep.task!r}: the session was not replayed from this "
            f"expert set (session.json says experts: {session.info.experts})"
        )


def _check_targets(
    session: Session, experts: ExpertSet, bag: BagEpisode, ep: ExpertEpisode
) -> None:
    got, want = bag.target_T_base_tcp, ep.target_T_base_tcp
    if len(got) != len(want):
        raise _Skip(
            f"{bag.path}: {len(got)} {tp.TARGET_POSE} messages, the expert has {len(want)} targets"
        )
    err = float(np.max(np.linalg.norm(got[:, :3] - want[:, :3], axis=1))) if len(got) else 0.0
    if err > TARGET_TOLERANCE_M:
        raise SessionError(
            f"{bag.path}: its targets differ from expert episode {ep.episode_id} in {experts.root} by up "
            f"to {100 * err:.2f} cm: the session was not replayed from this expert set "
            f"(session.json says experts: {session.info.experts})"
        )


def _read(session: Session, entry: EpisodeEntry) -> BagEpisode:
    if entry.bag is None:
        raise _Skip(f"no bag recorded ({entry.status}: {entry.reason or 'no reason given'})")
    bag = read_episode_bag(session.path / entry.bag, required=(tp.TCP_POSE,))
    bag_id = bag.metadata.get("episode_id")
    if bag_id is not None and bag_id != entry.episode_id:
        raise _Skip(f"{bag.path}: holds episode {bag_id}, session.json says {entry.episode_id}")
    if len(bag.tcp_t_s) < 2:
        raise _Skip(f"{bag.path}: {len(bag.tcp_t_s)} {tp.TCP_POSE} message(s), need at least 2")
    return bag


def _object_positions(bag: BagEpisode, task: str) -> tuple[F64 | None, F64 | None]:
    idx = target_object(task, bag.object_names)
    if idx is None or len(bag.object_poses) == 0:
        return None, None
    return bag.object_poses[0, idx, :3], bag.object_poses[-1, idx, :3]


def load_pairs(
    experts_dir: Path | str,
    session_dir: Path | str,
    baseline_dir: Path | str | None = None,
    *,
    strict: bool = False,
    progress: ProgressFn | None = None,
) -> LoadedPairs:
    """Pairs of every labelled session episode with its expert (see the module docstring)."""
    experts = load_expert_set(Path(experts_dir))
    session = _open_session(Path(session_dir), "--session")
    baseline = None
    if baseline_dir is not None:
        baseline = _open_session(Path(baseline_dir), "--baseline")
        if baseline.info.backend != "sim":
            raise InputError(
                f"--baseline {baseline_dir}: replayed on {baseline.info.backend!r}; the baseline must be a "
                "'sim' replay of the same experts (s2r replay --backend sim), the controller's tracking alone"
            )
    entries = session.entries
    expert_ids = set(experts.episode_ids)
    common = [i for i in entries if i in expert_ids]
    if not common:
        raise SessionError(
            f"{session_dir}: none of its {len(entries)} episode ids ({min(entries)}..{max(entries)}) is in "
            f"the expert set {experts_dir} ({len(expert_ids)} episodes"
            + (f", ids {min(expert_ids)}..{max(expert_ids)})" if expert_ids else ")")
            + ": wrong --experts?"
        )
    notes: list[str] = []
    if (
        session.info.experts is not None
        and Path(session.info.experts) != Path(experts_dir).resolve()
    ):
        notes.append(
            f"session.json names the expert set {session.info.experts}, compared with {experts_dir}: "
            "episodes matched by id and checked by task and targets"
        )
    not_replayed = sorted(expert_ids - set(entries))
    if not_replayed:
        notes.append(f"{len(not_replayed)} expert episode(s) not in the session (not replayed)")

    pairs: list[PairInput] = []
    excluded: list[ExcludedEpisode] = []
    no_baseline: list[int] = []
    baseline_problems: list[str] = []
    for n, (eid, entry) in enumerate(entries.items()):
        if progress is not None:
            progress(n + 1, len(entries), f"loading episode {eid}")
        if eid not in expert_ids:
            excluded.append(
                ExcludedEpisode(eid, entry.task, f"no expert episode {eid} in {experts_dir}", None)
            )
            continue
        labelled = entry.status in ("success", "failure")
        success = entry.status == "success" if labelled else None
        try:
            ep = experts.load(eid, with_images=False)
            _check_same_experts(session, experts, entry, ep)
            if not labelled:
                raise _Skip(f"{entry.status}: {entry.reason or 'no reason given'}")
            bag = _read(session, entry)
            _check_targets(session, experts, bag, ep)
            t_s, T = measured_path(bag)
            sim, chunk = sim_target_path(ep)
            obj = target_object(ep.task, ep.object_names)
            init_real, final_real = _object_positions(bag, ep.task)
            b_t = b_T = b_success = None
            if baseline is not None:
                b_entry = baseline.entry(eid)
                if b_entry is not None and b_entry.status in ("success", "failure") and b_entry.bag:
                    try:
                        b_bag = _read(baseline, b_entry)
                        _check_targets(baseline, experts, b_bag, ep)
                        b_t, b_T = measured_path(b_bag)
                        b_success = b_entry.status == "success"
                    except _Skip as skip:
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
                    success=bool(success),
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
        except SessionError:
            raise
        except _Skip as skip:
            if strict and labelled:
                raise SessionError(f"episode {eid}: {skip}") from None
            excluded.append(ExcludedEpisode(eid, entry.task, str(skip), success))
        except S2RError as exc:
            if strict:
                raise
            excluded.append(ExcludedEpisode(eid, entry.task, str(exc), success))
    if not pairs:
        reasons = "; ".join(f"episode {x.episode_id}: {x.reason}" for x in excluded[:2])
        more = f" (and {len(excluded) - 2} more)" if len(excluded) > 2 else ""
        raise SessionError(f"{session_dir}: no episode could be compared: {reasons}{more}")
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
        "backend": session.info.backend,
        "executor": session.info.executor,
    }
    return LoadedPairs(tuple(pairs), tuple(excluded), tuple(notes), sources)
