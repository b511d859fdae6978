"""``s2r rank-agreement``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import console
from s2r_cli.errors import InputError


def rank_agreement(
    pair: Annotated[
        list[str],
        typer.Option(
            "--pair",
            help="NAME=SIM_SESSION:LAB_SESSION: one policy's evaluation on sim and on the lab "
            "(repeat, >= 2).",
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for ranking.json and ranking.png.")
    ],
    n_boot: Annotated[int, typer.Option("--n-boot", help="Bootstrap resamples.")] = 2000,
    seed: Annotated[int, typer.Option("--seed", help="Bootstrap seed.")] = 0,
) -> None:
    """Does sim rank policies as the lab does? Pearson r of success rates and MMRV.

    MMRV (mean maximum rank violation, SIMPLER): for each policy, the largest lab success gap
    to a policy that sim orders the other way; averaged. 95 % intervals: percentile bootstrap
    over each session's trials (seeded). Writes ranking.json and a scatter plot of sim vs lab
    success (ranking.png).

    Examples:

      s2r rank-agreement --pair expert=runs/eval/expert_sim:runs/eval/expert_lab \
        --pair noisy=runs/eval/noisy_sim:runs/eval/noisy_lab --out reports/ranking
    """
    from s2r_cli.gap.ranking_report import parse_pair, rank_agreement_report

    if n_boot < 1:
        raise InputError(f"--n-boot {n_boot}: expected at least 1")
    result = rank_agreement_report([parse_pair(p) for p in pair], out, n_boot=n_boot, seed=seed)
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
    console.print(f"json: {out / 'ranking.json'}  figure: {out / 'ranking.png'}")
