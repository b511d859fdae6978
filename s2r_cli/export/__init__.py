"""LeRobot export (``s2r export-lerobot``). Importing this package does not import torch or
lerobot; they are loaded when a dataset is written (the ``s2r[lerobot]`` extra)."""

from s2r_cli.export.config import ExportConfig
from s2r_cli.export.exporter import ExportRequest, ExportSummary, SkippedEpisode, export_lerobot
from s2r_cli.export.lerobot_writer import ExportEpisode, WriteResult, WrittenEpisode, write_lerobot

__all__ = [
    "ExportConfig",
    "ExportEpisode",
    "ExportRequest",
    "ExportSummary",
    "SkippedEpisode",
    "WriteResult",
    "WrittenEpisode",
    "export_lerobot",
    "write_lerobot",
]
