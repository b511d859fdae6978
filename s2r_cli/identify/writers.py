"""What ``s2r identify`` writes: the config overlay, ``identify.json``, ``report.md``, figures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from s2r_cli import __version__
from s2r_cli.identify.held_out import Comparison
from s2r_cli.storage.atomic import write_text_atomic
from s2r_cli.storage.jsonable import dumps

if TYPE_CHECKING:
    from s2r_cli.identify.engine import IdentifyResult

FIGURES = "figures"


def overlay(result: IdentifyResult) -> dict[str, Any]:
    """The fitted keys as a ``--config`` file: ``sim.physics`` only."""
    values = {k: float(f"{getattr(result.identified, k):.6g}") for k in result.space.keys}
    return {"sim": {"physics": values}}


def _spread(result: IdentifyResult) -> dict[str, dict[str, float]]:
    out = {}
    for key in result.space.keys:
        v = np.array([t.values[key] for t in result.top])
        out[key] = {
            "start": getattr(result.start, key),
            "estimate": result.best.values[key],
            "top_mean": float(v.mean()),
            "top_std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "top_min": float(v.min()),
            "top_max": float(v.max()),
        }
    return out


def write_outputs(result: IdentifyResult) -> None:
    out = result.out
    text = yaml.safe_dump(overlay(result), sort_keys=False)
    write_text_atomic(
        out / "identified.yaml",
        "# sim.physics identified by s2r identify; use with --config this file\n" + text,
    )
    comp = result.comparison.all
    doc = {
        "format": "s2r-identify",
        "format_version": 1,
        "s2r_version": __version__,
        "parameters": _spread(result),
        "top_trials": len(result.top),
        "best_trial": result.best.number,
        "objective_m": {
            "start_fit": float(np.mean([e.total_m for e in result.fit_before])),
            "best_fit": result.best.objective_m,
        },
        "held_out": {k: (None if c is None else c.__dict__) for k, c in comp.items()},
        "held_out_stable": {
            k: (None if c is None else c.__dict__) for k, c in result.comparison.stable.items()
        },
        "chaotic_above_m": result.chaotic_above_m,
        "placement_spread_m": {str(k): v for k, v in sorted(result.spread_m.items())},
        "chaotic_episodes": list(result.chaotic_ids),
        "fit_episodes": list(result.fit_ids),
        "held_out_episodes": [
            {
                "episode_id": e.episode.episode_id,
                "task": e.episode.task,
                "before": e.before.__dict__,
                "after": e.after.__dict__,
            }
            for e in result.held_out
        ],
        "skipped": [s.__dict__ for s in result.skipped],
        "trials": len(result.trials),
        "wall_s": result.wall_s,
        "sim_s_per_episode": result.sim_s_per_episode,
        "trials_per_min": result.trials_per_min,
    }
    write_text_atomic(out / "identify.json", dumps(doc) + "\n")
    figures = out / FIGURES
    figures.mkdir(exist_ok=True)
    from s2r_cli.identify.figures import plot_cube_paths, plot_objective

    plot_objective(result, figures / "objective.png")
    plot_cube_paths(result, figures / "cube_paths.png")
    write_text_atomic(out / "report.md", report_markdown(result, comp, result.comparison.stable))


def _cm(m: float) -> str:
    return f"{m * 100:.2f}"


def _ci(c: Comparison, which: str) -> str:
    v, (lo, hi) = (c.before_m, c.before_ci_m) if which == "before" else (c.after_m, c.after_ci_m)
    return f"{_cm(v)} [{_cm(lo)}, {_cm(hi)}]"


def report_markdown(
    result: IdentifyResult,
    comp: dict[str, Comparison | None],
    stable: dict[str, Comparison | None],
) -> str:
    held_ids = {e.episode.episode_id for e in result.held_out}
    lines = [
        "# s2r identify",
        "",
        f"{len(result.trials)} trials (CMA-ES), {len(result.fit_ids)} fit episodes, "
        f"{len(result.held_out)} held-out; {result.wall_s:.0f} s, "
        f"{result.sim_s_per_episode * 1000:.0f} ms per simulated episode, "
        f"{result.trials_per_min:.1f} trials/min.",
        "",
        "## Held-out episodes (starting vs identified physics)",
        "",
        "Means over the held-out episodes in cm, paired bootstrap 95 % CIs; medians apart.",
        "",
        "| error | start | identified | identified / start | median, start | median, identified |",
        "|---|---|---|---|---|---|",
    ]
    names = {
        "final_m": "pushed cube final position",
        "frechet_m": "pushed cube path (Fréchet)",
        "total_m": "objective (final + Fréchet + other cube)",
    }
    rows = [(comp[k], n) for k, n in names.items()]
    rows.append((stable["final_m"], "pushed cube final position, stable episodes only"))
    for c, name in rows:
        if c is None:
            lines.append(f"| {name} | – | – | – | – | – |")
            continue
        lines.append(
            f"| {name} | {_ci(c, 'before')} | {_ci(c, 'after')} | "
            f"{c.ratio:.2f} [{c.ratio_ci[0]:.2f}, {c.ratio_ci[1]:.2f}] | "
            f"{_cm(c.before_median_m)} | {_cm(c.after_median_m)} |"
        )
    lines += [
        "",
        "## Parameters",
        "",
        f"Estimate = best trial ({result.best.number}); spread over the best {len(result.top)} trials.",
        "",
        "| parameter | start | estimate | best trials mean ± std |",
        "|---|---|---|---|",
    ]
    for key, s in _spread(result).items():
        lines.append(
            f"| `sim.physics.{key}` | {s['start']} | {s['estimate']:.4g} | "
            f"{s['top_mean']:.4g} ± {s['top_std']:.2g} |"
        )
    lines += [
        "",
        "## Figures",
        "",
        "![objective over trials](figures/objective.png)",
        "",
        "![held-out cube paths](figures/cube_paths.png)",
        "",
        "## Per held-out episode (cm)",
        "",
        f"Spread: how far the pushed cube's simulated end moves when its placement moves by "
        f"1 mm (start physics); above {_cm(result.chaotic_above_m or float('inf'))} cm an "
        "episode is chaotic and left out of the fit"
        + (
            f" (fit episodes left out: {list(sorted(set(result.chaotic_ids) - held_ids))})."
            if set(result.chaotic_ids) - held_ids
            else "."
        ),
        "",
        "| episode | task | spread | final, start | final, identified | Fréchet, start | Fréchet, identified |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in result.held_out:
        eid = e.episode.episode_id
        lines.append(
            f"| {eid} | {e.episode.task} | {_cm(result.spread_m.get(eid, float('nan')))} | "
            f"{_cm(e.before.final_m)} | {_cm(e.after.final_m)} | {_cm(e.before.frechet_m)} | "
            f"{_cm(e.after.frechet_m)} |"
        )
    if result.skipped:
        lines += ["", "## Left out", ""]
        lines += [f"- episode {s.episode_id}: {s.reason}" for s in result.skipped]
    lines += ["", f"Use it: `--config {Path(result.out) / 'identified.yaml'}`.", ""]
    return "\n".join(lines)
