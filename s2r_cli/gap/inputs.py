"""What the gap engine compares: one (sim, real) pair per episode, independent of file formats.

:mod:`s2r_cli.gap.pairs` builds these from an expert set and a session; tests and benchmarks
build them directly. Only positions (the first three columns of the poses) enter the metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import InputError
from s2r_cli.geometry.arrays import F64

I64 = NDArray[np.int64]


def _poses(value: ArrayLike, where: str, name: str, min_rows: int = 1) -> F64:
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {name} is not a numeric array ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 7 or arr.shape[0] < min_rows:
        raise InputError(
            f"{where}: {name} has shape {arr.shape}, expected (n >= {min_rows}, 7) poses"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(
            f"{where}: {name} row {int(np.argwhere(~np.isfinite(arr))[0][0])} is not finite"
        )
    arr.setflags(write=False)
    return arr


def _stamps(value: ArrayLike, n: int, where: str, name: str) -> F64:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise InputError(
            f"{where}: {name} has shape {arr.shape}, expected ({n},) to match the poses"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: {name} contains NaN or inf")
    if n > 1 and np.any(np.diff(arr) < 0):
        raise InputError(f"{where}: {name} is not sorted in time")
    arr.setflags(write=False)
    return arr


def _point(value: ArrayLike | None, where: str, name: str) -> F64 | None:
    if value is None:
        return None
    arr: F64 = np.ascontiguousarray(value, dtype=np.float64).ravel()
    if arr.shape == (7,):
        arr = arr[:3].copy()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(
            f"{where}: {name} must be a finite position (3,) or pose (7,), got {np.shape(value)}"
        )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class PairInput:
    """One episode's sim target path and its real measured path (plus optional extras).

    ``sim_T_base_tcp`` ``(M, 7)``: the commanded path (include the start pose first, so that the
    motion to the first target is part of it); ``sim_chunk_index`` ``(M,)``: the chunk of each
    vertex, the segment ending at vertex ``i`` belongs to chunk ``sim_chunk_index[i]``.
    ``real_t_s`` ``(N,)`` and ``real_T_base_tcp`` ``(N, 7)``: the measured TCP path.
    ``success``: task outcome of the real execution. ``placement_error_m``: calibration error of
    the target object (lab: true error; fr3: unknown). ``object_final_sim`` / ``object_final_real``:
    final position of the pushed cube (3,) in sim and real, where known; ``object_init_*`` its
    start positions (they separate the push itself from where calibration put the cube). ``baseline_*``: the same
    expert replayed on ``sim`` with the full executor (the controller's tracking error alone).
    """

    episode_id: int
    task: str
    instruction: str
    sim_T_base_tcp: F64
    sim_chunk_index: I64
    real_t_s: F64
    real_T_base_tcp: F64
    success: bool
    placement_error_m: float | None = None
    object_final_sim: F64 | None = None
    object_final_real: F64 | None = None
    object_init_sim: F64 | None = None
    object_init_real: F64 | None = None
    baseline_t_s: F64 | None = None
    baseline_T_base_tcp: F64 | None = None
    baseline_success: bool | None = None

    def __post_init__(self) -> None:
        where = f"pair for episode {self.episode_id!r}"
        if isinstance(self.episode_id, bool) or not isinstance(self.episode_id, int | np.integer):
            raise InputError(f"{where}: episode_id must be an integer")
        object.__setattr__(self, "episode_id", int(self.episode_id))
        sim = _poses(self.sim_T_base_tcp, where, "sim_T_base_tcp")
        object.__setattr__(self, "sim_T_base_tcp", sim)
        chunk = np.asarray(self.sim_chunk_index)
        if chunk.shape != (len(sim),) or (
            chunk.size and not np.issubdtype(chunk.dtype, np.integer)
        ):
            raise InputError(
                f"{where}: sim_chunk_index has shape {chunk.shape} dtype {chunk.dtype}, "
                f"expected ({len(sim)},) integers"
            )
        if chunk.size and chunk.min() < 0:
            raise InputError(f"{where}: sim_chunk_index must be >= 0")
        chunk = np.ascontiguousarray(chunk, dtype=np.int64)
        chunk.setflags(write=False)
        object.__setattr__(self, "sim_chunk_index", chunk)
        real = _poses(self.real_T_base_tcp, where, "real_T_base_tcp")
        object.__setattr__(self, "real_T_base_tcp", real)
        object.__setattr__(self, "real_t_s", _stamps(self.real_t_s, len(real), where, "real_t_s"))
        if (self.baseline_t_s is None) != (self.baseline_T_base_tcp is None):
            raise InputError(f"{where}: give both baseline_t_s and baseline_T_base_tcp, or neither")
        if self.baseline_T_base_tcp is not None and self.baseline_t_s is not None:
            base = _poses(self.baseline_T_base_tcp, where, "baseline_T_base_tcp")
            object.__setattr__(self, "baseline_T_base_tcp", base)
            object.__setattr__(
                self, "baseline_t_s", _stamps(self.baseline_t_s, len(base), where, "baseline_t_s")
            )
        object.__setattr__(
            self, "object_final_sim", _point(self.object_final_sim, where, "object_final_sim")
        )
        object.__setattr__(
            self, "object_final_real", _point(self.object_final_real, where, "object_final_real")
        )
        for name in ("object_init_sim", "object_init_real"):
            object.__setattr__(self, name, _point(getattr(self, name), where, name))
        if self.placement_error_m is not None:
            pe = float(self.placement_error_m)
            if not math.isfinite(pe) or pe < 0:
                raise InputError(
                    f"{where}: placement_error_m must be finite and >= 0, got {self.placement_error_m!r}"
                )
            object.__setattr__(self, "placement_error_m", pe)
        object.__setattr__(self, "success", bool(self.success))
        if self.baseline_success is not None:
            object.__setattr__(self, "baseline_success", bool(self.baseline_success))

    @property
    def n_chunks(self) -> int:
        return int(self.sim_chunk_index.max()) + 1


@dataclass(frozen=True)
class ExcludedEpisode:
    """An episode that is not among the pairs, and why (listed in every report).

    ``success`` is the task outcome if the session labelled it (e.g. a finished replay whose bag
    is unreadable): it still counts in the success rate. ``None`` when there is no label (an
    aborted replay, an episode of another expert set): listed, not counted.
    """

    episode_id: int | None
    task: str | None
    reason: str
    success: bool | None = None
