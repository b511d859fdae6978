"""``s2r identify``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import (
    ConfigOpt,
    OverwriteOpt,
    RayOpt,
    SetOpt,
    WorkersOpt,
    console,
    experts_option,
    out_option,
    resume_option,
    session_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.identify.engine import IdentifyRequest, IdentifyResult
from s2r_cli.identify.engine import identify as run_identify
from s2r_cli.identify.params import DEFAULT_KEYS, PARAMETERS, parse_space
from s2r_cli.parallel import ParallelSpec


def identify(
    experts: Annotated[Path, experts_option("The expert set the session replayed.")],
    session: Annotated[
        Path, session_option("A replay session with object poses (lab, or a measured cell).")
    ],
    out: Annotated[Path, out_option("Output folder (study, overlay, report).")] = Path("fit"),
    param: Annotated[
        list[str] | None,
        typer.Option(
            "--param",
            help="Fit this sim.physics key, optionally with bounds KEY=LOW:HIGH (repeat). "
            f"Default: {', '.join(DEFAULT_KEYS)}. Known: {', '.join(PARAMETERS)}.",
            show_default=False,
        ),
    ] = None,
    generations: Annotated[int, typer.Option(help="CMA-ES generations.")] = 12,
    population: Annotated[
        int | None,
        typer.Option(help="Candidates per generation (default 4 + 3 ln d).", show_default=False),
    ] = None,
    held_out_fraction: Annotated[
        float,
        typer.Option("--held-out-fraction", help="Fraction of each task's episodes held out."),
    ] = 0.5,
    chaotic_above_m: Annotated[
        float,
        typer.Option(
            "--chaotic-above-m",
            help="Leave out of the fit the episodes whose simulated end moves more than this "
            "(m) when the cube's placement moves 1 mm (chaotic off-centre pushes).",
        ),
    ] = 0.01,
    seed: Annotated[int, typer.Option(help="Seed of the split and of CMA-ES.")] = 0,
    workers: WorkersOpt = 2,
    ray: RayOpt = None,
    resume: Annotated[bool, resume_option("Continue the interrupted study in --out.")] = False,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Fit the simulator's physics (sim.physics) to a real session, checked on held-out episodes.

    Each trial replays the fit episodes' measured joints in PyBullet, with the cubes starting
    at their measured placements, and scores the simulated cubes against the measured ones
    (pushed cube final position + path Fréchet + the other cube's displacement). The lab's
    own physics (lab.physics) is never written. The simulator is configured as the expert set
    was made, with --config/--set on top (they set the starting sim.physics). Episodes count by
    the same rule as gap-report's (a label, real time by the session's own bound) and must hold
    object poses. Writes identified.yaml (a --config overlay), identify.json, report.md and
    figures/.

    Examples:

      s2r identify --experts experts --session runs/lab --out fit

      s2r identify -e experts --session runs/lab --param cube_lateral_friction=0.1:1.5 \
        --param cube_mass_kg

      s2r identify -e experts --session runs/lab --out fit --resume   # after Ctrl-C

      s2r identify -e experts --session runs/lab --set sim.physics.cube_mass_kg=0.3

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
        held_out_fraction=held_out_fraction,
        chaotic_above_m=chaotic_above_m,
        parallel=ParallelSpec(workers=workers, ray_address=ray),
        resume=resume,
        overwrite=overwrite,
        config=config,
        set_=tuple(set_ or ()),
    )
    with progress_bars() as bars:
        result = run_identify(request, bars)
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
