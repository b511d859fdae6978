"""``s2r identify``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import TaskID
from rich.table import Table

from s2r_cli.cli.common import console, progress
from s2r_cli.identify.engine import IdentifyRequest, IdentifyResult
from s2r_cli.identify.engine import identify as run_identify
from s2r_cli.identify.params import DEFAULT_KEYS, PARAMETERS, parse_space
from s2r_cli.parallel import ParallelSpec


def identify(
    experts: Annotated[
        Path, typer.Option("--experts", "-e", help="The expert set the session replayed.")
    ],
    session: Annotated[
        Path,
        typer.Option(
            "--session", "-s", help="A replay session with object poses (lab, or a measured cell)."
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output folder (study, overlay, report).")
    ] = Path("fit"),
    param: Annotated[
        list[str] | None,
        typer.Option(
            "--param",
            "-p",
            help="Fit this sim.physics key, optionally with bounds KEY=LOW:HIGH (repeat). "
            f"Default: {', '.join(DEFAULT_KEYS)}. Known: {', '.join(PARAMETERS)}.",
        ),
    ] = None,
    generations: Annotated[int, typer.Option(help="CMA-ES generations.")] = 12,
    population: Annotated[
        int | None, typer.Option(help="Candidates per generation (default 4 + 3 ln d).")
    ] = None,
    held_out: Annotated[
        float, typer.Option("--held-out", help="Fraction of each task's episodes held out.")
    ] = 0.5,
    chaotic_above: Annotated[
        float,
        typer.Option(
            "--chaotic-above",
            help="Leave out of the fit the episodes whose simulated end moves more than this "
            "(m) when the cube's placement moves 1 mm (chaotic off-centre pushes).",
        ),
    ] = 0.01,
    seed: Annotated[int, typer.Option(help="Seed of the split and of CMA-ES.")] = 0,
    workers: Annotated[
        int, typer.Option("--workers", "-j", help="Worker processes for the trials.")
    ] = 2,
    ray: Annotated[
        str | None,
        typer.Option("--ray", help="Run the trials on a Ray cluster: 'auto' or HOST:PORT."),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the interrupted study in --out.")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the study in --out.")
    ] = False,
) -> None:
    """Fit the simulator's physics (sim.physics) to a real session, checked on held-out episodes.

    Each trial replays the fit episodes' measured joints in PyBullet, with the cubes starting
    at their measured placements, and scores the simulated cubes against the measured ones
    (pushed cube final position + path Fréchet + the other cube's displacement). The lab's
    own physics (lab.physics) is never written. Writes identified.yaml (a --config overlay),
    identify.json, report.md and figures/.

    Examples:

      s2r identify --experts experts --session runs/lab --out fit

      s2r identify -e experts -s runs/lab -p cube_lateral_friction=0.1:1.5 -p cube_mass_kg

      s2r identify -e experts -s runs/lab --out fit --resume   # after Ctrl-C

      s2r generate-experts -n 4 --config fit/identified.yaml --out experts_fit
    """
    request = IdentifyRequest(
        experts=experts,
        session=session,
        out=out,
        space=parse_space(param or []),
        generations=generations,
        population=population,
        seed=seed,
        held_out_fraction=held_out,
        chaotic_above_m=chaotic_above,
        parallel=ParallelSpec(workers=workers, ray_address=ray),
        resume=resume,
        overwrite=overwrite,
    )
    with progress() as bar:
        jobs: dict[str, TaskID] = {}

        def on_progress(stage: str, done: int, total: int | None) -> None:
            if stage not in jobs:
                jobs[stage] = bar.add_task(stage, total=total, status="")
            bar.update(jobs[stage], completed=done, total=total)

        result = run_identify(request, on_progress)
    _print(result)


def _print(result: IdentifyResult) -> None:
    table = Table(title="identified sim.physics", title_justify="left")
    for col in ("parameter", "start", "identified"):
        table.add_column(col, justify="left" if col == "parameter" else "right")
    for key in result.space.keys:
        table.add_row(
            key, f"{getattr(result.start, key)}", f"{getattr(result.identified, key):.4g}"
        )
    console.print(table)
    if result.chaotic_ids:
        console.print(
            f"chaotic (left out of the fit, reported apart): episodes {list(result.chaotic_ids)}"
        )
    stable = result.comparison.stable["final_m"]
    if stable is not None and result.chaotic_ids:
        console.print(
            f"held-out, stable episodes only: {stable.before_m * 100:.2f} cm -> "
            f"{stable.after_m * 100:.2f} cm (x{stable.ratio:.2f}, 95 % CI "
            f"{stable.ratio_ci[0]:.2f}-{stable.ratio_ci[1]:.2f}, {stable.n} episodes)"
        )
    comp = result.comparison.all["final_m"]
    if comp is not None:
        console.print(
            f"held-out pushed-cube final error: {comp.before_m * 100:.2f} cm -> "
            f"{comp.after_m * 100:.2f} cm (x{comp.ratio:.2f}, 95 % CI "
            f"{comp.ratio_ci[0]:.2f}-{comp.ratio_ci[1]:.2f}, {comp.n} episodes); median "
            f"{comp.before_median_m * 100:.2f} -> {comp.after_median_m * 100:.2f} cm"
        )
    console.print(
        f"{len(result.trials)} trials, {result.sim_s_per_episode * 1000:.0f} ms per simulated "
        f"episode, {result.trials_per_min:.1f} trials/min, {result.wall_s:.0f} s"
    )
    console.print(
        f"overlay: [bold]{result.out / 'identified.yaml'}[/]; report: {result.out / 'report.md'}"
    )
