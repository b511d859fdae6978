"""The result of a gap-report: frozen dataclasses, metres throughout (rendered in cm).

Undefined values are ``None`` with a reason: an empty phase (no sample below or above the
threshold in one of the two curves) gives ``None`` metrics for that episode and phase, and the
aggregates say over how many episodes (``MeanCI.n``) they were taken.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.inputs import ExcludedEpisode
from s2r_cli.geometry.arrays import F64
from s2r_cli.metrics import MeanCI, Phase, Proportion


@dataclass(frozen=True)
class PhaseMetrics:
    """One phase of one (reference, measured) pair. ``None``: the phase is empty in a curve.

    ``dev_measured_to_ref_m`` is the paper's average path deviation: the mean, over the measured
    curve's resampled points in this phase, of the distance to the nearest segment of the whole
    reference path. ``dev_ref_to_measured_m`` is the reverse direction, ``dev_symmetric_m`` their
    mean. ``n_ref`` / ``n_measured``: resampled points of each curve in the phase.
    """

    frechet_m: float | None
    dev_measured_to_ref_m: float | None
    dev_ref_to_measured_m: float | None
    dev_symmetric_m: float | None
    n_ref: int
    n_measured: int


@dataclass(frozen=True)
class PathGap:
    """Metrics of one measured path against its reference (the sim target path)."""

    reaching: PhaseMetrics
    contact: PhaseMetrics
    full: PhaseMetrics
    #: largest distance of a measured point to the reference path
    max_deviation_m: float
    length_ref_m: float
    length_measured_m: float
    #: mean measured -> reference deviation per chunk (points assigned to the chunk of their
    #: nearest reference segment); ``None`` where no point fell on that chunk
    per_chunk_m: tuple[float | None, ...]
    #: the same against normalised progress along the reference (``progress_bins`` equal bins)
    per_progress_m: tuple[float | None, ...]

    def phase(self, phase: Phase | str) -> PhaseMetrics:
        return getattr(self, Phase(phase).value)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class ObjectGap:
    """Final position of the pushed cube, sim vs real (metres, base frame)."""

    sim_m: tuple[float, float, float]
    real_m: tuple[float, float, float]
    #: real - sim
    delta_m: tuple[float, float, float]
    error_xy_m: float
    error_3d_m: float
    #: ``delta`` along the commanded push direction: < 0, the real cube ended short of the sim one
    along_push_m: float | None
    #: (real displacement) - (sim displacement) when both start positions are known: the push
    #: itself, without where calibration placed the cube; and its xy norm, its part along the push
    displacement_delta_m: tuple[float, float, float] | None = None
    displacement_error_xy_m: float | None = None
    displacement_along_push_m: float | None = None


@dataclass(frozen=True)
class EpisodeGap:
    """One row of ``per_episode.csv``."""

    episode_id: int
    task: str
    instruction: str
    success: bool
    placement_error_m: float | None
    duration_s: float
    n_ref_vertices: int
    n_measured_samples: int
    total: PathGap
    baseline: PathGap | None
    baseline_success: bool | None
    object: ObjectGap | None


@dataclass(frozen=True)
class MetricRow:
    """One metric over episodes, per phase (a row of Table I)."""

    reaching: MeanCI
    contact: MeanCI
    full: MeanCI

    def phase(self, phase: Phase | str) -> MeanCI:
        return getattr(self, Phase(phase).value)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class GapTable:
    """The paper's Table I: Fréchet and average deviation per phase, success rate."""

    n_episodes: int
    frechet: MetricRow
    #: measured -> reference (the paper's direction)
    deviation: MetricRow
    deviation_ref_to_measured: MetricRow
    deviation_symmetric: MetricRow
    max_deviation: MeanCI
    success: Proportion | None


@dataclass(frozen=True)
class Decomposition:
    """Tracking error alone (sim replay) vs total gap (lab/fr3 replay), on the same episodes.

    ``difference`` rows are paired per episode: total - baseline, then mean ± CI.
    """

    n_paired: int
    baseline: GapTable
    total: GapTable
    frechet_difference: MetricRow
    deviation_difference: MetricRow


@dataclass(frozen=True)
class BinnedDeviation:
    """Mean measured -> reference deviation over episodes, per bin (chunk or progress)."""

    kind: str  # "chunk" | "progress"
    #: chunk indices, or bin centres of normalised progress in [0, 1]
    positions: tuple[float, ...]
    total: tuple[MeanCI, ...]
    baseline: tuple[MeanCI, ...] | None


@dataclass(frozen=True)
class ObjectGapSummary:
    n: int
    error_xy: MeanCI
    error_3d: MeanCI
    delta_x: MeanCI
    delta_y: MeanCI
    along_push: MeanCI
    #: over the episodes with known start positions (``n`` of these MeanCI)
    displacement_error_xy: MeanCI
    displacement_along_push: MeanCI


@dataclass(frozen=True)
class TaskGap:
    task: str
    n_episodes: int
    frechet: MetricRow
    deviation: MetricRow
    success: Proportion
    baseline_deviation_full: MeanCI | None
    object_error_xy: MeanCI


@dataclass(frozen=True)
class PlacementGap:
    """Calibration placement error next to the gap it causes (Pearson r over episodes)."""

    n: int
    placement_error: MeanCI
    r_with_deviation_full: float | None
    r_with_frechet_full: float | None
    r_with_object_error_xy: float | None


@dataclass(frozen=True, eq=False)
class OverlayPath:
    """Raw positions of one episode for the overlay figures (not written to JSON)."""

    episode_id: int
    task: str
    sim_xyz: F64
    real_xyz: F64
    baseline_xyz: F64 | None


@dataclass(frozen=True, eq=False)
class GapReport:
    config: GapConfig
    #: where the pairs came from (experts, session, baseline folders), for the record
    sources: Mapping[str, str | None]
    episodes: tuple[EpisodeGap, ...]
    table: GapTable
    decomposition: Decomposition | None
    per_chunk: BinnedDeviation
    per_progress: BinnedDeviation
    objects: ObjectGapSummary | None
    per_task: tuple[TaskGap, ...]
    placement: PlacementGap | None
    excluded: tuple[ExcludedEpisode, ...]
    #: one line each: empty phases, missing baselines, ...
    notes: tuple[str, ...]
    compute_s: float
    overlays: tuple[OverlayPath, ...] = field(default=(), metadata={"json": False})

    @property
    def n_pairs(self) -> int:
        return len(self.episodes)
