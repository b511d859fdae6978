"""``s2r rank-agreement``: pairs of evaluation sessions (one policy on sim, the same on the lab)
-> :func:`s2r_cli.gap.ranking.ranking_agreement`, written as ``ranking.json`` and a scatter plot
``ranking.png`` of sim vs lab success.

A trial's outcome is its session entry's status (``success`` 1, ``failure`` 0) for every id the
evaluation requested; aborted and unfinished trials are left out (they are redone by
``s2r evaluate --resume``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from s2r_cli import __version__
from s2r_cli.errors import InputError, S2RError
from s2r_cli.gap.ranking import PolicyOutcomes, RankingAgreement, ranking_agreement

JSON_NAME = "ranking.json"
FIGURE_NAME = "ranking.png"
FORMAT = "s2r-ranking"


@dataclass(frozen=True)
class SessionPair:
    """``NAME=SIM_DIR:LAB_DIR`` of the command line."""

    name: str
    sim: Path
    real: Path


def parse_pair(text: str) -> SessionPair:
    """``NAME=SIM_DIR:LAB_DIR`` (``NAME=`` optional: the sim folder's name)."""
    name, eq, rest = text.partition("=")
    if not eq:
        name, rest = "", text
    sim, colon, real = rest.partition(":")
    if not colon or not sim or not real:
        raise InputError(
            f"--pair {text!r}: expected NAME=SIM_SESSION:LAB_SESSION (two evaluation folders)"
        )
    return SessionPair(name or Path(sim).name, Path(sim), Path(real))


def _outcomes(folder: Path) -> tuple[str, tuple[int, ...], str]:
    """``(policy, outcomes, backend)`` of one evaluation session."""
    from s2r_cli.evaluate.report import EVALUATION_FILE, EvaluationIndex
    from s2r_cli.storage.session import Session

    index = folder / EVALUATION_FILE
    if not index.is_file():
        raise InputError(
            f"{folder}: no {EVALUATION_FILE}; expected a folder written by s2r evaluate"
        )
    plan = EvaluationIndex.load(index)
    session = Session.open(folder)
    out = []
    for eid in plan.requested_ids:
        entry = session.entry(eid)
        if entry is not None and entry.status in ("success", "failure"):
            out.append(1 if entry.status == "success" else 0)
    return plan.policy, tuple(out), str(session.info.backend)


def load_pairs(pairs: Sequence[SessionPair]) -> list[PolicyOutcomes]:
    """The outcomes of each pair; :class:`InputError` when a pair's two sessions evaluate
    different policies, are not sim and lab (or fr3), or a name repeats."""
    seen: set[str] = set()
    out = []
    for pair in pairs:
        if pair.name in seen:
            raise InputError(f"--pair {pair.name}: the name is given twice")
        seen.add(pair.name)
        try:
            pol_s, sim, back_s = _outcomes(pair.sim)
            pol_r, real, back_r = _outcomes(pair.real)
        except S2RError as exc:
            raise InputError(f"--pair {pair.name}: {exc}") from None
        if pol_s != pol_r:
            raise InputError(
                f"--pair {pair.name}: {pair.sim} evaluates {pol_s!r}, {pair.real} {pol_r!r}; "
                "a pair is one policy in two worlds"
            )
        if back_s != "sim" or back_r == "sim":
            raise InputError(
                f"--pair {pair.name}: expected a sim session then a lab/fr3 one, got "
                f"{back_s} ({pair.sim}) and {back_r} ({pair.real})"
            )
        out.append(PolicyOutcomes(pair.name, sim, real))
    return out


def rank_agreement_report(
    pairs: Sequence[SessionPair], out: Path, *, n_boot: int = 2000, seed: int = 0
) -> RankingAgreement:
    """Load, compute, write ``out/ranking.json`` and ``out/ranking.png``."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: output exists and is not empty; choose another --out")
    result = ranking_agreement(load_pairs(pairs), n_boot=n_boot, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    (out / JSON_NAME).write_text(json.dumps(to_json(result, pairs), indent=1) + "\n")
    scatter(result, out / FIGURE_NAME)
    return result


def _finite(x: float) -> float | None:
    return x if x == x else None  # NaN -> null


def to_json(result: RankingAgreement, pairs: Sequence[SessionPair]) -> dict[str, Any]:
    folders = {p.name: (str(p.sim), str(p.real)) for p in pairs}
    return {
        "format": FORMAT,
        "format_version": 1,
        "s2r_version": __version__,
        "n_boot": result.n_boot,
        "seed": result.seed,
        "confidence": result.confidence,
        "pearson": {k: _finite(v) for k, v in asdict(result.pearson).items()},
        "mmrv": {k: _finite(v) for k, v in asdict(result.mmrv).items()},
        "policies": [
            {
                "name": p.name,
                "sim": {"successes": sum(p.sim), "trials": len(p.sim), "rate": p.sim_rate},
                "real": {"successes": sum(p.real), "trials": len(p.real), "rate": p.real_rate},
                "sessions": folders.get(p.name),
            }
            for p in result.policies
        ],
    }


def scatter(result: RankingAgreement, path: Path) -> Path:
    """Sim vs lab success rate per policy, the diagonal, r and MMRV in the title. Policies at
    the same point share one marker and one label (their names, one per line)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 5.0))
    ax = fig.subplots()
    ax.plot([0, 100], [0, 100], color="#999999", linewidth=1, linestyle="--")
    points: dict[tuple[float, float], list[str]] = {}
    for p in result.policies:
        points.setdefault((100 * p.sim_rate, 100 * p.real_rate), []).append(p.name)
    for (x, y), names in points.items():
        ax.scatter([x], [y], s=40)
        right = x > 60.0  # labels of points on the right go to their left, inside the axes
        ax.annotate(
            "\n".join(names),
            (x, y),
            textcoords="offset points",
            xytext=(-6, -4) if right else (6, 4),
            ha="right" if right else "left",
            va="top" if right else "bottom",
            fontsize=8,
        )
    ax.set_xlim(-5, 105)
    ax.set_ylim(-5, 105)
    ax.set_xlabel("sim success (%)")
    ax.set_ylabel("lab success (%)")
    r, m = result.pearson, result.mmrv
    ax.set_title(
        f"Pearson r {r.value:.3f} [{r.lo:.3f}, {r.hi:.3f}]  MMRV {m.value:.3f} "
        f"[{m.lo:.3f}, {m.hi:.3f}]",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
