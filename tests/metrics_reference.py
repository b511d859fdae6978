"""Brute-force reference implementations the metrics tests compare against (slow, obvious)."""

from __future__ import annotations

import numpy as np


def frechet_full_table(P: np.ndarray, Q: np.ndarray) -> float:
    """Eiter & Mannila's recursion filled as the full (n, m) table from a numpy distance matrix."""
    D = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=2)
    n, m = D.shape
    ca = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            if i == 0 and j == 0:
                ca[i, j] = D[0, 0]
            elif i == 0:
                ca[i, j] = max(ca[0, j - 1], D[0, j])
            elif j == 0:
                ca[i, j] = max(ca[i - 1, 0], D[i, 0])
            else:
                ca[i, j] = max(min(ca[i - 1, j], ca[i - 1, j - 1], ca[i, j - 1]), D[i, j])
    return float(ca[-1, -1])


def point_to_polyline_enumerated(X: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every point to every segment (closest point clamped to the segment), then min."""
    if len(V) == 1:
        return np.linalg.norm(X - V[0], axis=1), np.zeros(len(X), dtype=int)
    A, B = V[:-1], V[1:]
    AB = B - A
    ab2 = np.einsum("sd,sd->s", AB, AB)
    AP = X[:, None, :] - A[None, :, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("nsd,sd->ns", AP, AB) / ab2[None, :]
    t = np.where(ab2[None, :] > 0, np.clip(t, 0.0, 1.0), 0.0)
    C = A[None, :, :] + t[..., None] * AB[None, :, :]
    d = np.linalg.norm(X[:, None, :] - C, axis=2)
    return d.min(axis=1), d.argmin(axis=1)


def point_to_polyline_sampled(X: np.ndarray, V: np.ndarray, per_segment: int = 2001) -> np.ndarray:
    """Distance to a dense sampling of the polyline: an upper bound, close to the exact value."""
    if len(V) == 1:
        return np.linalg.norm(X - V[0], axis=1)
    s = np.linspace(0.0, 1.0, per_segment)
    dense = (V[:-1, None, :] + s[None, :, None] * (V[1:] - V[:-1])[:, None, :]).reshape(
        -1, V.shape[1]
    )
    return np.array([np.min(np.linalg.norm(dense - x, axis=1)) for x in X])
