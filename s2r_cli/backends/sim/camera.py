"""The ``sim`` backend's fixed camera, rendered with PyBullet's TinyRenderer on demand."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.backends.sim.client import SimClient
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import camera_matrices
from s2r_cli.geometry.arrays import F64


class SimCamera:
    """:class:`~s2r_cli.backends.base.Camera`: the fixed camera, rendered with TinyRenderer."""

    def __init__(self, sim: SimClient, name: str = "front") -> None:
        self._sim = sim
        self.name = name
        self.width = sim.params.camera_width
        self.height = sim.params.camera_height
        self._light: dict[str, Any] = {}
        self._noise_std = 0.0
        self._noise_rng: np.random.Generator | None = None
        self._set_matrices(*camera_matrices(sim.params))

    def _set_matrices(self, view: list[float], proj: list[float]) -> None:
        self._view, self._proj = view, proj
        V = np.array(view).reshape(4, 4).T  # PyBullet matrices are column-major
        P = np.array(proj).reshape(4, 4).T
        self._PV = P @ V

    def set_look(
        self,
        eye_m: tuple[float, float, float],
        target_m: tuple[float, float, float],
        light: dict[str, Any] | None = None,
    ) -> None:
        """Look from ``eye_m`` at ``target_m`` (base frame), lit by TinyRenderer's ``light``
        keywords (domain randomization; :mod:`s2r_cli.experts.randomize`)."""
        params = replace(self._sim.params, camera_eye_m=eye_m, camera_target_m=target_m)
        self._set_matrices(*camera_matrices(params))
        self._light = dict(light or {})

    def set_noise(self, std: float, rng: np.random.Generator | None) -> None:
        """Gaussian pixel noise of ``std`` 8-bit levels on every frame, drawn from ``rng``."""
        self._noise_std, self._noise_rng = float(std), rng

    def frame(self) -> NDArray[np.uint8]:
        self._sim.require()
        _, _, rgba, _, _ = p.getCameraImage(
            self.width,
            self.height,
            self._view,
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._sim.cid,
            **self._light,
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        rgb = np.ascontiguousarray(img[:, :, :3])
        if self._noise_std > 0 and self._noise_rng is not None:
            noise = self._noise_rng.normal(0.0, self._noise_std, rgb.shape)
            rgb = np.clip(rgb + noise, 0, 255).round().astype(np.uint8)
        return rgb

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        """Simulated time stands still while PyBullet renders: render now."""
        img = self.frame()
        return lambda: img

    def project(self, points_base_m: F64) -> F64:
        """Pixel coordinates ``(N, 2)`` (column u, row v) of base-frame points ``(N, 3)``."""
        pts = np.atleast_2d(np.asarray(points_base_m, dtype=np.float64))
        clip = np.c_[pts, np.ones(len(pts))] @ self._PV.T
        ndc = clip[:, :2] / clip[:, 3:4]
        u = (ndc[:, 0] + 1.0) * 0.5 * self.width
        v = (1.0 - ndc[:, 1]) * 0.5 * self.height
        return np.c_[u, v]

    def close(self) -> None:
        """The camera shares the backend's client; :meth:`SimBackend.close` releases it."""
