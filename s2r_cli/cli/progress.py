"""How the CLI draws the engine's :class:`~s2r_cli.progress.Progress`: one rich bar per stage,
counts of the finished items' outcomes, and messages printed above the bars."""

from __future__ import annotations

import contextlib
from collections import Counter
from collections.abc import Iterator

from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.progress import Progress as RichProgress

from s2r_cli.cli.common import console
from s2r_cli.progress import Progress

__all__ = ["ProgressBars", "progress_bars"]

OUTCOME_STYLE = {"success": "green", "failure": "red", "aborted": "yellow"}


class ProgressBars:
    """A :data:`~s2r_cli.progress.ProgressFn` that draws on ``bar``."""

    def __init__(self, bar: RichProgress) -> None:
        self.bar = bar
        self.jobs: dict[str, TaskID] = {}
        self.outcomes: dict[str, Counter[str]] = {}

    def __call__(self, p: Progress) -> None:
        if p.message:
            self.bar.console.print(f"  [dim]{escape(p.message)}[/]", highlight=False)
        job = self.jobs.get(p.stage)
        if job is None:
            job = self.jobs[p.stage] = self.bar.add_task(p.stage, total=p.total, status="")
        counts = self.outcomes.setdefault(p.stage, Counter())
        if p.outcome is not None:
            counts[p.outcome] += 1
        shown = " ".join(
            f"[{OUTCOME_STYLE.get(o, 'bold')}]{n} {'ok' if o == 'success' else o}[/]"
            for o, n in sorted(counts.items())
        )
        status = escape(p.status)
        self.bar.update(
            job,
            total=p.total,
            completed=p.done,
            status=f"{shown} · {status}" if shown and status else shown or status,
        )


def _bar() -> RichProgress:
    return RichProgress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


@contextlib.contextmanager
def progress_bars() -> Iterator[ProgressBars]:
    """The progress callback of a command, drawn while the block runs."""
    with _bar() as bar:
        yield ProgressBars(bar)
