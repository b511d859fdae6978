"""s2r: a sim-to-real toolkit for chunk-based VLA manipulation policies on a Franka FR3."""

__version__ = "0.1.0"
