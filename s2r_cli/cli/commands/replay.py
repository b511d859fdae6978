"""``s2r replay``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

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
    guide_option,
    print_results,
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
    guide: Annotated[bool, guide_option("guide")] = True,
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

    Per episode: place the objects where the expert had them (pointer guide; --no-guide: by the
    world directly), go to the expert's initial joints, replay its chunks chained on targets,
    label success, save. Ctrl-C stops the motion, closes the bag and marks the episode aborted;
    rerunning with --resume skips finished episodes and redoes aborted ones.

    Examples:

      s2r replay --experts experts --backend lab --out runs/lab_01 --episodes 0-7

      s2r replay --experts experts --backend lab --out runs/lab_01 --resume

      s2r replay --experts experts --backend sim --out runs/sim_baseline

      s2r replay --experts experts --backend fr3 --robot-ip 172.16.0.2 --camera 0 --out runs/real_01
    """
    cfg = build_config(config, set_)
    with progress() as bar:
        shown = EpisodeProgress(bar, "replay")
        summary = replay_session(
            experts, out, backend, cfg, episodes, calibrate=guide, dry_run=dry_run,
            resume=resume, options=BackendOptions(robot_ip, camera), on_event=shown.on_event,
            on_episode=lambda e: shown.on_result(e.episode_id, e.status), on_start=shown.on_start,
        )  # fmt: skip
    if dry_run:
        console.print(
            "[green]dry run: every episode is within the safety envelope; nothing moved[/]"
        )
        return
    _print_summary(summary)
    aborted = [e.episode_id for e in summary.results if e.status == "aborted"]
    if aborted:
        console.print(
            f"[yellow]{len(aborted)} episode(s) aborted ({', '.join(map(str, aborted))}): "
            "run the same command with --resume to redo them[/]"
        )


def _print_summary(summary: ReplaySummary) -> None:
    session = Session.open(summary.session)
    rows = []
    for i, e in sorted(session.entries.items()):
        style = STATUS_STYLE.get(e.status, "")
        cells = (
            str(i), e.task, f"[{style}]{e.status}[/]",
            "-" if e.placement_error_m is None else f"{e.placement_error_m * 100:.1f} cm",
            "-" if e.motion_s is None else f"{e.motion_s:.1f} s",
            "-" if e.duration_s is None else f"{e.duration_s:.1f} s",
        )  # fmt: skip
        rows.append((cells, e.reason))
    c = session.summary()
    print_results(
        f"replay session {summary.session}",
        [("episode", "right"), ("task", "left"), ("status", "left"),
         ("placement error", "right"), ("motion", "right"), ("wall", "right")],
        rows,
        caption=f"{c['success']} success, {c['failure']} failure, {c['aborted']} aborted; "
        f"{len(summary.skipped)} skipped (already done)",
    )  # fmt: skip
