"""Episodes -> a LeRobot v3.0 dataset, written only through LeRobot's own API.

The engine knows nothing of bags or expert files: it takes :class:`ExportEpisode` values (one
frame per action) from any iterator and writes them with ``LeRobotDataset.create`` (or, to
resume, ``LeRobotDataset(repo_id, root)``, which is how ``lerobot-record --resume`` appends in
0.4.4), ``add_frame`` and ``save_episode``. ``finalize`` runs in a ``finally``: an export that
fails or is interrupted between episodes leaves a dataset that loads, holding every episode
saved so far.

LeRobot's per-episode metadata cannot carry our own fields, so which *source* episode became
which dataset episode is kept in a small sidecar, ``<out>/s2r_export.json``, rewritten
atomically around every ``save_episode``: first with the episode as ``pending``, then as done.
A crash between the two is resolved on resume by comparing with the dataset's own episode count.

torch and lerobot are imported only when a dataset is written (they are the ``s2r[lerobot]``
extra; a robot-side install may lack them).
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import ExportError
from s2r_cli.export.config import ExportConfig
from s2r_cli.export.sidecar import SIDECAR_NAME, ExportSidecar
from s2r_cli.geometry.chunks import ACTION_NAMES

F64 = NDArray[np.float64]

ROBOT_TYPE = "fr3"
STATE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper")
JOINT_NAMES = tuple(f"fr3_joint{i}" for i in range(1, 8))
STATE_KEY = "observation.state"
JOINTS_KEY = "observation.joints"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
INSTALL_HINT = "pip install 's2r[lerobot]'"


@dataclass(frozen=True, eq=False)
class ExportEpisode:
    """One episode as LeRobot frames: frame ``i`` is the moment action ``i`` starts.

    ``images``: camera name -> ``(T, H, W, 3)`` uint8 RGB; ``state`` ``(T, 8)``: measured TCP pose
    ``(x, y, z, qx, qy, qz, qw)`` in the base frame + measured gripper width (m); ``action``
    ``(T, 8)``: ``(dx, dy, dz, qx, qy, qz, qw, g)``; ``joints`` ``(T, 7)`` rad; ``action_t_s``
    ``(T,)``: when each action started (s from episode start; gives the action rate).
    ``source_id`` identifies the source episode across runs (resume); ``source_path`` is the
    bag or file it came from.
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
        if np.any(np.diff(self.action_t_s) < 0):
            raise ExportError(f"{where}: action_t_s is not non-decreasing")
        if not self.images:
            raise ExportError(f"{where}: no camera images")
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


@dataclass(frozen=True)
class WrittenEpisode:
    """One source episode saved as dataset episode ``episode_index``."""

    episode_index: int
    episode_id: int
    source_id: str
    source_path: str
    instruction: str
    frames: int
    action_rate_hz: float | None


@dataclass(frozen=True)
class WriteResult:
    """What :func:`write_lerobot` did. ``total_*`` count the whole dataset (with earlier runs)."""

    out: Path
    repo_id: str
    fps: int
    written: tuple[WrittenEpisode, ...]
    resumed: bool
    total_episodes: int
    total_frames: int


def exported_source_ids(out: Path) -> frozenset[str]:
    """Source ids already in the export at ``out`` (empty if there is none yet).

    Includes an episode left ``pending`` by a crash only if the dataset itself holds it, which
    :func:`write_lerobot` settles when it opens the dataset; here a pending entry counts as not
    exported, so at worst it is loaded from its source again and then skipped by the writer.
    """
    out = Path(out)
    if not (out / SIDECAR_NAME).exists():
        return frozenset()
    return ExportSidecar.read(out).source_ids


# ------------------------------------------------------------------------------------ lerobot


def require_lerobot() -> Any:
    """The ``LeRobotDataset`` class, or an ExportError telling how to install the extra."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        raise ExportError(
            f"exporting to LeRobot needs the lerobot extra ({exc.name or exc}): {INSTALL_HINT}"
        ) from None
    return LeRobotDataset


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence SVT-AV1's banner, libav's info lines and the per-episode HF 'Map' bars (the CLI
    draws its own progress)."""
    os.environ.setdefault("SVT_LOG", "1")
    try:
        from datasets.utils import logging as ds_logging

        was_enabled = ds_logging.is_progress_bar_enabled()
        ds_logging.disable_progress_bar()
    except ImportError:  # pragma: no cover - datasets comes with lerobot
        was_enabled = False
    libav = logging.getLogger("libav")
    level = libav.level
    libav.setLevel(logging.ERROR)
    try:
        import av.logging

        av.logging.set_libav_level(av.logging.ERROR)  # LeRobot restores libav's own stderr logger
    except (ImportError, AttributeError):  # pragma: no cover - PyAV comes with lerobot
        pass
    try:
        yield
    finally:
        libav.setLevel(level)
        if was_enabled:
            ds_logging.enable_progress_bar()


def dataset_features(cameras: Mapping[str, tuple[int, int]]) -> dict[str, dict[str, Any]]:
    """The LeRobot feature spec: one video per camera (``(H, W)``), state, joints, action."""
    feats: dict[str, dict[str, Any]] = {
        IMAGE_PREFIX + cam: {
            "dtype": "video",
            "shape": (int(h), int(w), 3),
            "names": ["height", "width", "channels"],
        }
        for cam, (h, w) in sorted(cameras.items())
    }
    feats[STATE_KEY] = {"dtype": "float32", "shape": (8,), "names": list(STATE_NAMES)}
    feats[JOINTS_KEY] = {"dtype": "float32", "shape": (7,), "names": list(JOINT_NAMES)}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (8,), "names": list(ACTION_NAMES)}
    return feats


def _image_hw(size: int | tuple[int, int] | None) -> tuple[int, int] | None:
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


def _open_existing(
    LeRobotDataset: Any, out: Path, repo_id: str, config: ExportConfig
) -> tuple[Any, ExportSidecar]:
    sidecar = ExportSidecar.read(out)
    if not (out / "meta" / "info.json").is_file():
        raise ExportError(f"{out}: no meta/info.json, not a LeRobot dataset; cannot resume it")
    this_run = sidecar.model_copy(update={"repo_id": repo_id})
    sidecar.check_same(this_run, out, hint=f"resume with --repo-id {sidecar.repo_id}")
    try:
        ds = LeRobotDataset(
            repo_id,
            root=out,
            video_backend="pyav",
            vcodec=config.vcodec,
        )
    except Exception as exc:  # a dataset we cannot open must not be appended to
        raise ExportError(
            f"{out}: existing dataset does not load ({type(exc).__name__}: {exc})"
        ) from None
    n_ds, n_sc = ds.meta.total_episodes, len(sidecar.episodes)
    pending = sidecar.pending
    if n_ds == n_sc + 1 and isinstance(pending, dict) and pending.get("episode_index") == n_sc:
        sidecar = sidecar.with_done(pending)  # saved by LeRobot, crash before the sidecar said so
    elif n_ds != n_sc:
        raise ExportError(
            f"{out}: the dataset holds {n_ds} episodes but {SIDECAR_NAME} records {n_sc}; "
            "cannot tell which source episodes are exported"
        )
    sidecar = sidecar.model_copy(update={"pending": None})
    sidecar.save(out)
    if config.image_writer_threads:
        ds.start_image_writer(num_processes=0, num_threads=config.image_writer_threads)
    if config.fps is not None and config.fps != ds.fps:
        raise ExportError(f"{out}: dataset fps is {ds.fps}, config export.fps {config.fps}")
    return ds, sidecar


def _discard_partial_episode(ds: Any) -> None:
    """Drop frames added for an episode that was never saved (their temporary PNGs too, which
    ``save_episode`` of the next episode with the same index would otherwise encode)."""
    from lerobot.datasets.utils import DEFAULT_IMAGE_PATH

    buf = getattr(ds, "episode_buffer", None)
    if not buf or not buf.get("size"):
        return
    if ds.image_writer is not None:
        ds.image_writer.wait_until_done()
    ep_index = int(np.asarray(buf["episode_index"]).reshape(-1)[0])
    for key in ds.meta.camera_keys:
        img_dir = (
            ds.root
            / Path(
                DEFAULT_IMAGE_PATH.format(image_key=key, episode_index=ep_index, frame_index=0)
            ).parent
        )
        shutil.rmtree(img_dir, ignore_errors=True)
    ds.episode_buffer = ds.create_episode_buffer()


def write_lerobot(
    episodes: Iterable[ExportEpisode],
    out: Path,
    repo_id: str,
    *,
    config: ExportConfig | None = None,
    resume: bool = False,
    image_size: int | tuple[int, int] | None = None,
    source: Mapping[str, Any] | None = None,
    on_episode: Callable[[WrittenEpisode], None] | None = None,
) -> WriteResult:
    """Write ``episodes`` to the LeRobot dataset at ``out``; see the module docstring.

    ``image_size``: output ``(height, width)`` (an int: square); default the recorded size of the
    first episode (or the dataset's own when resuming). ``source``: recorded in the sidecar.
    fps = ``config.fps`` or the first episode's action rate, rounded. Episodes whose
    ``source_id`` is already exported are skipped. Without ``resume`` ``out`` must not exist.
    """
    config = config or ExportConfig()
    out = Path(out)
    hw_request = _image_hw(image_size)
    if out.exists() and not resume:
        raise ExportError(
            f"{out}: output exists; pass --resume to append to it, or choose another --out"
        )
    LeRobotDataset = require_lerobot()
    iterator = iter(episodes)
    resumed = out.exists()
    ds: Any = None
    sidecar: ExportSidecar | None = None
    written: list[WrittenEpisode] = []
    created = False
    with _quiet():
        if resumed:
            ds, sidecar = _open_existing(LeRobotDataset, out, repo_id, config)
        try:
            done = set(sidecar.source_ids) if sidecar else set()
            for ep in iterator:
                if ep.source_id in done:
                    continue
                if ds is None:
                    ds, sidecar = _create(
                        LeRobotDataset, out, repo_id, ep, config, hw_request, source
                    )
                    created = True
                assert sidecar is not None
                frames = _episode_images(ep, sidecar, hw_request)
                index = int(ds.meta.total_episodes)
                entry = WrittenEpisode(
                    episode_index=index,
                    episode_id=int(ep.episode_id),
                    source_id=ep.source_id,
                    source_path=ep.source_path,
                    instruction=ep.instruction,
                    frames=ep.n_frames,
                    action_rate_hz=ep.action_rate_hz,
                )
                sidecar = sidecar.with_pending(asdict(entry))
                sidecar.save(out)
                _add_episode(ds, ep, frames)
                sidecar = sidecar.with_done(asdict(entry))
                sidecar.save(out)
                done.add(ep.source_id)
                written.append(entry)
                if on_episode is not None:
                    on_episode(entry)
        finally:
            if ds is not None:
                try:
                    _discard_partial_episode(ds)
                finally:
                    ds.stop_image_writer()
                    ds.finalize()
                if created and ds.meta.total_episodes == 0:
                    shutil.rmtree(out, ignore_errors=True)  # ours, and holds nothing
    if ds is None:
        fps = sidecar.fps if sidecar else int(config.fps or 0)
        return WriteResult(out, repo_id, fps, (), resumed, 0, 0)
    return WriteResult(
        out=out,
        repo_id=repo_id,
        fps=int(ds.fps),
        written=tuple(written),
        resumed=resumed,
        total_episodes=int(ds.meta.total_episodes),
        total_frames=int(ds.meta.total_frames),
    )


def _create(
    LeRobotDataset: Any,
    out: Path,
    repo_id: str,
    first: ExportEpisode,
    config: ExportConfig,
    hw_request: tuple[int, int] | None,
    source: Mapping[str, Any] | None,
) -> tuple[Any, ExportSidecar]:
    fps = config.fps
    if fps is None:
        rate = first.action_rate_hz
        if rate is None:
            raise ExportError(
                f"episode {first.episode_id} ({first.source_path}): cannot measure the action rate "
                f"from {first.n_frames} action start(s); set export.fps"
            )
        fps = max(1, round(rate))
    cameras = {
        cam: hw_request or (int(img.shape[1]), int(img.shape[2]))
        for cam, img in first.images.items()
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    ds = LeRobotDataset.create(
        repo_id,
        fps=int(fps),
        features=dataset_features(cameras),
        root=out,
        robot_type=ROBOT_TYPE,
        use_videos=True,
        image_writer_threads=config.image_writer_threads,
        video_backend="pyav",
        vcodec=config.vcodec,
    )
    sidecar = ExportSidecar(
        repo_id=repo_id,
        fps=int(fps),
        cameras={cam: (int(hw[0]), int(hw[1])) for cam, hw in cameras.items()},
        source=dict(source or {}),
        config=config.model_dump(mode="json"),
    )
    sidecar.save(out)
    return ds, sidecar


def _episode_images(
    ep: ExportEpisode, sidecar: ExportSidecar, hw_request: tuple[int, int] | None
) -> dict[str, NDArray[np.uint8]]:
    """The episode's images at the dataset's size (resized only when a size was asked for)."""
    where = f"episode {ep.episode_id} ({ep.source_path})"
    if set(ep.images) != set(sidecar.cameras):
        raise ExportError(
            f"{where}: cameras {sorted(ep.images)}, the dataset has {sorted(sidecar.cameras)}"
        )
    frames = {}
    for cam, img in ep.images.items():
        h, w = sidecar.cameras[cam]
        if hw_request is not None and hw_request != (h, w):
            raise ExportError(
                f"{where}: the dataset's {cam!r} images are {h}x{w}, not the asked {hw_request}"
            )
        if img.shape[1:3] != (h, w) and hw_request is None:
            raise ExportError(
                f"{where}: camera {cam!r} recorded {img.shape[1]}x{img.shape[2]}, the dataset holds "
                f"{h}x{w}; pass an image size (--image-size {h}x{w}) to resize"
            )
        frames[cam] = _resize(img, (h, w))
    return frames


def _add_episode(ds: Any, ep: ExportEpisode, images: Mapping[str, NDArray[np.uint8]]) -> None:
    state = ep.state.astype(np.float32)
    joints = ep.joints.astype(np.float32)
    action = ep.action.astype(np.float32)
    keys = {cam: IMAGE_PREFIX + cam for cam in images}
    for i in range(ep.n_frames):
        frame: dict[str, Any] = {key: images[cam][i] for cam, key in keys.items()}
        frame[STATE_KEY] = state[i]
        frame[JOINTS_KEY] = joints[i]
        frame[ACTION_KEY] = action[i]
        frame["task"] = ep.instruction
        ds.add_frame(frame)
    ds.save_episode()
