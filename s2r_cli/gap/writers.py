"""Files of a gap-report: ``report.json``, ``per_episode.csv``, ``figures/*.png``, ``report.md``.

``report.json`` holds every number of the report in metres (keys end in ``_m``), ``null`` where
undefined (never NaN: the encoder refuses it). ``per_episode.csv`` has one row per compared
episode (empty cells where undefined). ``report.md`` embeds the figures and the tables in cm.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd

from s2r_cli import __version__
from s2r_cli.errors import InputError, RequestError
from s2r_cli.gap import figures as figs
from s2r_cli.gap.render import (
    DECOMPOSITION_HEADER,
    TASK_HEADER,
    caption,
    cell,
    decomposition_rows,
    markdown_table,
    table_rows,
    task_rows,
)
from s2r_cli.gap.report import EpisodeGap, GapReport, PathGap
from s2r_cli.metrics import PHASES
from s2r_cli.storage.jsonable import to_jsonable

FORMAT = "s2r-gap-report"
FORMAT_VERSION = 1


#: The report's JSON document, in the report folder (the file that makes a folder a report).
REPORT_JSON = "report.json"


class ReportFiles(NamedTuple):
    """What :func:`write_report` wrote."""

    out_dir: Path
    json: Path
    csv: Path
    markdown: Path
    figures: dict[str, Path]

    def moved_to(self, out_dir: Path) -> ReportFiles:
        """The same files after their folder became ``out_dir``."""

        def moved(p: Path) -> Path:
            return out_dir / p.relative_to(self.out_dir)

        return ReportFiles(
            out_dir,
            moved(self.json),
            moved(self.csv),
            moved(self.markdown),
            {k: moved(v) for k, v in self.figures.items()},
        )


def report_dict(report: GapReport) -> dict[str, Any]:
    """The JSON document of ``report``."""
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "s2r_version": __version__}
    doc.update(to_jsonable(report))
    doc["table_cm"] = {
        "header": ["Metric", *(p.value for p in PHASES)],
        "rows": table_rows(report.table),
        "caption": caption(report),
    }
    return doc


def _path_columns(prefix: str, g: PathGap | None, n_chunks: int, n_bins: int) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for p in PHASES:
        m = None if g is None else g.phase(p)
        ph = p.value
        row[f"{prefix}frechet_{ph}_m"] = None if m is None else m.frechet_m
        row[f"{prefix}dev_{ph}_m"] = None if m is None else m.dev_measured_to_ref_m
        row[f"{prefix}dev_sim_to_real_{ph}_m"] = None if m is None else m.dev_ref_to_measured_m
        row[f"{prefix}dev_symmetric_{ph}_m"] = None if m is None else m.dev_symmetric_m
        row[f"{prefix}n_sim_points_{ph}"] = None if m is None else m.n_ref
        row[f"{prefix}n_real_points_{ph}"] = None if m is None else m.n_measured
    row[f"{prefix}max_dev_m"] = None if g is None else g.max_deviation_m
    row[f"{prefix}length_sim_m"] = None if g is None else g.length_ref_m
    row[f"{prefix}length_real_m"] = None if g is None else g.length_measured_m
    for i in range(n_chunks):
        v = None if g is None or i >= len(g.per_chunk_m) else g.per_chunk_m[i]
        row[f"{prefix}dev_chunk{i}_m"] = v
    for i in range(n_bins):
        row[f"{prefix}dev_progress{i:02d}_m"] = None if g is None else g.per_progress_m[i]
    return row


def episode_row(e: EpisodeGap, n_chunks: int, n_bins: int, with_baseline: bool) -> dict[str, Any]:
    """One row of ``per_episode.csv`` (real = measured path of the session, sim = target path)."""
    row: dict[str, Any] = {
        "episode_id": e.episode_id,
        "task": e.task,
        "instruction": e.instruction,
        "success": e.success,
        "placement_error_m": e.placement_error_m,
        "duration_s": e.duration_s,
        "n_sim_targets": e.n_ref_vertices,
        "n_real_samples": e.n_measured_samples,
    }
    row.update(_path_columns("", e.total, n_chunks, n_bins))
    if with_baseline:
        row["baseline_success"] = e.baseline_success
        row.update(_path_columns("baseline_", e.baseline, n_chunks, n_bins))
    o = e.object
    for k, name in enumerate("xyz"):
        row[f"cube_sim_{name}_m"] = None if o is None else o.sim_m[k]
        row[f"cube_real_{name}_m"] = None if o is None else o.real_m[k]
    row["cube_error_xy_m"] = None if o is None else o.error_xy_m
    row["cube_error_3d_m"] = None if o is None else o.error_3d_m
    row["cube_along_push_m"] = None if o is None else o.along_push_m
    row["cube_push_error_xy_m"] = None if o is None else o.displacement_error_xy_m
    row["cube_push_along_m"] = None if o is None else o.displacement_along_push_m
    return row


def per_episode_frame(report: GapReport) -> pd.DataFrame:
    n_chunks = len(report.per_chunk.positions)
    n_bins = len(report.per_progress.positions)
    base = any(e.baseline is not None for e in report.episodes)
    rows = [episode_row(e, n_chunks, n_bins, base) for e in report.episodes]
    if rows:
        return pd.DataFrame(rows)
    empty = EpisodeGap.__dataclass_fields__  # header only: a report over no pairs
    return pd.DataFrame(columns=[f for f in empty if f not in ("total", "baseline", "object")])


def _md_sources(report: GapReport) -> list[str]:
    lines = []
    for k, v in report.sources.items():
        lines.append(f"- {k}: `{v}`" if v is not None else f"- {k}: —")
    return lines


def markdown(report: GapReport, figures: Mapping[str, Path], out_dir: Path) -> str:
    """``report.md``: tables in cm and the figures (paths relative to ``out_dir``)."""
    cfg = report.config
    t = report.table
    L: list[str] = ["# Sim-to-real gap report", ""]
    L += _md_sources(report)
    L += [
        f"- episodes compared: {report.n_pairs}; not compared: {len(report.excluded)}",
        f"- resampling spacing: {1000 * cfg.spacing_m:g} mm; z threshold: {100 * cfg.contact_z_m:g} cm "
        f"(reaching above, contact at or below); confidence: {100 * cfg.confidence:g} %",
        "",
        "## Table I — sim target path vs real measured path",
        "",
        markdown_table(["Metric", "Reaching", "Contact", "Full"], table_rows(t)),
        "",
        f"_{caption(report)}._",
        "",
        "Other directions of the deviation (cm): "
        + "; ".join(
            f"{name}: " + ", ".join(f"{p.value} {cell(row.phase(p), t.n_episodes)}" for p in PHASES)
            for name, row in (
                ("sim → real", t.deviation_ref_to_measured),
                ("symmetric mean", t.deviation_symmetric),
            )
        )
        + f". Largest single-point deviation per episode: {cell(t.max_deviation)} cm.",
        "",
    ]
    if report.notes:
        L += ["Notes:", ""] + [f"- {n}" for n in report.notes] + [""]
    if report.decomposition is not None:
        d = report.decomposition
        L += [
            "## Decomposition: controller tracking error vs total gap",
            "",
            f"The same {d.n_paired} experts replayed on `sim` with the full executor (tracking error "
            "alone) and on the real side (total gap); difference paired per episode.",
            "",
            markdown_table(DECOMPOSITION_HEADER, decomposition_rows(report)),
            "",
        ]
    if "overlays" in figures:
        L += [
            "## Paths",
            "",
            f"![sim vs real paths]({figures['overlays'].relative_to(out_dir).as_posix()})",
            "",
        ]
    if "distributions" in figures:
        L += [
            "## Distributions per phase",
            "",
            f"![distributions]({figures['distributions'].relative_to(out_dir).as_posix()})",
            "",
        ]
    L += ["## Where the gap appears", ""]
    if "deviation_progress" in figures:
        L += [
            f"![deviation vs progress]({figures['deviation_progress'].relative_to(out_dir).as_posix()})",
            "",
        ]
    pc = report.per_chunk
    if pc.positions:
        header = ["Chunk", *(str(int(c)) for c in pc.positions)]
        rows = [["real replay (cm)", *(cell(ci) for ci in pc.total)]]
        if pc.baseline is not None:
            rows.append(["sim replay (cm)", *(cell(ci) for ci in pc.baseline)])
        L += [markdown_table(header, rows), ""]
    if report.objects is not None:
        o = report.objects
        L += [
            "## Object-level gap: pushed cube final position, real − sim",
            "",
            markdown_table(
                [
                    "N",
                    "xy error (cm)",
                    "3-D error (cm)",
                    "Δx (cm)",
                    "Δy (cm)",
                    "along push (cm, < 0: short)",
                    "push displacement error xy (cm)",
                    "push displacement along push (cm)",
                ],
                [
                    [
                        str(o.n),
                        cell(o.error_xy),
                        cell(o.error_3d),
                        cell(o.delta_x),
                        cell(o.delta_y),
                        cell(o.along_push),
                        cell(o.displacement_error_xy) if o.displacement_error_xy.n else "—",
                        cell(o.displacement_along_push) if o.displacement_along_push.n else "—",
                    ]
                ],
            ),
            "",
            "Final position: where the cube ended, real − sim (includes where calibration placed it). "
            "Push displacement: (real end − real start) − (sim end − sim start), the push alone.",
            "",
        ]
        if "object_gap" in figures:
            L += [f"![object gap]({figures['object_gap'].relative_to(out_dir).as_posix()})", ""]
    if report.per_task:
        L += ["## Per task", "", markdown_table(TASK_HEADER, task_rows(report)), ""]
    if report.placement is not None:
        p = report.placement

        def r(v: float | None) -> str:
            return "—" if v is None else f"{v:+.2f}"

        L += [
            "## Calibration placement error next to the gap",
            "",
            markdown_table(
                [
                    "N",
                    "placement error (cm)",
                    "r with deviation (full)",
                    "r with Fréchet (full)",
                    "r with cube xy error",
                ],
                [
                    [
                        str(p.n),
                        cell(p.placement_error),
                        r(p.r_with_deviation_full),
                        r(p.r_with_frechet_full),
                        r(p.r_with_object_error_xy),
                    ]
                ],
            ),
            "",
        ]
        if "placement" in figures:
            L += [f"![placement]({figures['placement'].relative_to(out_dir).as_posix()})", ""]
    if report.excluded:
        outcome = {True: "success", False: "failure", None: "unknown"}
        excluded = [
            [
                "—" if x.episode_id is None else str(x.episode_id),
                x.task or "—",
                outcome[x.success],
                x.reason,
            ]
            for x in report.excluded
        ]
        header = ["Episode", "Task", "Outcome", "Reason"]
        L += ["## Excluded episodes", "", markdown_table(header, excluded), ""]
    L += [
        "## Definitions",
        "",
        "- Sim target path: the start pose and the `chunk2traj` targets of the expert (open-loop chaining); "
        "real path: the measured TCP positions of the replay. Positions only.",
        f"- Both paths are resampled by arc length every {1000 * cfg.spacing_m:g} mm before the metrics, so "
        "they do not depend on the sampling rates (64 targets vs >= 100 Hz).",
        "- Fréchet: discrete Fréchet distance (Eiter & Mannila) between the resampled phase curves (each path "
        "split by its own z).",
        "- Average deviation: mean distance from each resampled real point of the phase to the nearest segment "
        "of the whole sim target path (the paper's direction); per chunk / progress: by the nearest segment.",
        "- Mean ± half-width of the t-interval over episodes; success rate with a Wilson interval over "
        "the labelled episodes (an aborted replay has no label: it is listed, not counted).",
        "",
    ]
    return "\n".join(L)


def write_report(report: GapReport, out_dir: Path | str) -> ReportFiles:
    """Write the report files into ``out_dir`` (created). The command writes into an empty
    temporary folder (:func:`s2r_cli.gap.engine.gap_report`), so no file of an older report
    is left beside these."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RequestError(f"{{out}} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fig_dir = out / "figures"
        written: dict[str, Path] = {}
        if report.config.figures:
            fig_dir.mkdir(exist_ok=True)
            for name, draw in figs.FIGURES.items():
                path = draw(report, fig_dir / f"{name}.png")
                if path is not None:
                    written[name] = path
        json_path = out / REPORT_JSON
        json_path.write_text(
            json.dumps(report_dict(report), indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        csv_path = out / "per_episode.csv"
        per_episode_frame(report).to_csv(csv_path, index=False)
        md_path = out / "report.md"
        md_path.write_text(markdown(report, written, out), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{out}: cannot write the report: {exc}") from None
    return ReportFiles(out, json_path, csv_path, md_path, written)
