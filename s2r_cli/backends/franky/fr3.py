"""``fr3``: a real Franka FR3 through franky, a real RGB camera, and a human operator.

Shares the robot path with ``lab`` line for line (:class:`FrankyDriver`); only the camera
(:class:`OpenCVCamera`, or a recorded bag's frames: ``--camera recorded:BAG``), the operator (:class:`HumanOperator`, rich prompts) and the object
poses (unknown: ``None``) differ. Construction validates everything and fails with one line
naming what is missing: the robot's address (within ``connect_timeout_s``), then the camera.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.franky.config import FrankyDriverConfig
from s2r_cli.backends.franky.driver import FrankyDriver
from s2r_cli.backends.franky.recorded_camera import RecordedCamera, is_recorded, recorded_camera
from s2r_cli.config import Config
from s2r_cli.errors import BackendError, InputError
from s2r_cli.geometry.arrays import F64
from s2r_cli.tasks import task_by_name


def _parse_device(device: int | str) -> int | str:
    if isinstance(device, int):
        return device
    text = str(device).strip()
    if not text:
        raise BackendError("camera: empty device (give an index like 0 or a path like /dev/video0)")
    return int(text) if text.isdigit() else text


def fit_frame(img: NDArray[np.uint8], width: int, height: int) -> NDArray[np.uint8]:
    """Centre-crop ``img`` to the aspect ratio of ``width x height``, then resize (no distortion)."""
    import cv2

    h, w = img.shape[:2]
    if (w, h) == (width, height):
        return img
    target = width / height
    if w / h > target:  # too wide
        cw = round(h * target)
        x0 = (w - cw) // 2
        img = img[:, x0 : x0 + cw]
    else:
        ch = round(w / target)
        y0 = (h - ch) // 2
        img = img[y0 : y0 + ch]
    return np.ascontiguousarray(cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA))


class OpenCVCamera:
    """:class:`~s2r_cli.backends.base.Camera` over an OpenCV capture device (index or path).

    A grab thread keeps only the newest frame, so :meth:`frame` returns what the camera sees
    now, not a frame that waited in the driver's buffer. Frames are RGB, centre-cropped and
    resized to ``width x height``.
    """

    def __init__(
        self,
        device: int | str,
        width: int,
        height: int,
        name: str = "front",
        open_timeout_s: float = 5.0,
    ) -> None:
        import cv2

        self.name, self.width, self.height = name, int(width), int(height)
        self.device = _parse_device(device)
        if isinstance(self.device, str) and not os.path.exists(self.device):
            raise BackendError(f"camera {self.device}: no such device")
        self._cap = cv2.VideoCapture(self.device)
        if not self._cap.isOpened():
            self._cap.release()
            raise BackendError(
                f"camera {self.device!r}: cannot be opened (missing or not a camera?)"
            )
        self._cv2 = cv2
        self._latest: NDArray[np.uint8] | None = None
        self._cond = threading.Condition()
        self._running = True
        self._thread = threading.Thread(target=self._grab, name=f"camera-{self.name}", daemon=True)
        self._thread.start()
        with self._cond:
            self._cond.wait_for(
                lambda: self._latest is not None or not self._running, open_timeout_s
            )
        if self._latest is None:
            self.close()
            raise BackendError(
                f"camera {self.device!r}: opened but delivered no frame within {open_timeout_s:g} s"
            )

    def _grab(self) -> None:
        failures = 0
        while self._running:
            ok, bgr = self._cap.read()
            if not ok:
                failures += 1
                if failures > 50:
                    with self._cond:
                        self._running = False
                        self._cond.notify_all()
                    return
                time.sleep(0.02)
                continue
            failures = 0
            with self._cond:
                self._latest = np.asarray(bgr, dtype=np.uint8)
                self._cond.notify_all()

    def _latest_bgr(self) -> NDArray[np.uint8]:
        with self._cond:
            if not self._running or self._latest is None:
                raise BackendError(f"camera {self.device!r}: stopped delivering frames")
            return self._latest

    def _convert(self, bgr: NDArray[np.uint8]) -> NDArray[np.uint8]:
        rgb = np.asarray(self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB), dtype=np.uint8)
        return fit_frame(rgb, self.width, self.height)

    def frame(self) -> NDArray[np.uint8]:
        return self._convert(self._latest_bgr())

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        """The newest frame now; colour conversion and resizing happen when it is called."""
        bgr = self._latest_bgr()  # the grab thread replaces, never mutates, this array
        return lambda: self._convert(bgr)

    def close(self) -> None:
        self._running = False
        if (
            getattr(self, "_thread", None) is not None
            and self._thread is not threading.current_thread()
        ):
            self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self._cap.release()


class _EOFRaising:
    """rich re-prompts forever on an exhausted stream; make end-of-input an ``EOFError`` (as
    ``input()`` does on a closed stdin)."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    def readline(self) -> str:
        line = self._stream.readline()
        if not line:
            raise EOFError
        return line


class HumanOperator:
    """:class:`~s2r_cli.backends.base.World` of the real cell: a person answering prompts.

    Object poses are unknown (``None``); a placement returns ``None`` (nobody measures where the
    cube really went); success is asked. ``console``/``stream`` can be injected (tests, other UIs).
    """

    def __init__(
        self, cfg: Config, console: Any | None = None, stream: TextIO | None = None
    ) -> None:
        from rich.console import Console

        self.object_names: tuple[str, ...] = tuple(c.name for c in cfg.scene.cubes)
        self.console = console if console is not None else Console()
        self._stream = stream

    def object_poses(self) -> dict[str, F64] | None:
        return None

    def _confirm(self, question: str) -> bool:
        from rich.prompt import Confirm

        stream = None if self._stream is None else _EOFRaising(self._stream)
        try:
            return bool(Confirm.ask(question, console=self.console, stream=stream))  # type: ignore[arg-type]
        except EOFError:
            raise BackendError("operator prompt: no input (stdin closed)") from None

    def place_object(self, name: str, T_base_object: F64) -> F64 | None:
        if name not in self.object_names:
            raise InputError(f"no object {name!r}; objects: {', '.join(self.object_names)}")
        p = np.asarray(T_base_object, dtype=np.float64)
        self.console.print(
            f"[bold]Place the {name} cube[/] under the gripper "
            f"(target x={p[0]:.3f} m, y={p[1]:.3f} m in the robot base frame), flat on the table."
        )
        while not self._confirm(f"Is the {name} cube in place?"):
            self.console.print(f"Place the {name} cube under the gripper, then answer y.")
        return None

    def centre_object(self, name: str, T_base_object: F64) -> F64 | None:
        """Camera calibration: the cube centred between the lowered fingertips, by eye."""
        p = np.asarray(T_base_object, dtype=np.float64)
        self.console.print(
            f"[bold]Centre the {name} cube[/] between the fingertips (target x={p[0]:.3f} m, "
            f"y={p[1]:.3f} m), flat on the table, its faces square to the fingers: the gaps on "
            "either side equal."
        )
        while not self._confirm(f"Is the {name} cube centred?"):
            self.console.print(f"Centre the {name} cube between the fingertips, then answer y.")
        return None

    def accept_placement(self, name: str, guidance: str) -> bool:
        """Guided placement: ``guidance`` says how far off the camera measures ``name`` and which
        way to move it; the operator may take the placement as it is instead."""
        self.console.print(f"[bold]{guidance}[/]")
        return self._confirm(f"Take the {name} cube as it is (n: you move it as told)?")

    def move_object(self, name: str, correction_xy_m: F64, message: str) -> F64 | None:
        """The operator moves ``name`` as ``message`` says; nobody measures where it went."""
        while not self._confirm(f"Have you moved the {name} cube as told?"):
            self.console.print(message)
        return None

    def label_success(self, task: str, initial_poses: dict[str, F64]) -> tuple[bool, str]:
        t = task_by_name(task)
        ok = self._confirm(
            f"Did the robot {t.instruction} (and leave the {t.other_color} cube in place)?"
        )
        return ok, f"operator answered {'yes' if ok else 'no'}"


class FR3Backend:
    """The ``fr3`` backend: ``driver`` (robot path, as ``lab``), ``camera``, ``world`` (human)."""

    name = "fr3"
    #: a real FR3 keeps its own 1 kHz loop (libfranka's reflex reports a missed cycle)
    realtime = None

    def __init__(
        self,
        cfg: Config,
        robot_ip: str,
        camera_device: int | str,
        connect_timeout_s: float = 3.0,
        console: Any | None = None,
        stream: TextIO | None = None,
        driver_overrides: dict[str, Any] | None = None,
    ) -> None:
        if not robot_ip or not str(robot_ip).strip():
            raise InputError("{robot_ip}: empty; give the FR3's address, e.g. 172.16.0.2")
        self.config = cfg
        self.host = str(robot_ip).strip()
        overrides = {"connect_timeout_s": connect_timeout_s, **(driver_overrides or {})}
        # --- the robot path: identical to lab ---
        self.driver = FrankyDriver(
            FrankyDriverConfig.from_config(cfg, self.host, **overrides), name="fr3"
        )
        try:
            self.camera: OpenCVCamera | RecordedCamera = (
                recorded_camera(
                    str(camera_device), cfg.camera.width, cfg.camera.height, cfg.camera.name
                )
                if is_recorded(camera_device)
                else OpenCVCamera(
                    camera_device, cfg.camera.width, cfg.camera.height, cfg.camera.name
                )
            )
        except BaseException:
            self.driver.close()
            raise
        self.world = HumanOperator(cfg, console=console, stream=stream)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.driver.close()
        self.camera.close()

    def __enter__(self) -> FR3Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
