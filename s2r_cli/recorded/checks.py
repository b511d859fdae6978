"""Is a session a real execution of this expert set? The pairing checks of the read side.

Each episode of a session read with an expert set must be the expert's, by task
(:func:`check_same_experts`) and by its targets (replay) or chunks (evaluation;
:func:`check_identity`), and its bag must be this episode's (:func:`read_bag`). Another expert
set or policy is a :class:`~s2r_cli.errors.SessionError` (the whole session is wrong); an
episode that cannot be compared raises :class:`Skip` (it is left out, with the reason).
"""

from __future__ import annotations

import json

import numpy as np

from s2r_cli.errors import SessionError
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.experts.expert_set import ExpertSet
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import BagEpisode, read_episode_bag
from s2r_cli.storage.session import EVALUATION_FILE, EpisodeEntry, Session

#: A session's /target_pose and the expert's targets must agree to this (metres): the replay
#: sends the expert's targets unchanged, so anything larger means another expert set.
TARGET_TOLERANCE_M = 1e-6

#: An evaluation of the expert policy records the expert's chunks unchanged (float64 in the
#: bag): anything larger than this means another policy or another expert set.
CHUNK_TOLERANCE = 1e-9


class Skip(Exception):
    """An episode that cannot be used: it is left out, with this reason."""


def evaluation_policy(session: Session) -> str | None:
    """The policy of an evaluation session (``evaluation.json``), or ``None`` if unreadable."""
    # written next to session.json by ``s2r evaluate``; read here only to name the policy
    try:
        doc = json.loads((session.path / EVALUATION_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    policy = doc.get("policy") if isinstance(doc, dict) else None
    return policy if isinstance(policy, str) else None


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
    policy = evaluation_policy(session)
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
    """The bag of a session episode, if it is this episode's."""
    if entry.bag is None:
        raise Skip(f"no bag recorded ({entry.status}: {entry.reason or 'no reason given'})")
    bag = read_episode_bag(session.path / entry.bag, required=(tp.TCP_POSE,))
    bag_id = bag.metadata.get("episode_id")
    if bag_id is not None and bag_id != entry.episode_id:
        raise Skip(f"{bag.path}: holds episode {bag_id}, session.json says {entry.episode_id}")
    return bag
