"""Options and helpers shared by the commands."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console, JustifyMethod
from rich.markup import escape
from rich.table import Table

from s2r_cli.config import Config, load_config
from s2r_cli.policy.protocol import API_KEY_ENV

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


def resume_option(help: str) -> Any:
    """``--resume`` (``help``: what is continued)."""
    return typer.Option("--resume", help=help)


def overwrite_option(help: str) -> Any:
    """``--overwrite`` (``help``: what is replaced)."""
    return typer.Option("--overwrite", help=help)


ResumeOpt = Annotated[
    bool, resume_option("Continue the interrupted work in --out (finished items kept).")
]
OverwriteOpt = Annotated[
    bool, overwrite_option("Replace what this command wrote in --out (never another folder).")
]
SessionResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume",
        help="Continue the session in --out (finished episodes are skipped, aborted ones "
        "redone); without it or --overwrite, a folder that is not empty is refused.",
    ),
]
SessionOverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace the session in --out (refused if the folder holds no session.json).",
    ),
]
WorkersOpt = Annotated[
    int,
    typer.Option("--workers", "-j", help="Worker processes (the output does not depend on it)."),
]
RayOpt = Annotated[
    str | None,
    typer.Option(
        "--ray",
        metavar="auto|ADDRESS",
        help="Run on a Ray cluster: 'auto' (the cluster this node belongs to) or the head's "
        "HOST:PORT. Needs the ray extra; --workers is then unused.",
        show_default=False,
    ),
]
DeviceOpt = Annotated[
    str | None,
    typer.Option(
        "--device", help="torch device of a lerobot: policy (cpu, cuda).", show_default=False
    ),
]


def experts_option(help: str) -> Any:
    """``--experts/-e``, an expert set folder (``help``: what the command reads it for)."""
    return typer.Option("--experts", "-e", help=help, show_default=False)


def out_option(help: str) -> Any:
    """``--out/-o``, the folder a command writes (``help``: what it holds)."""
    return typer.Option("--out", "-o", help=help, show_default=False)


def session_option(help: str) -> Any:
    """``--session``, a recorded session folder read by a command (no short flag: ``-s`` is
    ``--set``)."""
    return typer.Option("--session", help=help, show_default=False)


def backend_option(help: str = "sim | lab | fr3") -> Any:
    """``--backend/-b``, the robot backend."""
    return typer.Option("--backend", "-b", help=help)


def policy_option(help: str) -> Any:
    """``--policy/-p``, a policy spec."""
    return typer.Option("--policy", "-p", help=help, show_default=False)


def api_key_option(help: str) -> Any:
    """``--api-key`` (or the ``S2R_API_KEY`` environment variable), the policy server's key
    (``help``: who sends it)."""
    return typer.Option(
        "--api-key",
        envvar=API_KEY_ENV,
        help=f"{help} Prefer the environment variable: a command line is visible to other users.",
        show_default=False,
    )


def guide_option(default: str) -> Any:
    """``--guide/--no-guide``, the pointer guide's one name in every command (``default``: what
    the command does without either, for the help)."""
    return typer.Option(
        "--guide/--no-guide",
        help="Place the objects with the robot as a pointer guide, or directly by the world "
        f"(default: {default}).",
        show_default=False,
    )


RobotIpOpt = Annotated[
    str | None, typer.Option("--robot-ip", help="FR3 FCI address (fr3 backend).")
]
CameraOpt = Annotated[
    str | None,
    typer.Option(
        "--camera",
        help="OpenCV camera index or path (fr3 backend); recorded:BAG plays back the frames "
        "of an episode bag (a dry run without a camera).",
    ),
]
ObjectsOpt = Annotated[
    str | None,
    typer.Option(
        "--objects",
        help="Where object poses come from: truth (the world's own; sim, lab) or camera "
        "(perceived in the frames; on fr3 the only source, and it needs a camera calibration). "
        "Default: truth on sim and lab, camera on a calibrated fr3.",
        show_default=False,
    ),
]


def build_config(config: Path | None, overrides: list[str] | None) -> Config:
    return load_config(config, tuple(overrides or ()))


#: The narrowest reason column a result table keeps; below it, reasons are printed under it.
REASON_MIN_WIDTH = 20


def print_results(
    title: str,
    columns: Sequence[tuple[str, JustifyMethod]],
    rows: Sequence[tuple[Sequence[str], str]],
    caption: str = "",
    label: str = "episode",
) -> None:
    """A result table whose reasons are always readable in full: ``columns`` (header, justify)
    and ``rows`` (cells, reason). The reasons are the last column, wrapped, if the terminal
    leaves it at least :data:`REASON_MIN_WIDTH` characters; else one line each under the table
    (``label`` and the row's first cell, then the reason)."""

    def table(with_reason: bool) -> Table:
        t = Table(title=title, title_justify="left", caption=caption or None)
        t.caption_justify = "left"
        for name, justify in columns:
            t.add_column(name, justify=justify, no_wrap=True)
        if with_reason:
            t.add_column("reason", min_width=REASON_MIN_WIDTH, overflow="fold")
        for cells, reason in rows:
            t.add_row(*cells, *((escape(reason),) if with_reason else ()))
        return t

    narrow = table(False)
    spare = console.width - console.measure(narrow).maximum - 3  # "│ " + " " of one more column
    if spare >= REASON_MIN_WIDTH:
        console.print(table(True))
        return
    console.print(narrow)
    for cells, reason in rows:
        if reason:
            console.print(f"  {label} {cells[0]}: {escape(reason)}", highlight=False)
