"""Which episodes can inform a fit: their simulated outcome must not hinge on a millimetre.

An off-centre push is chaotic: moving the pushed cube's start by 1 mm can change where it ends
by centimetres (measured on the lab's episodes). Such an episode scores a candidate by chance,
not by its physics, and an optimiser that chases it overfits. :func:`placement_spread_m`
replays an episode under the start physics with the pushed cube's placement moved by
``delta_m`` along x and y (both signs) and returns the largest distance between the final
positions; above ``--chaotic-above-m`` the episode is left out of the objective (it is still
replayed and reported on).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from s2r_cli.config import SimPhysicsConfig
from s2r_cli.identify.episodes import MeasuredEpisode

if TYPE_CHECKING:
    from s2r_cli.identify.replay import PhysicsReplayer

#: the placement change (m) an episode's outcome must be robust to
DELTA_M = 0.001


def shifted(ep: MeasuredEpisode, dx_m: float, dy_m: float) -> MeasuredEpisode:
    """``ep`` with the pushed cube starting ``(dx, dy)`` away (the measured path unchanged)."""
    poses = ep.object_poses.copy()
    poses[0, ep.pushed, 0] += dx_m
    poses[0, ep.pushed, 1] += dy_m
    return replace(ep, object_poses=poses)


def placement_spread_m(
    replayer: PhysicsReplayer, ep: MeasuredEpisode, phys: SimPhysicsConfig, delta_m: float = DELTA_M
) -> float:
    """Largest distance (m, xy) between the pushed cube's final positions over the nominal
    and four shifted placements."""
    finals = []
    for dx, dy in ((0.0, 0.0), (delta_m, 0.0), (-delta_m, 0.0), (0.0, delta_m), (0.0, -delta_m)):
        poses = replayer.simulate(shifted(ep, dx, dy), phys)
        finals.append(poses[-1, ep.pushed, :2])
    f = np.asarray(finals)
    return float(np.max(np.linalg.norm(f[:, None, :] - f[None, :, :], axis=2)))
