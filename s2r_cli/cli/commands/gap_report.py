"""``s2r gap-report``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from s2r_cli.cli.common import ConfigOpt, SetOpt, build_config, console, progress


def gap_report(
    experts: Annotated[
        Path, typer.Option("--experts", "-e", help="Expert set (the sim target paths).")
    ],
    session: Annotated[
        Path, typer.Option("--session", help="Replay/evaluation session (the measured paths).")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Report folder (reports/NAME).")],
    baseline: Annotated[
        Path | None,
        typer.Option(
            help="A `sim` replay of the same experts: the controller's own tracking error."
        ),
    ] = None,
    episodes_shown: Annotated[
        int, typer.Option("--overlays", help="Episodes drawn in the path overlays.")
    ] = 4,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Measure the sim-to-real gap per (sim target path, real measured path) pair (paper Table I).

    Discrete Fréchet distance and mean point-to-segment deviation after arc-length resampling
    (metrics.spacing_m), split by a z threshold (metrics.contact_z_m) into reaching and contact;
    mean ± 95 % t-interval over episodes, success with a Wilson interval. With --baseline, the
    gap is decomposed into tracking error (sim replay) and the rest. Writes report.json,
    per_episode.csv, PNG figures and report.md.

    Examples:

      s2r gap-report --experts experts --session runs/lab_01 --baseline runs/sim_01 --out reports/lab_01

      s2r gap-report -e experts --session runs/lab_01 -o reports/fine --set metrics.spacing_m=0.001
    """
    from s2r_cli.gap import (
        GapConfig,
        build_gap_report,
        render_extra_tables,
        render_table,
        write_report,
    )

    cfg = build_config(config, set_)
    gap_cfg = GapConfig.from_metrics(
        cfg.metrics, overlay_episodes=episodes_shown, figures=not no_figures
    )
    with progress() as bar:
        job = bar.add_task("gap-report", total=None, status="")

        def on_progress(done: int, total: int, what: str) -> None:
            bar.update(job, total=total, completed=done, status=what)

        report = build_gap_report(experts, session, baseline, gap_cfg, on_progress)
        bar.update(job, status="writing report")
        files = write_report(report, out)
    console.print(render_table(report))
    for table in render_extra_tables(report):
        console.print(table)
    console.print(
        f"report: [bold]{files.markdown}[/]  json: {files.json.name}  csv: {files.csv.name}  figures: {len(files.figures)}"
    )
