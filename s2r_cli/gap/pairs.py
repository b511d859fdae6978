"""(sim, real) pairs from disk: an expert set (docs/FORMATS.md) and a replay or evaluation session.

Matching is by episode id. For each session episode with a label (``success`` / ``failure``)
and a bag: the sim target path is the expert's start pose followed by its ``chunk2traj`` targets
(the commanded path, motion to the first target included); the real path is the bag's
``/tcp_pose`` from the start of the first action (the last sample at or before the first
``/target_pose`` stamp) to the end. Pushed-cube positions come from the expert's object
trajectory and the bag's ``/s2r/objects`` (lab/sim only).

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
unless ``strict``; if none can be compared, the first reasons are raised.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.realtime import RealtimeBound, RealtimeFigures
from s2r_cli.errors import InputError, S2RError, SessionError
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import ExpertSet, load_expert_set
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import BagEpisode, read_episode_bag
from s2r_cli.storage.session import EpisodeEntry, Session

F64 = NDArray[np.float64]

#: A session's /target_pose and the expert's targets must agree to this (metres): the replay
#: sends the expert's targets unchanged, so anything larger means another expert set.
TARGET_TOLERANCE_M = 1e-6

#: An evaluation of the expert policy records the expert's chunks unchanged (float64 in the
#: bag): anything larger than this means another policy or another expert set.
CHUNK_TOLERANCE = 1e-9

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


def _evaluation_policy(session: Session) -> str | None:
    """The policy of an evaluation session (``evaluation.json``), or ``None`` if unreadable."""
    # written next to session.json by ``s2r evaluate`` (docs/FORMATS.md, "Evaluation"); read
    # here only to name the policy in messages (imported here: the evaluate engine is heavy)
    from s2r_cli.evaluate.report import EVALUATION_FILE

    try:
        doc = json.loads((session.path / EVALUATION_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    policy = doc.get("policy") if isinstance(doc, dict) else None
    return policy if isinstance(policy, str) else None


def _open_session(path: Path, what: str) -> Session:
    session = Session.open(path)
    kind = session.info.kind
    if kind == "evaluate" and session.info.experts is None:
        policy = _evaluation_policy(session)
        raise SessionError(
            f"{path}: an evaluation"
            + (f" of policy {policy!r}" if policy else "")
            + " on sampled scenes, without an expert set: it has no sim path to compare with; "
            f"{what} must be a replay (s2r replay) or an evaluation run with --policy expert, "
            "and --experts the expert set that evaluation used (s2r evaluate --policy expert "
            "--experts DIR)"
        )
    if kind not in ("replay", "evaluate"):
        raise SessionError(
            f"{path}: a {kind!r} session; {what} must be a replay of an expert set "
            "(s2r replay) or an evaluation of --policy expert on it (s2r evaluate)"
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


def _not_expert(session: Session) -> str:
    source = f"session.json says experts: {session.info.experts}"
    policy = _evaluation_policy(session)
    if policy is not None:
        source += f", evaluation.json says policy: {policy!r}"
    return (
        f"the evaluation did not run --policy expert on this expert set ({source}); "
        "gap-report compares the expert's sim path with a real execution of its chunks"
    )


def _check_chunks(
    session: Session, experts: ExpertSet, bag: BagEpisode, ep: ExpertEpisode, reason: str
) -> None:
    """An evaluation's episode is the expert's if it executed the expert's chunks."""
    got, want = bag.chunks, ep.chunks
    if len(got) == 0:
        raise _Skip(
            f"{bag.path}: no chunk executed ({tp.ACTION_CHUNK} is empty: the trial stopped before "
            f"its first action: {reason or 'no reason given'})"
        )
    if got.shape[1:] != want.shape[1:]:
        raise SessionError(
            f"{bag.path}: chunks of {got.shape[1]} actions, expert episode {ep.episode_id} in "
            f"{experts.root} has chunks of {want.shape[1]}: {_not_expert(session)}"
        )
    n = min(len(got), len(want))
    err = float(np.max(np.abs(got[:n] - want[:n])))
    if not err <= CHUNK_TOLERANCE:  # NaN included
        raise SessionError(
            f"{bag.path}: its chunks differ from those of expert episode {ep.episode_id} in "
            f"{experts.root} by up to {err:.3g}: {_not_expert(session)}"
        )
    if len(got) != len(want):
        raise _Skip(
            f"{bag.path}: {len(got)} of the expert's {len(want)} chunks executed (the trial "
            f"stopped early: {reason or 'no reason given'}); the comparison needs the whole episode"
        )


def _check_identity(
    session: Session, experts: ExpertSet, bag: BagEpisode, ep: ExpertEpisode, entry: EpisodeEntry
) -> None:
    """The bag executed expert episode ``ep``: by its targets (replay) or chunks (evaluation)."""
    if session.info.kind == "evaluate":
        _check_chunks(session, experts, bag, ep, entry.reason)
    else:
        _check_targets(session, experts, bag, ep)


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


def realtime_problem(entry: EpisodeEntry, min_sim_wall: float) -> str | None:
    """Why an episode's real-time figures (lab) put it outside the bound, or ``None``: its loop
    ran below ``min_sim_wall`` over a window, or broke the bound during a motion (an episode
    recorded with the lab's abort switched off, or by an s2r without the abort)."""
    if entry.realtime is None:
        return None
    try:
        rt = RealtimeFigures.from_json(dict(entry.realtime))
    except (KeyError, TypeError):
        return "its real-time figures in session.json are incomplete"
    if rt.violation:
        return f"recorded although {rt.violation}"
    if rt.min_window_sim_wall < min_sim_wall:
        return (
            f"the lab ran below real time (sim/wall {rt.min_window_sim_wall:.2f} over a window, "
            f"bound {min_sim_wall:g})"
        )
    return None


def load_pairs(
    experts_dir: Path | str,
    session_dir: Path | str,
    baseline_dir: Path | str | None = None,
    *,
    strict: bool = False,
    progress: ProgressFn | None = None,
    min_sim_wall: float = RealtimeBound().min_sim_wall,
) -> LoadedPairs:
    """Pairs of every labelled session episode with its expert (see the module docstring).
    Lab episodes whose real-time figures break ``min_sim_wall`` are excluded, saying why."""
    experts = load_expert_set(Path(experts_dir))
    session = _open_session(Path(session_dir), "--session")
    baseline = None
    if baseline_dir is not None:
        baseline = _open_session(Path(baseline_dir), "--baseline")
        if baseline.info.backend != "sim":
            raise InputError(
                f"--baseline {baseline_dir}: recorded on {baseline.info.backend!r}; the baseline must be a "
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
            late = realtime_problem(entry, min_sim_wall)
            if late is not None:
                success = None  # a label from a run that was not real time does not count
                raise _Skip(late)
            bag = _read(session, entry)
            _check_identity(session, experts, bag, ep, entry)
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
                        _check_identity(baseline, experts, b_bag, ep, b_entry)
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
        "session_kind": session.info.kind,
        "backend": session.info.backend,
        "executor": session.info.executor,
    }
    return LoadedPairs(tuple(pairs), tuple(excluded), tuple(notes), sources)
