"""The held-out comparison: starting vs identified physics, with paired bootstrap CIs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from s2r_cli.identify.objective import EpisodeError
from s2r_cli.metrics import bootstrap_distribution

#: bootstrap resamples of the held-out episodes
N_BOOTSTRAP = 2000


@dataclass(frozen=True)
class Comparison:
    """Mean of a per-episode error before and after, and after / before, with 95 % CIs."""

    n: int
    before_m: float
    before_ci_m: tuple[float, float]
    after_m: float
    after_ci_m: tuple[float, float]
    ratio: float
    ratio_ci: tuple[float, float]
    #: medians over episodes: the typical episode, apart from the few chaotic pushes
    before_median_m: float
    after_median_m: float


def compare(before: Sequence[float], after: Sequence[float], seed: int) -> Comparison | None:
    """Paired bootstrap over episodes (seeded); ``None`` without episodes."""
    b, a = np.asarray(before, dtype=np.float64), np.asarray(after, dtype=np.float64)
    if len(b) == 0:
        return None

    def means(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
        mx, my = x.mean(axis=axis), y.mean(axis=axis)
        return np.stack([mx, my, my / np.maximum(mx, 1e-12)])

    # paired: the same episodes drawn for before and after
    mb, ma, ratio = bootstrap_distribution(
        (b, a), means, n_resamples=N_BOOTSTRAP, rng=np.random.default_rng([seed, 7]), paired=True
    )

    def ci(x: np.ndarray) -> tuple[float, float]:
        lo, hi = np.percentile(x, [2.5, 97.5])
        return float(lo), float(hi)

    return Comparison(
        n=len(b),
        before_m=float(b.mean()),
        before_ci_m=ci(mb),
        after_m=float(a.mean()),
        after_ci_m=ci(ma),
        ratio=float(a.mean() / max(b.mean(), 1e-12)),
        ratio_ci=ci(ratio),
        before_median_m=float(np.median(b)),
        after_median_m=float(np.median(a)),
    )


#: the per-episode errors compared: ``EpisodeError`` attribute -> what it is
ERRORS = ("final_m", "frechet_m", "total_m")


@dataclass(frozen=True)
class HeldOutComparison:
    """Start vs identified physics on the held-out episodes, per error of :data:`ERRORS`:
    over all of them, and over the stable ones (the chaotic left out)."""

    all: dict[str, Comparison | None]
    stable: dict[str, Comparison | None]


def compare_held_out(
    pairs: Sequence[tuple[int, EpisodeError, EpisodeError]],
    chaotic_ids: Sequence[int],
    seed: int,
) -> HeldOutComparison:
    """``pairs``: ``(episode_id, before, after)`` per held-out episode."""

    def per_error(
        subset: list[tuple[int, EpisodeError, EpisodeError]],
    ) -> dict[str, Comparison | None]:
        return {
            k: compare(
                [getattr(b, k) for _, b, _ in subset], [getattr(a, k) for _, _, a in subset], seed
            )
            for k in ERRORS
        }

    stable = [x for x in pairs if x[0] not in set(chaotic_ids)]
    return HeldOutComparison(per_error(list(pairs)), per_error(stable))
