"""``s2r replay``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import JustifyMethod

from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    ObjectsOpt,
    RobotIpOpt,
    SessionOverwriteOpt,
    SessionResumeOpt,
    SetOpt,
    backend_option,
    build_config,
    console,
    experts_option,
    guide_option,
    out_option,
    print_results,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.rollout import ReplayRequest, ReplayResult, replay_session

STATUS_STYLE = {"success": "green", "failure": "red", "aborted": "yellow"}


def replay(
    experts: Annotated[Path, experts_option("Expert set folder.")],
    out: Annotated[Path, out_option("Session folder (runs/NAME).")],
    backend: Annotated[str, backend_option()] = "lab",
    episodes: Annotated[str | None, typer.Option(help="Episode ids: all, 3, 0-7, 0,2,5-6.")] = None,
    guide: Annotated[bool, guide_option("guide")] = True,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Check every episode against the safety envelope and print the plan; "
            "move nothing.",
        ),
    ] = False,
    resume: SessionResumeOpt = False,
    overwrite: SessionOverwriteOpt = False,
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
    objects: ObjectsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Replay experts open-loop on a robot backend, one rosbag2 per episode.

    Per episode: place the objects where the expert had them (pointer guide; --no-guide: by the
    world directly), go to the expert's initial joints, replay its chunks chained on targets,
    label success, save. Ctrl-C stops the motion, closes the bag and marks the episode aborted;
    rerunning with --resume skips finished episodes and redoes aborted ones, and --overwrite
    replaces the session (a folder that holds something else is never replaced).

    Examples:

      s2r replay --experts experts --backend lab --out runs/lab_01 --episodes 0-7

      s2r replay --experts experts --backend lab --out runs/lab_01 --resume

      s2r replay --experts experts --backend sim --out runs/sim_baseline

      s2r replay --experts experts --backend fr3 --robot-ip 172.16.0.2 --camera 0 --out runs/real_01
    """
    request = ReplayRequest(
        experts=experts,
        out=out,
        backend=backend,
        config=build_config(config, set_),
        episodes=episodes,
        guide=guide,
        dry_run=dry_run,
        resume=resume,
        overwrite=overwrite,
        robot_ip=robot_ip,
        camera=camera,
        objects=objects,
    )
    with progress_bars() as bars:
        result = replay_session(request, bars)
    if result.dry_run:
        for p in result.planned:
            console.print(
                f"  episode {p.episode_id} ({p.task}): {p.actions} actions, {p.waypoints} "
                f"waypoints, {p.gripper_changes} gripper changes: within the envelope",
                highlight=False,
            )
        console.print(
            "[green]dry run: every episode is within the safety envelope; nothing moved[/]"
        )
        return
    _print_summary(result)
    if result.aborted:
        console.print(
            f"[yellow]{len(result.aborted)} episode(s) aborted "
            f"({', '.join(map(str, result.aborted))}): "
            "run the same command with --resume to redo them[/]"
        )


def _print_summary(result: ReplayResult) -> None:
    rows = []
    for e in result.entries:
        style = STATUS_STYLE.get(e.status, "")
        error = e.placement_error_m
        cells = (
            str(e.episode_id),
            e.task,
            f"[{style}]{e.status}[/]",
            "-" if error is None else f"{error * 100:.1f} cm",
            "-" if e.motion_s is None else f"{e.motion_s:.1f} s",
            "-" if e.duration_s is None else f"{e.duration_s:.1f} s",
        )
        rows.append((cells, e.reason))
    c = result.counts
    columns: list[tuple[str, JustifyMethod]] = [
        ("episode", "right"),
        ("task", "left"),
        ("status", "left"),
        ("placement error", "right"),
        ("motion", "right"),
        ("wall", "right"),
    ]
    print_results(
        f"replay session {result.session}",
        columns,
        rows,
        caption=f"{c['success']} success, {c['failure']} failure, {c['aborted']} aborted; "
        f"{len(result.skipped)} skipped (already done)",
    )
