"""The calling thread's scheduling, kept across libraries that raise it to real time."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator


@contextlib.contextmanager
def calling_thread_scheduling_kept() -> Iterator[None]:
    """Restore the calling thread's scheduling policy and priority on the way out.

    Two libraries s2r calls raise the calling thread to ``SCHED_FIFO`` at priority 99 and leave
    it there: libfranka's ``Robot`` constructor (measured: ``(0, 0)`` before ``franky.Robot``,
    ``(1, 99)`` after) and LeRobot's dataset writing (its video encoding; the same figures
    around ``export-lerobot``). franky runs every motion's 1 kHz loop in a thread of its own, which libfranka
    raises again, so the caller's thread does not need it, and keeping it is harmful: the
    s2r main thread (planning, recording, Python) would compete with the control loop at its
    own priority, and every process started from it afterwards inherits ``SCHED_FIFO`` 99. In the
    test suite that made a ``while True: pass`` load process a real-time hog that starved the
    lab's renderer (pinned by llvmpipe to the same core) for over 60 s: "lab renderer did not
    start within 60 s" (docs/ARCHITECTURE.md, "Helper processes and the scheduler")."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
                os.sched_setscheduler(0, policy, param)
