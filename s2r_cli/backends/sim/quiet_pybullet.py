"""Import PyBullet without its "pybullet build time" banner.

The banner is printed by the C extension at import, bypassing Python's streams, so it lands in
the middle of command output (and of ``--help``). Import ``p`` from here instead.
"""

from __future__ import annotations

import ctypes
import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        import pybullet

        ctypes.CDLL(None).fflush(None)  # C stdio buffers the banner when output is a pipe
        return pybullet
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


p = _import_quietly()
