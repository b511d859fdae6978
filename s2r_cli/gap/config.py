"""Settings of a gap-report, recorded in every report."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from s2r_cli.config.sections import MetricsConfig
from s2r_cli.errors import ConfigError


@dataclass(frozen=True)
class GapConfig:
    """How pairs are compared and reported.

    ``spacing_m``, ``contact_z_m`` and ``confidence`` are the ``metrics`` section of the
    configuration (``configs/metrics.yaml``, validated there): the arc-length step both curves
    are resampled to, the z threshold (reaching above, contact at or below; each curve split by
    its own z), and the level of the t-intervals (means over episodes) and Wilson intervals
    (success). ``progress_bins``: bins of normalised progress for "deviation against progress".
    ``overlay_episodes``: episodes drawn in the path-overlay figures (one per task first).
    ``figures``: write PNG figures. ``strict``: fail on the first episode that cannot be paired
    instead of listing it. Which episodes count (the real-time bound among them) is not a
    setting of the report: it is the read side's rule, from the session (:mod:`s2r_cli.recorded`).
    """

    spacing_m: float = MetricsConfig().spacing_m
    contact_z_m: float = MetricsConfig().contact_z_m
    confidence: float = MetricsConfig().confidence
    progress_bins: int = 20
    overlay_episodes: int = 4
    figures: bool = True
    strict: bool = False

    def __post_init__(self) -> None:
        try:
            MetricsConfig(
                spacing_m=self.spacing_m,
                contact_z_m=self.contact_z_m,
                confidence=self.confidence,
            )
        except ValidationError as exc:
            first = exc.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            raise ConfigError(
                f"metrics.{key}: {first['msg']}, got {first.get('input')!r}"
            ) from None
        for name, low in (("progress_bins", 1), ("overlay_episodes", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"gap-report {name}: expected an integer >= {low}, got {value!r}")

    @classmethod
    def from_metrics(cls, metrics: MetricsConfig, **overrides: Any) -> GapConfig:
        """From the ``metrics`` section of the s2r configuration (``configs/metrics.yaml``)."""
        return cls(
            spacing_m=metrics.spacing_m,
            contact_z_m=metrics.contact_z_m,
            confidence=metrics.confidence,
            **overrides,
        )
