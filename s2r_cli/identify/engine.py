"""``s2r identify``: fit the simulator's physics to a real session, checked on held-out episodes.

1. Load the session's episodes paired with their expert set (measured joints, gripper, cubes).
2. Split them into fit and held-out sets (seeded, per task).
3. Run the CMA-ES study on the fit set: every trial replays each fit episode's measured arm in
   PyBullet under candidate ``sim.physics`` and scores the cubes against the measured ones.
4. Replay the held-out episodes under the starting physics (the expert set's) and under the
   best trial's, and compare.
5. Write the config overlay, ``identify.json``, ``report.md`` and the figures.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2r_cli.config import Config, SimPhysicsConfig, load_config
from s2r_cli.errors import RequestError
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.geometry.arrays import F64
from s2r_cli.identify.episodes import MeasuredEpisode, SkippedEpisode, load_measured
from s2r_cli.identify.held_out import HeldOutComparison, compare_held_out
from s2r_cli.identify.objective import EpisodeError, episode_error
from s2r_cli.identify.params import ParameterSpace
from s2r_cli.identify.split import split_episodes
from s2r_cli.identify.study import Study, Trial
from s2r_cli.parallel import ParallelSpec
from s2r_cli.parallel.workers import Workers
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.storage.atomic import write_text_atomic
from s2r_cli.storage.out_dir import OutMode, claim_out

SETTINGS = "settings.json"
OVERLAY = "identified.yaml"
RESULT = "identify.json"


@dataclass(frozen=True)
class IdentifyRequest:
    """One identification study. The simulator is configured as the expert set was made,
    with ``config`` (a YAML overlay) and ``set_`` (``section.key=value`` items) on top: they
    set the starting ``sim.physics`` and the replay's sim settings. Field names are the
    ``s2r identify`` parameters' (errors name them: :class:`~s2r_cli.errors.RequestError`)."""

    experts: Path
    session: Path
    out: Path
    space: ParameterSpace
    generations: int = 12
    population: int | None = None  # None: CMA-ES's default, 4 + 3 ln(d)
    seed: int = 0
    held_out_fraction: float = 0.5
    #: episodes whose simulated outcome moves more than this (m) under a 1 mm placement
    #: change are left out of the fit (see :mod:`s2r_cli.identify.sensitivity`); None: none
    chaotic_above_m: float | None = 0.01
    parallel: ParallelSpec = field(default_factory=ParallelSpec)
    resume: bool = False
    overwrite: bool = False
    config: Path | None = None
    set_: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.chaotic_above_m is not None and not self.chaotic_above_m > 0:
            raise RequestError(
                f"{{chaotic_above_m}} {self.chaotic_above_m}: expected a distance > 0 (m)"
            )
        if self.generations < 1:
            raise RequestError(f"{{generations}} {self.generations}: expected a positive integer")
        if self.population is not None and self.population < 4:
            raise RequestError(
                f"{{population}} {self.population}: expected at least 4 (CMA-ES recombines "
                "the best half)"
            )


@dataclass(frozen=True)
class HeldOutEpisode:
    """One held-out episode replayed under the starting and the identified physics."""

    episode: MeasuredEpisode
    before: EpisodeError
    after: EpisodeError
    before_poses: F64
    after_poses: F64


@dataclass(frozen=True)
class IdentifyResult:
    out: Path
    space: ParameterSpace
    start: SimPhysicsConfig
    identified: SimPhysicsConfig
    best: Trial
    top: tuple[Trial, ...]
    trials: tuple[Trial, ...]
    fit_ids: tuple[int, ...]
    #: placement spread of every episode (m) and those left out of the fit for it
    spread_m: dict[int, float]
    chaotic_ids: tuple[int, ...]
    chaotic_above_m: float | None
    comparison: HeldOutComparison
    held_out: tuple[HeldOutEpisode, ...]
    fit_before: tuple[EpisodeError, ...]
    skipped: tuple[SkippedEpisode, ...]
    wall_s: float
    sim_s_per_episode: float
    trials_per_min: float


def _settings(req: IdentifyRequest, config: Config) -> dict[str, Any]:
    """What a resumed study must share with the one it continues."""
    start = config.sim.physics
    return {
        "experts": str(req.experts.resolve()),
        "session": str(req.session.resolve()),
        "parameters": [[p.key, p.low, p.high, p.log] for p in req.space.parameters],
        "generations": req.generations,
        "population": req.population,
        "seed": req.seed,
        "held_out_fraction": req.held_out_fraction,
        "chaotic_above_m": req.chaotic_above_m,
        "start": start.model_dump(mode="json"),
        "sim": config.sim.model_dump(mode="json"),
    }


def _prepare(req: IdentifyRequest, settings: dict[str, Any]) -> None:
    """The ``--out`` policy (:mod:`s2r_cli.storage.out_dir`); a resumed study must have been
    started with the same settings."""
    mode = claim_out(
        req.out, marker=SETTINGS, what="a study", resume=req.resume, overwrite=req.overwrite
    )
    if mode is OutMode.RESUME:
        path = req.out / SETTINGS
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            raise RequestError(
                f"{path}: not valid JSON; pass {{overwrite}} to start again"
            ) from None
        changed = sorted(k for k in settings if old.get(k) != settings[k])
        if changed:
            raise RequestError(
                f"{{out}} {req.out}: the study was started with other {', '.join(changed)}; "
                "resume with the same arguments, or choose another {out}"
            )
    write_text_atomic(req.out / SETTINGS, json.dumps(settings, indent=2) + "\n")


def _replay_held_out(
    config: Config,
    episodes: tuple[MeasuredEpisode, ...],
    start: SimPhysicsConfig,
    identified: SimPhysicsConfig,
    progress: ProgressFn,
) -> tuple[HeldOutEpisode, ...]:
    from s2r_cli.identify.replay import PhysicsReplayer

    replayer = PhysicsReplayer(config)
    out = []
    try:
        for n, ep in enumerate(episodes):
            before = replayer.simulate(ep, start)
            after = replayer.simulate(ep, identified)
            out.append(
                HeldOutEpisode(
                    ep, episode_error(ep, before), episode_error(ep, after), before, after
                )
            )
            progress(Progress("held-out episodes", n + 1, len(episodes)))
    finally:
        replayer.close()
    return tuple(out)


def identify(req: IdentifyRequest, progress: ProgressFn = no_progress) -> IdentifyResult:
    """Run (or resume) the study of ``req`` and write its outputs in ``req.out``."""
    from s2r_cli.identify.study import evaluate, init_args, init_worker, sensitivities
    from s2r_cli.identify.writers import write_outputs

    req.parallel.check()
    t0 = time.perf_counter()
    experts = load_expert_set(req.experts)
    config = experts.config
    if req.config is not None or req.set_:
        config = load_config(req.config, req.set_, base=config)
    start = config.sim.physics
    measured = load_measured(req.experts, req.session, progress=progress)
    fit_all, held_out = split_episodes(measured.episodes, req.held_out_fraction, req.seed)
    _prepare(req, _settings(req, config))
    with Workers(req.parallel, init_worker, init_args(config, measured.episodes)) as workers:
        progress(Progress("sensitivity", 0, None))
        spread = sensitivities(workers, measured.episodes, start)
        progress(Progress("sensitivity", len(spread), len(spread)))
        limit = req.chaotic_above_m
        chaotic = tuple(sorted(i for i, s in spread.items() if limit is not None and s > limit))
        fit = tuple(e for e in fit_all if e.episode_id not in chaotic)
        if not fit:
            raise RequestError(
                f"{{chaotic_above_m}} {limit}: every fit episode's outcome moves more than that "
                "under a 1 mm placement change ("
                + ", ".join(f"{spread[e.episode_id]:.3f} m" for e in fit_all)
                + "); raise it or record more episodes"
            )
        fit_before = evaluate(workers, fit, start)
        study = Study(
            req.out / "study", req.space, start, req.seed, req.generations, req.population
        )
        total = req.generations * study.population
        progress(Progress("trials", len(study.trials), total))
        n_before, t_study = len(study.trials), time.perf_counter()
        study.run(workers, fit, lambda _t: progress(Progress("trials", len(study.trials), total)))
    t_study = time.perf_counter() - t_study
    n_run = len(study.trials) - n_before
    best = study.best()
    identified = req.space.physics(start, best.values)
    held = _replay_held_out(config, held_out, start, identified, progress)
    trials = tuple(sorted(study.trials.values(), key=lambda t: t.number))
    sim_s = sum(t.sim_s for t in trials)
    n_sims = sum(len(t.errors) for t in trials)
    wall = time.perf_counter() - t0
    result = IdentifyResult(
        out=req.out,
        space=req.space,
        start=start,
        identified=identified,
        best=best,
        top=tuple(study.top()),
        trials=trials,
        fit_ids=tuple(e.episode_id for e in fit),
        spread_m=spread,
        chaotic_ids=chaotic,
        chaotic_above_m=limit,
        comparison=compare_held_out(
            [(e.episode.episode_id, e.before, e.after) for e in held], chaotic, req.seed
        ),
        held_out=held,
        fit_before=fit_before,
        skipped=measured.skipped,
        wall_s=wall,
        sim_s_per_episode=sim_s / max(n_sims, 1),
        trials_per_min=n_run / t_study * 60.0 if n_run else 0.0,
    )
    write_outputs(result)
    return result
