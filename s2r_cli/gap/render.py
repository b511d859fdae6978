"""Tables of a gap-report: the paper's Table I (rich and Markdown) and the tables beyond it.

Values are shown in centimetres as ``mean ± half-width`` of the confidence interval, like the
paper; a cell computed over fewer episodes than the table says ``(n=K)``; an empty cell says
``no samples``; a single episode says ``(n=1)`` (no interval).
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.table import Table

from s2r_cli.gap.report import GapReport, GapTable, MetricRow
from s2r_cli.metrics import PHASES, MeanCI, Proportion

CM = 100.0


def cell(ci: MeanCI, n_total: int | None = None, scale: float = CM, digits: int = 2) -> str:
    """``"2.77 ± 0.08"``; ``"2.77 ± 0.08 (n=180)"`` when fewer than ``n_total`` episodes."""
    text = ci.format(scale, digits)
    if ci.n >= 2 and n_total is not None and ci.n < n_total:
        text += f" (n={ci.n})"
    return text


def success_cell(p: Proportion | None) -> str:
    return "—" if p is None else p.format()


def table_rows(table: GapTable) -> list[list[str]]:
    """Rows of Table I: metric name, reaching, contact, full."""
    n = table.n_episodes

    def row(name: str, r: MetricRow) -> list[str]:
        return [name, *(cell(r.phase(p), n) for p in PHASES)]

    return [
        row("Fréchet distance (cm)", table.frechet),
        row("Average eef path deviation (cm)", table.deviation),
        ["Task success rate", "—", "—", success_cell(table.success)],
    ]


def caption(report: GapReport) -> str:
    cfg = report.config
    return (
        f"mean ± {100 * cfg.confidence:.0f}% CI over {report.table.n_episodes} episodes; "
        f"paths resampled every {1000 * cfg.spacing_m:g} mm; phases split at z = {100 * cfg.contact_z_m:g} cm; "
        "deviation: each real point to the nearest segment of the sim target path"
    )


def render_table(
    report: GapReport, title: str = "Sim2Real metrics (sim target path vs real measured path)"
) -> Table:
    """The paper's Table I as a :class:`rich.table.Table`."""
    t = Table(title=title, caption=caption(report), title_justify="left", caption_justify="left")
    t.add_column("Metric")
    for p in PHASES:
        t.add_column(p.value.capitalize(), justify="right")
    for r in table_rows(report.table):
        t.add_row(*r)
    return t


def decomposition_rows(report: GapReport) -> list[list[str]]:
    """Rows ``metric, what, reaching, contact, full`` of the tracking vs total decomposition."""
    d = report.decomposition
    if d is None:
        return []
    n = d.n_paired
    rows = []
    for name, base, total, diff in (
        ("Fréchet (cm)", d.baseline.frechet, d.total.frechet, d.frechet_difference),
        ("Avg deviation (cm)", d.baseline.deviation, d.total.deviation, d.deviation_difference),
    ):
        rows.append([name, "sim replay (tracking only)", *(cell(base.phase(p), n) for p in PHASES)])
        rows.append(["", "real replay (total gap)", *(cell(total.phase(p), n) for p in PHASES)])
        rows.append(["", "difference (paired)", *(cell(diff.phase(p), n) for p in PHASES)])
    rows.append(
        [
            "Task success",
            "sim replay / real replay",
            "—",
            "—",
            f"{success_cell(d.baseline.success)} / {success_cell(d.total.success)}",
        ]
    )
    return rows


def task_rows(report: GapReport) -> list[list[str]]:
    """``task, n, Fréchet full, deviation full, deviation contact, success, cube error``."""
    rows = []
    for t in report.per_task:
        rows.append(
            [
                t.task,
                str(t.n_episodes),
                cell(t.frechet.full),
                cell(t.deviation.full),
                cell(t.deviation.contact),
                success_cell(t.success),
                cell(t.object_error_xy) if t.object_error_xy.n else "—",
            ]
        )
    return rows


TASK_HEADER = [
    "Task",
    "N",
    "Fréchet full (cm)",
    "Deviation full (cm)",
    "Deviation contact (cm)",
    "Success",
    "Cube final xy error (cm)",
]
DECOMPOSITION_HEADER = ["Metric", "Path measured", "Reaching", "Contact", "Full"]


def _rich(title: str, header: Sequence[str], rows: Sequence[Sequence[str]]) -> Table:
    t = Table(title=title, title_justify="left")
    for i, h in enumerate(header):
        # first column (task / metric names) never truncated
        t.add_column(h, justify="left" if i < 2 else "right", no_wrap=i == 0)
    for r in rows:
        t.add_row(*r)
    return t


def render_extra_tables(report: GapReport) -> list[Table]:
    """The decomposition and per-task tables (empty list entries are skipped)."""
    out = []
    if report.decomposition is not None:
        out.append(
            _rich(
                "Decomposition: controller tracking vs total gap",
                DECOMPOSITION_HEADER,
                decomposition_rows(report),
            )
        )
    if report.per_task:
        out.append(_rich("Per task", TASK_HEADER, task_rows(report)))
    return out


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def esc(s: str) -> str:
        return s.replace("|", "\\|")

    lines = [
        "| " + " | ".join(esc(h) for h in header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)
