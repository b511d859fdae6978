"""``--camera recorded:BAG``: the fr3 backend's camera fed the frames of a recorded episode bag.

A dry run of a real cell's whole pipeline without a camera: point ``fr3`` at a robot (an FR3,
or the lab's server on a loopback address), and the camera plays back the frames another run
recorded. One frame per :meth:`capture` (the recorder's frame at each action start and at the
episode end, as when the bag was recorded), so replaying the bag's own expert shows each action
the frame it was recorded with; :meth:`frame` (a perception look between captures) shows the
next frame to be captured, and the last one once all are used.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import BackendError, BagError

#: the ``--camera`` prefix that selects this camera
RECORDED_PREFIX = "recorded:"


class RecordedCamera:
    """:class:`~s2r_cli.backends.base.Camera` playing back ``/camera/color/image_raw`` of the
    episode bag at ``path``, fitted to ``width x height`` (see the module docstring)."""

    def __init__(self, path: Path | str, width: int, height: int, name: str = "front") -> None:
        from s2r_cli.backends.franky.fr3 import fit_frame
        from s2r_cli.recording.reader import read_episode_bag

        self.name, self.width, self.height = name, int(width), int(height)
        self.path = Path(path)
        try:
            bag = read_episode_bag(self.path)
            frames = bag.images(range(bag.n_images))
        except BagError as exc:
            raise BackendError(f"camera {RECORDED_PREFIX}{self.path}: {exc}") from None
        if not len(frames):
            raise BackendError(f"camera {RECORDED_PREFIX}{self.path}: the bag holds no frame")
        self._frames = [fit_frame(f, self.width, self.height) for f in frames]
        self._next = 0
        self._lock = threading.Lock()

    @property
    def captured(self) -> int:
        """Frames handed out by :meth:`capture` so far."""
        return self._next

    def frame(self) -> NDArray[np.uint8]:
        with self._lock:
            return self._frames[min(self._next, len(self._frames) - 1)].copy()

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        with self._lock:
            image = self._frames[min(self._next, len(self._frames) - 1)]
            self._next += 1
        return image.copy

    def close(self) -> None:
        pass


def is_recorded(device: int | str) -> bool:
    return isinstance(device, str) and device.startswith(RECORDED_PREFIX)


def recorded_camera(device: str, width: int, height: int, name: str) -> RecordedCamera:
    return RecordedCamera(device[len(RECORDED_PREFIX) :], width, height, name)
