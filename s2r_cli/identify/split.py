"""The fit / held-out split of identification episodes: seeded, per task."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from s2r_cli.errors import RequestError
from s2r_cli.identify.episodes import MeasuredEpisode


def split_episodes(
    episodes: Sequence[MeasuredEpisode], held_out_fraction: float, seed: int
) -> tuple[tuple[MeasuredEpisode, ...], tuple[MeasuredEpisode, ...]]:
    """``(fit, held_out)``: within each task, a seeded shuffle puts ``round(fraction * n)``
    episodes (at least one, when the task has two or more) in the held-out set."""
    if not 0.0 <= held_out_fraction < 1.0:
        raise RequestError(
            f"{{held_out_fraction}} {held_out_fraction}: expected a fraction in [0, 1)"
        )
    by_task: dict[str, list[MeasuredEpisode]] = defaultdict(list)
    for ep in sorted(episodes, key=lambda e: e.episode_id):
        by_task[ep.task].append(ep)
    fit: list[MeasuredEpisode] = []
    held: list[MeasuredEpisode] = []
    for k, task in enumerate(sorted(by_task)):
        group = by_task[task]
        order = np.random.default_rng([seed, k]).permutation(len(group))
        n_held = round(held_out_fraction * len(group))
        if held_out_fraction > 0 and len(group) >= 2:
            n_held = min(max(n_held, 1), len(group) - 1)
        chosen = {int(i) for i in order[:n_held]}
        for i, ep in enumerate(group):
            (held if i in chosen else fit).append(ep)
    if not fit:
        raise RequestError(
            "no episode left to fit: lower {held_out_fraction} or record more episodes"
        )
    key = lambda e: e.episode_id  # noqa: E731
    return tuple(sorted(fit, key=key)), tuple(sorted(held, key=key))
