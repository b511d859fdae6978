"""Helper processes of the lab (MuJoCo server, renderer) that never outlive their parent.

A helper is a fresh interpreter (``python -m <module>``) joined to the parent by a socket pair
wrapped in a ``multiprocessing`` :class:`Connection`. Not ``multiprocessing.Process``: its
``spawn`` start method re-imports the parent's ``__main__``, so any script that builds a lab at
module level without an ``if __name__ == "__main__"`` guard would crash (seen here), and its
``fork`` method would copy a parent that may already run franky's control threads. A fresh
interpreter also gets its own environment (``MUJOCO_GL=egl`` must be set before MuJoCo is
imported).

Lifetime rules:

* the child runs in its own session (``start_new_session``), so the terminal's Ctrl-C reaches
  only the parent, which stops the robot and closes recordings first, then the children;
* the child runs on the ordinary scheduler (:func:`ordinary_scheduling`), whatever its parent's
  thread was raised to;
* the child watches its parent (:class:`ParentWatch`): when the parent dies, even by SIGKILL,
  the child is re-parented and exits within a fraction of a second. ``prctl(PR_SET_PDEATHSIG)``
  is not used: it fires when the parent *thread* that started the child exits, which would kill
  the lab if it had been started from a worker thread;
* the parent (:func:`stop_child`) asks politely, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection
from typing import Any


class ParentWatch:
    """``alive()`` is False once the process that started us has gone (we were re-parented)."""

    def __init__(self, parent_pid: int) -> None:
        self.parent_pid = parent_pid

    def alive(self) -> bool:
        return os.getppid() == self.parent_pid


def spawn_child(
    module: str, env: Mapping[str, str] | None = None
) -> tuple[subprocess.Popen[bytes], Connection]:
    """Start ``python -m module`` with a connection to it; the child calls :func:`child_main`."""
    parent_sock, child_sock = socket.socketpair()
    child_env = dict(os.environ)
    if env:
        child_env.update(env)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", module, str(child_sock.fileno()), str(os.getpid())],
            pass_fds=(child_sock.fileno(),),
            env=child_env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            start_new_session=True,
        )
    except BaseException:
        parent_sock.close()
        raise
    finally:
        child_sock.close()
    return proc, Connection(parent_sock.detach())


def ordinary_scheduling() -> None:
    """Put this process on the ordinary time-sharing scheduler (``SCHED_OTHER``, nice kept).

    A helper inherits its parent's policy: started from a thread that libfranka had raised to
    ``SCHED_FIFO`` 99, a helper ran as a real-time task that never yields its core (see
    ``scheduling.calling_thread_scheduling_kept``, which now keeps the parent's thread
    ordinary; this is the helper's own guarantee). Lowering one's own policy is always
    permitted."""
    with contextlib.suppress(OSError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def child_main(run: Callable[[Connection, ParentWatch], Any]) -> None:
    """Entry point of a helper (``if __name__ == "__main__": child_main(run)``)."""
    ordinary_scheduling()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    fd, parent_pid = int(sys.argv[1]), int(sys.argv[2])
    conn = Connection(fd)
    watch = ParentWatch(parent_pid)
    if not watch.alive():  # the parent died while we were starting
        return
    try:
        run(conn, watch)
    finally:
        with contextlib.suppress(Exception):
            conn.close()


def recv_until(conn: Connection, watch: ParentWatch, poll_s: float = 0.2) -> Any:
    """Block for the next message, but give up (``EOFError``) when the parent is gone."""
    while not conn.poll(poll_s):
        if not watch.alive():
            raise EOFError("parent process is gone")
    return conn.recv()


def stop_child(proc: subprocess.Popen[bytes] | None, grace_s: float = 3.0) -> None:
    """Wait ``grace_s`` for ``proc`` to exit, then SIGTERM, then SIGKILL; never raises."""
    if proc is None:
        return
    for action, wait_s in ((None, grace_s), (proc.terminate, 1.0), (proc.kill, 2.0)):
        with contextlib.suppress(Exception):
            if action is not None:
                action()
            proc.wait(wait_s)
            return
