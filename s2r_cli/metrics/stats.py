"""Statistics over episodes: mean ± t-interval, success rate with a Wilson interval, bootstrap.

N is small (tens to 200 episodes, 5 per task in an evaluation), so the mean's interval uses
Student's t, not the normal approximation, and a proportion uses Wilson's score interval, which
stays inside [0, 1] and is sensible at 0 % and 100 % (the paper reports 100 %). Undefined values are
``None`` with the reason visible in ``n``: ``n = 0`` has no mean, ``n = 1`` a mean but no interval.
Nothing here returns NaN.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri, stdtrit

from s2r_cli.errors import MetricsError

DEFAULT_CONFIDENCE = 0.95


def _confidence(confidence: float) -> float:
    c = float(confidence)
    if not (0.0 < c < 1.0):
        raise MetricsError(f"confidence must be in (0, 1), got {confidence!r}")
    return c


@dataclass(frozen=True)
class MeanCI:
    """Mean of ``n`` values with a two-sided ``confidence`` t-interval ``mean ± half_width``.

    ``n = 0``: every field but ``n`` is ``None``. ``n = 1``: ``mean`` only (``std``, ``half_width``,
    ``low``, ``high`` are ``None``: one value has no spread).
    """

    n: int
    confidence: float
    mean: float | None
    std: float | None
    half_width: float | None
    low: float | None
    high: float | None

    def scaled(self, factor: float) -> MeanCI:
        """The same statistic in other units (e.g. ``100`` for metres -> cm)."""

        def s(v: float | None) -> float | None:
            return None if v is None else v * factor

        lo, hi = s(self.low), s(self.high)
        if factor < 0 and lo is not None and hi is not None:
            lo, hi = hi, lo
        std = None if self.std is None else self.std * abs(factor)
        hw = None if self.half_width is None else self.half_width * abs(factor)
        return MeanCI(self.n, self.confidence, s(self.mean), std, hw, lo, hi)

    def format(self, scale: float = 1.0, digits: int = 2) -> str:
        """``"2.77 ± 0.08"``, ``"2.77 (n=1)"`` or ``"no samples"``."""
        if self.mean is None:
            return "no samples"
        m = self.mean * scale
        if self.half_width is None:
            return f"{m:.{digits}f} (n=1)"
        return f"{m:.{digits}f} ± {self.half_width * abs(scale):.{digits}f}"


def mean_ci(values: Iterable[float], confidence: float = DEFAULT_CONFIDENCE) -> MeanCI:
    """Mean and t-interval of finite ``values`` (refuses NaN/inf: filter missing values first)."""
    c = _confidence(confidence)
    items = list(values)
    if any(v is None for v in items):
        raise MetricsError("mean_ci: values contain None; drop missing values first")
    try:
        x = np.asarray(items, dtype=np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise MetricsError(
            f"mean_ci: values must be numbers ({exc}); drop missing values first"
        ) from None
    if not np.all(np.isfinite(x)):
        raise MetricsError(
            f"mean_ci: {int(np.count_nonzero(~np.isfinite(x)))} value(s) are NaN or inf"
        )
    n = len(x)
    if n == 0:
        return MeanCI(0, c, None, None, None, None, None)
    mean = float(x.mean())
    if n == 1:
        return MeanCI(1, c, mean, None, None, None, None)
    std = float(x.std(ddof=1))
    half = float(stdtrit(n - 1, 0.5 + c / 2.0)) * std / math.sqrt(n)
    return MeanCI(n, c, mean, std, half, mean - half, mean + half)


@dataclass(frozen=True)
class Proportion:
    """``successes`` out of ``n`` with a Wilson score interval; ``rate`` etc. ``None`` when ``n = 0``."""

    successes: int
    n: int
    confidence: float
    rate: float | None
    low: float | None
    high: float | None

    def format(self) -> str:
        """``"100% [93–100%] (50/50)"`` or ``"no episodes"``."""
        if self.rate is None or self.low is None or self.high is None:
            return "no episodes"
        return (
            f"{100 * self.rate:.0f}% [{100 * self.low:.0f}–{100 * self.high:.0f}%] "
            f"({self.successes}/{self.n})"
        )


def wilson_interval(successes: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> Proportion:
    """Success rate ``successes / n`` with its Wilson score interval."""
    c = _confidence(confidence)
    if isinstance(successes, bool) or isinstance(n, bool):
        raise MetricsError(f"wilson_interval: counts must be integers, got {successes!r}/{n!r}")
    k, m = int(successes), int(n)
    if k != successes or m != n or m < 0 or not (0 <= k <= m):
        raise MetricsError(
            f"wilson_interval: expected integers 0 <= successes <= n, got {successes!r}/{n!r}"
        )
    if m == 0:
        return Proportion(0, 0, c, None, None, None)
    z = float(ndtri(0.5 + c / 2.0))
    p = k / m
    denom = 1.0 + z * z / m
    centre = (p + z * z / (2 * m)) / denom
    half = z * math.sqrt(p * (1 - p) / m + z * z / (4 * m * m)) / denom
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == m else min(1.0, centre + half)
    return Proportion(k, m, c, p, low, high)


def bootstrap_distribution(
    samples: Sequence[np.ndarray],
    statistic: Callable[..., np.ndarray],
    *,
    n_resamples: int,
    rng: np.random.Generator,
    paired: bool,
) -> np.ndarray:
    """The bootstrap distribution of ``statistic`` over ``samples`` (``scipy.stats.bootstrap``).

    ``statistic(*resampled, axis=-1)`` is vectorized and returns an array of shape ``(k, ...)``
    (or ``(...)``); the result has shape ``(k, n_resamples)``. ``paired``: the same indices are
    drawn for every sample (equal lengths). Callers take their own percentile intervals from the
    distribution (dropping resamples whose statistic is undefined), so scipy's interval and its
    warning about degenerate distributions (a constant error, a 0 % policy) are not used.

    A sample of one observation resamples to itself; scipy refuses those, and ``[x, x]`` is the
    same distribution, so such a sample is given twice.
    """
    from scipy.stats import DegenerateDataWarning, bootstrap

    data = [np.asarray(s, dtype=np.float64) for s in samples]
    if any(len(s) == 0 for s in data):
        raise MetricsError("bootstrap_distribution: every sample needs at least one observation")
    data = [np.repeat(s, 2) if len(s) == 1 else s for s in data]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # undefined statistics (NaN) included
        result = bootstrap(
            data,
            statistic,
            n_resamples=n_resamples,
            paired=paired,
            vectorized=True,
            method="percentile",
            random_state=rng,
        )
    return np.asarray(result.bootstrap_distribution)
