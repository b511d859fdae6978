"""Arc-length resampling of a polyline to a common spacing.

Discrete metrics (Fréchet, mean deviation over points) depend on where the vertices are: a 64-target
path against a 100 Hz recording inflates Fréchet by up to half the longest target segment, and a
robot pausing at a gripper change puts hundreds of samples on one spot. Resampling both curves at
the same arc-length spacing makes the metrics a property of the *paths* and not of the sampling
rates (docs/ARCHITECTURE.md, "Metrics").

The new vertices are at equal arc-length steps ``L / ceil(L / spacing) <= spacing`` along the
polyline, endpoints kept exactly. Repeated consecutive points (a robot standing still) are
dropped before interpolating; a curve of zero length resamples to its single point. Corners
between input vertices are cut by at most the spacing, the price of a fixed spacing.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.metrics.validate import as_curve, positive

#: Default spacing of the gap-report (2 mm).
DEFAULT_SPACING_M = 0.002


def arc_length(points: ArrayLike) -> NDArray[np.float64]:
    """Cumulative arc length ``(n,)`` along a polyline ``(n, d)``, starting at 0."""
    X = as_curve(points, "arc length: curve")
    seglen = np.linalg.norm(np.diff(X, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seglen)])


def resample_by_arc_length(
    points: ArrayLike, spacing_m: float = DEFAULT_SPACING_M
) -> NDArray[np.float64]:
    """``points`` ``(n, d)`` resampled at equal arc-length steps of at most ``spacing_m``.

    Returns ``(k, d)`` with ``k = ceil(L / spacing_m) + 1`` (``k = 1`` when the length ``L`` is 0);
    the first and last points are the input's first and last points.
    """
    X = as_curve(points, "resample: curve")
    spacing = positive(spacing_m, "resample: spacing_m")
    seglen = np.linalg.norm(np.diff(X, axis=0), axis=1)
    moving = seglen > 0.0
    if not np.any(moving):
        return X[:1].copy()
    keep = np.concatenate([[True], moving])
    V = X[keep]
    lens = seglen[moving]
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    total = float(cum[-1])
    nseg = max(1, math.ceil(total / spacing - 1e-9))
    s = np.linspace(0.0, total, nseg + 1)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lens) - 1)
    frac = np.clip((s - cum[idx]) / lens[idx], 0.0, 1.0)
    out = V[idx] + frac[:, None] * (V[idx + 1] - V[idx])
    out[0] = V[0]
    out[-1] = V[-1]
    return out
