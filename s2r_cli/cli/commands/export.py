"""``s2r export-lerobot``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import ConfigOpt, SetOpt, build_config, console, progress
from s2r_cli.errors import InputError
from s2r_cli.export import export_lerobot as export_engine
from s2r_cli.export.exporter import ExportProgress
from s2r_cli.policy.env_state import parse_env_state


def _image_size(spec: str | None) -> tuple[int, int] | None:
    if spec is None:
        return None
    try:
        if "x" in spec:
            h, w = (int(v) for v in spec.lower().split("x"))
        else:
            h = w = int(spec)
    except ValueError:
        raise InputError(
            f"--image-size {spec!r}: expected HxW (e.g. 224x224) or one integer"
        ) from None
    if h < 16 or w < 16:
        raise InputError(f"--image-size {spec!r}: expected at least 16 pixels per side")
    return h, w


def export_lerobot(
    source: Annotated[
        Path,
        typer.Argument(
            help="A replay/evaluation session folder or an expert set made with --images."
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="Dataset root (datasets/NAME); must not exist unless --resume."
        ),
    ],
    repo_id: Annotated[
        str, typer.Option("--repo-id", help="LeRobot repo id, e.g. local/s2r_push.")
    ],
    resume: Annotated[
        bool, typer.Option("--resume", help="Append the source's episodes not yet exported.")
    ] = False,
    include_failures: Annotated[
        bool, typer.Option("--include-failures", help="Also export failed episodes.")
    ] = False,
    image_size: Annotated[
        str | None, typer.Option(help="Output image size HxW (default: as recorded).")
    ] = None,
    env_state: Annotated[
        str | None,
        typer.Option(
            "--env-state",
            help="Write observation.environment_state: task (one-hot over the four tasks), "
            "objects (each object's pose, sim/lab only), positions (each object's x y z "
            "only), or task with one of them: task,objects, task,positions; any of these "
            "with ,time appends the action index since the episode start "
            "(e.g. task,objects,time).",
        ),
    ] = None,
    images: Annotated[
        bool, typer.Option("--images/--no-images", help="Write the camera images.")
    ] = True,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Write a LeRobot v3.0 dataset from a session (real) or an expert set (sim).

    Frames are taken at action boundaries: images, observation.state (TCP pose + gripper),
    observation.joints, and the action (dx dy dz qx qy qz qw g); task = the instruction.
    --resume may append another source (co-training: a session onto an expert set's export)
    when the features match.

    Examples:

      s2r export-lerobot runs/lab_01 --out datasets/lab_01 --repo-id local/lab_01

      s2r export-lerobot experts_img --out datasets/sim --repo-id local/sim --image-size 224x224

      s2r export-lerobot experts_img --out datasets/sim_state --repo-id local/sim_state \
        --env-state task,objects --no-images
    """
    cfg = build_config(config, set_)
    env = parse_env_state(env_state)
    size = _image_size(image_size)
    with progress() as bar:
        job = bar.add_task("export", total=None, status="")

        def on_progress(p: ExportProgress) -> None:
            bar.update(
                job,
                total=p.total,
                completed=p.done,
                status=f"episode {p.episode_id}: {p.frames} frames",
            )

        summary = export_engine(
            source, out, repo_id, resume=resume, include_failures=include_failures, image_size=size,
            config=cfg.export, progress=on_progress, env_state=env, images=images,
        )  # fmt: skip
    table = Table(title=f"export-lerobot -> {summary.out}", title_justify="left")
    for col in ("", "this run", "dataset total"):
        table.add_column(col, justify="right" if col else "left")
    table.add_row("episodes", str(summary.episodes), str(summary.total_episodes))
    table.add_row("frames", str(summary.frames), str(summary.total_frames))
    table.add_row("duration", f"{summary.duration_s:.1f} s at {summary.fps} fps", "")
    table.add_row("size on disk", "", f"{summary.size_bytes / 1e6:.1f} MB")
    table.add_row("skipped", str(len(summary.skipped)), "")
    console.print(table)
    for s in summary.skipped:
        console.print(f"  [yellow]skipped[/] episode {s.episode_id}: {s.reason}")
    console.print(
        f"load it with: LeRobotDataset({summary.repo_id!r}, root={str(summary.out)!r}, video_backend='pyav')"
    )
