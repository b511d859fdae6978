"""JSON for what s2r writes into indexes and metadata: numpy values, paths, read-only mappings."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def json_default(obj: object) -> object:
    """``json.dumps(..., default=json_default)``: arrays and numpy scalars as lists and numbers,
    paths as strings, any mapping as a dict."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return dict(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
