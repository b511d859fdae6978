"""Point-to-curve distance: each point to the nearest *segment* of a reference polyline.

The paper's "average eef path deviation" is the mean, over the measured (real) points, of the
distance to the nearest segment of the simulated target path. Distances to segments, not to
vertices: 64 targets ~1-3 cm apart would otherwise add up to half a segment length of spurious
"deviation". The computation is exact in any dimension (closest point on the segment, clamped to
its ends); a zero-length segment (repeated vertex) degenerates to its point, and a one-point
reference to the distance to that point.

:func:`directed_mean_deviation` is the paper's direction (points -> reference);
:func:`symmetric_mean_deviation` averages both directions, so a real path that stops short of or
overshoots the reference is penalised too. The mean is over the *given* points: resample the
point curve by arc length first (:mod:`s2r_cli.metrics.resample`) for a mean weighted by path
length rather than by dwell time (a robot pausing at a gripper change would otherwise count many
times).

Speed: segments are grouped in blocks with a bounding sphere; a block whose sphere is farther
than the best distance found so far is skipped (an exact bound, so the result is the enumeration's),
and the search starts at the block that held the previous point's nearest segment.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.metrics.validate import as_curve, same_dimension

#: Segments per bounding-sphere block.
_BLOCK = 16


class Projection(NamedTuple):
    """For each query point: distance to the polyline, nearest segment, its parameter, progress.

    ``segment[i]`` is ``j`` for the segment from vertex ``j`` to ``j + 1`` (0 for a one-point
    polyline), ``t[i]`` in ``[0, 1]`` locates the closest point on it, and ``progress[i]`` in
    ``[0, 1]`` is that closest point's arc length along the polyline divided by its length (0 for a
    polyline of zero length).
    """

    distance: NDArray[np.float64]
    segment: NDArray[np.int64]
    t: NDArray[np.float64]
    progress: NDArray[np.float64]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _point_segment_sq(
    X: NDArray[np.float64], i: int, V: NDArray[np.float64], j: int
) -> tuple[float, float]:
    """Squared distance from ``X[i]`` to segment ``V[j] -> V[j+1]`` and the clamped parameter."""
    dim = X.shape[1]
    j1 = j + 1 if j + 1 < V.shape[0] else j
    ab2 = 0.0
    dot = 0.0
    for k in range(dim):
        ab = V[j1, k] - V[j, k]
        ab2 += ab * ab
        dot += (X[i, k] - V[j, k]) * ab
    t = 0.0
    if ab2 > 0.0:
        t = dot / ab2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    s = 0.0
    for k in range(dim):
        diff = X[i, k] - (V[j, k] + t * (V[j1, k] - V[j, k]))
        s += diff * diff
    return s, t


def point_segment_distance(p: ArrayLike, a: ArrayLike, b: ArrayLike) -> float:
    """Distance from point ``p`` to the segment ``a -> b`` (any dimension; a zero-length segment
    is its point): the one point-to-segment distance of s2r, the kernel of
    :func:`project_onto_polyline`. Inputs are trusted (finite, same length)."""
    X = np.ascontiguousarray(p, dtype=np.float64).reshape(1, -1)
    V = np.ascontiguousarray(np.stack([np.asarray(a), np.asarray(b)]), dtype=np.float64)
    d2, _ = _point_segment_sq(X, 0, V.reshape(2, -1), 0)
    return float(np.sqrt(d2))


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _project(
    X: NDArray[np.float64], V: NDArray[np.float64], block: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    n = X.shape[0]
    dim = X.shape[1]
    nseg = V.shape[0] - 1 if V.shape[0] > 1 else 1
    nblk = (nseg + block - 1) // block
    # bounding sphere of each block's vertices (it contains the block's segments by convexity)
    centre = np.empty((nblk, dim), dtype=np.float64)
    radius = np.empty(nblk, dtype=np.float64)
    for b in range(nblk):
        lo = b * block
        hi = min(lo + block, nseg)  # last vertex index of the block (segment hi-1 ends there)
        if hi > V.shape[0] - 1:
            hi = V.shape[0] - 1
        for k in range(dim):
            vmin = V[lo, k]
            vmax = V[lo, k]
            for v in range(lo + 1, hi + 1):
                if V[v, k] < vmin:
                    vmin = V[v, k]
                if V[v, k] > vmax:
                    vmax = V[v, k]
            centre[b, k] = 0.5 * (vmin + vmax)
        r2 = 0.0
        for v in range(lo, hi + 1):
            s = 0.0
            for k in range(dim):
                diff = V[v, k] - centre[b, k]
                s += diff * diff
            if s > r2:
                r2 = s
        # inflate a hair so that rounding can never make the bound exceed the true distance
        radius[b] = np.sqrt(r2) * (1.0 + 1e-9) + 1e-12
    dist = np.empty(n, dtype=np.float64)
    seg = np.empty(n, dtype=np.int64)
    par = np.empty(n, dtype=np.float64)
    start_blk = 0
    for i in range(n):
        best = np.inf
        best_j = 0
        best_t = 0.0
        for bb in range(nblk):
            b = start_blk + bb
            if b >= nblk:
                b -= nblk
            if bb > 0:
                s = 0.0
                for k in range(dim):
                    diff = X[i, k] - centre[b, k]
                    s += diff * diff
                lb = np.sqrt(s) - radius[b]
                if lb > 0.0 and lb * lb > best:
                    continue
            lo = b * block
            hi = min(lo + block, nseg)
            for j in range(lo, hi):
                d2, t = _point_segment_sq(X, i, V, j)
                if d2 < best or (d2 == best and j < best_j):
                    best = d2
                    best_j = j
                    best_t = t
        dist[i] = np.sqrt(best)
        seg[i] = best_j
        par[i] = best_t
        start_blk = best_j // block
    return dist, seg, par


def _checked(
    points: ArrayLike, polyline: ArrayLike, what: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    X = as_curve(points, f"{what}: points")
    V = as_curve(polyline, f"{what}: reference polyline")
    same_dimension(X, V, f"{what}: points", "reference polyline")
    return X, V


def project_onto_polyline(points: ArrayLike, polyline: ArrayLike) -> Projection:
    """Nearest segment of ``polyline`` ``(m, d)`` for every point of ``points`` ``(n, d)``.

    Ties go to the lowest segment index (as an enumeration in order would).
    """
    X, V = _checked(points, polyline, "point-to-curve")
    return project_unchecked(X, V)


def project_unchecked(X: NDArray[np.float64], V: NDArray[np.float64]) -> Projection:
    """:func:`project_onto_polyline` for curves already validated (C-contiguous float64, same d)."""
    dist, seg, t = _project(X, V, _BLOCK)
    seglen = np.linalg.norm(np.diff(V, axis=0), axis=1) if len(V) > 1 else np.zeros(1)
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    total = float(cum[-1])
    if total > 0.0:
        progress = np.clip((cum[seg] + t * seglen[seg]) / total, 0.0, 1.0)
    else:
        progress = np.zeros(len(X))
    return Projection(dist, seg, t, progress)


def directed_mean_deviation(points: ArrayLike, reference: ArrayLike) -> float:
    """Mean distance from each of ``points`` to the nearest segment of ``reference``."""
    X, V = _checked(points, reference, "mean deviation")
    dist, _, _ = _project(X, V, _BLOCK)
    return float(dist.mean())


def symmetric_mean_deviation(a: ArrayLike, b: ArrayLike) -> float:
    """``(mean d(a -> b) + mean d(b -> a)) / 2``, each term as :func:`directed_mean_deviation`."""
    return 0.5 * (directed_mean_deviation(a, b) + directed_mean_deviation(b, a))
