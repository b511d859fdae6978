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

The episode: :mod:`s2r_cli.export.episode`; LeRobot's API: :mod:`s2r_cli.export.lerobot_api`;
images: :mod:`s2r_cli.export.images`. torch and lerobot are imported only when a dataset is
written (they are the ``s2r[lerobot]`` extra; a robot-side install may lack them).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from s2r_cli.errors import ExportError, RequestError
from s2r_cli.export.config import ExportConfig
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.export.images import episode_images, image_hw
from s2r_cli.export.lerobot_api import (
    ACTION_KEY,
    IMAGE_PREFIX,
    JOINTS_KEY,
    ROBOT_TYPE,
    STATE_KEY,
    add_episode,
    dataset_features,
    discard_partial_episode,
    require_lerobot,
)
from s2r_cli.export.lerobot_api import quiet as _quiet  # the name bench/bench_export.py uses
from s2r_cli.export.sidecar import SIDECAR_NAME, ExportSidecar
from s2r_cli.policy.env_state import EnvStateSpec
from s2r_cli.policy.framing import FULL_FRAME, Framing
from s2r_cli.scheduling import calling_thread_scheduling_kept

__all__ = [
    "ACTION_KEY",
    "IMAGE_PREFIX",
    "JOINTS_KEY",
    "ROBOT_TYPE",
    "SIDECAR_NAME",
    "STATE_KEY",
    "ExportEpisode",
    "WriteResult",
    "WrittenEpisode",
    "dataset_features",
    "exported_source_ids",
    "require_lerobot",
    "write_lerobot",
]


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


def _open_existing(
    LeRobotDataset: Any, out: Path, repo_id: str, config: ExportConfig
) -> tuple[Any, ExportSidecar]:
    sidecar = ExportSidecar.read(out)
    if not (out / "meta" / "info.json").is_file():
        raise ExportError(f"{out}: no meta/info.json, not a LeRobot dataset; cannot resume it")
    this_run = sidecar.model_copy(update={"repo_id": repo_id})
    sidecar.check_same(this_run, out, hint=f"resume with the repo id {sidecar.repo_id!r}")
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


def _check_features(
    sidecar: ExportSidecar,
    out: Path,
    env_state: EnvStateSpec | None,
    images: bool,
    image_storage: str = "video",
    framing: Framing = FULL_FRAME,
) -> None:
    """Resume / co-training: this run must write the dataset's features."""
    have, want = sidecar.env_state, None if env_state is None else str(env_state)
    if have != want:
        raise ExportError(
            f"{out}: features differ: the dataset has observation.environment_state "
            f"{have or 'none'}, this run {{env_state}} {want or 'none'}; pass {{env_state}} {have}"
            if have
            else f"{out}: features differ: the dataset has no observation.environment_state, "
            f"this run {{env_state}} {want}; drop {{env_state}}"
        )
    if images != bool(sidecar.cameras):
        cams = ", ".join(IMAGE_PREFIX + c for c in sorted(sidecar.cameras)) or "no images"
        flag = "--images" if sidecar.cameras else "--no-images"
        raise ExportError(f"{out}: features differ: the dataset has {cams}; pass {flag}")
    stored = str(sidecar.config.get("image_storage", "video"))
    if images and stored != image_storage:
        raise ExportError(
            f"{out}: features differ: the dataset stores its frames as {stored}, this run "
            f"{{image_storage}} {image_storage}; pass {{image_storage}} {stored}"
        )
    have_framing = Framing.from_json(sidecar.framing, str(out / SIDECAR_NAME))
    if images and have_framing != framing:
        raise ExportError(
            f"{out}: features differ: the dataset's images are {have_framing}, this run's "
            f"{framing}; pass {have_framing.options}"
        )


def _check_episode(ep: ExportEpisode, sidecar: ExportSidecar, images: bool) -> None:
    where = f"episode {ep.episode_id} ({ep.source_path})"
    if ep.env_state_names != sidecar.env_state_names:
        extra = sorted(set(ep.env_state_names) - set(sidecar.env_state_names))
        missing = sorted(set(sidecar.env_state_names) - set(ep.env_state_names))
        raise ExportError(
            f"{where}: features differ: observation.environment_state names "
            f"{len(ep.env_state_names)} values, the dataset {len(sidecar.env_state_names)} "
            f"(not in the dataset: {extra[:4] or 'none'}; missing: {missing[:4] or 'none'})"
        )
    if images and set(ep.images) != set(sidecar.cameras):
        raise ExportError(
            f"{where}: features differ: cameras {sorted(IMAGE_PREFIX + c for c in ep.images)}, "
            f"the dataset has {sorted(IMAGE_PREFIX + c for c in sidecar.cameras)}"
        )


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
    env_state: EnvStateSpec | None = None,
    images: bool = True,
    framing: Framing = FULL_FRAME,
) -> WriteResult:
    """Write ``episodes`` to the LeRobot dataset at ``out``; see the module docstring.

    ``image_size``: output ``(height, width)`` (an int: square); default the recorded size of the
    first episode (or the dataset's own when resuming). ``source``: recorded in the sidecar.
    fps = ``config.fps`` or the first episode's action rate, rounded. Episodes whose
    ``source_id`` is already exported are skipped. Without ``resume`` ``out`` must not exist.
    ``env_state``: the ``observation.environment_state`` the episodes carry (recorded in the
    sidecar); ``images=False`` writes no camera feature; ``framing``: the crop of every image,
    before its resize (recorded in the sidecar for ``lerobot:DIR``). Resuming, possibly from
    another source (co-training: an expert set and a session in one dataset), all three must
    match the dataset's.
    """
    config = config or ExportConfig()
    out = Path(out)
    hw_request = image_hw(image_size)
    if out.exists() and not resume:
        raise RequestError(
            f"{{out}} {out}: output exists; pass {{resume}} to append to it, or choose another {{out}}"
        )
    LeRobotDataset = require_lerobot()
    iterator = iter(episodes)
    resumed = out.exists()
    ds: Any = None
    sidecar: ExportSidecar | None = None
    written: list[WrittenEpisode] = []
    created = False
    # LeRobot's video encoding raises this thread to SCHED_FIFO 99 and leaves it there
    with _quiet(), calling_thread_scheduling_kept():
        if resumed:
            ds, sidecar = _open_existing(LeRobotDataset, out, repo_id, config)
            _check_features(sidecar, out, env_state, images, config.image_storage, framing)
            if source and dict(source) not in [dict(s) for s in sidecar.sources]:
                sidecar = sidecar.model_copy(update={"sources": (*sidecar.sources, dict(source))})
                sidecar.save(out)
        try:
            done = set(sidecar.source_ids) if sidecar else set()
            for ep in iterator:
                if ep.source_id in done:
                    continue
                if ds is None:
                    ds, sidecar = _create(
                        LeRobotDataset,
                        out,
                        repo_id,
                        ep,
                        config,
                        hw_request,
                        source,
                        images,
                        env_state,
                        framing,
                    )
                    created = True
                assert sidecar is not None
                _check_episode(ep, sidecar, images)
                frames = episode_images(ep, sidecar, hw_request, framing) if images else {}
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
                add_episode(ds, ep, frames)
                sidecar = sidecar.with_done(asdict(entry))
                sidecar.save(out)
                done.add(ep.source_id)
                written.append(entry)
                if on_episode is not None:
                    on_episode(entry)
        finally:
            if ds is not None:
                try:
                    discard_partial_episode(ds)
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


def _hw(images: Any) -> tuple[int, int]:
    return int(images.shape[1]), int(images.shape[2])


def _create(
    LeRobotDataset: Any,
    out: Path,
    repo_id: str,
    first: ExportEpisode,
    config: ExportConfig,
    hw_request: tuple[int, int] | None,
    source: Mapping[str, Any] | None,
    images: bool,
    env_state: EnvStateSpec | None,
    framing: Framing,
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
        cam: hw_request or _hw(framing.apply(img[:1]))
        for cam, img in first.images.items()
        if images
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    ds = LeRobotDataset.create(
        repo_id,
        fps=int(fps),
        features=dataset_features(cameras, first.env_state_names, config.image_storage),
        root=out,
        robot_type=ROBOT_TYPE,
        use_videos=config.image_storage == "video",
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
        env_state=None if env_state is None else str(env_state),
        env_state_names=first.env_state_names,
        framing=framing.to_json() if images else FULL_FRAME.to_json(),
        sources=(dict(source),) if source else (),
    )
    sidecar.save(out)
    return ds, sidecar
