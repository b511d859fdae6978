"""The one progress callback every engine entry point takes.

An engine reports what it has done as :class:`Progress` values; the CLI draws them (one bar
per ``stage``, see ``s2r_cli.cli.progress``) and a library caller may ignore them
(:func:`no_progress`). Nothing in the engine formats for a terminal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Progress", "ProgressFn", "no_progress"]


@dataclass(frozen=True)
class Progress:
    """How far one stage of a command is.

    ``stage`` names what is counted ("replay", "trials", "loading episodes"); ``done`` of
    ``total`` items are finished (``total`` ``None`` while unknown). ``status`` says what the
    stage is on; ``outcome`` is the label of the item that just finished (``"success"``,
    ``"failure"``, ``"aborted"``) where items have one; ``message`` is a line worth printing
    above the bar (a step of the current episode, a retry)."""

    stage: str
    done: int
    total: int | None
    status: str = ""
    outcome: str | None = None
    message: str | None = None


ProgressFn = Callable[[Progress], None]


def no_progress(_: Progress) -> None:
    """The progress callback of a caller that does not watch."""
