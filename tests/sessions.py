"""Sessions for tests and benchmarks: an episode's outcome recorded as the recorders record it,
one :class:`~s2r_cli.storage.session.EpisodeEntry` through :meth:`Session.put`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from s2r_cli.storage.session import EpisodeEntry, Session, Status


def mark_episode(
    session: Session,
    episode_id: int,
    status: Status | str,
    *,
    task: str,
    instruction: str,
    bag: Path | str | None,
    **fields: Any,
) -> EpisodeEntry:
    """Record one episode (``fields``: the other :class:`EpisodeEntry` fields). The entry is
    built unvalidated, so that :meth:`Session.put`, which validates every field, is what
    refuses a bad value (with its :class:`~s2r_cli.errors.SessionError`)."""
    entry = EpisodeEntry.model_construct(
        episode_id=episode_id,
        status=status,
        task=task,
        instruction=instruction,
        bag=None if bag is None else str(bag),
        **fields,
    )
    return session.put(entry)
