"""The bag on disk while an episode is recorded: hidden until finished, renamed into place.

Why a temporary folder: the bag is written under ``<bags>/.<name>.partial-<pid>/<name>/``
(hidden; the inner folder already has the final name so the ``.mcap`` file inside is
``<name>.mcap``) and renamed to ``<bags>/<name>`` only by a clean
:meth:`~s2r_cli.recording.writer.EpisodeRecorder.close`. Hence the final path holds a complete
bag or nothing:

* clean close -> ``<bags>/<name>`` (and a previous ``<name>.aborted`` of the same episode is
  removed: the folder then matches the session index);
* abort (an exception or Ctrl-C in the ``with`` block, or
  :meth:`~s2r_cli.recording.writer.EpisodeRecorder.abort`) -> the bag is closed cleanly, marked
  ``s2r.recording: aborted`` in ``metadata.yaml`` and kept at ``<bags>/<name>.aborted``
  (replacing an older one) for inspection; if the bag itself failed (disk full) it is discarded;
* hard crash (SIGKILL, power loss) -> only the hidden partial folder remains; the next
  recorder for the same episode deletes it once its process is gone.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from s2r_cli.errors import BagError
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import typestore
from s2r_cli.recording.paths import PARTIAL_MARK, aborted_path, partial_root
from s2r_cli.storage.atomic import fsync_dir


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: existence check only, nothing is sent
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync_tree(folder: Path) -> None:
    for f in folder.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    fsync_dir(folder)


class PartialBag:
    """One rosbag2 (MCAP, version 9) for the episode bag ``path``, written in this process's
    hidden partial folder. Not thread-safe: one thread at a time uses :attr:`writer`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.aborted_path = aborted_path(path)
        self.root = partial_root(path, os.getpid())
        self.bag = self.root / path.name
        self.writer: Writer | None = None

    def create(
        self, *, with_objects: bool, t_start_ns: int, metadata_cdr: bytes | memoryview
    ) -> dict[str, Connection]:
        """Create the bag, register every topic (the object topics only ``with_objects``),
        write the ``/s2r/episode`` message; the connections by topic name."""
        if self.path.exists():
            raise BagError(f"{self.path}: a bag already exists there; refusing to overwrite it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.remove_stale_partials()
        if self.root.exists():
            raise BagError(f"{self.path}: this process is already recording it")
        self.root.mkdir()
        writer = Writer(self.bag, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
            ts = typestore()
            connections = {
                t.name: writer.add_connection(t.name, t.msgtype, typestore=ts)
                for t in tp.TOPICS
                if t.name not in tp.OBJECT_TOPICS.values() or with_objects
            }
            writer.write(connections[tp.EPISODE], t_start_ns, metadata_cdr)
        except (WriterError, OSError) as err:
            with contextlib.suppress(Exception):
                writer.abort()
            shutil.rmtree(self.root, ignore_errors=True)
            raise BagError(f"{self.path}: cannot create bag: {err}") from err
        self.writer = writer
        return connections

    def finish(self, dest: Path, recording: str, reason: str | None) -> None:
        """Close the writer, mark ``metadata.yaml`` (``s2r.recording``, ``s2r.abort_reason``),
        fsync and rename the bag to ``dest`` (an older bag at :attr:`aborted_path` is replaced).
        Raises on any failure; the caller then :meth:`discard`\\ s."""
        writer = self.writer
        assert writer is not None
        writer.set_custom_data("s2r.format", f"{tp.EPISODE_FORMAT}/{tp.EPISODE_FORMAT_VERSION}")
        writer.set_custom_data("s2r.recording", recording)
        if reason is not None:
            writer.set_custom_data("s2r.abort_reason", reason)
        writer.close()
        _fsync_tree(self.bag)
        if dest == self.aborted_path and dest.exists():
            shutil.rmtree(dest)  # an older aborted attempt of this episode
        os.rename(self.bag, dest)
        self.root.rmdir()
        fsync_dir(dest.parent)

    def discard(self, *, abort_writer: bool) -> None:
        """Delete the partial folder (aborting the writer first when ``abort_writer``)."""
        if abort_writer and self.writer is not None:
            with contextlib.suppress(Exception):
                self.writer.abort()
        shutil.rmtree(self.root, ignore_errors=True)

    def remove_stale_partials(self) -> None:
        """Delete partial folders of this episode left by crashed processes."""
        prefix = f".{self.path.name}{PARTIAL_MARK}"
        for p in self.path.parent.glob(f"{prefix}*"):
            try:
                pid = int(p.name[len(prefix) :])
            except ValueError:
                continue
            if pid != os.getpid() and not _pid_alive(pid):
                shutil.rmtree(p, ignore_errors=True)
