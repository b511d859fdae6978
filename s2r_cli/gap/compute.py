"""The gap engine: :class:`PairInput` list in, :class:`GapReport` out (no file formats here).

Per pair (docs/ARCHITECTURE.md, "Metrics"): both curves are resampled by arc length to ``spacing_m``; each is
split into phases by its own heights; per phase, the discrete Fréchet distance between the two
phase curves, and the mean distance from the measured points to the nearest segment of the
*whole* sim target path (a measured point near the threshold is compared with the path, not with
an arbitrary half of it), the reverse direction and their mean. Over episodes: mean ± t-interval,
success with a Wilson interval. Then the analyses beyond the paper's table: decomposition against
a sim replay, deviation per chunk and along progress, the pushed cube's final position, per task,
placement error.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import InputError
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.gap.report import (
    BinnedDeviation,
    Decomposition,
    EpisodeGap,
    GapReport,
    GapTable,
    MetricRow,
    ObjectGap,
    ObjectGapSummary,
    OverlayPath,
    PathGap,
    PhaseMetrics,
    PlacementGap,
    TaskGap,
)
from s2r_cli.metrics import (
    PHASES,
    MeanCI,
    Phase,
    Proportion,
    mean_ci,
    resample_by_arc_length,
    split_by_z,
    wilson_interval,
)
from s2r_cli.metrics.deviation import project_unchecked
from s2r_cli.metrics.frechet import frechet_unchecked
from s2r_cli.metrics.resample import arc_length

F64 = NDArray[np.float64]

#: ``progress(done, total, what)``, called after each episode.
ProgressFn = Callable[[int, int, str], None]

#: Unit vector of the push per direction word in the task name (``push_left_red``).
_PUSH_DIRECTIONS = {"left": np.array([0.0, 1.0, 0.0]), "right": np.array([0.0, -1.0, 0.0])}


def _binned_mean(index: NDArray[np.int64], values: F64, n_bins: int) -> tuple[float | None, ...]:
    counts = np.bincount(index, minlength=n_bins)[:n_bins]
    sums = np.bincount(index, weights=values, minlength=n_bins)[:n_bins]
    return tuple(float(s / c) if c else None for s, c in zip(sums, counts, strict=True))


def path_gap(
    ref_xyz: F64,
    ref_chunk_index: NDArray[np.int64],
    measured_xyz: F64,
    config: GapConfig,
    n_chunks: int,
) -> PathGap:
    """All metrics of one measured path ``(N, 3)`` against one reference path ``(M, 3)``."""
    ref_r = resample_by_arc_length(ref_xyz, config.spacing_m)
    meas_r = resample_by_arc_length(measured_xyz, config.spacing_m)
    split_ref = split_by_z(ref_r, config.z_threshold_m)
    split_meas = split_by_z(meas_r, config.z_threshold_m)
    # inputs validated once here; the kernels below take them as they are
    ref_xyz = np.ascontiguousarray(ref_xyz, dtype=np.float64)
    measured_xyz = np.ascontiguousarray(measured_xyz, dtype=np.float64)
    to_ref = project_unchecked(meas_r, ref_xyz)
    to_meas = project_unchecked(ref_r, measured_xyz).distance
    phases: dict[Phase, PhaseMetrics] = {}
    for phase in PHASES:
        mask_ref, mask_meas = split_ref.mask(phase), split_meas.mask(phase)
        n_ref, n_meas = int(mask_ref.sum()), int(mask_meas.sum())
        if n_ref and n_meas:
            full = phase is Phase.FULL
            frechet = frechet_unchecked(
                ref_r if full else ref_r[mask_ref], meas_r if full else meas_r[mask_meas]
            )
        else:
            frechet = None
        d_mr = float(to_ref.distance[mask_meas].mean()) if n_meas else None
        d_rm = float(to_meas[mask_ref].mean()) if n_ref else None
        sym = 0.5 * (d_mr + d_rm) if d_mr is not None and d_rm is not None else None
        phases[phase] = PhaseMetrics(frechet, d_mr, d_rm, sym, n_ref, n_meas)
    last = len(ref_chunk_index) - 1
    seg_chunk = ref_chunk_index[np.minimum(to_ref.segment + 1, last)]
    n_bins = config.progress_bins
    prog_bin = np.minimum((to_ref.progress * n_bins).astype(np.int64), n_bins - 1)
    return PathGap(
        reaching=phases[Phase.REACHING],
        contact=phases[Phase.CONTACT],
        full=phases[Phase.FULL],
        max_deviation_m=float(to_ref.distance.max()),
        length_ref_m=float(arc_length(ref_xyz)[-1]),
        length_measured_m=float(arc_length(measured_xyz)[-1]),
        per_chunk_m=_binned_mean(seg_chunk, to_ref.distance, n_chunks),
        per_progress_m=_binned_mean(prog_bin, to_ref.distance, n_bins),
    )


def _push_direction(task: str) -> F64 | None:
    for word, direction in _PUSH_DIRECTIONS.items():
        if f"_{word}_" in f"_{task}_":
            return direction
    return None


def _t3(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _object_gap(pair: PairInput) -> ObjectGap | None:
    if pair.object_final_sim is None or pair.object_final_real is None:
        return None
    sim, real = pair.object_final_sim, pair.object_final_real
    delta = real - sim
    direction = _push_direction(pair.task)
    disp = None
    if pair.object_init_sim is not None and pair.object_init_real is not None:
        disp = (real - pair.object_init_real) - (sim - pair.object_init_sim)
    return ObjectGap(
        sim_m=_t3(sim),
        real_m=_t3(real),
        delta_m=_t3(delta),
        error_xy_m=float(np.linalg.norm(delta[:2])),
        error_3d_m=float(np.linalg.norm(delta)),
        along_push_m=None if direction is None else float(delta @ direction),
        displacement_delta_m=None if disp is None else _t3(disp),
        displacement_error_xy_m=None if disp is None else float(np.linalg.norm(disp[:2])),
        displacement_along_push_m=None
        if disp is None or direction is None
        else float(disp @ direction),
    )


def episode_gap(pair: PairInput, config: GapConfig, n_chunks: int | None = None) -> EpisodeGap:
    """The per-episode metrics of one pair (total gap, and baseline if the pair has one)."""
    chunks = pair.n_chunks if n_chunks is None else n_chunks
    sim = pair.sim_T_base_tcp[:, :3]
    total = path_gap(sim, pair.sim_chunk_index, pair.real_T_base_tcp[:, :3], config, chunks)
    baseline = None
    if pair.baseline_T_base_tcp is not None:
        baseline = path_gap(
            sim, pair.sim_chunk_index, pair.baseline_T_base_tcp[:, :3], config, chunks
        )
    return EpisodeGap(
        episode_id=pair.episode_id,
        task=pair.task,
        instruction=pair.instruction,
        success=pair.success,
        placement_error_m=pair.placement_error_m,
        duration_s=float(pair.real_t_s[-1] - pair.real_t_s[0]),
        n_ref_vertices=len(pair.sim_T_base_tcp),
        n_measured_samples=len(pair.real_T_base_tcp),
        total=total,
        baseline=baseline,
        baseline_success=pair.baseline_success,
        object=_object_gap(pair),
    )


# -- aggregation ---------------------------------------------------------------------------------


def _ci(values: Sequence[float | None], confidence: float) -> MeanCI:
    return mean_ci([v for v in values if v is not None], confidence)


def _row(paths: Sequence[PathGap], attr: str, confidence: float) -> MetricRow:
    cells = {p: _ci([getattr(g.phase(p), attr) for g in paths], confidence) for p in PHASES}
    return MetricRow(cells[Phase.REACHING], cells[Phase.CONTACT], cells[Phase.FULL])


def _table(paths: Sequence[PathGap], success: Proportion | None, confidence: float) -> GapTable:
    return GapTable(
        n_episodes=len(paths),
        frechet=_row(paths, "frechet_m", confidence),
        deviation=_row(paths, "dev_measured_to_ref_m", confidence),
        deviation_ref_to_measured=_row(paths, "dev_ref_to_measured_m", confidence),
        deviation_symmetric=_row(paths, "dev_symmetric_m", confidence),
        max_deviation=mean_ci([p.max_deviation_m for p in paths], confidence),
        success=success,
    )


def _success(flags: Sequence[bool], confidence: float) -> Proportion:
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


def _decomposition(eps: Sequence[EpisodeGap], c: float) -> Decomposition | None:
    paired = [e for e in eps if e.baseline is not None]
    if not paired:
        return None
    known = [e.baseline_success for e in paired if e.baseline_success is not None]
    base_success = _success([bool(s) for s in known], c) if known else None
    return Decomposition(
        n_paired=len(paired),
        baseline=_table([e.baseline for e in paired if e.baseline is not None], base_success, c),
        total=_table([e.total for e in paired], _success([e.success for e in paired], c), c),
        frechet_difference=_difference_row(paired, "frechet_m", c),
        deviation_difference=_difference_row(paired, "dev_measured_to_ref_m", c),
    )


def _binned(
    eps: Sequence[EpisodeGap], attr: str, positions: tuple[float, ...], c: float
) -> BinnedDeviation:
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


def _objects(eps: Sequence[EpisodeGap], c: float) -> ObjectGapSummary | None:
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


def _placement(eps: Sequence[EpisodeGap], c: float) -> PlacementGap | None:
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


def _per_task(
    eps: Sequence[EpisodeGap], excluded: Sequence[ExcludedEpisode], c: float
) -> tuple[TaskGap, ...]:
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
                success=_success([e.success for e in te] + extra.get(task, []), c),
                baseline_deviation_full=_ci(baselines, c) if baselines else None,
                object_error_xy=_ci([e.object.error_xy_m if e.object else None for e in te], c),
            )
        )
    return tuple(out)


def _overlays(pairs: Sequence[PairInput], n: int) -> tuple[OverlayPath, ...]:
    """Up to ``n`` episodes: the first of each task, then the next ones in order."""
    first: dict[str, PairInput] = {}
    for p in pairs:
        first.setdefault(p.task, p)
    chosen = list(first.values())[:n]
    for p in pairs:
        if len(chosen) >= n:
            break
        if all(p is not q for q in chosen):
            chosen.append(p)
    chosen.sort(key=lambda p: p.episode_id)
    return tuple(
        OverlayPath(
            p.episode_id,
            p.task,
            p.sim_T_base_tcp[:, :3],
            p.real_T_base_tcp[:, :3],
            None if p.baseline_T_base_tcp is None else p.baseline_T_base_tcp[:, :3],
        )
        for p in chosen
    )


def _notes(
    eps: Sequence[EpisodeGap], excluded: Sequence[ExcludedEpisode], config: GapConfig
) -> tuple[str, ...]:
    notes = []
    thr_cm = 100 * config.z_threshold_m
    for phase, side in ((Phase.CONTACT, "below"), (Phase.REACHING, "above")):
        empty = [e.episode_id for e in eps if e.total.phase(phase).frechet_m is None]
        if empty:
            ids = ", ".join(map(str, empty[:10])) + (" ..." if len(empty) > 10 else "")
            notes.append(
                f"{phase.value} phase: no samples {side} z = {thr_cm:.1f} cm in the sim or the real "
                f"path of {len(empty)} of {len(eps)} episodes (ids {ids}); left out of that column"
            )
    no_base = [e.episode_id for e in eps if e.baseline is None]
    if no_base and len(no_base) < len(eps):
        notes.append(
            f"decomposition over {len(eps) - len(no_base)} episodes: {len(no_base)} have no sim baseline"
        )
    if excluded:
        notes.append(f"{len(excluded)} episode(s) not compared (listed under 'Excluded episodes')")
    return tuple(notes)


def compute_gap_report(
    pairs: Sequence[PairInput],
    config: GapConfig | None = None,
    *,
    excluded: Sequence[ExcludedEpisode] = (),
    sources: Mapping[str, str | None] | None = None,
    notes: Sequence[str] = (),
    progress: ProgressFn | None = None,
) -> GapReport:
    """Compare every pair and aggregate (see the module docstring).

    ``excluded``: episodes that could not be paired, listed in the report; those with a known
    outcome count in the success rate. ``notes``: lines from the caller (e.g. the loader), listed
    first. An empty ``pairs`` gives a report of "no samples".
    """
    cfg = config or GapConfig()
    t0 = time.perf_counter()
    seen: set[int] = set()
    for p in pairs:
        if not isinstance(p, PairInput):
            raise InputError(
                f"compute_gap_report: expected PairInput items, got {type(p).__name__}"
            )
        if p.episode_id in seen:
            raise InputError(f"compute_gap_report: episode {p.episode_id} appears in two pairs")
        seen.add(p.episode_id)
    n_chunks = max((p.n_chunks for p in pairs), default=0)
    eps: list[EpisodeGap] = []
    for i, p in enumerate(pairs):
        eps.append(episode_gap(p, cfg, n_chunks))
        if progress is not None:
            progress(i + 1, len(pairs), f"episode {p.episode_id}")
    c = cfg.confidence
    flags = [e.success for e in eps] + [x.success for x in excluded if x.success is not None]
    table = _table([e.total for e in eps], _success(flags, c), c)
    nb = cfg.progress_bins
    report = GapReport(
        config=cfg,
        sources=dict(sources or {}),
        episodes=tuple(eps),
        table=table,
        decomposition=_decomposition(eps, c),
        per_chunk=_binned(eps, "per_chunk_m", tuple(float(i) for i in range(n_chunks)), c),
        per_progress=_binned(eps, "per_progress_m", tuple((i + 0.5) / nb for i in range(nb)), c),
        objects=_objects(eps, c),
        per_task=_per_task(eps, excluded, c),
        placement=_placement(eps, c),
        excluded=tuple(excluded),
        notes=(*notes, *_notes(eps, excluded, cfg)),
        compute_s=time.perf_counter() - t0,
        overlays=_overlays(pairs, cfg.overlay_episodes),
    )
    return report
