"""``s2r rank-agreement``: pairs of evaluation sessions (one policy on sim, the same on the lab)
-> :func:`s2r_cli.evaluate.ranking.ranking_agreement`, written as ``ranking.json`` and a scatter
plot ``ranking.png`` of sim vs lab success.

A trial's outcome is its label (``success`` 1, ``failure`` 0) for every id the evaluation
requested, where the read side's rule counts it (:mod:`s2r_cli.recorded`): aborted and
unfinished trials, and trials recorded when the lab lost real time, are left out with the
rule's reason (an aborted one is redone by ``s2r evaluate --resume``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from s2r_cli import __version__
from s2r_cli.errors import RequestError, S2RError
from s2r_cli.evaluate.ranking import PolicyOutcomes, RankingAgreement, ranking_agreement
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.storage.out_dir import atomic_dir, claim_out

JSON_NAME = "ranking.json"
FIGURE_NAME = "ranking.png"
FORMAT = "s2r-ranking"


@dataclass(frozen=True)
class SessionPair:
    """``NAME=SIM_DIR:LAB_DIR`` of the command line."""

    name: str
    sim: Path
    real: Path


@dataclass(frozen=True)
class LeftOut:
    """A trial of ``session`` (a pair's folder) that does not count, and the rule's reason."""

    pair: str
    session: Path
    episode_id: int
    reason: str


@dataclass(frozen=True)
class RankAgreementRequest:
    """``pair``: one policy's evaluation on sim and on the lab per item (>= 2); ``out``: the
    folder of ``ranking.json`` and ``ranking.png`` (refused if it holds anything unless
    ``overwrite``, and then only a ranking); ``n_boot`` bootstrap resamples, seeded by
    ``seed``. Field names are the ``s2r rank-agreement`` parameters' (errors name them)."""

    pair: tuple[SessionPair, ...]
    out: Path
    n_boot: int = 2000
    seed: int = 0
    overwrite: bool = False
    #: of the bootstrap intervals (``metrics.confidence``)
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if self.n_boot < 1:
            raise RequestError(f"{{n_boot}} {self.n_boot}: expected at least 1")


@dataclass(frozen=True)
class RankAgreementResult:
    agreement: RankingAgreement
    left_out: tuple[LeftOut, ...]
    json: Path
    figure: Path


def parse_pair(text: str) -> SessionPair:
    """``NAME=SIM_DIR:LAB_DIR`` (``NAME=`` optional: the sim folder's name)."""
    name, eq, rest = text.partition("=")
    if not eq:
        name, rest = "", text
    sim, colon, real = rest.partition(":")
    if not colon or not sim or not real:
        raise RequestError(
            f"{{pair}} {text!r}: expected NAME=SIM_SESSION:LAB_SESSION (two evaluation folders)"
        )
    return SessionPair(name or Path(sim).name, Path(sim), Path(real))


def _outcomes(folder: Path) -> tuple[str, tuple[int, ...], str, list[tuple[int, str]]]:
    """``(policy, outcomes, backend, left out)`` of one evaluation session."""
    from s2r_cli.evaluate.report import EVALUATION_FILE, EvaluationIndex
    from s2r_cli.recorded.reader import read_session
    from s2r_cli.recorded.rule import EpisodeRule

    index = folder / EVALUATION_FILE
    if not index.is_file():
        raise RequestError(
            f"{folder}: no {EVALUATION_FILE}; expected a folder written by s2r evaluate"
        )
    plan = EvaluationIndex.load(index)
    session = read_session(folder, "pair", paired=False, bags=False)
    rule = EpisodeRule.of_session(session, needs_bag=False)
    out, left_out = [], []
    for eid in plan.requested_ids:
        entry = session.entry(eid)
        if entry is None:
            continue  # not run yet (s2r evaluate --resume runs it)
        problem = rule.entry_problem(entry)
        if problem is not None:
            left_out.append((eid, problem))
            continue
        out.append(1 if entry.status == "success" else 0)
    return plan.policy, tuple(out), str(session.info.backend), left_out


def load_pairs(
    pairs: Sequence[SessionPair], progress: ProgressFn = no_progress
) -> tuple[list[PolicyOutcomes], list[LeftOut]]:
    """The outcomes of each pair and the trials left out; :class:`RequestError` when a pair's
    two sessions evaluate different policies, are not sim and lab (or fr3), or a name
    repeats."""
    seen: set[str] = set()
    out, left_out = [], []
    for n, pair in enumerate(pairs):
        progress(Progress("reading sessions", n, len(pairs), pair.name))
        if pair.name in seen:
            raise RequestError(f"{{pair}} {pair.name}: the name is given twice")
        seen.add(pair.name)
        try:
            pol_s, sim, back_s, left_s = _outcomes(pair.sim)
            pol_r, real, back_r, left_r = _outcomes(pair.real)
        except S2RError as exc:
            raise RequestError(f"{{pair}} {pair.name}: {exc.template}") from None
        if pol_s != pol_r:
            raise RequestError(
                f"{{pair}} {pair.name}: {pair.sim} evaluates {pol_s!r}, {pair.real} {pol_r!r}; "
                "a pair is one policy in two worlds"
            )
        if back_s != "sim" or back_r == "sim":
            raise RequestError(
                f"{{pair}} {pair.name}: expected a sim session then a lab/fr3 one, got "
                f"{back_s} ({pair.sim}) and {back_r} ({pair.real})"
            )
        out.append(PolicyOutcomes(pair.name, sim, real))
        left_out += [LeftOut(pair.name, pair.sim, i, why) for i, why in left_s]
        left_out += [LeftOut(pair.name, pair.real, i, why) for i, why in left_r]
    progress(Progress("reading sessions", len(pairs), len(pairs)))
    return out, left_out


def rank_agreement(
    request: RankAgreementRequest, progress: ProgressFn = no_progress
) -> RankAgreementResult:
    """Load, compute, write ``ranking.json`` and ``ranking.png`` into ``request.out``
    (swapped in whole when written)."""
    out = Path(request.out)
    claim_out(
        out,
        marker=JSON_NAME,
        what="a ranking",
        overwrite=request.overwrite,
        resumable=False,
        clear=False,
        create=False,
    )
    outcomes, left_out = load_pairs(request.pair, progress)
    result = ranking_agreement(
        outcomes, n_boot=request.n_boot, seed=request.seed, confidence=request.confidence
    )
    with atomic_dir(out) as tmp:
        doc = to_json(result, request.pair, left_out)
        (tmp / JSON_NAME).write_text(json.dumps(doc, indent=1) + "\n")
        scatter(result, tmp / FIGURE_NAME)
    return RankAgreementResult(result, tuple(left_out), out / JSON_NAME, out / FIGURE_NAME)


def _finite(x: float) -> float | None:
    return x if x == x else None  # NaN -> null


def to_json(
    result: RankingAgreement, pairs: Sequence[SessionPair], left_out: Sequence[LeftOut] = ()
) -> dict[str, Any]:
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
        "left_out": [
            {
                "policy": x.pair,
                "session": str(x.session),
                "episode_id": x.episode_id,
                "reason": x.reason,
            }
            for x in left_out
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
