"""The sim-to-real gap-report (issue 4): metrics of (sim target path, real measured path) pairs.

Engine: :func:`compute_gap_report` (pairs in memory) and :func:`build_gap_report` (expert set +
session folders); output: :func:`write_report` (JSON, CSV, PNG figures, Markdown) and
:func:`render_table` (the paper's Table I as a rich table).
"""

from s2r_cli.gap.compute import ProgressFn, compute_gap_report, episode_gap, path_gap
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.gap.report import EpisodeGap, GapReport, GapTable, PathGap, PhaseMetrics

__all__ = [
    "EpisodeGap",
    "ExcludedEpisode",
    "GapConfig",
    "GapReport",
    "GapTable",
    "PairInput",
    "PathGap",
    "PhaseMetrics",
    "ProgressFn",
    "compute_gap_report",
    "episode_gap",
    "path_gap",
]
