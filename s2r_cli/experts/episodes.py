"""Expert episode files: one deterministic ``.npz`` per episode (fields in docs/FORMATS.md).

The loader validates every field (presence, dtype, shape, finiteness, unit quaternions,
consistency between fields) and names the file and field when something is wrong.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import EpisodeFileError, S2RError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.chunks import check_chunk
from s2r_cli.geometry.pose import check_pose
from s2r_cli.storage.npz import write_npz


@dataclass(frozen=True, eq=False)
class ExpertEpisode:
    """One expert demonstration generated in simulation. Times in seconds from episode start."""

    episode_id: int
    task: str
    instruction: str
    seed: int
    success: bool
    executor: str
    object_names: tuple[str, ...]
    init_object_poses: F64  # (n_obj, 7) T_base_object
    init_q_rad: F64  # (7,)
    init_T_base_tcp: F64  # (7,)
    chunks: F64  # (m, k, 8)
    target_T_base_tcp: F64  # (m*k, 7)
    target_gripper: F64  # (m*k,)
    t_s: F64  # (N,)
    T_base_tcp: F64  # (N, 7) measured
    q_rad: F64  # (N, 7)
    gripper_width_m: F64  # (N,)
    object_poses: F64  # (N, n_obj, 7)
    action_t_s: F64  # (m*k,)
    images: NDArray[np.uint8] | None = None  # (m*k, H, W, 3)
    extra: dict[str, Any] | None = None  # free-form metadata (attempts, reason, ...)

    @property
    def n_actions(self) -> int:
        return int(self.chunks.shape[0] * self.chunks.shape[1])

    def object_index(self, name: str) -> int:
        return self.object_names.index(name)


_META_KEYS = ("episode_id", "task", "instruction", "seed", "success", "executor", "object_names")
_ARRAY_FIELDS = tuple(f.name for f in fields(ExpertEpisode) if f.name not in (*_META_KEYS, "extra"))


def episode_filename(episode_id: int) -> str:
    return f"episode_{episode_id:06d}.npz"


def save_episode(path: Path, ep: ExpertEpisode, s2r_version: str) -> None:
    """Write ``ep`` to ``path`` (atomic, byte-deterministic)."""
    meta = {k: getattr(ep, k) for k in _META_KEYS}
    meta["object_names"] = list(ep.object_names)
    meta["s2r_version"] = s2r_version
    meta["extra"] = ep.extra or {}
    arrays: dict[str, np.ndarray] = {
        "meta": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    }
    for name in _ARRAY_FIELDS:
        value = getattr(ep, name)
        if value is not None:
            arrays[name] = value
    write_npz(path, arrays)


def _fail(path: Path, field: str, what: str) -> EpisodeFileError:
    return EpisodeFileError(f"{path}: field {field!r} {what}")


def load_episode(path: Path, *, with_images: bool = True) -> ExpertEpisode:
    """Read and validate one episode file."""
    path = Path(path)
    if not path.is_file():
        raise EpisodeFileError(f"{path}: episode file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            raw = {n: npz[n] for n in names if with_images or n != "images"}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise EpisodeFileError(f"{path}: not a readable episode file ({exc})") from None
    if "meta" not in raw:
        raise _fail(path, "meta", "is missing")
    try:
        meta = json.loads(raw["meta"].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise _fail(path, "meta", "is not valid JSON") from None
    for key in _META_KEYS:
        if key not in meta:
            raise _fail(path, f"meta.{key}", "is missing")
    required = [f for f in _ARRAY_FIELDS if f != "images"]
    for name in required:
        if name not in raw:
            raise _fail(path, name, "is missing")
    arr = {n: np.asarray(raw[n], dtype=np.float64) for n in required}
    n_obj = len(meta["object_names"])
    chunks = arr["chunks"]
    if chunks.ndim != 3 or chunks.shape[2] != 8:
        raise _fail(path, "chunks", f"has shape {chunks.shape}, expected (m, k, 8)")
    n_act = chunks.shape[0] * chunks.shape[1]
    n = len(arr["t_s"])
    expected = {
        "init_object_poses": (n_obj, 7),
        "init_q_rad": (7,),
        "init_T_base_tcp": (7,),
        "target_T_base_tcp": (n_act, 7),
        "target_gripper": (n_act,),
        "t_s": (n,),
        "T_base_tcp": (n, 7),
        "q_rad": (n, 7),
        "gripper_width_m": (n,),
        "object_poses": (n, n_obj, 7),
        "action_t_s": (n_act,),
    }
    for name, shape in expected.items():
        if arr[name].shape != shape:
            raise _fail(path, name, f"has shape {arr[name].shape}, expected {shape}")
        if not np.all(np.isfinite(arr[name])):
            raise _fail(path, name, "contains NaN or inf")
    if n < 2 or np.any(np.diff(arr["t_s"]) <= 0):
        raise _fail(path, "t_s", "must hold >= 2 strictly increasing stamps")
    try:
        for name in (
            "init_object_poses",
            "init_T_base_tcp",
            "target_T_base_tcp",
            "T_base_tcp",
            "object_poses",
        ):
            arr[name] = check_pose(arr[name], name)
        for t, chunk in enumerate(chunks):
            chunks[t] = check_chunk(chunk, f"chunk {t}")
    except S2RError as exc:
        raise EpisodeFileError(f"{path}: {exc}") from None
    images = raw.get("images")
    if images is not None and (
        images.dtype != np.uint8
        or images.ndim != 4
        or images.shape[0] != n_act
        or images.shape[3] != 3
    ):
        raise _fail(
            path,
            "images",
            f"has {images.dtype} {images.shape}, expected uint8 ({n_act}, H, W, 3)",
        )
    return ExpertEpisode(
        episode_id=int(meta["episode_id"]),
        task=str(meta["task"]),
        instruction=str(meta["instruction"]),
        seed=int(meta["seed"]),
        success=bool(meta["success"]),
        executor=str(meta["executor"]),
        object_names=tuple(meta["object_names"]),
        images=images,
        extra=meta.get("extra") or {},
        **{k: v for k, v in arr.items() if k != "chunks"},
        chunks=chunks,
    )
