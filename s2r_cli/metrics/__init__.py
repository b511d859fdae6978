"""Path metrics for the sim-to-real gap (docs/ARCHITECTURE.md, "Metrics").

Curves are ``(n, d)`` float arrays of points (positions in metres for the gap-report). Every
function validates its input and raises :class:`MetricsError` (an :class:`~s2r_cli.errors.S2RError`)
with one line naming the argument; empty phases and undefined statistics are ``None``, never NaN.
"""

from s2r_cli.errors import MetricsError  # defined with the other errors; exported here too
from s2r_cli.metrics.deviation import (
    Projection,
    directed_mean_deviation,
    point_segment_distance,
    project_onto_polyline,
    symmetric_mean_deviation,
)
from s2r_cli.metrics.frechet import discrete_frechet
from s2r_cli.metrics.phases import PHASES, Phase, PhaseSplit, split_by_z
from s2r_cli.metrics.resample import arc_length, resample_by_arc_length
from s2r_cli.metrics.stats import (
    MeanCI,
    Proportion,
    bootstrap_distribution,
    mean_ci,
    wilson_interval,
)

__all__ = [
    "PHASES",
    "MeanCI",
    "MetricsError",
    "Phase",
    "PhaseSplit",
    "Projection",
    "Proportion",
    "arc_length",
    "bootstrap_distribution",
    "directed_mean_deviation",
    "discrete_frechet",
    "mean_ci",
    "point_segment_distance",
    "project_onto_polyline",
    "resample_by_arc_length",
    "split_by_z",
    "symmetric_mean_deviation",
    "wilson_interval",
]
