"""``s2r gap-report``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from s2r_cli.cli.common import (
    ConfigOpt,
    OverwriteOpt,
    SetOpt,
    build_config,
    console,
    experts_option,
    out_option,
    session_option,
)
from s2r_cli.cli.progress import progress_bars


def gap_report(
    experts: Annotated[Path, experts_option("Expert set (the sim target paths).")],
    session: Annotated[Path, session_option("Replay/evaluation session (the measured paths).")],
    out: Annotated[Path, out_option("Report folder (reports/NAME).")],
    baseline: Annotated[
        Path | None,
        typer.Option(
            help="A `sim` replay of the same experts: the controller's own tracking error.",
            show_default=False,
        ),
    ] = None,
    overlays: Annotated[
        int, typer.Option("--overlays", help="Episodes drawn in the path overlays.")
    ] = 4,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Measure the sim-to-real gap per (sim target path, real measured path) pair (paper Table I).

    Discrete Fréchet distance and mean point-to-segment deviation after arc-length resampling
    (metrics.spacing_m), split by a z threshold (metrics.contact_z_m) into reaching and contact;
    mean ± 95 % t-interval over episodes, success with a Wilson interval. With --baseline, the
    gap is decomposed into tracking error (sim replay) and the rest. Which episodes count is
    the same rule as identify's and export-lerobot's (a label, real time by the bound the
    session was recorded under); each one left out is listed with its reason. Writes
    report.json, per_episode.csv, PNG figures and report.md into --out, swapped in whole: a
    folder that holds anything is refused unless --overwrite (and then only a report).

    Examples:

      s2r gap-report --experts experts --session runs/lab_01 --baseline runs/sim_01 --out reports/lab_01

      s2r gap-report -e experts --session runs/lab_01 -o reports/fine --set metrics.spacing_m=0.001
    """
    from s2r_cli.gap import (
        GapConfig,
        GapReportRequest,
        render_extra_tables,
        render_table,
    )
    from s2r_cli.gap import gap_report as run_gap_report

    cfg = build_config(config, set_)
    request = GapReportRequest(
        experts=experts,
        session=session,
        out=out,
        baseline=baseline,
        config=GapConfig.from_metrics(
            cfg.metrics, overlay_episodes=overlays, figures=not no_figures
        ),
        overwrite=overwrite,
    )
    with progress_bars() as bars:
        result = run_gap_report(request, bars)
    console.print(render_table(result.report))
    for table in render_extra_tables(result.report):
        console.print(table)
    files = result.files
    console.print(
        f"report: [bold]{files.markdown}[/]  json: {files.json.name}  csv: {files.csv.name}  "
        f"figures: {len(files.figures)}"
    )
