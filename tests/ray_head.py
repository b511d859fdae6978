"""A real local Ray head for the tests: started with ``ray start --head --block`` in its own
process group (2 CPUs, loopback only, no dashboard, a short temporary directory: Ray's unix
sockets live there and their paths must stay short), stopped by killing that group, checked
to leave no process behind.

Ray rewrites 127.0.0.1 to the machine's outward address unless
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``; it is read when ``ray`` is imported, so this module
sets it at import (test collection, before any test imports ray) for the test process, and
the head inherits it. The head's workers get this folder on ``PYTHONPATH`` (parallel_work).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

TESTS = Path(__file__).resolve().parent
RAY = Path(sys.executable).with_name("ray")
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 20.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _procs() -> dict[int, tuple[int, int, str]]:
    """pid -> (ppid, pgid, command line) of every process."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if stat[0] != "Z":  # zombies are gone but for their exit status
            out[int(d.name)] = (int(stat[1]), int(stat[2]), cmd.strip())
    return out


class RayHead:
    def __init__(
        self, proc: subprocess.Popen[bytes], address: str, temp_dir: Path, log: IO[bytes]
    ) -> None:
        self.proc = proc
        self.log = log
        self.address = address
        self.temp_dir = temp_dir

    def processes(self) -> set[int]:
        """Every live process of this head: its group, and their descendants (Ray workers
        start their own process groups)."""
        procs = _procs()
        mine = {pid for pid, (_, pgid, _) in procs.items() if pgid == self.proc.pid}
        grew = True
        while grew:
            kids = {pid for pid, (ppid, _, _) in procs.items() if ppid in mine} - mine
            mine |= kids
            grew = bool(kids)
        return mine

    def busy_workers(self) -> list[int]:
        """Worker processes running a task now (Ray titles them ``ray::<function>``)."""
        procs = _procs()
        return [
            pid
            for pid in self.processes()
            if pid in procs and procs[pid][2].startswith("ray::_call")
        ]

    def stop(self) -> None:
        from s2r_cli.parallel.ray_connect import disconnect

        disconnect()
        left = self.processes()
        # ``ray start --block`` stops its own processes on SIGTERM (about 2 s); what is still
        # there after STOP_TIMEOUT_S is killed.
        for sig, targets in ((signal.SIGTERM, {self.proc.pid}), (signal.SIGKILL, left)):
            for pid in targets:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while left and time.monotonic() < deadline:
                time.sleep(0.1)
                self.proc.poll()
                alive = _procs()
                left = {pid for pid in left if pid in alive}
            if not left:
                break
        self.proc.wait(timeout=STOP_TIMEOUT_S)
        self.log.close()
        shutil.rmtree(self.temp_dir, ignore_errors=True)
        assert not left, f"Ray processes left behind: {sorted(left)}"


def start_head(num_cpus: int = 2) -> RayHead:
    temp_dir = Path(tempfile.mkdtemp(prefix="s2r-ray-", dir="/tmp"))
    port = free_port()
    env = {
        **os.environ,
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
        "PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")])),
    }
    cmd = [
        str(RAY), "start", "--head", "--block", "--num-cpus", str(num_cpus),
        "--node-ip-address", "127.0.0.1", "--port", str(port), "--temp-dir", str(temp_dir),
        "--include-dashboard=false", "--disable-usage-stats",
    ]  # fmt: skip
    log = open(temp_dir / "ray_start.log", "wb")  # noqa: SIM115 (closed by RayHead.stop)
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    head = RayHead(proc, f"127.0.0.1:{port}", temp_dir, log)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        if "Ray runtime started" in (temp_dir / "ray_start.log").read_text(errors="replace"):
            return head
        time.sleep(0.2)
    text = (temp_dir / "ray_start.log").read_text(errors="replace")
    head.stop()
    raise RuntimeError(f"ray start --head did not come up:\n{text[-3000:]}")


@pytest.fixture(scope="module", name="ray_head")
def ray_head_fixture() -> Iterator[RayHead]:
    """A head for the module's tests (import ``ray_head_fixture``; request ``ray_head``)."""
    pytest.importorskip("ray")
    head = start_head()
    try:
        yield head
    finally:
        head.stop()
