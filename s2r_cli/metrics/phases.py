"""Phases of a manipulation path by a height threshold (paper, Sec. IV).

``reaching``: samples strictly above the threshold (free-space motion: the approach, and also the
retraction after the push); ``contact``: samples at or below it (pushing height, the robot touches
the cube); ``full``: every sample. Each curve is split by its *own* heights. A phase may be
non-contiguous (approach + retraction); its curve is the samples in order, so a metric sees the
jump between runs in both curves alike. A phase with no samples is *empty*: :meth:`PhaseSplit.select`
returns ``None`` and callers report "no samples", never NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import MetricsError, choices
from s2r_cli.metrics.validate import as_curve


class Phase(StrEnum):
    """A part of the path the metrics are reported on."""

    REACHING = "reaching"
    CONTACT = "contact"
    FULL = "full"


#: The columns of Table I, in order.
PHASES: tuple[Phase, ...] = (Phase.REACHING, Phase.CONTACT, Phase.FULL)


def as_phase(value: str | Phase) -> Phase:
    """``value`` as a :class:`Phase`; refuses unknown names with the valid ones listed."""
    try:
        return Phase(value)
    except ValueError:
        raise MetricsError(
            f"unknown phase {value!r}; expected {choices(p.value for p in PHASES)}"
        ) from None


@dataclass(frozen=True, eq=False)
class PhaseSplit:
    """Which samples of one curve belong to which phase."""

    z_threshold_m: float
    reaching: NDArray[np.bool_]
    contact: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.reaching)

    def mask(self, phase: str | Phase) -> NDArray[np.bool_]:
        """Boolean mask of the samples in ``phase``."""
        p = as_phase(phase)
        if p is Phase.REACHING:
            return self.reaching
        if p is Phase.CONTACT:
            return self.contact
        return np.ones(len(self.reaching), dtype=bool)

    def count(self, phase: str | Phase) -> int:
        """Number of samples in ``phase``."""
        return int(np.count_nonzero(self.mask(phase)))

    def is_empty(self, phase: str | Phase) -> bool:
        """True when ``phase`` has no sample."""
        return self.count(phase) == 0

    def select(self, points: ArrayLike, phase: str | Phase) -> NDArray[np.float64] | None:
        """The rows of ``points`` (the curve that was split) in ``phase``, or ``None`` if empty."""
        X = as_curve(points, "phase select: curve")
        if len(X) != len(self):
            raise MetricsError(
                f"phase select: curve has {len(X)} points but the split has {len(self)}"
            )
        m = self.mask(phase)
        if not np.any(m):
            return None
        return X[m]

    def runs(self, phase: str | Phase) -> list[tuple[int, int]]:
        """Contiguous runs ``[start, stop)`` of ``phase``, in order."""
        m = self.mask(phase).astype(np.int8)
        edges = np.diff(np.concatenate([[0], m, [0]]))
        starts = np.flatnonzero(edges == 1)
        stops = np.flatnonzero(edges == -1)
        return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def split_by_z(points: ArrayLike, z_threshold_m: float, axis: int = 2) -> PhaseSplit:
    """Split a curve ``(n, d)`` by coordinate ``axis`` (z by default) at ``z_threshold_m``."""
    X = as_curve(points, "phase split: curve", min_points=0)
    thr = float(z_threshold_m)
    if not np.isfinite(thr):
        raise MetricsError(f"phase split: z_threshold_m must be finite, got {z_threshold_m!r}")
    if not 0 <= axis < X.shape[1]:
        raise MetricsError(
            f"phase split: axis {axis} out of range for points of dimension {X.shape[1]}"
        )
    z = X[:, axis]
    above = z > thr
    return PhaseSplit(thr, above, ~above)
