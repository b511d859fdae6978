"""The s2r process and the lab's helpers stay on the ordinary scheduler.

libfranka's ``Robot`` constructor raises the calling thread to ``SCHED_FIFO`` 99 and leaves it
there; every process started from that thread afterwards inherited it. In the test suite a
``while True: pass`` load process so became a real-time hog, and the lab renderer (pinned by
llvmpipe to the same core) was starved for over 60 s: "lab renderer did not start within 60 s",
3 of 4 fresh-clone runs after the first lab test module (docs/ARCHITECTURE.md, "Helper processes
and the scheduler").
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from s2r_cli.backends.lab.backend import LabBackend
from s2r_cli.backends.lab.server import LabServer
from s2r_cli.config import Config
from s2r_cli.scheduling import calling_thread_scheduling_kept


def policy_of(pid: int) -> int:
    """The scheduling policy of a process's main thread (field 41 of /proc/PID/stat)."""
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(stat[41 - 3])


def fifo_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def test_the_guard_restores_a_thread_raised_inside_it() -> None:
    if not fifo_allowed():
        pytest.skip("setting SCHED_FIFO needs CAP_SYS_NICE (CI runs as root)")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    with calling_thread_scheduling_kept():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))  # what libfranka does
    assert (os.sched_getscheduler(0), os.sched_getparam(0)) == before
    with pytest.raises(RuntimeError), calling_thread_scheduling_kept():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        raise RuntimeError("connect failed")
    assert (os.sched_getscheduler(0), os.sched_getparam(0)) == before


@pytest.mark.slow
def test_connecting_franky_leaves_the_calling_thread_ordinary() -> None:
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    with LabBackend(Config()) as lab:
        lab.driver.state()
        assert os.sched_getscheduler(0) == os.SCHED_OTHER, "franky's connect raised this thread"
        assert all(policy_of(pid) == os.SCHED_OTHER for pid in lab.pids)


@pytest.mark.slow
def test_a_helper_started_from_a_real_time_thread_runs_ordinary() -> None:
    if not fifo_allowed():
        pytest.skip("setting SCHED_FIFO needs CAP_SYS_NICE (CI runs as root)")
    cfg = Config()
    found: dict[str, int] = {}

    def start_from_fifo_thread() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))  # this thread only
        with LabServer(cfg.scene, cfg.camera, cfg.robot.ready_q_rad) as server:
            assert server.pid is not None
            found["policy"] = policy_of(server.pid)

    worker = threading.Thread(target=start_from_fifo_thread)
    worker.start()
    worker.join(120)
    assert found == {"policy": os.SCHED_OTHER}
