"""One rosbag2 (MCAP) per episode, written while the robot moves.

Why a writer thread, woken in batches: the driver's sampler calls
:meth:`EpisodeRecorder.on_state` at >= 100 Hz while a motion runs. That call only checks the
sample and appends it (a frozen :class:`RobotState`) to a deque, a few microseconds; CDR
serialisation and file I/O (1 MiB MCAP chunks, images) happen on one background thread, so a
slow disk never delays a state sample or a motion command. The writer is *not* woken per
sample: waking a thread hands it the GIL at once, and the sampler would then wait for the
serialisation anyway (measured: ~100 us per call instead of a few). It drains the deque every
:data:`FLUSH_INTERVAL_S` and releases the GIL between messages (``os.sched_yield``, ~2 us;
``time.sleep(0)`` costs ~90 us of timer slack here). The same thread is the only one touching
the rosbags ``Writer``, which is not thread-safe.

Why a temporary folder, and what an abort or a crash leaves: :mod:`s2r_cli.recording.partial_bag`
(the final path holds a complete bag or nothing). The metadata message:
:mod:`s2r_cli.recording.episode_metadata`.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.interfaces import Connection

from s2r_cli.backends.base import RobotState
from s2r_cli.errors import BagError
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import CdrEncoder, stamp_ns
from s2r_cli.recording.episode_metadata import (
    REQUIRED_METADATA_KEYS,
    RESERVED_METADATA_KEYS,
    check_metadata_keys,
    episode_metadata_json,
)
from s2r_cli.recording.partial_bag import PartialBag
from s2r_cli.storage.atomic import deferred_sigint

__all__ = [
    "FLUSH_INTERVAL_S",
    "REQUIRED_METADATA_KEYS",
    "RESERVED_METADATA_KEYS",
    "EpisodeRecorder",
]

#: How often the writer thread drains what was recorded (seconds). Bounds the data still in
#: memory, not what reaches the bag: close() always writes everything.
FLUSH_INTERVAL_S = 0.05

# Pending item kinds.
_STATE, _TARGET, _CHUNK, _IMAGE, _OBJECTS, _MEASURED = range(6)


def _yield_gil() -> None:
    """Release the GIL for a moment (``os.sched_yield`` releases it around the syscall)."""
    _sched_yield()


_sched_yield = getattr(os, "sched_yield", lambda: None)


def _vector(a: ArrayLike, n: int, what: str) -> NDArray[np.float64]:
    arr = np.array(a, dtype=np.float64)  # a copy: the caller may reuse its buffer
    if arr.shape != (n,):
        raise ValueError(f"{what}: expected shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: contains NaN or inf: {arr.tolist()}")
    return arr


class EpisodeRecorder:
    """Records one episode into one rosbag2 (MCAP, version 9) with the topics of
    :mod:`s2r_cli.recording.topics`. Implements :class:`s2r_cli.backends.base.StateListener`.

    Usage (times on the driver's clock, ``driver.now_s()``)::

        with EpisodeRecorder(bag_path, metadata, t_start_s=driver.now_s(),
                             object_names=world.object_names) as rec:
            rec.record_chunk(t, chunk)
            rec.record_target(t, T_base_tcp, g)
            rec.record_image(t, camera.frame())
            driver.move_joints(q_path, listener=rec)
        rec.result_path   # bags/<name> after a clean exit, bags/<name>.aborted after an exception

    ``metadata`` must hold :data:`REQUIRED_METADATA_KEYS` and be JSON serialisable (numpy
    arrays are converted); it is written once, at open, as the ``/s2r/episode`` String.
    All ``record_*`` methods and :meth:`on_state` may be called from any thread.
    """

    def __init__(
        self,
        path: Path | str,
        metadata: Mapping[str, Any],
        *,
        t_start_s: float,
        object_names: Sequence[str] = (),
    ) -> None:
        self.path = Path(path)
        self._bag = PartialBag(self.path)
        self.aborted_path = self._bag.aborted_path
        check_metadata_keys(metadata)
        self._t_start_ns = stamp_ns(t_start_s, "t_start_s")
        self.object_names: tuple[str, ...] = tuple(object_names)
        if len(set(self.object_names)) != len(self.object_names):
            raise ValueError(f"object_names: duplicates in {list(self.object_names)}")
        self._metadata_json = episode_metadata_json(
            metadata, t_start_s=t_start_s, object_names=self.object_names
        )
        self.metadata: dict[str, Any] = json.loads(self._metadata_json)

        self._lock = threading.Lock()
        self._status: Literal["new", "open", "closed", "aborted", "failed"] = "new"
        self._pending: collections.deque[tuple[int, int, Any]] = collections.deque()
        self._wake = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._counts: dict[str, int] = {}
        self._late_samples = 0
        self._chunk_k: int | None = None
        self._image_shape: tuple[int, ...] | None = None
        self._connections: dict[str, Connection] = {}
        self._encoder = CdrEncoder()
        self.result_path: Path | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> Self:
        """Create the (temporary) bag, register every topic, write the metadata message."""
        if self._status != "new":
            raise RuntimeError(f"{self.path}: recorder already {self._status}")
        self._connections = self._bag.create(
            with_objects=bool(self.object_names),
            t_start_ns=self._t_start_ns,
            metadata_cdr=self._encoder.string(self._metadata_json),
        )
        self._counts = dict.fromkeys(self._connections, 0)
        self._counts[tp.EPISODE] = 1
        self._thread = threading.Thread(target=self._run, name="s2r-bag-writer", daemon=True)
        self._status = "open"
        self._thread.start()
        return self

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> Literal[False]:
        if self._status != "open":
            return False
        if exc is None:
            self.close()
        elif isinstance(exc, KeyboardInterrupt):
            self.abort("interrupted (Ctrl-C)")
        else:
            self.abort(f"{type(exc).__name__}: {exc}")
        return False

    def close(self) -> Path:
        """Finish the bag and move it to its final path (returned)."""
        with deferred_sigint():
            self._stop("closed")
            if self.path.exists():  # cannot happen through s2r; never overwrite
                kept = self._finish(self.aborted_path, "aborted", "final path appeared meanwhile")
                raise BagError(
                    f"{self.path}: appeared while recording; this recording kept at {kept}"
                )
            final = self._finish(self.path, "complete", None)
            if final is None:
                raise BagError(f"{self.path}: recording failed, bag discarded: {self._error}")
            if self.aborted_path.exists():
                shutil.rmtree(self.aborted_path, ignore_errors=True)
            return final

    def abort(self, reason: str) -> Path | None:
        """Stop recording, close the bag cleanly and keep it at :attr:`aborted_path` (returned),
        with ``reason`` in its ``metadata.yaml`` custom data. ``None`` if the bag itself had
        failed and was discarded. Nothing is ever left at :attr:`path`."""
        with deferred_sigint():
            if self._status != "open":
                return self.result_path
            self._stop("aborted")
            return self._finish(self.aborted_path, "aborted", reason)

    def _finish(self, dest: Path, recording: str, reason: str | None) -> Path | None:
        """Close the writer (thread already stopped) and rename the bag to ``dest``; on any
        failure discard the partial bag and return ``None``."""
        assert self._bag.writer is not None
        if self._error is not None:
            self._discard(abort_writer=True)
            return None
        try:
            self._bag.finish(dest, recording, reason)
        except Exception as err:
            self._error = err
            self._discard(abort_writer=False)
            return None
        self.result_path = dest
        return dest

    @property
    def status(self) -> str:
        """``new``, ``open``, ``closed``, ``aborted`` or ``failed``."""
        return self._status

    @property
    def counts(self) -> dict[str, int]:
        """Messages accepted per topic so far."""
        with self._lock:
            return dict(self._counts)

    @property
    def late_samples(self) -> int:
        """State samples that arrived after close/abort and were dropped."""
        return self._late_samples

    # -- recording -----------------------------------------------------------------------------
    def on_state(self, state: RobotState) -> None:
        """StateListener: one measured sample -> /joint_states, /tcp_pose, /gripper/width.

        Kept minimal because it runs in the driver's sampler loop: a stamp and shape check,
        then the sample itself (a frozen :class:`RobotState`; its arrays must not be modified
        afterwards — the drivers build fresh arrays per sample) is appended for the writer
        thread. Values are recorded as measured (no finiteness check here). Never raises for a
        recorder problem (that would break the motion): samples after close are counted in
        :attr:`late_samples`; a write failure is reported by the next ``record_*`` call or
        :meth:`close` on the main thread."""
        t_ns = stamp_ns(state.t_s, "state.t_s")
        for name in ("q_rad", "dq_rad_s", "T_base_tcp"):
            if getattr(getattr(state, name), "shape", None) != (7,):
                raise ValueError(f"state.{name}: expected an array of shape (7,)")
        with self._lock:
            if self._status != "open" or self._error is not None:
                if self._status == "new":
                    raise RuntimeError(f"{self.path}: on_state before open()")
                self._late_samples += 1
                return
            self._pending.append((_STATE, t_ns, state))
            self._counts[tp.JOINT_STATES] += 1
            self._counts[tp.TCP_POSE] += 1
            self._counts[tp.GRIPPER_WIDTH] += 1

    def record_target(self, t_s: float, T_base_tcp: ArrayLike, g: float) -> None:
        """The target of one action, when it starts executing -> /target_pose, /gripper/command."""
        t_ns = stamp_ns(t_s)
        T = _vector(T_base_tcp, 7, "T_base_tcp")
        g = float(g)
        if g not in (0.0, 1.0):
            raise ValueError(f"g: expected 0 (open) or 1 (closed), got {g}")
        self._put(_TARGET, t_ns, (T, g), (tp.TARGET_POSE, tp.GRIPPER_COMMAND))

    def record_chunk(self, t_s: float, chunk: ArrayLike) -> None:
        """An action chunk ``(k, 8)`` as sent to the executor -> /action_chunk. ``k`` is fixed by
        the first chunk of the episode."""
        t_ns = stamp_ns(t_s)
        arr = np.array(chunk, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 8 or arr.shape[0] < 1:
            raise ValueError(f"chunk: expected shape (k, 8), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("chunk: contains NaN or inf")
        with self._lock:
            if self._chunk_k is None:
                self._chunk_k = arr.shape[0]
            elif arr.shape[0] != self._chunk_k:
                raise ValueError(
                    f"chunk: k={arr.shape[0]} but this episode's chunks have k={self._chunk_k}"
                )
        self._put(_CHUNK, t_ns, arr, (tp.ACTION_CHUNK,))

    def record_image(self, t_s: float, rgb: NDArray[np.uint8]) -> None:
        """A camera frame ``(H, W, 3)`` uint8 RGB -> /camera/color/image_raw. The shape is fixed
        by the first frame (one fixed camera)."""
        t_ns = stamp_ns(t_s)
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8:
            raise ValueError(
                f"image: expected a uint8 numpy array, got {getattr(rgb, 'dtype', type(rgb))}"
            )
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
            raise ValueError(f"image: expected shape (H, W, 3), got {rgb.shape}")
        with self._lock:
            if self._image_shape is None:
                self._image_shape = rgb.shape
            elif rgb.shape != self._image_shape:
                raise ValueError(
                    f"image: shape {rgb.shape} differs from this episode's {self._image_shape}"
                )
        self._put(_IMAGE, t_ns, np.array(rgb, dtype=np.uint8, order="C"), (tp.IMAGE,))

    def record_objects(
        self, t_s: float, poses: Mapping[str, ArrayLike], *, measured: bool = False
    ) -> None:
        """``T_base_object`` per object, in :attr:`object_names` order: the ground truth
        (lab/sim) -> /s2r/objects, or ``measured`` by the camera -> /s2r/objects/measured."""
        t_ns = stamp_ns(t_s)
        if not self.object_names:
            raise ValueError("object poses: the recorder was created without object_names")
        if set(poses) != set(self.object_names):
            raise ValueError(
                f"object poses: expected keys {sorted(self.object_names)}, got {sorted(poses)}"
            )
        arr = np.stack([_vector(poses[n], 7, f"pose of {n}") for n in self.object_names])
        if measured:
            self._put(_MEASURED, t_ns, arr, (tp.OBJECTS_MEASURED,))
        else:
            self._put(_OBJECTS, t_ns, arr, (tp.OBJECTS,))

    # -- internals -----------------------------------------------------------------------------
    def _put(self, kind: int, t_ns: int, payload: Any, topics: tuple[str, ...]) -> None:
        with self._lock:
            if self._error is not None:
                raise BagError(f"{self.path}: recording failed: {self._error}")
            if self._status != "open":
                raise BagError(f"{self.path}: recorder is {self._status}, cannot record")
            self._pending.append((kind, t_ns, payload))
            for name in topics:
                self._counts[name] += 1

    def _run(self) -> None:
        writer = self._bag.writer
        enc = self._encoder
        assert writer is not None
        c = self._connections
        pending = self._pending
        try:
            while True:
                self._wake.wait(FLUSH_INTERVAL_S)
                self._wake.clear()
                stopping = self._stopping  # read before the drain: nothing appended is lost
                while pending:
                    kind, t_ns, payload = pending.popleft()
                    if kind == _STATE:
                        st: RobotState = payload
                        width = float(st.gripper_width_m)
                        js = enc.joint_states(t_ns, st.q_rad, st.dq_rad_s, width)
                        writer.write(c[tp.JOINT_STATES], t_ns, js)
                        writer.write(c[tp.TCP_POSE], t_ns, enc.pose_stamped(t_ns, st.T_base_tcp))
                        writer.write(c[tp.GRIPPER_WIDTH], t_ns, enc.gripper_width(t_ns, width))
                    elif kind == _TARGET:
                        T, g = payload
                        writer.write(c[tp.TARGET_POSE], t_ns, enc.pose_stamped(t_ns, T))
                        writer.write(c[tp.GRIPPER_COMMAND], t_ns, enc.gripper_command(t_ns, g))
                    elif kind == _CHUNK:
                        writer.write(c[tp.ACTION_CHUNK], t_ns, enc.action_chunk(payload))
                    elif kind == _IMAGE:
                        writer.write(c[tp.IMAGE], t_ns, enc.image(t_ns, payload))
                    elif kind == _OBJECTS:
                        writer.write(c[tp.OBJECTS], t_ns, enc.objects(t_ns, payload))
                    elif kind == _MEASURED:
                        writer.write(c[tp.OBJECTS_MEASURED], t_ns, enc.objects(t_ns, payload))
                    _yield_gil()  # let a waiting sampler have the GIL between messages
                if stopping:
                    return
        except BaseException as err:  # reported on the main thread by _put / close
            with self._lock:
                self._error = err

    def _stop(self, status: Literal["closed", "aborted"]) -> None:
        with self._lock:
            if self._status != "open":
                raise RuntimeError(f"{self.path}: recorder is {self._status}")
            self._status = status
            self._stopping = True
        self._wake.set()
        assert self._thread is not None
        self._thread.join()

    def _discard(self, *, abort_writer: bool) -> None:
        self._status = "failed"
        self._bag.discard(abort_writer=abort_writer)
