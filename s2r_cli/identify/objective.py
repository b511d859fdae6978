"""How far a simulated episode's cubes are from the measured ones (metres, xy on the table).

Three terms per episode, summed into the objective:

* ``final_m``: the pushed cube's final position error;
* ``frechet_m``: the discrete Fréchet distance between the pushed cube's simulated and
  measured paths (sampled at the same stamps), so the way it got there counts too;
* ``other_m``: the error of the other cube's displacement (it should stay put in both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2r_cli.geometry.arrays import F64
from s2r_cli.identify.episodes import MeasuredEpisode
from s2r_cli.metrics.frechet import discrete_frechet


@dataclass(frozen=True)
class EpisodeError:
    episode_id: int
    final_m: float
    frechet_m: float
    other_m: float

    @property
    def total_m(self) -> float:
        return self.final_m + self.frechet_m + self.other_m


def episode_error(ep: MeasuredEpisode, sim_poses: F64) -> EpisodeError:
    """Compare ``sim_poses`` (O, n, 7), sampled at ``ep.object_t_s``, with the measured poses."""
    real = ep.object_poses
    i = ep.pushed
    final = float(np.linalg.norm(sim_poses[-1, i, :2] - real[-1, i, :2]))
    frechet = float(discrete_frechet(sim_poses[:, i, :2], real[:, i, :2]))
    others = [j for j in range(real.shape[1]) if j != i]
    other = 0.0
    for j in others:
        d_sim = sim_poses[-1, j, :2] - sim_poses[0, j, :2]
        d_real = real[-1, j, :2] - real[0, j, :2]
        other += float(np.linalg.norm(d_sim - d_real))
    return EpisodeError(ep.episode_id, final, frechet, other)


def objective_m(errors: list[EpisodeError]) -> float:
    """The optimiser's objective: the mean total error over episodes (m)."""
    return float(np.mean([e.total_m for e in errors]))
