"""``s2r export-lerobot``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import (
    ConfigOpt,
    OverwriteOpt,
    SetOpt,
    build_config,
    console,
    out_option,
    resume_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.errors import RequestError
from s2r_cli.export import ExportRequest, ExportSummary
from s2r_cli.export import export_lerobot as run_export
from s2r_cli.policy.env_state import parse_env_state
from s2r_cli.policy.framing import parse_crop


def _image_size(spec: str | None) -> tuple[int, int] | None:
    if spec is None:
        return None
    try:
        if "x" in spec:
            h, w = (int(v) for v in spec.lower().split("x"))
        else:
            h = w = int(spec)
    except ValueError:
        raise RequestError(
            f"{{image_size}} {spec!r}: expected HxW (e.g. 224x224) or one integer"
        ) from None
    return h, w


def export_lerobot(
    source: Annotated[
        Path,
        typer.Option(
            "--source",
            "-i",
            help="A replay/evaluation session folder or an expert set made with --images.",
            show_default=False,
        ),
    ],
    out: Annotated[Path, out_option("Dataset root (datasets/NAME).")],
    repo_id: Annotated[
        str,
        typer.Option("--repo-id", help="LeRobot repo id, e.g. local/s2r_push.", show_default=False),
    ],
    resume: Annotated[
        bool, resume_option("Append the source's episodes not yet exported to --out.")
    ] = False,
    overwrite: OverwriteOpt = False,
    include_failures: Annotated[
        bool, typer.Option("--include-failures", help="Also export failed episodes.")
    ] = False,
    image_size: Annotated[
        str | None,
        typer.Option(
            help="Output image size HxW (default: as recorded, or as cropped).",
            show_default=False,
        ),
    ] = None,
    crop: Annotated[
        str | None,
        typer.Option(
            "--crop",
            help="Crop every image before --image-size: workspace (where the cubes are pushed, "
            "as the source's camera sees it) or L,T,R,B fractions of the image. "
            "Stored with the dataset; lerobot:DIR crops the camera image the same way. "
            "Default: the full frame.",
            show_default=False,
        ),
    ] = None,
    env_state: Annotated[
        str | None,
        typer.Option(
            "--env-state",
            help="Write observation.environment_state: task (one-hot over the four tasks), "
            "objects (each object's pose: see --objects), positions (each object's x y z "
            "only), or task with one of them: task,objects, task,positions; any of these "
            "with ,time appends the action index since the episode start "
            "(e.g. task,objects,time).",
            show_default=False,
        ),
    ] = None,
    images: Annotated[
        bool, typer.Option("--images/--no-images", help="Write the camera images.")
    ] = True,
    image_storage: Annotated[
        str | None,
        typer.Option(
            "--image-storage",
            help="video (AV1 MP4: small; LeRobot's default) or images (PNG frames: larger, "
            "nothing to decode when training). Default: export.image_storage (video).",
            show_default=False,
        ),
    ] = None,
    colour_swap: Annotated[
        bool,
        typer.Option(
            "--colour-swap",
            help="Also write each episode with the red and blue cubes' colours swapped in the "
            "images and in the task (push_left_red -> push_left_blue), actions unchanged: "
            "only the colour tells which cube to push.",
        ),
    ] = False,
    target_colour: Annotated[
        str | None,
        typer.Option(
            "--target-colour",
            help="red or blue: show the cube to push in this colour. Each episode whose task "
            "names the other colour is written with the cubes' colours swapped in the images "
            "and in the task, actions unchanged; stored with the dataset, and lerobot:DIR "
            "recolours the camera image by the trial's task the same way.",
            show_default=False,
        ),
    ] = None,
    objects: Annotated[
        str | None,
        typer.Option(
            "--objects",
            help="A session's object poses for --env-state: truth (/s2r/objects, sim and lab) "
            "or camera (/s2r/objects/measured, recorded with --objects camera). Default: the "
            "ground truth where recorded, else the camera's (a real cell).",
            show_default=False,
        ),
    ] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Write a LeRobot v3.0 dataset from a session (real) or an expert set (sim).

    Frames are taken at action boundaries: images, observation.state (TCP pose + gripper),
    observation.joints, and the action (dx dy dz qx qy qz qw g); task = the instruction.
    A session's episodes count by the same rule as gap-report's and identify's (a label, real
    time by the bound the session was recorded under): each one left out is listed with its
    reason. --out must be empty unless --resume (append: also another source, e.g. co-training
    a session onto an expert set's export, when the features match) or --overwrite.

    Examples:

      s2r export-lerobot --source runs/lab_01 --out datasets/lab_01 --repo-id local/lab_01

      s2r export-lerobot -i experts_img -o datasets/sim --repo-id local/sim --image-size 224x224

      s2r export-lerobot -i runs/lab_01 -o datasets/lab_crop --repo-id local/lab_crop \\
        --crop workspace --image-size 48x192 --env-state task,time --image-storage images

      s2r export-lerobot -i experts_img -o datasets/sim_swap --repo-id local/sim_swap \\
        --crop workspace --image-size 32x128 --env-state task,time --colour-swap

      s2r export-lerobot -i runs/lab_01 -o datasets/lab_red --repo-id local/lab_red \\
        --crop workspace --image-size 32x128 --env-state task,time --target-colour red

      s2r export-lerobot -i experts_img -o datasets/sim_state --repo-id local/sim_state \\
        --env-state task,objects --no-images

      s2r export-lerobot -i runs/lab_camera -o datasets/lab_perceived --repo-id local/lab_p \\
        --env-state task,objects,time --objects camera --no-images
    """
    cfg = build_config(config, set_)
    request = ExportRequest(
        source=source,
        out=out,
        repo_id=repo_id,
        resume=resume,
        overwrite=overwrite,
        include_failures=include_failures,
        image_size=_image_size(image_size),
        env_state=parse_env_state(env_state),
        images=images,
        objects=objects,
        image_storage=image_storage,
        framing=parse_crop(crop),
        colour_swap=colour_swap,
        target_colour=target_colour,
        export=cfg.export,
    )
    with progress_bars() as bars:
        summary = run_export(request, bars)
    _print(summary)


def _print(summary: ExportSummary) -> None:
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
        hint = " (--include-failures keeps it)" if s.failure else ""
        console.print(f"  [yellow]skipped[/] episode {s.episode_id}: {s.reason}{hint}")
    console.print(
        f"load it with: LeRobotDataset({summary.repo_id!r}, root={str(summary.out)!r}, "
        "video_backend='pyav')"
    )
