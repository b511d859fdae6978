"""How far the camera's measured object poses lie from the ground truth, in a bag that holds
both (the lab with ``--objects camera``: ``/s2r/objects/measured`` beside ``/s2r/objects``).

Both are written at the same stamps (each camera frame's), so a measured message is compared
with the ground-truth message of its own stamp; a hidden cube's measured pose is its last
sighting (docs/FORMATS.md), so the error includes that staleness.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from s2r_cli.geometry.arrays import F64
from s2r_cli.recording.reader import BagEpisode

#: a measured message and a ground-truth one this close (s) share a frame
_SAME_STAMP_S = 1e-6


def camera_errors_m(bag: BagEpisode) -> F64:
    """Horizontal errors (m) of every cube in every measured message that has a ground-truth
    message at its stamp; empty where the bag lacks either."""
    truth, measured = bag.objects("truth"), bag.objects("camera")
    if not len(truth.t_s) or not len(measured.t_s):
        return np.empty(0)
    i = np.clip(np.searchsorted(truth.t_s, measured.t_s), 0, len(truth.t_s) - 1)
    same = np.abs(truth.t_s[i] - measured.t_s) <= _SAME_STAMP_S
    d = measured.poses[same, :, :2] - truth.poses[i[same], :, :2]
    return np.linalg.norm(d, axis=-1).reshape(-1)


class CameraErrorSummary(NamedTuple):
    """The camera's horizontal error over a session: ``n`` cube sightings in ``episodes``."""

    n: int
    episodes: int
    median_m: float
    p95_m: float
    max_m: float

    def line(self) -> str:
        return (
            f"camera vs ground truth (/s2r/objects/measured against /s2r/objects): median "
            f"{self.median_m * 1000:.1f} mm, p95 {self.p95_m * 1000:.1f} mm, max "
            f"{self.max_m * 1000:.1f} mm horizontal over {self.n} cube poses in {self.episodes} "
            "episode(s) (a hidden cube counts at its last sighting)"
        )


def summarise_camera_errors(bags: Iterable[BagEpisode]) -> CameraErrorSummary | None:
    """The :class:`CameraErrorSummary` of ``bags``, ``None`` where none holds both tracks."""
    per_bag = [e for e in (camera_errors_m(b) for b in bags) if e.size]
    if not per_bag:
        return None
    e = np.concatenate(per_bag)
    return CameraErrorSummary(
        int(e.size),
        len(per_bag),
        float(np.median(e)),
        float(np.percentile(e, 95)),
        float(e.max()),
    )
