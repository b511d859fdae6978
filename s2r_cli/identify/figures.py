"""The figures of ``s2r identify`` (matplotlib's Agg canvas through ``Figure``; no pyplot)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from s2r_cli.identify.engine import IdentifyResult


def _save(fig: Figure, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def plot_objective(result: IdentifyResult, path: Path) -> None:
    """Every trial's objective (fit set) and the best so far; the start as a line."""
    trials = result.trials
    n = np.array([t.number for t in trials])
    y = np.array([t.objective_m for t in trials]) * 100
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    ax.scatter(n, y, s=10, color="0.55", label="trial")
    ax.plot(n, np.minimum.accumulate(y), color="C0", label="best so far")
    start = float(np.mean([e.total_m for e in result.fit_before])) * 100
    ax.axhline(start, color="C3", ls="--", label="start physics")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective on fit episodes (cm)")
    ax.set_ylim(0, max(np.percentile(y, 95), start) * 1.15)
    ax.legend(frameon=False)
    ax.set_title("CMA-ES study")
    _save(fig, path)


def plot_cube_paths(result: IdentifyResult, path: Path) -> None:
    """Per held-out episode: the pushed cube's xy path measured, simulated with the starting
    physics and with the identified physics."""
    held = result.held_out
    n = max(len(held), 1)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(3.0 * cols, 3.2 * rows), layout="constrained")
    for k, e in enumerate(held):
        ax = fig.add_subplot(rows, cols, k + 1)
        i = e.episode.pushed
        real = e.episode.object_poses[:, i, :2] * 100
        for xy, color, label in (
            (real, "k", "measured"),
            (e.before_poses[:, i, :2] * 100, "C3", "start"),
            (e.after_poses[:, i, :2] * 100, "C0", "identified"),
        ):
            ax.plot(xy[:, 1], xy[:, 0], color=color, label=label, lw=1.5)
            ax.plot(xy[-1, 1], xy[-1, 0], "o", color=color, ms=4)
        ax.set_title(f"episode {e.episode.episode_id}\n{e.episode.task}", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=7, frameon=False)
        if k % cols == 0:
            ax.set_ylabel("x (cm)", fontsize=8)
        ax.set_xlabel("y (cm)", fontsize=8)
    if not held:
        fig.add_subplot().text(0.5, 0.5, "no held-out episode", ha="center")
    _save(fig, path)
