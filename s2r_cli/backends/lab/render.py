"""The lab's camera: MuJoCo offscreen rendering in a helper process, one frame on request.

Why a separate process, and only on demand (measured on this 2-core machine: docs/ARCHITECTURE.md, "The lab"): a
render thread inside the franky-sim server process slows the simulation several-fold (the
server loop is Python: GIL contention), and even a separate process rendering continuously
steals the CPU the 1 kHz loop needs. So the renderer sleeps until asked, draws the scene at the
joint state the server reports at that moment, and runs llvmpipe single-threaded
(``LP_NUM_THREADS=1``). ``MUJOCO_GL=egl`` is set in the helper's environment before MuJoCo is
imported (it is read at import time); a MuJoCo ``Renderer`` works only in the thread that made it,
which is the helper's only thread.
"""

from __future__ import annotations

import atexit
import contextlib
import subprocess
import threading
import time
import weakref
import xml.etree.ElementTree as ET
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.lab.child_process import (
    ParentWatch,
    child_main,
    recv_until,
    spawn_child,
    stop_child,
)
from s2r_cli.backends.lab.scene import CAMERA_NAME
from s2r_cli.backends.lab.server import LabServer
from s2r_cli.errors import BackendError

RENDER_ENV = {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "LP_NUM_THREADS": "1"}


@dataclass(frozen=True)
class LabRenderOptions:
    """Image quality vs render time (llvmpipe, 256x256, loaded 2-core machine: shadows on
    ~0.21 s, off ~0.07-0.09 s per frame; 8x anti-aliasing adds ~25 %). Shadows are off by
    default so frames grabbed at every action do not stall the episode."""

    shadows: bool = False
    shadow_size: int = 2048
    msaa_samples: int = 4


def render_xml(xml: str, options: LabRenderOptions) -> str:
    """The server's MJCF with the renderer's quality settings."""
    root = ET.fromstring(xml)
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    quality = visual.find("quality")
    if quality is None:
        quality = ET.SubElement(visual, "quality")
    quality.set("shadowsize", str(options.shadow_size if options.shadows else 0))
    quality.set("offsamples", str(max(0, options.msaa_samples)))
    return ET.tostring(root, encoding="unicode")


def _render_main(conn: Connection, watch: ParentWatch) -> None:
    try:
        import mujoco  # after the environment above: the GL backend is chosen at import

        xml, camera, width, height = recv_until(conn, watch)
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, height=height, width=width)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=camera)
        renderer.render()  # first frame compiles shaders: do it before anyone waits for it
        conn.send(("ready", None))
    except EOFError:
        return
    except Exception as exc:
        with contextlib.suppress(Exception):
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        while True:
            try:
                msg = recv_until(conn, watch)
            except EOFError:
                return
            if msg[0] == "stop":
                return
            try:
                qpos = np.asarray(msg[1], dtype=np.float64)
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                mujoco.mj_camlight(model, data)
                renderer.update_scene(data, camera=camera)
                reply: Any = ("ok", renderer.render().copy())
            except Exception as exc:
                reply = ("error", f"{type(exc).__name__}: {exc}")
            conn.send(reply)
    finally:
        with contextlib.suppress(Exception):
            renderer.close()


def _shutdown(proc: subprocess.Popen[bytes], conn: Connection, lock: threading.Lock) -> None:
    with contextlib.suppress(Exception), lock:
        conn.send(("stop",))
    with contextlib.suppress(Exception):
        conn.close()
    stop_child(proc)


class LabRenderer:
    """Renders the lab scene (the server's MJCF) from ``qpos`` in a helper process."""

    def __init__(
        self,
        width: int,
        height: int,
        options: LabRenderOptions = LabRenderOptions(),
        start_timeout_s: float = 60.0,
    ) -> None:
        """Starts the helper at once (imports and EGL set-up overlap the server's start);
        :meth:`init` hands it the scene."""
        self.width, self.height = int(width), int(height)
        self.options = options
        self._start_timeout_s = start_timeout_s
        self._lock = threading.Lock()
        self._proc, self._conn = spawn_child(__name__, env=RENDER_ENV)
        self._finalizer = weakref.finalize(self, _shutdown, self._proc, self._conn, self._lock)
        atexit.register(self._finalizer)
        self._ready = False

    def init(self, xml: str, camera: str = CAMERA_NAME) -> None:
        try:
            self._conn.send((render_xml(xml, self.options), camera, self.width, self.height))
            t_end = time.monotonic() + self._start_timeout_s
            while not self._conn.poll(0.05):
                if self._proc.poll() is not None:
                    raise BackendError(
                        f"lab renderer exited during start (exit code {self._proc.returncode})"
                    )
                if time.monotonic() > t_end:
                    raise BackendError(
                        f"lab renderer did not start within {self._start_timeout_s:.0f} s"
                    )
            kind, payload = self._conn.recv()
        except (EOFError, BrokenPipeError, OSError) as exc:
            raise BackendError(
                f"lab renderer is gone during start ({type(exc).__name__})"
            ) from None
        if kind != "ready":
            raise BackendError(f"lab renderer failed to start (MUJOCO_GL=egl): {payload}")
        self._ready = True

    def render(self, qpos: NDArray[np.float64], timeout_s: float = 30.0) -> NDArray[np.uint8]:
        if not self._ready:
            raise BackendError("lab renderer is not initialised")
        with self._lock:
            try:
                self._conn.send(("render", qpos))
                if not self._conn.poll(timeout_s):
                    raise BackendError(f"lab renderer did not answer within {timeout_s:.0f} s")
                kind, payload = self._conn.recv()
            except (EOFError, BrokenPipeError, OSError) as exc:
                raise BackendError(f"lab renderer is gone ({type(exc).__name__})") from None
        if kind != "ok":
            raise BackendError(f"lab renderer: {payload}")
        return np.asarray(payload, dtype=np.uint8)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def close(self) -> None:
        self._finalizer()
        with contextlib.suppress(Exception):
            atexit.unregister(self._finalizer)


class LabCamera:
    """:class:`~s2r_cli.backends.base.Camera` of the lab: the fixed MuJoCo camera, on demand.

    :meth:`frame` blocks for one render. :meth:`capture` takes the scene state *now* (one
    round trip to the server, ~1 ms) and returns a function that renders it, so the robot can
    keep moving meanwhile: the image shows the instant of the capture, however late it is drawn.
    """

    def __init__(self, server: LabServer, renderer: LabRenderer, name: str = "front") -> None:
        self.name = name
        self.width = renderer.width
        self.height = renderer.height
        self._server = server
        self._renderer = renderer
        self._pool: ThreadPoolExecutor | None = None
        #: sim time of the state the last frame (of :meth:`frame`) shows
        self.last_sim_time_s: float | None = None

    def frame(self) -> NDArray[np.uint8]:
        t_sim, qpos = self._server.qpos()
        img = self._renderer.render(qpos)
        self.last_sim_time_s = t_sim
        return img

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        """Snapshot the scene now (one server round trip); the returned function renders it
        (blocking, callable from any thread; frames render one at a time)."""
        _, qpos = self._server.qpos()
        return lambda: self._renderer.render(qpos)

    def frame_async(self) -> Future[NDArray[np.uint8]]:
        """:meth:`capture` now, rendered on a worker thread; the future yields the image."""
        render = self.capture()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lab-render")
        return self._pool.submit(render)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._renderer.close()


if __name__ == "__main__":
    child_main(_render_main)
