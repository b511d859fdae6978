"""One episode to export, as LeRobot frames: what any source hands to the writer."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import ExportError
from s2r_cli.geometry.arrays import F64


@dataclass(frozen=True, eq=False)
class ExportEpisode:
    """One episode as LeRobot frames: frame ``i`` is the moment action ``i`` starts.

    ``images``: camera name -> ``(T, H, W, 3)`` uint8 RGB (empty: an export without images); ``state`` ``(T, 8)``: measured TCP pose
    ``(x, y, z, qx, qy, qz, qw)`` in the base frame + measured gripper width (m); ``action``
    ``(T, 8)``: ``(dx, dy, dz, qx, qy, qz, qw, g)``; ``joints`` ``(T, 7)`` rad; ``action_t_s``
    ``(T,)``: when each action started (s from episode start; gives the action rate).
    ``source_id`` identifies the source episode across runs (resume); ``source_path`` is the
    bag or file it came from. ``env_state`` ``(T, D)``: ``observation.environment_state``
    (:mod:`s2r_cli.policy.env_state`) named by ``env_state_names``, or ``None``.
    """

    episode_id: int
    instruction: str
    images: Mapping[str, NDArray[np.uint8]]
    state: F64
    action: F64
    joints: F64
    action_t_s: F64
    source_id: str
    source_path: str
    env_state: F64 | None = None
    env_state_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        where = f"episode {self.episode_id} ({self.source_path})"
        if not self.instruction:
            raise ExportError(f"{where}: empty instruction (the LeRobot task)")
        n = len(self.action)
        if n < 1:
            raise ExportError(f"{where}: no actions to export")
        for name, arr, tail in (
            ("state", self.state, (8,)),
            ("action", self.action, (8,)),
            ("joints", self.joints, (7,)),
            ("action_t_s", self.action_t_s, ()),
        ):
            if np.shape(arr) != (n, *tail):
                raise ExportError(
                    f"{where}: {name} has shape {np.shape(arr)}, expected {(n, *tail)}"
                )
            if not np.all(np.isfinite(arr)):
                raise ExportError(f"{where}: {name} contains NaN or inf")
        if self.env_state is not None:
            if np.shape(self.env_state) != (n, len(self.env_state_names)):
                raise ExportError(
                    f"{where}: env_state has shape {np.shape(self.env_state)}, expected "
                    f"{(n, len(self.env_state_names))}"
                )
            if not np.all(np.isfinite(self.env_state)):
                raise ExportError(f"{where}: env_state contains NaN or inf")
        if np.any(np.diff(self.action_t_s) < 0):
            raise ExportError(f"{where}: action_t_s is not non-decreasing")
        for cam, img in self.images.items():
            if not cam.replace("_", "").isalnum():
                raise ExportError(f"{where}: camera name {cam!r} must be letters, digits or _")
            if img.dtype != np.uint8 or img.ndim != 4 or img.shape[0] != n or img.shape[3] != 3:
                raise ExportError(
                    f"{where}: camera {cam!r} images are {img.dtype} {img.shape}, "
                    f"expected uint8 ({n}, H, W, 3)"
                )

    @property
    def n_frames(self) -> int:
        return len(self.action)

    @property
    def action_rate_hz(self) -> float | None:
        """1 / median interval between action starts (robust to gripper pauses); None if < 2."""
        if self.n_frames < 2:
            return None
        dt = float(np.median(np.diff(self.action_t_s)))
        return 1.0 / dt if dt > 0 else None
