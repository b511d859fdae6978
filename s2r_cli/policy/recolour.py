"""Recolour the two cubes of a camera image by chromaticity: red pixels blue and blue red.

One function shared by ``export-lerobot --colour-swap`` (:mod:`s2r_cli.export.colour_swap`),
``export-lerobot --target-colour`` and ``lerobot:DIR`` at inference
(:mod:`s2r_cli.policy.framing`), so that an image is recoloured the same way on both sides.

A pixel whose chromaticity ``rgb / (r + g + b)`` lies within :data:`CHROMA_TOLERANCE` of one
cube's colour takes the other's, scaled channel by channel (``rgb * rgb_other / rgb_cube``: the
shading stays); table, robot and background stay. Nothing here imports torch or lerobot.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Largest chromaticity distance (L2 over ``rgb / sum``) of a pixel recoloured as a cube's: the
#: lab's and sim's cube faces lie within 0.05 of their colour, the table 0.4 away.
CHROMA_TOLERANCE = 0.15

RGB = tuple[float, float, float]


def _chroma(rgb: NDArray[np.float64]) -> NDArray[np.float64]:
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1e-9)


def swap_colours(images: NDArray[np.uint8], a: RGB, b: RGB) -> NDArray[np.uint8]:
    """``(..., 3)`` uint8 images with the pixels of colour ``a`` recoloured ``b`` and back
    (``a``, ``b``: rgb in 0..1, every channel > 0)."""
    px = images.astype(np.float64)
    out = px.copy()
    ca, cb = np.asarray(a), np.asarray(b)
    chroma = _chroma(px)
    for src, dst in ((ca, cb), (cb, ca)):
        mask = np.linalg.norm(chroma - _chroma(src), axis=-1) < CHROMA_TOLERANCE
        out[mask] = px[mask] * (dst / src)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
