"""The identification study: seeded CMA-ES (the ``cmaes`` package, as optuna's CMA-ES sampler
uses) over the unit cube of a :class:`~s2r_cli.identify.params.ParameterSpace`.

A generation's candidates are simulated in parallel through :mod:`s2r_cli.parallel`; their
results are told to the optimiser in trial order, so the study does not depend on the number
of workers. The study lives in a folder:

* ``state.pkl``: the optimiser at the start of the current generation, written atomically
  before the generation is asked. ``cmaes`` does not pickle its random stream, so every
  generation reseeds it from ``(seed, generation)``;
* ``trials.jsonl``: one line per finished trial (appended as each finishes).

An interrupted study resumes from ``state.pkl``: it asks the same candidates again (same random
state) and takes the trials already in ``trials.jsonl`` instead of simulating them anew, so a
resumed study ends where an uninterrupted one would.
"""

from __future__ import annotations

import json
import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from cmaes import CMA

from s2r_cli.config import Config, SimPhysicsConfig
from s2r_cli.errors import InputError
from s2r_cli.identify.episodes import MeasuredEpisode
from s2r_cli.identify.objective import EpisodeError, objective_m
from s2r_cli.identify.params import ParameterSpace
from s2r_cli.parallel.workers import Workers

STATE = "state.pkl"
TRIALS = "trials.jsonl"
#: CMA-ES step size in the unit cube (a third of each parameter's range)
SIGMA0 = 0.3


@dataclass(frozen=True)
class Trial:
    number: int
    generation: int
    u: tuple[float, ...]
    values: dict[str, float]
    objective_m: float
    errors: tuple[EpisodeError, ...]
    sim_s: float  # worker seconds spent simulating


# -- worker side --------------------------------------------------------------------------------

_REPLAYER: Any = None
_EPISODES: dict[int, MeasuredEpisode] = {}


def init_worker(config_json: str, episodes: tuple[MeasuredEpisode, ...]) -> None:
    global _REPLAYER, _EPISODES
    from s2r_cli.identify.replay import PhysicsReplayer

    _REPLAYER = PhysicsReplayer(Config.model_validate_json(config_json))
    _EPISODES = {e.episode_id: e for e in episodes}


def _simulate(
    item: tuple[int, str, tuple[int, ...]],
) -> tuple[int, tuple[EpisodeError, ...], float]:
    from s2r_cli.identify.objective import episode_error

    number, physics_json, ids = item
    phys = SimPhysicsConfig.model_validate_json(physics_json)
    t0 = time.perf_counter()
    errors = tuple(episode_error(_EPISODES[i], _REPLAYER.simulate(_EPISODES[i], phys)) for i in ids)
    return number, errors, time.perf_counter() - t0


def _sensitivity(item: tuple[int, str]) -> tuple[int, float]:
    from s2r_cli.identify.sensitivity import placement_spread_m

    episode_id, physics_json = item
    phys = SimPhysicsConfig.model_validate_json(physics_json)
    return episode_id, placement_spread_m(_REPLAYER, _EPISODES[episode_id], phys)


def init_args(
    config: Config, episodes: Sequence[MeasuredEpisode]
) -> tuple[str, tuple[MeasuredEpisode, ...]]:
    """What every worker of a study is started with (:func:`init_worker`): the config and every
    episode the study's items name."""
    return config.model_dump_json(), tuple(episodes)


def sensitivities(
    workers: Workers, episodes: Sequence[MeasuredEpisode], phys: SimPhysicsConfig
) -> dict[int, float]:
    """:func:`~s2r_cli.identify.sensitivity.placement_spread_m` of every episode (m)."""
    items = [(e.episode_id, phys.model_dump_json()) for e in episodes]
    return dict(workers.map_unordered(_sensitivity, items))


def evaluate(
    workers: Workers, episodes: Sequence[MeasuredEpisode], phys: SimPhysicsConfig
) -> tuple[EpisodeError, ...]:
    """Every episode simulated under ``phys``, scored."""
    item = (0, phys.model_dump_json(), tuple(e.episode_id for e in episodes))
    ((_, errors, _),) = workers.map_unordered(_simulate, [item])
    return errors


# -- the study ----------------------------------------------------------------------------------


def _read_trials(path: Path) -> dict[int, Trial]:
    trials: dict[int, Trial] = {}
    if not path.is_file():
        return trials
    lines = path.read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines):
        try:
            d = json.loads(line)
            d["errors"] = tuple(EpisodeError(**e) for e in d["errors"])
            d["u"] = tuple(d["u"])
            trial = Trial(**d)
        except (ValueError, TypeError, KeyError):
            if n == len(lines) - 1:
                break  # a line cut by an interruption: that trial is simulated again
            raise InputError(
                f"{path}: line {n + 1} is not a trial; remove the study to restart"
            ) from None
        trials[trial.number] = trial
    return trials


class Study:
    """CMA-ES over ``space`` for ``generations`` generations of ``population`` candidates."""

    def __init__(
        self,
        folder: Path,
        space: ParameterSpace,
        base: SimPhysicsConfig,
        seed: int,
        generations: int,
        population: int | None,
    ) -> None:
        self.folder = folder
        self.space = space
        self.base = base
        self.generations = generations
        self.seed = seed
        folder.mkdir(parents=True, exist_ok=True)
        state = folder / STATE
        if state.is_file():
            with state.open("rb") as f:
                self.generation, self.cma = pickle.load(f)
        else:
            d = len(space.parameters)
            self.cma = CMA(
                mean=space.start(base),
                sigma=SIGMA0,
                bounds=np.array([[0.0, 1.0]] * d),
                seed=seed,
                population_size=population,
            )
            self.generation = 0
        self.trials = _read_trials(folder / TRIALS)

    @property
    def population(self) -> int:
        return int(self.cma.population_size)

    @property
    def done(self) -> bool:
        return self.generation >= self.generations

    def _save_state(self) -> None:
        tmp = self.folder / (STATE + ".tmp")
        with tmp.open("wb") as f:
            pickle.dump((self.generation, self.cma), f)
        tmp.replace(self.folder / STATE)

    def run(
        self,
        workers: Workers,
        episodes: Sequence[MeasuredEpisode],
        on_trial: Callable[[Trial], None] | None = None,
    ) -> None:
        """Run the remaining generations (resuming the one that was cut short) on ``workers``,
        started with :func:`init_args` of these episodes."""
        while not self.done:
            self._generation(workers, episodes, on_trial)
        self._save_state()

    def _generation(
        self,
        workers: Workers,
        episodes: Sequence[MeasuredEpisode],
        on_trial: Callable[[Trial], None] | None,
    ) -> None:
        self._save_state()
        g, pop = self.generation, self.population
        self.cma.reseed_rng((self.seed * 1_000_003 + g) % 2**32)
        us = [self.cma.ask() for _ in range(pop)]
        numbers = [g * pop + k for k in range(pop)]
        for n, u in zip(numbers, us, strict=True):
            old = self.trials.get(n)
            if old is not None and not np.allclose(old.u, u, rtol=0, atol=1e-12):
                del self.trials[n]  # another study's trial: simulated again
        todo = [(n, u) for n, u in zip(numbers, us, strict=True) if n not in self.trials]
        for n in numbers:
            if n in self.trials and on_trial is not None:
                on_trial(self.trials[n])  # finished before the interruption
        ids = tuple(e.episode_id for e in episodes)
        items = [
            (n, self.space.physics(self.base, self.space.values(u)).model_dump_json(), ids)
            for n, u in todo
        ]
        us_by_n = dict(todo)
        with (self.folder / TRIALS).open("a", encoding="utf-8") as log:
            for number, errors, sim_s in workers.map_unordered(_simulate, items):
                u = us_by_n[number]
                trial = Trial(
                    number,
                    g,
                    tuple(float(x) for x in u),
                    self.space.values(u),
                    objective_m(list(errors)),
                    errors,
                    sim_s,
                )
                log.write(json.dumps(asdict(trial)) + "\n")
                log.flush()
                self.trials[number] = trial
                if on_trial is not None:
                    on_trial(trial)
        self.cma.tell([(np.asarray(self.trials[n].u), self.trials[n].objective_m) for n in numbers])
        self.generation += 1

    def best(self) -> Trial:
        return min(self.trials.values(), key=lambda t: (t.objective_m, t.number))

    def top(self, fraction: float = 0.1, at_least: int = 3) -> list[Trial]:
        ranked = sorted(self.trials.values(), key=lambda t: (t.objective_m, t.number))
        return ranked[: max(at_least, round(fraction * len(ranked)))]
