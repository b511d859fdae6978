"""Settings of ``s2r export-lerobot``: the ``export`` section of :mod:`s2r_cli.config`."""

from s2r_cli.config import ExportConfig

__all__ = ["ExportConfig"]
