"""``s2r replay``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.backends.factory import BackendOptions
from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    EpisodeProgress,
    RobotIpOpt,
    SessionResumeOpt,
    SetOpt,
    build_config,
    console,
    progress,
)
from s2r_cli.rollout.replay import ReplaySummary, replay_session
from s2r_cli.storage.session import Session

STATUS_STYLE = {"success": "green", "failure": "red", "aborted": "yellow"}


def replay(
    experts: Annotated[Path, typer.Option("--experts", "-e", help="Expert set folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Session folder (runs/NAME).")],
    backend: Annotated[str, typer.Option("--backend", "-b", help="sim | lab | fr3")] = "lab",
    episodes: Annotated[str | None, typer.Option(help="Episode ids: all, 3, 0-7, 0,2,5-6.")] = None,
    no_calibrate: Annotated[
        bool, typer.Option("--no-calibrate", help="Place objects without the pointer guide.")
    ] = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Check every episode against the safety envelope and print the plan; move nothing.",
        ),
    ] = False,
    resume: SessionResumeOpt = False,
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Replay experts open-loop on a robot backend, one rosbag2 per episode.

    Per episode: calibrate (pointer guide), go to the expert's initial joints, replay its chunks
    chained on targets, label success, save. Rerunning skips finished episodes; Ctrl-C stops the
    motion, closes the bag and marks the episode aborted.

    Examples:

      s2r replay --experts experts --backend lab --out runs/lab_01 --episodes 0-7

      s2r replay --experts experts --backend sim --out runs/sim_baseline

      s2r replay --experts experts --backend fr3 --robot-ip 172.16.0.2 --camera 0 --out runs/real_01
    """
    del resume
    cfg = build_config(config, set_)
    with progress() as bar:
        shown = EpisodeProgress(bar, "replay")
        summary = replay_session(
            experts, out, backend, cfg, episodes, not no_calibrate, dry_run,
            BackendOptions(robot_ip, camera), shown.on_event,
            lambda r: shown.on_result(r.episode_id, r.status), shown.on_start,
        )  # fmt: skip
    if dry_run:
        console.print(
            "[green]dry run: every episode is within the safety envelope; nothing moved[/]"
        )
        return
    console.print(_summary_table(summary))
    aborted = [e.episode_id for e in summary.results if e.status == "aborted"]
    if aborted:
        console.print(
            f"[yellow]{len(aborted)} episode(s) aborted ({', '.join(map(str, aborted))}): "
            "run the same command again to redo them[/]"
        )


def _summary_table(summary: ReplaySummary) -> Table:
    session = Session.open(summary.session)
    table = Table(title=f"replay session {summary.session}", title_justify="left")
    for col in ("episode", "task", "status", "placement error", "motion", "wall", "reason"):
        table.add_column(
            col,
            justify="left" if col in ("task", "reason", "status") else "right",
            no_wrap=col != "reason",
        )
    for i, e in sorted(session.entries.items()):
        style = STATUS_STYLE.get(e.status, "")
        table.add_row(
            str(i), e.task, f"[{style}]{e.status}[/]",
            "-" if e.placement_error_m is None else f"{e.placement_error_m * 100:.1f} cm",
            "-" if e.motion_s is None else f"{e.motion_s:.1f} s",
            "-" if e.duration_s is None else f"{e.duration_s:.1f} s",
            e.reason,
        )  # fmt: skip
    c = session.summary()
    table.caption = f"{c.get('success', 0)} success, {c.get('failure', 0)} failure, {c.get('aborted', 0)} aborted; {len(summary.skipped)} skipped (already done)"
    return table
