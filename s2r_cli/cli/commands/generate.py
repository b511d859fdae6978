"""``s2r generate-experts``."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import ConfigOpt, SetOpt, build_config, console, progress
from s2r_cli.experts.expert_set import Shard
from s2r_cli.experts.generate import EpisodeOutcome, GenerationSummary, generate_expert_set
from s2r_cli.tasks import parse_tasks


def generate_experts(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output folder of the expert set.")
    ] = Path("experts"),
    n_per_task: Annotated[int, typer.Option("--n-per-task", "-n", help="Episodes per task.")] = 50,
    tasks: Annotated[
        str, typer.Option(help="'all' or comma-separated task names, e.g. push_left_red.")
    ] = "all",
    seed: Annotated[
        int, typer.Option(help="Random seed; same seed, same files byte for byte.")
    ] = 0,
    workers: Annotated[
        int,
        typer.Option("--workers", "-j", help="Worker processes (output does not depend on it)."),
    ] = 1,
    shard: Annotated[
        str | None, typer.Option(help="Only shard I/N of the episodes (cluster arrays), e.g. 0/4.")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="auto|ADDRESS",
            help="Run the episodes as tasks on a Ray cluster: 'auto' (the cluster this node "
            "belongs to) or the head's HOST:PORT. Needs the ray extra; --workers is then unused.",
        ),
    ] = None,
    images: Annotated[
        bool, typer.Option("--images", help="Also store the sim camera image at every action.")
    ] = False,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue an interrupted set in --out.")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the expert set in --out.")
    ] = False,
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

      s2r generate-experts -n 500 --images --ray auto --out experts   # on a node of a Ray cluster

      s2r generate-experts -n 500 --ray 10.0.0.5:6379 --out experts   # the Ray head's HOST:PORT
    """
    cfg = build_config(config, set_)
    task_list = parse_tasks(tasks)
    shard_spec = Shard.parse(shard) if shard else None
    with progress() as bar:
        job = bar.add_task("experts", total=None, status="")
        kept = [0, 0]

        def on_start(total: int, done: int) -> None:
            bar.update(
                job, total=total, completed=done, status=f"{done} already done" if done else ""
            )

        def on_outcome(o: EpisodeOutcome) -> None:
            kept[0 if o.success else 1] += 1
            bar.update(job, advance=1, status=f"[green]{kept[0]} kept[/] [red]{kept[1]} failed[/]")

        summary = generate_expert_set(
            out,
            cfg,
            task_list,
            n_per_task,
            seed,
            workers,
            shard_spec,
            images,
            resume,
            overwrite,
            on_outcome,
            on_start,
            ray_address=ray,
        )
    console.print(_summary_table(summary))
    console.print(f"expert set: [bold]{summary.out}[/] ({summary.wall_s:.1f} s)")


def _summary_table(summary: GenerationSummary) -> Table:
    table = Table(title="generate-experts", title_justify="left")
    for col in ("task", "kept", "sim success rate", "mean path length", "time"):
        table.add_column(col, justify="right" if col != "task" else "left")
    by_task: dict[str, list[EpisodeOutcome]] = defaultdict(list)
    for o in summary.outcomes:
        by_task[o.task].append(o)
    for task, rows in by_task.items():
        kept = [o for o in rows if o.success]
        attempts = sum(o.attempts for o in rows)
        rate = sum(o.successes for o in rows) / attempts if attempts else 0.0
        length = sum(o.path_length_m for o in kept) / len(kept) if kept else 0.0
        table.add_row(
            task,
            f"{len(kept)}/{len(rows)}",
            f"{rate:.1%}",
            f"{length:.3f} m",
            f"{sum(o.wall_s for o in rows):.1f} s",
        )
    if summary.skipped:
        table.caption = f"{summary.skipped} episodes already present (resumed)"
    return table
