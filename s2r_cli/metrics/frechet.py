"""Discrete Fréchet distance (Eiter & Mannila, 1994), exact, one-row dynamic programme.

The coupling table ``ca[i, j] = max(min(ca[i-1, j], ca[i-1, j-1], ca[i, j-1]), d(p_i, q_j))`` only
ever reads the previous row, so one row of length ``min(n, m)`` suffices (the distance is
symmetric, so the shorter curve indexes the row): O(nm) time, O(min(n, m)) memory, no recursion
(``frechetdist`` dies past ~500 points for that reason). The loop runs on *squared* distances and
takes one square root at the end: ``sqrt`` is monotone, so every max/min picks the same cell and
the result equals the textbook recursion up to the rounding of that one root.

Discrete Fréchet is a maximum over couplings of *vertices*: for a sparse curve (64 targets) against
a dense one (a 100 Hz recording) it is inflated by up to half the longest segment. Resample both
curves by arc length first (:mod:`s2r_cli.metrics.resample`); the gap-report does.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.metrics.validate import as_curve, same_dimension


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _frechet_sq(P: NDArray[np.float64], Q: NDArray[np.float64]) -> float:
    """Squared discrete Fréchet distance; ``Q`` indexes the row (pass the shorter curve as Q)."""
    n = P.shape[0]
    m = Q.shape[0]
    dim = P.shape[1]
    row = np.empty(m, dtype=np.float64)
    # first row: ca[0, j] = max(ca[0, j-1], d(p_0, q_j))
    acc = 0.0
    for j in range(m):
        s = 0.0
        for k in range(dim):
            diff = P[0, k] - Q[j, k]
            s += diff * diff
        if s > acc:
            acc = s
        row[j] = acc
    for i in range(1, n):
        # column 0: ca[i, 0] = max(ca[i-1, 0], d(p_i, q_0))
        s = 0.0
        for k in range(dim):
            diff = P[i, k] - Q[0, k]
            s += diff * diff
        diag = row[0]
        left = diag if diag > s else s
        row[0] = left
        for j in range(1, m):
            up = row[j]
            best = diag if diag < up else up
            if left < best:
                best = left
            s = 0.0
            for k in range(dim):
                diff = P[i, k] - Q[j, k]
                s += diff * diff
            left = best if best > s else s
            row[j] = left
            diag = up
    return row[m - 1]


def frechet_unchecked(P: NDArray[np.float64], Q: NDArray[np.float64]) -> float:
    """:func:`discrete_frechet` for curves already validated (C-contiguous float64, same d)."""
    if len(P) < len(Q):
        P, Q = Q, P
    return float(np.sqrt(_frechet_sq(P, Q)))


def discrete_frechet(P: ArrayLike, Q: ArrayLike) -> float:
    """Discrete Fréchet distance between two curves ``(n, d)`` and ``(m, d)``.

    Any dimension, unequal lengths, one-point curves (the distance is then the largest distance
    from that point to the other curve's vertices). Units are those of the input.
    """
    a = as_curve(P, "Fréchet: first curve")
    b = as_curve(Q, "Fréchet: second curve")
    same_dimension(a, b, "Fréchet: first curve", "second curve")
    return frechet_unchecked(a, b)
