"""The gap-report from folders: what ``s2r gap-report`` calls (the CLI only renders).

result = gap_report(GapReportRequest(experts=..., session=..., out=...), progress)
console.print(render_table(result.report))
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from s2r_cli.gap.compute import compute_gap_report
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.pairs import load_pairs
from s2r_cli.gap.report import GapReport
from s2r_cli.gap.writers import REPORT_JSON, ReportFiles, write_report
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.storage.out_dir import atomic_dir, claim_out


@dataclass(frozen=True)
class GapReportRequest:
    """One gap-report: ``experts`` (the sim target paths), ``session`` (the measured paths),
    optional ``baseline`` (a ``sim`` replay of the same experts), written to ``out``
    (refused if it holds anything unless ``overwrite``, and then only a report folder)."""

    experts: Path
    session: Path
    out: Path
    baseline: Path | None = None
    config: GapConfig = field(default_factory=GapConfig)
    overwrite: bool = False


@dataclass(frozen=True)
class GapReportResult:
    report: GapReport
    files: ReportFiles


def build_gap_report(
    experts_dir: Path | str,
    session_dir: Path | str,
    baseline_dir: Path | str | None = None,
    config: GapConfig | None = None,
    progress: ProgressFn = no_progress,
) -> GapReport:
    """Load the (expert, session[, sim baseline]) pairs and compute the report, in memory.
    Raises one-line :class:`~s2r_cli.errors.S2RError` for bad input (see
    :mod:`s2r_cli.gap.pairs`)."""
    cfg = config or GapConfig()
    loaded = load_pairs(
        experts_dir, session_dir, baseline_dir, strict=cfg.strict, progress=progress
    )
    return compute_gap_report(
        loaded.pairs,
        cfg,
        excluded=loaded.excluded,
        sources=loaded.sources,
        notes=loaded.notes,
        progress=progress,
    )


def gap_report(request: GapReportRequest, progress: ProgressFn = no_progress) -> GapReportResult:
    """Build the report of ``request`` and write it to ``request.out``: into a temporary folder
    swapped in when complete, so the old report stays whole until the new one is, and nothing
    of it is left beside the new one."""
    claim_out(
        request.out,
        marker=REPORT_JSON,
        what="a gap report",
        overwrite=request.overwrite,
        resumable=False,
        clear=False,
        create=False,
    )
    report = build_gap_report(
        request.experts, request.session, request.baseline, request.config, progress
    )
    progress(Progress("writing report", 0, 1))
    with atomic_dir(request.out) as tmp:
        written = write_report(report, tmp)
    progress(Progress("writing report", 1, 1))
    return GapReportResult(report, written.moved_to(request.out))
