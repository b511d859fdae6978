"""Settings of a gap-report, recorded in every report."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from s2r_cli.backends.realtime import RealtimeBound
from s2r_cli.errors import ConfigError

if TYPE_CHECKING:
    from s2r_cli.config import MetricsConfig


@dataclass(frozen=True)
class GapConfig:
    """How pairs are compared and reported.

    ``spacing_m``: arc-length step both curves are resampled to before the discrete metrics.
    ``z_threshold_m``: reaching above, contact at or below (each curve split by its own z).
    ``confidence``: of the t-intervals (means over episodes) and Wilson intervals (success).
    ``progress_bins``: bins of normalised progress for "deviation against progress".
    ``overlay_episodes``: episodes drawn in the path-overlay figures (one per task first).
    ``figures``: write PNG figures (``write_report``).
    ``strict``: fail on the first episode that cannot be paired instead of listing it.
    ``min_sim_wall``: lab episodes whose loop ran below this sim/wall ratio over a window
    (their stored real-time figures) are excluded, with the reason.
    """

    spacing_m: float = 0.002
    z_threshold_m: float = 0.05
    confidence: float = 0.95
    progress_bins: int = 20
    overlay_episodes: int = 4
    figures: bool = True
    strict: bool = False
    min_sim_wall: float = RealtimeBound().min_sim_wall

    def __post_init__(self) -> None:
        if not (math.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise ConfigError(f"gap-report spacing_m: expected a value > 0, got {self.spacing_m!r}")
        if not math.isfinite(self.z_threshold_m):
            raise ConfigError(
                f"gap-report z_threshold_m: expected a finite value, got {self.z_threshold_m!r}"
            )
        if not (0.0 < self.min_sim_wall <= 1.0):
            raise ConfigError(
                f"gap-report min_sim_wall: expected a value in (0, 1], got {self.min_sim_wall!r}"
            )
        if not (0.0 < self.confidence < 1.0):
            raise ConfigError(
                f"gap-report confidence: expected a value in (0, 1), got {self.confidence!r}"
            )
        if (
            isinstance(self.progress_bins, bool)
            or not isinstance(self.progress_bins, int)
            or self.progress_bins < 1
        ):
            raise ConfigError(
                f"gap-report progress_bins: expected an integer >= 1, got {self.progress_bins!r}"
            )
        if (
            isinstance(self.overlay_episodes, bool)
            or not isinstance(self.overlay_episodes, int)
            or self.overlay_episodes < 0
        ):
            raise ConfigError(
                f"gap-report overlay_episodes: expected an integer >= 0, got {self.overlay_episodes!r}"
            )

    @classmethod
    def from_metrics(cls, metrics: MetricsConfig, **overrides: Any) -> GapConfig:
        """From the ``metrics`` section of the s2r configuration (``configs/metrics.yaml``)."""
        return cls(spacing_m=metrics.spacing_m, z_threshold_m=metrics.contact_z_m, **overrides)

    def to_dict(self) -> dict[str, Any]:
        return {
            "spacing_m": self.spacing_m,
            "z_threshold_m": self.z_threshold_m,
            "confidence": self.confidence,
            "progress_bins": self.progress_bins,
            "overlay_episodes": self.overlay_episodes,
            "figures": self.figures,
            "strict": self.strict,
        }
