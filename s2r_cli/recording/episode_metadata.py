"""The episode metadata a bag carries once, at open, as the ``/s2r/episode`` String (JSON)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

from s2r_cli import __version__
from s2r_cli.recording import topics as tp
from s2r_cli.storage.jsonable import json_default

#: Keys the caller's episode metadata must contain (values may be ``None`` where unknown).
REQUIRED_METADATA_KEYS = (
    "episode_id",
    "task",
    "instruction",
    "experts",
    "calibration",
    "backend",
    "executor",
    "config",
)
#: Keys the recorder adds to the metadata itself.
RESERVED_METADATA_KEYS = ("format", "format_version", "s2r_version", "t_start_s", "object_names")


def check_metadata_keys(metadata: Mapping[str, Any]) -> None:
    """``ValueError`` unless ``metadata`` holds every required key and no reserved one."""
    missing = [k for k in REQUIRED_METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"episode metadata: missing keys {missing}")
    reserved = [k for k in RESERVED_METADATA_KEYS if k in metadata]
    if reserved:
        raise ValueError(f"episode metadata: keys {reserved} are set by the recorder")


def episode_metadata_json(
    metadata: Mapping[str, Any], *, t_start_s: float, object_names: Sequence[str]
) -> str:
    """The caller's ``metadata`` (checked with :func:`check_metadata_keys` first) with the
    recorder's keys in front, as JSON; numpy values are converted, NaN/inf refused."""
    full = {
        "format": tp.EPISODE_FORMAT,
        "format_version": tp.EPISODE_FORMAT_VERSION,
        "s2r_version": __version__,
        "t_start_s": float(t_start_s),
        "object_names": list(object_names),
        **dict(metadata),
    }
    try:
        return json.dumps(full, default=json_default, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"episode metadata: not JSON serialisable: {err}") from err
