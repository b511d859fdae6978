"""Options and helpers shared by the commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from s2r_cli.config import Config, load_config

console = Console()
err_console = Console(stderr=True)

ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        "-c",
        help="YAML file with config sections (overrides configs/*.yaml).",
        show_default=False,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        "-s",
        help="Override one value: section.key=value (repeatable).",
        show_default=False,
    ),
]

SessionResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume", help="Accepted for symmetry: a rerun always resumes the session in --out."
    ),
]
RobotIpOpt = Annotated[
    str | None, typer.Option("--robot-ip", help="FR3 FCI address (fr3 backend).")
]
CameraOpt = Annotated[
    str | None, typer.Option("--camera", help="OpenCV camera index or path (fr3 backend).")
]


def build_config(config: Path | None, overrides: list[str] | None) -> Config:
    return load_config(config, tuple(overrides or ()))


def progress() -> Progress:
    """The progress bar every long command uses."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


class EpisodeProgress:
    """The progress bar of a command that runs episodes (replay, evaluate): counts per status,
    the last episode's outcome, and step messages printed above the bar."""

    def __init__(self, bar: Progress, label: str) -> None:
        self.bar = bar
        self.job = bar.add_task(label, total=None, status="")
        self.counts = {"success": 0, "failure": 0}

    def on_start(self, total: int, done: int) -> None:
        self.bar.update(
            self.job, total=total, completed=done, status=f"{done} already done" if done else ""
        )

    def on_result(self, episode_id: int, status: str, what: str = "") -> None:
        self.counts[status] = self.counts.get(status, 0) + 1
        ok, failed = self.counts["success"], self.counts["failure"]
        self.bar.update(
            self.job,
            advance=1,
            status=f"[green]{ok} ok[/] [red]{failed} failed[/] · {what or 'ep'} {episode_id} {status}",
        )

    def on_event(self, msg: str) -> None:
        self.bar.console.print(f"  [dim]{msg}[/]", highlight=False)
