"""The gap engine: :class:`PairInput` list in, :class:`GapReport` out (no file formats here).

Each pair's metrics: :mod:`s2r_cli.gap.episode_metrics`; their aggregation over episodes (mean
± t-interval, success with a Wilson interval, decomposition against a sim replay, per chunk and
progress, the pushed cube, per task, placement error): :mod:`s2r_cli.gap.aggregate`. Here: the
report put together, with its overlay paths and notes.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from s2r_cli.errors import InputError
from s2r_cli.gap import aggregate as agg
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.episode_metrics import episode_gap, path_gap
from s2r_cli.gap.inputs import ExcludedEpisode, PairInput
from s2r_cli.gap.report import EpisodeGap, GapReport, OverlayPath
from s2r_cli.metrics import Phase
from s2r_cli.progress import Progress, ProgressFn, no_progress

__all__ = ["compute_gap_report", "episode_gap", "path_gap"]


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
    thr_cm = 100 * config.contact_z_m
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
    progress: ProgressFn = no_progress,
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
        progress(Progress("comparing episodes", i + 1, len(pairs), f"episode {p.episode_id}"))
    c = cfg.confidence
    flags = [e.success for e in eps] + [x.success for x in excluded if x.success is not None]
    table = agg.table([e.total for e in eps], agg.success_rate(flags, c), c)
    nb = cfg.progress_bins
    report = GapReport(
        config=cfg,
        sources=dict(sources or {}),
        episodes=tuple(eps),
        table=table,
        decomposition=agg.decomposition(eps, c),
        per_chunk=agg.binned(eps, "per_chunk_m", tuple(float(i) for i in range(n_chunks)), c),
        per_progress=agg.binned(eps, "per_progress_m", tuple((i + 0.5) / nb for i in range(nb)), c),
        objects=agg.objects(eps, c),
        per_task=agg.per_task(eps, excluded, c),
        placement=agg.placement(eps, c),
        excluded=tuple(excluded),
        notes=(*notes, *_notes(eps, excluded, cfg)),
        compute_s=time.perf_counter() - t0,
        overlays=_overlays(pairs, cfg.overlay_episodes),
    )
    return report
