"""PNG figures of a gap-report (matplotlib Agg through ``Figure.savefig``; no pyplot, so no
global backend or figure state is touched and nothing needs a display).

Each function draws one figure from a :class:`GapReport` and returns the file it wrote, or
``None`` when the report has nothing to draw (no baseline, no object poses, ...).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from s2r_cli.gap.report import BinnedDeviation, GapReport, OverlayPath
from s2r_cli.metrics import PHASES, MeanCI

CM = 100.0
DPI = 100
C_SIM, C_REAL, C_BASE = "#1f77b4", "#d62728", "#2ca02c"


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _side_axis(o: OverlayPath, z_threshold_m: float) -> int:
    """The horizontal axis of the side view: the one along which the sim path extends most near
    the table (the push), so that the contact phase is seen edge-on."""
    low = o.sim_xyz[o.sim_xyz[:, 2] <= z_threshold_m + 0.05]
    pts = low if len(low) >= 2 else o.sim_xyz
    ext = np.ptp(pts[:, :2], axis=0)
    return 1 if ext[1] >= ext[0] else 0


def overlays(report: GapReport, path: Path) -> Path | None:
    """Top-down (x-y) and side (y-z or x-z) views of sim vs real paths for a few episodes."""
    eps = report.overlays
    if not eps:
        return None
    fig = Figure(figsize=(9.0, 3.0 * len(eps)))
    axes = fig.subplots(len(eps), 2, squeeze=False)
    fig.subplots_adjust(
        left=0.08,
        right=0.98,
        top=1 - 0.25 / len(eps),
        bottom=0.45 / (len(eps) + 1),
        hspace=0.45,
        wspace=0.25,
    )
    thr = report.config.contact_z_m * CM
    names = "xyz"
    for row, o in zip(axes, eps, strict=True):
        top, side = row
        h = _side_axis(o, report.config.contact_z_m)
        for ax, (i, j) in ((top, (0, 1)), (side, (h, 2))):
            ax.plot(
                o.sim_xyz[:, i] * CM,
                o.sim_xyz[:, j] * CM,
                "-o",
                color=C_SIM,
                ms=2.5,
                lw=1.2,
                label="sim target",
            )
            ax.plot(
                o.real_xyz[:, i] * CM,
                o.real_xyz[:, j] * CM,
                "-",
                color=C_REAL,
                lw=1.0,
                label="real measured",
            )
            if o.baseline_xyz is not None:
                ax.plot(
                    o.baseline_xyz[:, i] * CM,
                    o.baseline_xyz[:, j] * CM,
                    "--",
                    color=C_BASE,
                    lw=1.0,
                    label="sim replay",
                )
            ax.set_xlabel(f"{names[i]} (cm)")
            ax.set_ylabel(f"{names[j]} (cm)")
            ax.grid(alpha=0.3)
        top.set_aspect("equal", adjustable="datalim")
        side.axhline(thr, color="grey", lw=0.8, ls=":", label=f"z threshold {thr:g} cm")
        top.set_title(f"episode {o.episode_id} ({o.task}) — top-down", fontsize=9)
        side.set_title(f"episode {o.episode_id} — side", fontsize=9)
    axes[0][1].legend(fontsize=7, loc="best")
    return _save(fig, path)


def _box(
    ax: Axes, groups: Sequence[Sequence[float]], labels: Sequence[str], colors: Sequence[str]
) -> None:
    pos = np.arange(len(groups), dtype=float)
    data = [np.asarray(g, dtype=float) * CM for g in groups]
    nonempty = [i for i, d in enumerate(data) if d.size]
    if nonempty:
        bp = ax.boxplot(
            [data[i] for i in nonempty],
            positions=pos[nonempty],
            widths=0.6,
            showfliers=False,
            patch_artist=True,
        )
        for patch, i in zip(bp["boxes"], nonempty, strict=True):
            patch.set_facecolor(colors[i])
            patch.set_alpha(0.35)
    rng = np.random.default_rng(0)
    for i, d in enumerate(data):
        if d.size:
            ax.plot(
                pos[i] + rng.uniform(-0.18, 0.18, d.size), d, ".", color=colors[i], ms=3, alpha=0.6
            )
        else:
            ax.text(
                pos[i],
                0.5,
                "no samples",
                transform=ax.get_xaxis_transform(),
                ha="center",
                fontsize=7,
                rotation=90,
            )
    ax.set_xticks(pos, labels, fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def distributions(report: GapReport, path: Path) -> Path | None:
    """Per-episode Fréchet and deviation per phase (real replay, and sim replay if given)."""
    eps = report.episodes
    if not eps:
        return None
    has_base = any(e.baseline is not None for e in eps)
    fig = Figure(figsize=(10.0, 4.0))
    axes = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.86, bottom=0.16, wspace=0.2)
    for ax, attr, title in (
        (axes[0], "frechet_m", "Fréchet distance (cm)"),
        (axes[1], "dev_measured_to_ref_m", "Average path deviation (cm)"),
    ):
        groups, labels, colors = [], [], []
        for p in PHASES:
            groups.append([v for e in eps if (v := getattr(e.total.phase(p), attr)) is not None])
            labels.append(f"{p.value}\nreal" if has_base else p.value)
            colors.append(C_REAL)
            if has_base:
                groups.append(
                    [
                        v
                        for e in eps
                        if e.baseline is not None
                        and (v := getattr(e.baseline.phase(p), attr)) is not None
                    ]
                )
                labels.append(f"{p.value}\nsim")
                colors.append(C_BASE)
        _box(ax, groups, labels, colors)
        ax.set_title(title, fontsize=10)
    fig.suptitle(f"Distributions over {len(eps)} episodes", fontsize=10)
    return _save(fig, path)


def _band(ax: Axes, x: np.ndarray, cis: Sequence[MeanCI], color: str, label: str) -> None:
    m = np.array([np.nan if c.mean is None else c.mean * CM for c in cis])
    lo = np.array([np.nan if c.low is None else c.low * CM for c in cis])
    hi = np.array([np.nan if c.high is None else c.high * CM for c in cis])
    ax.plot(x, m, "-o", color=color, ms=3, label=label)
    ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)


def _bars(ax: Axes, b: BinnedDeviation) -> None:
    x = np.asarray(b.positions)
    series = [(b.total, C_REAL, "real replay")]
    if b.baseline is not None:
        series.append((b.baseline, C_BASE, "sim replay"))
    w = 0.8 / len(series)
    for k, (cis, color, label) in enumerate(series):
        m = np.array([0.0 if c.mean is None else c.mean * CM for c in cis])
        err = np.array([0.0 if c.half_width is None else c.half_width * CM for c in cis])
        ax.bar(
            x + (k - (len(series) - 1) / 2) * w,
            m,
            w,
            yerr=err,
            color=color,
            alpha=0.6,
            label=label,
            capsize=2,
        )
    ax.set_xticks(x, [str(int(v)) for v in x])


def deviation_progress(report: GapReport, path: Path) -> Path | None:
    """Where the gap appears: deviation against normalised progress along the sim path, and per chunk."""
    if not report.episodes:
        return None
    fig = Figure(figsize=(10.0, 4.0))
    ax1, ax2 = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.9, bottom=0.13, wspace=0.22)
    pp = report.per_progress
    x = np.asarray(pp.positions)
    _band(ax1, x, pp.total, C_REAL, "real replay")
    if pp.baseline is not None:
        _band(ax1, x, pp.baseline, C_BASE, "sim replay (tracking only)")
    ax1.set_xlabel("normalised progress along the sim target path")
    ax1.set_ylabel("mean deviation (cm)")
    ax1.set_xlim(0, 1)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax1.set_title(
        f"Deviation vs progress (mean ± {100 * report.config.confidence:.0f}% CI)", fontsize=10
    )
    if report.per_chunk.positions:
        _bars(ax2, report.per_chunk)
    ax2.set_xlabel("chunk")
    ax2.set_ylabel("mean deviation (cm)")
    ax2.grid(axis="y", alpha=0.3)
    ax2.set_title("Deviation per chunk", fontsize=10)
    return _save(fig, path)


def object_gap(report: GapReport, path: Path) -> Path | None:
    """Final position of the pushed cube, real - sim, per episode and task."""
    eps = [e for e in report.episodes if e.object is not None]
    if not eps:
        return None
    fig = Figure(figsize=(5.5, 4.5))
    ax = fig.subplots()
    fig.subplots_adjust(left=0.14, right=0.97, top=0.92, bottom=0.12)
    for task in sorted({e.task for e in eps}):
        d = (
            np.array([e.object.delta_m[:2] for e in eps if e.task == task and e.object is not None])
            * CM
        )
        ax.plot(d[:, 0], d[:, 1], "o", ms=4, alpha=0.7, label=task)
    ax.axhline(0, color="grey", lw=0.8)
    ax.axvline(0, color="grey", lw=0.8)
    ax.set_xlabel("Δx real − sim (cm)")
    ax.set_ylabel("Δy real − sim (cm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Pushed cube final position, real − sim", fontsize=10)
    return _save(fig, path)


def placement(report: GapReport, path: Path) -> Path | None:
    """Calibration placement error against the path deviation and the cube's final error."""
    eps = [e for e in report.episodes if e.placement_error_m is not None]
    if not eps:
        return None
    fig = Figure(figsize=(10.0, 4.0))
    ax1, ax2 = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.88, bottom=0.13, wspace=0.22)
    pe = np.array([e.placement_error_m for e in eps], dtype=float) * CM
    dev = (
        np.array([np.nan if (v := e.total.full.dev_measured_to_ref_m) is None else v for e in eps])
        * CM
    )
    ax1.plot(pe, dev, "o", color=C_REAL, ms=4, alpha=0.7)
    ax1.set_xlabel("placement error (cm)")
    ax1.set_ylabel("average path deviation, full (cm)")
    ax1.grid(alpha=0.3)
    obj = np.array([np.nan if e.object is None else e.object.error_xy_m for e in eps]) * CM
    ax2.plot(pe, obj, "o", color=C_SIM, ms=4, alpha=0.7)
    ax2.set_xlabel("placement error (cm)")
    ax2.set_ylabel("cube final xy error (cm)")
    ax2.grid(alpha=0.3)
    if np.all(np.isnan(obj)):
        ax2.text(0.5, 0.5, "no object poses", transform=ax2.transAxes, ha="center")
    fig.suptitle("Calibration placement error next to the gap", fontsize=10)
    return _save(fig, path)


#: name -> drawing function, in the order of the Markdown report
FIGURES = {
    "overlays": overlays,
    "distributions": distributions,
    "deviation_progress": deviation_progress,
    "object_gap": object_gap,
    "placement": placement,
}
