"""An episode's camera images at the dataset's size: cropped by the dataset's framing
(:mod:`s2r_cli.policy.framing`), then the size asked for, checked against the dataset's, and
resized only when one was asked for."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import ExportError
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.export.sidecar import ExportSidecar
from s2r_cli.policy.framing import Framing


def image_hw(size: int | tuple[int, int] | None) -> tuple[int, int] | None:
    """``(height, width)`` of an image size option (an int: square), checked."""
    if size is None:
        return None
    hw = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
    if min(hw) < 8 or max(hw) > 4096:
        raise ExportError(f"image size {hw} (height, width): expected 8..4096 pixels each")
    return hw


def _resize(frames: NDArray[np.uint8], hw: tuple[int, int]) -> NDArray[np.uint8]:
    if frames.shape[1:3] == hw:
        return frames
    import cv2

    h, w = hw
    interp = cv2.INTER_AREA if h * w < frames.shape[1] * frames.shape[2] else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (w, h), interpolation=interp) for f in frames])


def episode_images(
    ep: ExportEpisode,
    sidecar: ExportSidecar,
    hw_request: tuple[int, int] | None,
    framing: Framing,
) -> dict[str, NDArray[np.uint8]]:
    """The episode's images, cropped by ``framing``, at the dataset's size (resized only when a
    size was asked for)."""
    where = f"episode {ep.episode_id} ({ep.source_path})"
    if set(ep.images) != set(sidecar.cameras):
        raise ExportError(
            f"{where}: cameras {sorted(ep.images)}, the dataset has {sorted(sidecar.cameras)}"
        )
    frames = {}
    for cam, recorded in ep.images.items():
        h, w = sidecar.cameras[cam]
        img = framing.apply(recorded)
        if hw_request is not None and hw_request != (h, w):
            raise ExportError(
                f"{where}: the dataset's {cam!r} images are {h}x{w}, not the asked {hw_request}"
            )
        if img.shape[1:3] != (h, w) and hw_request is None:
            kept = "" if framing.crop is None else f" ({framing})"
            raise ExportError(
                f"{where}: camera {cam!r} recorded {img.shape[1]}x{img.shape[2]}{kept}, the "
                f"dataset holds {h}x{w}; pass an image size ({{image_size}} {h}x{w}) to resize"
            )
        frames[cam] = _resize(img, (h, w))
    return frames
