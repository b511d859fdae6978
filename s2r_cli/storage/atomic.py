"""Crash- and Ctrl-C-safe file updates.

A file that indexes finished work (``session.json``) must never be seen half written: it is
written to a temporary file beside it, flushed to disk and moved over the old one with
``os.replace`` (atomic on POSIX within one filesystem). A Ctrl-C that arrives during the write
is *deferred* until the write is complete (:func:`deferred_sigint`), so the interrupted program
still leaves the new, complete index behind and then stops as the user asked.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType


@contextlib.contextmanager
def deferred_sigint() -> Iterator[None]:
    """Hold back SIGINT for the duration of the block, then deliver it to the previous handler.

    Only the main thread can swap signal handlers; elsewhere (and if handlers cannot be
    installed) the block runs unprotected, which is still atomic thanks to ``os.replace``.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[tuple[int, FrameType | None]] = []

    def _hold(signum: int, frame: FrameType | None) -> None:
        received.append((signum, frame))

    try:
        previous = signal.signal(signal.SIGINT, _hold)
    except ValueError:  # not the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            signum, frame = received[0]
            if callable(previous):
                previous(signum, frame)  # default_int_handler raises KeyboardInterrupt here
            elif previous == signal.SIG_DFL:
                os.kill(os.getpid(), signal.SIGINT)


def fsync_dir(path: Path) -> None:
    """Flush a directory entry (after a rename) to disk; best effort where unsupported."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically: readers see the old or the new file, never a
    mix, even after a crash, a full disk or a Ctrl-C (deferred until the replace is done)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    with deferred_sigint():
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        fsync_dir(path.parent)
