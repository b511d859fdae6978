"""Read a session: open it, pair each entry with its bag and expert episode, apply the rule.

:func:`read_session` opens a session folder for reading (it never creates or resumes one).
:func:`recorded_episodes` walks its entries in order and yields one :class:`RecordedEpisode`
per entry: usable (its bag read and, given an expert set, checked to be that expert's episode)
or left out with the reason, by the one :class:`~s2r_cli.recorded.rule.EpisodeRule`. A session
that does not belong to the expert set at all (another task or other targets under the same
id) is a :class:`~s2r_cli.errors.SessionError`, not a left-out episode.

Errors name the request field that gave the folder (``{session}``, ``{baseline}``): the CLI
renders it as the flag (:class:`~s2r_cli.errors.RequestError`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from s2r_cli.errors import S2RError, SessionError
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.recorded.checks import (
    Skip,
    check_identity,
    check_same_experts,
    evaluation_policy,
    read_bag,
)
from s2r_cli.recorded.rule import EpisodeRule
from s2r_cli.storage.session import EpisodeEntry, Session

if TYPE_CHECKING:
    from s2r_cli.experts.episodes import ExpertEpisode
    from s2r_cli.experts.expert_set import ExpertSet
    from s2r_cli.recording.reader import BagEpisode

__all__ = ["RecordedEpisode", "read_session", "recorded_episodes"]


def read_session(
    path: Path, field: str = "session", *, paired: bool = True, bags: bool = True
) -> Session:
    """The session at ``path``, given by request field ``field``, opened to be read.

    ``paired``: the reader compares it with an expert set, so it must be a replay or an
    evaluation of the expert policy on one (an evaluation on sampled scenes has no sim path).
    ``bags``: the reader reads recordings, so it must hold at least one bag (a reader of the
    labels alone, like ``rank-agreement``, passes ``False``)."""
    session = Session.open(path)
    kind = session.info.kind
    if paired and kind == "evaluate" and session.info.experts is None:
        policy = evaluation_policy(session)
        raise SessionError(
            f"{path}: an evaluation"
            + (f" of policy {policy!r}" if policy else "")
            + " on sampled scenes, without an expert set: it has no sim path to compare with; "
            f"{{{field}}} must be a replay (s2r replay) or an evaluation run with --policy "
            "expert, and {experts} the expert set that evaluation used (s2r evaluate --policy "
            "expert --experts DIR)"
        )
    if not session.entries:
        raise SessionError(f"{path}: session holds no episodes (nothing was recorded)")
    if bags and all(e.bag is None for e in session.entries.values()):
        raise SessionError(
            f"{path}: session has no bags ({len(session.entries)} episode(s), all aborted "
            "before recording)"
        )
    return session


@dataclass(frozen=True, eq=False)
class RecordedEpisode:
    """One session entry as a reader sees it: ``excluded`` is ``None`` when it counts (then
    ``bag`` is read, and ``expert`` is its expert episode when an expert set was given), else
    why it is left out. ``success`` is its label where the label counts: ``None`` for an
    aborted episode, one from a run that lost real time, or one without an expert episode."""

    entry: EpisodeEntry
    excluded: str | None
    success: bool | None
    bag: BagEpisode | None = None
    expert: ExpertEpisode | None = None

    @property
    def episode_id(self) -> int:
        return self.entry.episode_id

    @property
    def usable(self) -> bool:
        return self.excluded is None


def recorded_episodes(
    session: Session,
    rule: EpisodeRule,
    experts: ExpertSet | None = None,
    *,
    strict: bool = False,
    progress: ProgressFn = no_progress,
    stage: str = "reading episodes",
) -> Iterator[RecordedEpisode]:
    """Every entry of ``session`` in order, usable or left out (see the module docstring).

    ``experts``: pair each entry with the expert episode of its id (an id the set lacks is
    left out). ``strict``: a labelled entry that would be left out raises instead."""
    entries = session.entries
    for n, (eid, entry) in enumerate(entries.items()):
        progress(Progress(stage, n + 1, len(entries), f"episode {eid}"))
        success = rule.label(entry)
        try:
            ep = None
            if experts is not None:
                if eid not in experts.entries:
                    success = None
                    raise Skip(f"no expert episode {eid} in {experts.root}")
                ep = experts.load(eid, with_images=False)
                check_same_experts(session, experts, entry, ep)
            problem = rule.entry_problem(entry)
            if problem is not None:
                raise Skip(problem)
            bag = read_bag(session, entry)
            problem = rule.bag_problem(bag)
            if problem is not None:
                raise Skip(problem)
            if experts is not None and ep is not None:
                check_identity(session, experts, bag, ep, entry)
        except SessionError:
            raise
        except Skip as skip:
            if strict and entry.finished:
                raise SessionError(f"episode {eid}: {skip}") from None
            yield RecordedEpisode(entry, str(skip), success)
            continue
        except S2RError as exc:
            if strict:
                raise
            yield RecordedEpisode(entry, str(exc), success)
            continue
        yield RecordedEpisode(entry, None, success, bag, ep)
