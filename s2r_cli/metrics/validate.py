"""Input validation shared by the metrics: curves are finite ``(n, d)`` float64 arrays."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import MetricsError


def as_curve(points: ArrayLike, what: str, min_points: int = 1) -> NDArray[np.float64]:
    """``points`` as a C-contiguous float64 ``(n, d)`` array with ``n >= min_points``, ``d >= 1``.

    A 1-D input is refused rather than guessed (is it one point or n scalars?).
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MetricsError(f"{what}: not a numeric array ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise MetricsError(f"{what}: expected shape (n, d) with d >= 1, got {arr.shape}")
    if arr.shape[0] < min_points:
        raise MetricsError(f"{what}: expected at least {min_points} point(s), got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        row = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise MetricsError(f"{what}: point {row} is not finite: {arr[row].tolist()}")
    return np.ascontiguousarray(arr)


def same_dimension(
    a: NDArray[np.float64], b: NDArray[np.float64], what_a: str, what_b: str
) -> None:
    """Refuse curves living in different spaces."""
    if a.shape[1] != b.shape[1]:
        raise MetricsError(
            f"{what_a} has dimension {a.shape[1]} but {what_b} has {b.shape[1]}; expected the same"
        )


def positive(value: float, what: str) -> float:
    """A finite, strictly positive float."""
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise MetricsError(f"{what}: expected a finite value > 0, got {value!r}")
    return v
