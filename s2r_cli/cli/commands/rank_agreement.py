"""``s2r rank-agreement``."""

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
)
from s2r_cli.cli.progress import progress_bars


def rank_agreement(
    pair: Annotated[
        list[str],
        typer.Option(
            "--pair",
            help="NAME=SIM_SESSION:LAB_SESSION: one policy's evaluation on sim and on the lab "
            "(repeat, >= 2).",
            show_default=False,
        ),
    ],
    out: Annotated[Path, out_option("Folder for ranking.json and ranking.png.")],
    n_boot: Annotated[int, typer.Option("--n-boot", help="Bootstrap resamples.")] = 2000,
    seed: Annotated[int, typer.Option("--seed", help="Bootstrap seed.")] = 0,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Does sim rank policies as the lab does? Pearson r of success rates and MMRV.

    MMRV (mean maximum rank violation, SIMPLER): for each policy, the largest lab success gap
    to a policy that sim orders the other way; averaged. Intervals (metrics.confidence, 95 %):
    percentile bootstrap over each session's trials (seeded). A trial counts by the same rule
    as gap-report's (a label, real time by the session's own bound); those left out are listed
    with their reason. Writes ranking.json and a scatter plot of sim vs lab success
    (ranking.png) into --out, refused if it holds anything unless --overwrite.

    Examples:

      s2r rank-agreement --pair expert=runs/eval/expert_sim:runs/eval/expert_lab \\
        --pair noisy=runs/eval/noisy_sim:runs/eval/noisy_lab --out reports/ranking
    """
    from s2r_cli.evaluate.ranking_report import RankAgreementRequest, parse_pair
    from s2r_cli.evaluate.ranking_report import rank_agreement as run_rank_agreement

    cfg = build_config(config, set_)
    request = RankAgreementRequest(
        pair=tuple(parse_pair(p) for p in pair),
        out=out,
        n_boot=n_boot,
        seed=seed,
        overwrite=overwrite,
        confidence=cfg.metrics.confidence,
    )
    with progress_bars() as bars:
        done = run_rank_agreement(request, bars)
    result = done.agreement
    table = Table(title="sim vs lab success per policy", title_justify="left")
    for col in ("policy", "sim", "lab"):
        table.add_column(col, justify="left" if col == "policy" else "right")
    for p in result.policies:
        table.add_row(
            p.name,
            f"{100 * p.sim_rate:.0f}% ({sum(p.sim)}/{len(p.sim)})",
            f"{100 * p.real_rate:.0f}% ({sum(p.real)}/{len(p.real)})",
        )
    console.print(table)
    r, m = result.pearson, result.mmrv
    pct = round(100 * result.confidence)
    console.print(
        f"Pearson r {r.value:.3f} [{r.lo:.3f}, {r.hi:.3f}]  ·  MMRV {m.value:.3f} "
        f"[{m.lo:.3f}, {m.hi:.3f}]  ({pct} % bootstrap, {result.n_boot} resamples, seed {result.seed})"
    )
    for x in done.left_out:
        console.print(
            f"  [yellow]left out[/] {x.pair}: {x.session} trial {x.episode_id}: {x.reason}"
        )
    console.print(f"json: {done.json}  figure: {done.figure}")
