"""Sim–real ranking agreement of policies (SIMPLER's measure): does simulation rank policies
as the real world does?

From each policy's trial outcomes in both worlds: the Pearson correlation of the success rates
and the MMRV (mean maximum rank violation, Li et al., *Evaluating Real-World Robot Manipulation
Policies in Simulation*, 2024):

    RV(i, j) = |R_i - R_j| * 1[(S_i > S_j) != (R_i > R_j)]
    MMRV     = mean_i max_j RV(i, j)

``S``: sim success rates, ``R``: real (lab) success rates; a violation weighs by how far apart the
two policies really are, so swapping two policies of equal real skill costs nothing. Pearson
follows SIMPLER's convention: two vectors equal after centring (constant ones included) give 1;
otherwise a constant vector gives NaN. Both come with percentile bootstrap intervals
(``scipy.stats.bootstrap``, unpaired: the trials of every (policy, world) are resampled with
replacement on their own, seeded, B times; resamples whose statistic is undefined are dropped).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from s2r_cli.errors import InputError
from s2r_cli.geometry.arrays import F64
from s2r_cli.metrics import bootstrap_distribution


def pearson(sim: ArrayLike, real: ArrayLike) -> float:
    s, r = np.asarray(sim, dtype=np.float64), np.asarray(real, dtype=np.float64)
    if s.shape != r.shape or s.ndim != 1 or len(s) < 2:
        raise InputError(
            f"pearson: expected two vectors of one length >= 2, got {s.shape}, {r.shape}"
        )
    s, r = s - s.mean(), r - r.mean()
    if np.array_equal(s, r):
        return 1.0
    den = float(np.sqrt(np.sum(s * s) * np.sum(r * r)))
    return float(np.sum(s * r) / den) if den > 0 else float("nan")


def mmrv(sim: ArrayLike, real: ArrayLike) -> float:
    """Mean maximum rank violation of the sim rates ``sim`` against the real rates ``real``."""
    s, r = np.asarray(sim, dtype=np.float64), np.asarray(real, dtype=np.float64)
    if s.shape != r.shape or s.ndim != 1 or len(s) < 1:
        raise InputError(f"mmrv: expected two vectors of one length, got {s.shape}, {r.shape}")
    violated = (s[:, None] > s[None, :]) != (r[:, None] > r[None, :])
    rv = np.abs(r[:, None] - r[None, :]) * violated
    return float(np.mean(rv.max(axis=1)))


@dataclass(frozen=True)
class PolicyOutcomes:
    """One policy's trial outcomes (1 success, 0 failure) in sim and in the real world (lab)."""

    name: str
    sim: tuple[int, ...]
    real: tuple[int, ...]

    @property
    def sim_rate(self) -> float:
        return float(np.mean(self.sim))

    @property
    def real_rate(self) -> float:
        return float(np.mean(self.real))


@dataclass(frozen=True)
class Interval:
    value: float
    lo: float
    hi: float


@dataclass(frozen=True)
class RankingAgreement:
    """Pearson r and MMRV with bootstrap percentile intervals (``confidence``, ``n_boot``)."""

    policies: tuple[PolicyOutcomes, ...]
    pearson: Interval
    mmrv: Interval
    n_boot: int
    seed: int
    confidence: float


def _interval(value: float, samples: F64, confidence: float) -> Interval:
    ok = samples[np.isfinite(samples)]
    if ok.size == 0:
        return Interval(value, float("nan"), float("nan"))
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(ok, [a, 1.0 - a])
    return Interval(value, float(lo), float(hi))


def ranking_agreement(
    policies: Sequence[PolicyOutcomes],
    *,
    n_boot: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> RankingAgreement:
    """Pearson and MMRV of ``policies`` (>= 2, each with trials in both worlds), bootstrapped."""
    if len(policies) < 2:
        raise InputError(f"ranking agreement needs at least 2 policies, got {len(policies)}")
    for p in policies:
        if not p.sim or not p.real:
            world = "sim" if not p.sim else "real"
            raise InputError(f"policy {p.name!r}: no finished {world} trial to rank")
    if n_boot < 1 or not 0.0 < confidence < 1.0:
        raise InputError(f"bootstrap: n_boot {n_boot} >= 1 and 0 < confidence {confidence} < 1")
    sim = np.array([p.sim_rate for p in policies])
    real = np.array([p.real_rate for p in policies])
    samples = [np.asarray(t, dtype=np.float64) for p in policies for t in (p.sim, p.real)]

    def rates(resampled: Sequence[F64], axis: int) -> tuple[F64, F64]:
        means = np.stack([np.mean(t, axis=axis) for t in resampled], axis=-1)  # (..., 2P)
        return means[..., 0::2], means[..., 1::2]

    def both(*resampled: F64, axis: int = -1) -> F64:
        s, r = rates(resampled, axis)
        s2, r2 = np.atleast_2d(s), np.atleast_2d(r)
        out = np.array([[pearson(a, b), mmrv(a, b)] for a, b in zip(s2, r2, strict=True)])
        return out.T if s.ndim > 1 else out[0]

    r_samples, m_samples = bootstrap_distribution(
        samples, both, n_resamples=n_boot, rng=np.random.default_rng(seed), paired=False
    )
    return RankingAgreement(
        policies=tuple(policies),
        pearson=_interval(pearson(sim, real), r_samples, confidence),
        mmrv=_interval(mmrv(sim, real), m_samples, confidence),
        n_boot=n_boot,
        seed=seed,
        confidence=confidence,
    )
