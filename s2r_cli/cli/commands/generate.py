"""``s2r generate-experts``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import (
    ConfigOpt,
    RayOpt,
    SetOpt,
    WorkersOpt,
    build_config,
    console,
    out_option,
    overwrite_option,
    resume_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.experts.generate import (
    GenerateRequest,
    GenerateResult,
    generate_expert_set,
)


def generate_experts(
    out: Annotated[Path, out_option("Output folder of the expert set.")] = Path("experts"),
    n_per_task: Annotated[int, typer.Option("--n-per-task", "-n", help="Episodes per task.")] = 50,
    tasks: Annotated[
        str, typer.Option(help="'all' or comma-separated task names, e.g. push_left_red.")
    ] = "all",
    seed: Annotated[
        int, typer.Option(help="Random seed; same seed, same files byte for byte.")
    ] = 0,
    workers: WorkersOpt = 1,
    shard: Annotated[
        str | None, typer.Option(help="Only shard I/N of the episodes (cluster arrays), e.g. 0/4.")
    ] = None,
    ray: RayOpt = None,
    images: Annotated[
        bool, typer.Option("--images", help="Also store the sim camera image at every action.")
    ] = False,
    randomize: Annotated[
        str | None,
        typer.Option(
            "--randomize",
            help="Domain randomization per episode: physics (cube mass, frictions), visual "
            "(light, colours, camera pose, pixel noise), or physics,visual; ranges in the "
            "randomize config section, drawn values in the manifest.",
            show_default=False,
        ),
    ] = None,
    resume: Annotated[bool, resume_option("Continue an interrupted set in --out.")] = False,
    overwrite: Annotated[bool, overwrite_option("Replace the expert set in --out.")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Generate scripted push experts in PyBullet (m chunks of k actions each).

    Each kept episode succeeded in simulation; failed attempts are resampled. The files are
    byte-identical whichever engine (local processes or Ray), worker count or shard made them.

    Examples:

      s2r generate-experts --n-per-task 50 --out experts

      s2r generate-experts -n 10 --tasks push_left_red,push_right_blue --images --out experts_img

      s2r generate-experts -n 50 --shard 3/8 --out experts/shard_3   # one job of a SLURM array

      s2r generate-experts -n 100 --images --randomize physics,visual --out experts_dr

      s2r generate-experts -n 500 --images --ray auto --out experts   # on a node of a Ray cluster

      s2r generate-experts -n 500 --ray 10.0.0.5:6379 --out experts   # the Ray head's HOST:PORT
    """
    request = GenerateRequest(
        out=out,
        config=build_config(config, set_),
        tasks=tasks,
        n_per_task=n_per_task,
        seed=seed,
        workers=workers,
        shard=shard,
        ray=ray,
        images=images,
        randomize=randomize or (),
        resume=resume,
        overwrite=overwrite,
    )
    with progress_bars() as bars:
        result = generate_expert_set(request, bars)
    console.print(_summary_table(result))
    console.print(f"expert set: [bold]{result.out}[/] ({result.wall_s:.1f} s)")


def _summary_table(summary: GenerateResult) -> Table:
    table = Table(title="generate-experts", title_justify="left")
    for col in ("task", "kept", "sim success rate", "mean path length", "time"):
        table.add_column(col, justify="right" if col != "task" else "left")
    for t in summary.per_task:
        table.add_row(
            t.task,
            f"{t.kept}/{t.run}",
            f"{t.sim_success_rate:.1%}",
            f"{t.mean_path_length_m:.3f} m",
            f"{t.wall_s:.1f} s",
        )
    if summary.skipped:
        table.caption = f"{summary.skipped} episodes already present (resumed)"
    return table
