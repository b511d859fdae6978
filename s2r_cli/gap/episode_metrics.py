"""The metrics of one pair: its measured path against its sim target path, and the pushed cube.

Per pair (docs/ARCHITECTURE.md, "Metrics"): both curves are resampled by arc length to
``spacing_m``; each is split into phases by its own heights; per phase, the discrete Fréchet
distance between the two phase curves, and the mean distance from the measured points to the
nearest segment of the *whole* sim target path (a measured point near the threshold is compared
with the path, not with an arbitrary half of it), the reverse direction and their mean; the
deviation per chunk and along progress; the pushed cube's final position and displacement, real
against sim.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.inputs import PairInput
from s2r_cli.gap.report import EpisodeGap, ObjectGap, PathGap, PhaseMetrics
from s2r_cli.geometry.arrays import F64
from s2r_cli.metrics import PHASES, Phase, resample_by_arc_length, split_by_z
from s2r_cli.metrics.deviation import project_unchecked
from s2r_cli.metrics.frechet import frechet_unchecked
from s2r_cli.metrics.resample import arc_length
from s2r_cli.tasks import find_task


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
    split_ref = split_by_z(ref_r, config.contact_z_m)
    split_meas = split_by_z(meas_r, config.contact_z_m)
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


def _t3(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _object_gap(pair: PairInput) -> ObjectGap | None:
    if pair.object_final_sim is None or pair.object_final_real is None:
        return None
    sim, real = pair.object_final_sim, pair.object_final_real
    delta = real - sim
    task = find_task(pair.task)
    direction = None if task is None else task.direction_vec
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
