"""Over episodes: per-episode metrics to the report's tables (mean ± t-interval, success with a
Wilson interval), the decomposition against a sim replay, deviation per chunk and along
progress, the pushed cube, per task, placement error."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from s2r_cli.gap.inputs import ExcludedEpisode
from s2r_cli.gap.report import (
    BinnedDeviation,
    Decomposition,
    EpisodeGap,
    GapTable,
    MetricRow,
    ObjectGapSummary,
    PathGap,
    PlacementGap,
    TaskGap,
)
from s2r_cli.metrics import PHASES, MeanCI, Phase, Proportion, mean_ci, wilson_interval


def _ci(values: Sequence[float | None], confidence: float) -> MeanCI:
    return mean_ci([v for v in values if v is not None], confidence)


def _row(paths: Sequence[PathGap], attr: str, confidence: float) -> MetricRow:
    cells = {p: _ci([getattr(g.phase(p), attr) for g in paths], confidence) for p in PHASES}
    return MetricRow(cells[Phase.REACHING], cells[Phase.CONTACT], cells[Phase.FULL])


def table(paths: Sequence[PathGap], success: Proportion | None, confidence: float) -> GapTable:
    """The table of ``paths`` (Fréchet, deviations per phase, max deviation) and ``success``."""
    return GapTable(
        n_episodes=len(paths),
        frechet=_row(paths, "frechet_m", confidence),
        deviation=_row(paths, "dev_measured_to_ref_m", confidence),
        deviation_ref_to_measured=_row(paths, "dev_ref_to_measured_m", confidence),
        deviation_symmetric=_row(paths, "dev_symmetric_m", confidence),
        max_deviation=mean_ci([p.max_deviation_m for p in paths], confidence),
        success=success,
    )


def success_rate(flags: Sequence[bool], confidence: float) -> Proportion:
    """The share of ``True`` in ``flags``, with its Wilson interval."""
    return wilson_interval(sum(bool(f) for f in flags), len(flags), confidence)


def _difference_row(eps: Sequence[EpisodeGap], attr: str, confidence: float) -> MetricRow:
    cells = {}
    for p in PHASES:
        diffs = []
        for e in eps:
            assert e.baseline is not None
            a, b = getattr(e.total.phase(p), attr), getattr(e.baseline.phase(p), attr)
            if a is not None and b is not None:
                diffs.append(a - b)
        cells[p] = mean_ci(diffs, confidence)
    return MetricRow(cells[Phase.REACHING], cells[Phase.CONTACT], cells[Phase.FULL])


def decomposition(eps: Sequence[EpisodeGap], c: float) -> Decomposition | None:
    """Total against sim-baseline gap, over the episodes with a baseline (``None``: none)."""
    paired = [e for e in eps if e.baseline is not None]
    if not paired:
        return None
    known = [e.baseline_success for e in paired if e.baseline_success is not None]
    base_success = success_rate([bool(s) for s in known], c) if known else None
    return Decomposition(
        n_paired=len(paired),
        baseline=table([e.baseline for e in paired if e.baseline is not None], base_success, c),
        total=table([e.total for e in paired], success_rate([e.success for e in paired], c), c),
        frechet_difference=_difference_row(paired, "frechet_m", c),
        deviation_difference=_difference_row(paired, "dev_measured_to_ref_m", c),
    )


def binned(
    eps: Sequence[EpisodeGap], attr: str, positions: tuple[float, ...], c: float
) -> BinnedDeviation:
    """Mean deviation per bin of ``attr`` (``per_chunk_m``, ``per_progress_m``)."""
    n = len(positions)

    def column(paths: Sequence[PathGap]) -> tuple[MeanCI, ...]:
        return tuple(
            _ci([getattr(p, attr)[i] for p in paths if i < len(getattr(p, attr))], c)
            for i in range(n)
        )

    baselines = [e.baseline for e in eps if e.baseline is not None]
    return BinnedDeviation(
        kind="chunk" if attr == "per_chunk_m" else "progress",
        positions=positions,
        total=column([e.total for e in eps]),
        baseline=column(baselines) if baselines else None,
    )


def objects(eps: Sequence[EpisodeGap], c: float) -> ObjectGapSummary | None:
    """The pushed cube, real against sim, over the episodes that have its positions."""
    objs = [e.object for e in eps if e.object is not None]
    if not objs:
        return None
    return ObjectGapSummary(
        n=len(objs),
        error_xy=mean_ci([o.error_xy_m for o in objs], c),
        error_3d=mean_ci([o.error_3d_m for o in objs], c),
        delta_x=mean_ci([o.delta_m[0] for o in objs], c),
        delta_y=mean_ci([o.delta_m[1] for o in objs], c),
        along_push=_ci([o.along_push_m for o in objs], c),
        displacement_error_xy=_ci([o.displacement_error_xy_m for o in objs], c),
        displacement_along_push=_ci([o.displacement_along_push_m for o in objs], c),
    )


def _pearson(x: Sequence[float | None], y: Sequence[float | None]) -> float | None:
    pairs = [(a, b) for a, b in zip(x, y, strict=True) if a is not None and b is not None]
    if len(pairs) < 3:
        return None
    a, b = np.array(pairs).T
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def placement(eps: Sequence[EpisodeGap], c: float) -> PlacementGap | None:
    """Placement error and its correlation with the path and cube gaps."""
    with_pe = [e for e in eps if e.placement_error_m is not None]
    if not with_pe:
        return None
    pe = [e.placement_error_m for e in with_pe]
    return PlacementGap(
        n=len(with_pe),
        placement_error=_ci(pe, c),
        r_with_deviation_full=_pearson(pe, [e.total.full.dev_measured_to_ref_m for e in with_pe]),
        r_with_frechet_full=_pearson(pe, [e.total.full.frechet_m for e in with_pe]),
        r_with_object_error_xy=_pearson(
            pe, [e.object.error_xy_m if e.object else None for e in with_pe]
        ),
    )


def per_task(
    eps: Sequence[EpisodeGap], excluded: Sequence[ExcludedEpisode], c: float
) -> tuple[TaskGap, ...]:
    """The table per task; excluded episodes with a known outcome count in its success rate."""
    by_task: dict[str, list[EpisodeGap]] = defaultdict(list)
    for e in eps:
        by_task[e.task].append(e)
    extra: dict[str, list[bool]] = defaultdict(list)
    for x in excluded:
        if x.task is not None and x.success is not None:
            extra[x.task].append(x.success)
    out = []
    for task in sorted(set(by_task) | set(extra)):
        te = by_task.get(task, [])
        paths = [e.total for e in te]
        baselines = [e.baseline.full.dev_measured_to_ref_m for e in te if e.baseline is not None]
        out.append(
            TaskGap(
                task=task,
                n_episodes=len(te),
                frechet=_row(paths, "frechet_m", c),
                deviation=_row(paths, "dev_measured_to_ref_m", c),
                success=success_rate([e.success for e in te] + extra.get(task, []), c),
                baseline_deviation_full=_ci(baselines, c) if baselines else None,
                object_error_xy=_ci([e.object.error_xy_m if e.object else None for e in te], c),
            )
        )
    return tuple(out)
