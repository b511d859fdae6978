"""Is a session a real execution of this expert set? The checks of :mod:`s2r_cli.gap.pairs`.

A session must be a replay or an evaluation of the expert policy (:func:`open_session`); each
of its episodes must be the expert's, by task (:func:`check_same_experts`) and by its targets
(replay) or chunks (evaluation; :func:`check_identity`), and readable (:func:`read_bag`).
Another expert set or policy is a :class:`~s2r_cli.errors.SessionError`; an episode that cannot
be compared raises :class:`Skip` (it is listed as excluded).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from s2r_cli.backends.realtime import RealtimeFigures
from s2r_cli.errors import SessionError
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import ExpertSet
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import BagEpisode, read_episode_bag
from s2r_cli.storage.session import EpisodeEntry, Session

#: A session's /target_pose and the expert's targets must agree to this (metres): the replay
#: sends the expert's targets unchanged, so anything larger means another expert set.
TARGET_TOLERANCE_M = 1e-6

#: An evaluation of the expert policy records the expert's chunks unchanged (float64 in the
#: bag): anything larger than this means another policy or another expert set.
CHUNK_TOLERANCE = 1e-9


class Skip(Exception):
    """An episode that cannot be compared: it becomes an excluded episode (gap.inputs)."""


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


def open_session(path: Path, what: str) -> Session:
    """The session at ``path`` (``what``: its option, for messages) if it can hold pairs."""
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


def check_same_experts(
    session: Session, experts: ExpertSet, entry: EpisodeEntry, ep: ExpertEpisode
) -> None:
    """The session's episode has the task of the expert episode of the same id."""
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
        raise Skip(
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
        raise Skip(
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
        raise Skip(
            f"{bag.path}: {len(got)} of the expert's {len(want)} chunks executed (the trial "
            f"stopped early: {reason or 'no reason given'}); the comparison needs the whole episode"
        )


def check_identity(
    session: Session, experts: ExpertSet, bag: BagEpisode, ep: ExpertEpisode, entry: EpisodeEntry
) -> None:
    """The bag executed expert episode ``ep``: by its targets (replay) or chunks (evaluation)."""
    if session.info.kind == "evaluate":
        _check_chunks(session, experts, bag, ep, entry.reason)
    else:
        _check_targets(session, experts, bag, ep)


def read_bag(session: Session, entry: EpisodeEntry) -> BagEpisode:
    """The bag of a session episode, if it is this episode's and holds a path."""
    if entry.bag is None:
        raise Skip(f"no bag recorded ({entry.status}: {entry.reason or 'no reason given'})")
    bag = read_episode_bag(session.path / entry.bag, required=(tp.TCP_POSE,))
    bag_id = bag.metadata.get("episode_id")
    if bag_id is not None and bag_id != entry.episode_id:
        raise Skip(f"{bag.path}: holds episode {bag_id}, session.json says {entry.episode_id}")
    if len(bag.tcp_t_s) < 2:
        raise Skip(f"{bag.path}: {len(bag.tcp_t_s)} {tp.TCP_POSE} message(s), need at least 2")
    return bag


def realtime_problem(entry: EpisodeEntry, min_sim_wall: float) -> str | None:
    """Why an episode's real-time figures (lab) put it outside the bound, or ``None``: its loop
    ran below ``min_sim_wall`` over a window, or broke the bound during a motion (an episode
    recorded with the lab's abort switched off, or by an s2r without the abort). A lockstep
    episode (``lab.clock=lockstep``) ran on the lab's own clock: its sim/wall ratio changes
    nothing in it and is not held against it."""
    if entry.realtime is None:
        return None
    try:
        rt = RealtimeFigures.from_json(dict(entry.realtime))
    except (KeyError, TypeError):
        return "its real-time figures in session.json are incomplete"
    if rt.violation:
        return f"recorded although {rt.violation}"
    if rt.clock == "wall" and rt.min_window_sim_wall < min_sim_wall:
        return (
            f"the lab ran below real time (sim/wall {rt.min_window_sim_wall:.2f} over a window, "
            f"bound {min_sim_wall:g})"
        )
    return None
