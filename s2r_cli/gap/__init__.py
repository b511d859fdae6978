"""The sim-to-real gap-report (issue 4): metrics of (sim target path, real measured path) pairs.

Engine: :func:`gap_report` (the command: a :class:`GapReportRequest` in, the report written to
its folder out), :func:`build_gap_report` (expert set + session folders) and
:func:`compute_gap_report` (pairs in memory, :class:`PairInput`); output: :func:`write_report`
(JSON, CSV, PNG figures, Markdown) and :func:`render_table` (the paper's Table I as a rich
table). The heavy parts
(matplotlib, pandas, rosbags) are imported on first use, so importing this package is cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from s2r_cli.gap.compute import compute_gap_report, episode_gap, path_gap
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.gap.report import EpisodeGap, GapReport, GapTable, PathGap, PhaseMetrics

if TYPE_CHECKING:
    from s2r_cli.gap.engine import GapReportRequest, GapReportResult, build_gap_report, gap_report
    from s2r_cli.gap.pairs import load_pairs
    from s2r_cli.gap.render import render_extra_tables, render_table
    from s2r_cli.gap.writers import ReportFiles, write_report

_LAZY = {
    "build_gap_report": "s2r_cli.gap.engine",
    "gap_report": "s2r_cli.gap.engine",
    "GapReportRequest": "s2r_cli.gap.engine",
    "GapReportResult": "s2r_cli.gap.engine",
    "load_pairs": "s2r_cli.gap.pairs",
    "render_table": "s2r_cli.gap.render",
    "render_extra_tables": "s2r_cli.gap.render",
    "write_report": "s2r_cli.gap.writers",
    "ReportFiles": "s2r_cli.gap.writers",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 's2r_cli.gap' has no attribute {name!r}")


__all__ = [
    "EpisodeGap",
    "ExcludedEpisode",
    "GapConfig",
    "GapReport",
    "GapReportRequest",
    "GapReportResult",
    "GapTable",
    "PairInput",
    "PathGap",
    "PhaseMetrics",
    "ReportFiles",
    "build_gap_report",
    "compute_gap_report",
    "episode_gap",
    "gap_report",
    "load_pairs",
    "path_gap",
    "render_extra_tables",
    "render_table",
    "write_report",
]
