"""The parameters identification may fit: ``sim.physics`` keys with physical bounds.

The optimiser works in the unit cube: each parameter maps ``u in [0, 1]`` onto its bounds,
log-uniformly where the physical scale spans decades (friction, mass, stiffness), linearly
where zero is a valid value (spinning/rolling friction, restitution).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from s2r_cli.config import SimPhysicsConfig
from s2r_cli.errors import RequestError, choices
from s2r_cli.geometry.arrays import F64


@dataclass(frozen=True)
class Parameter:
    """One fitted ``sim.physics`` key: bounds in its own unit, and the scale of the search."""

    key: str
    low: float
    high: float
    log: bool
    #: the widest physically meaningful range (a ``--param`` bound outside it is refused)
    limit_low: float
    limit_high: float
    unit: str

    def value(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        if self.log:
            return float(
                math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
            )
        return float(self.low + u * (self.high - self.low))

    def unit_of(self, value: float) -> float:
        if self.log:
            span = math.log(self.high) - math.log(self.low)
            return (math.log(value) - math.log(self.low)) / span
        return (value - self.low) / (self.high - self.low)


#: Every parameter ``s2r identify`` knows, with its default search bounds.
PARAMETERS: dict[str, Parameter] = {
    p.key: p
    for p in (
        Parameter("cube_lateral_friction", 0.05, 2.0, True, 1e-3, 5.0, ""),
        Parameter("table_lateral_friction", 0.05, 4.0, True, 1e-3, 5.0, ""),
        Parameter("finger_lateral_friction", 0.05, 4.0, True, 1e-3, 5.0, ""),
        Parameter("cube_spinning_friction", 0.0, 0.05, False, 0.0, 1.0, "m"),
        Parameter("cube_rolling_friction", 0.0, 0.01, False, 0.0, 1.0, "m"),
        Parameter("cube_restitution", 0.0, 0.5, False, 0.0, 1.0, ""),
        Parameter("cube_mass_kg", 0.02, 1.0, True, 1e-3, 10.0, "kg"),
        Parameter("contact_stiffness_n_m", 1e3, 1e6, True, 1.0, 1e9, "N/m"),
        Parameter("contact_damping", 1.0, 1e3, True, 1e-3, 1e6, "N s/m"),
    )
}

#: What is fitted unless ``--param`` says otherwise: the parameters a quasi-static push is
#: sensitive to (measured on the embedded lab).
DEFAULT_KEYS: tuple[str, ...] = (
    "cube_lateral_friction",
    "table_lateral_friction",
    "finger_lateral_friction",
    "cube_spinning_friction",
    "cube_mass_kg",
)


@dataclass(frozen=True)
class ParameterSpace:
    parameters: tuple[Parameter, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.parameters)

    def values(self, u: Sequence[float] | F64) -> dict[str, float]:
        return {p.key: p.value(float(x)) for p, x in zip(self.parameters, u, strict=True)}

    def physics(self, base: SimPhysicsConfig, values: Mapping[str, float]) -> SimPhysicsConfig:
        """``base`` with ``values`` written in (a soft contact needs both of its keys)."""
        merged = {**base.model_dump(), **values}
        if (merged["contact_stiffness_n_m"] is None) != (merged["contact_damping"] is None):
            merged["contact_stiffness_n_m"] = merged["contact_stiffness_n_m"] or 1e5
            merged["contact_damping"] = merged["contact_damping"] or 100.0
        return SimPhysicsConfig.model_validate(merged)

    def start(self, base: SimPhysicsConfig) -> F64:
        """The unit-cube point of ``base`` (clipped into the bounds): where the search starts."""
        u = []
        for p in self.parameters:
            v = getattr(base, p.key)
            if v is None:
                v = math.sqrt(p.low * p.high) if p.log else (p.low + p.high) / 2
            v = min(max(float(v), p.low), p.high)
            u.append(p.unit_of(v))
        return np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)


def parse_space(specs: Sequence[str]) -> ParameterSpace:
    """``--param`` values: ``KEY`` (default bounds) or ``KEY=LOW:HIGH``; none = the default set."""
    if not specs:
        return ParameterSpace(tuple(PARAMETERS[k] for k in DEFAULT_KEYS))
    chosen: list[Parameter] = []
    for spec in specs:
        key, _, bounds = spec.partition("=")
        key = key.strip()
        if key not in PARAMETERS:
            raise RequestError(
                f"{{param}} {spec!r}: unknown parameter; valid: {choices(PARAMETERS)}"
            )
        p = PARAMETERS[key]
        if bounds:
            try:
                lo_s, hi_s = bounds.split(":")
                lo, hi = float(lo_s), float(hi_s)
            except ValueError:
                raise RequestError(
                    f"{{param}} {spec!r}: expected KEY=LOW:HIGH, e.g. {key}={p.low}:{p.high}"
                ) from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise RequestError(f"{{param}} {spec!r}: expected finite bounds with LOW < HIGH")
            if lo < p.limit_low or hi > p.limit_high or (p.log and lo <= 0):
                raise RequestError(
                    f"{{param}} {spec!r}: outside the physical bounds of {key} "
                    f"[{p.limit_low:g}, {p.limit_high:g}]{' ' + p.unit if p.unit else ''}"
                    + (" (and > 0: searched on a log scale)" if p.log else "")
                )
            p = Parameter(key, lo, hi, p.log, p.limit_low, p.limit_high, p.unit)
        if any(c.key == key for c in chosen):
            raise RequestError(f"{{param}} {key}: given twice")
        chosen.append(p)
    return ParameterSpace(tuple(chosen))
