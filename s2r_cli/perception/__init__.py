"""Cube poses from one RGB frame: the camera's table-plane model and the colour detector
(docs/ARCHITECTURE.md, "Perception")."""

from s2r_cli.perception.detect import CubeSighting, perceive, perceive_scene, wrap_quarter_turn
from s2r_cli.perception.plane import (
    TablePlane,
    configured_table_plane,
    feature_height_m,
    table_plane_of,
)

__all__ = [
    "CubeSighting",
    "TablePlane",
    "configured_table_plane",
    "feature_height_m",
    "perceive",
    "perceive_scene",
    "table_plane_of",
    "wrap_quarter_turn",
]
