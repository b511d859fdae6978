"""Trivial module-level work for the execution layer's tests (imported by name in workers:
spawned pool processes inherit ``sys.path``, Ray workers get this folder on ``PYTHONPATH``)."""

from __future__ import annotations

import os
import time

_OFFSET: int | None = None
_INITS = 0


def init(offset: int) -> None:
    global _OFFSET, _INITS
    _OFFSET = offset
    _INITS += 1


def add_offset(x: int) -> tuple[int, int, int]:
    """(x + offset, this process's pid, how many times init ran in it)."""
    assert _OFFSET is not None, "init did not run in this worker"
    return x + _OFFSET, os.getpid(), _INITS


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"item {x}: refused")
    return x


def slow_after_zero(x: int) -> int:
    """Item 0 at once, every other one in 60 s: a run to stop early."""
    if x:
        time.sleep(60.0)
    return x
