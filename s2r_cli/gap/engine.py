"""The gap-report from folders: what ``s2r gap-report`` calls (the CLI only renders).

report = build_gap_report(experts_dir, session_dir, baseline_dir, config=GapConfig(...),
                          progress=callback)
write_report(report, out_dir)
console.print(render_table(report))
"""

from __future__ import annotations

from pathlib import Path

from s2r_cli.gap.compute import ProgressFn, compute_gap_report
from s2r_cli.gap.config import GapConfig
from s2r_cli.gap.pairs import load_pairs
from s2r_cli.gap.report import GapReport


def build_gap_report(
    experts_dir: Path | str,
    session_dir: Path | str,
    baseline_dir: Path | str | None = None,
    config: GapConfig | None = None,
    progress: ProgressFn | None = None,
) -> GapReport:
    """Load the (expert, session[, sim baseline]) pairs and compute the report.

    ``progress(done, total, what)`` is called once per episode loaded and once per episode
    compared (``total`` is twice the number of session episodes). Raises one-line
    :class:`~s2r_cli.errors.S2RError` for bad input (see :mod:`s2r_cli.gap.pairs`).
    """
    cfg = config or GapConfig()
    loaded_total = [0]

    def on_load(done: int, total: int, what: str) -> None:
        loaded_total[0] = total
        if progress is not None:
            progress(done, 2 * total, what)

    loaded = load_pairs(
        experts_dir,
        session_dir,
        baseline_dir,
        strict=cfg.strict,
        progress=on_load,
        min_sim_wall=cfg.min_sim_wall,
    )
    n_loaded = loaded_total[0]

    def on_compute(done: int, total: int, what: str) -> None:
        if progress is not None:
            # excluded episodes have nothing to compute: the bar still ends at its total
            progress(n_loaded + round(done * n_loaded / max(total, 1)), 2 * n_loaded, what)

    return compute_gap_report(
        loaded.pairs,
        cfg,
        excluded=loaded.excluded,
        sources=loaded.sources,
        notes=loaded.notes,
        progress=on_compute,
    )
