"""Where an episode bag lives while it is recorded, when finished, and when aborted.

Kept free of heavy imports so that the session index can use the same names.
"""

from __future__ import annotations

from pathlib import Path

ABORTED_SUFFIX = ".aborted"
PARTIAL_MARK = ".partial-"


def aborted_path(final_path: Path) -> Path:
    """``bags/episode_000000`` -> ``bags/episode_000000.aborted``: the last aborted attempt."""
    return final_path.with_name(final_path.name + ABORTED_SUFFIX)


def partial_root(final_path: Path, pid: int) -> Path:
    """The hidden folder a process ``pid`` records into: ``bags/.episode_000000.partial-<pid>``."""
    return final_path.parent / f".{final_path.name}{PARTIAL_MARK}{pid}"
