"""``s2r export-lerobot``: a session or an expert set -> a LeRobot v3.0 dataset.

The one engine function the CLI calls. It lists the source's episodes, drops the ones not to
export (failures unless asked for, episodes an earlier run already exported), loads the rest one
at a time and hands them to :func:`s2r_cli.export.lerobot_writer.write_lerobot`.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from s2r_cli.errors import RequestError, choices
from s2r_cli.export.colour_swap import (
    SWAP_SUFFIX,
    colour_swapped,
    cube_colours,
    with_target_colour,
)
from s2r_cli.export.config import ExportConfig
from s2r_cli.export.lerobot_writer import (
    ExportEpisode,
    WrittenEpisode,
    exported_source_ids,
    require_lerobot,
    write_lerobot,
)
from s2r_cli.export.sidecar import SIDECAR_NAME
from s2r_cli.export.sources import SourceEpisode, open_source
from s2r_cli.policy.env_state import EnvStateSpec
from s2r_cli.policy.framing import FULL_FRAME, Framing, workspace_crop
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.recording.topics import OBJECT_TOPICS
from s2r_cli.storage.out_dir import OutMode, claim_out
from s2r_cli.tasks import COLORS

_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class SkippedEpisode:
    """A source episode not exported, and why; ``failure``: a failure that
    ``include_failures`` would export."""

    episode_id: int
    source_id: str
    reason: str
    failure: bool = False


#: the values of ``export.image_storage`` / ``--image-storage``
IMAGE_STORAGES: tuple[str, ...] = ("video", "images")


@dataclass(frozen=True)
class ExportRequest:
    """One export: ``source`` (a session folder or an expert set) into the dataset at ``out``.

    ``image_size``: output ``(height, width)`` in pixels, default the recorded size. ``out``
    must be empty unless ``resume`` (append the episodes not yet exported: from this source, or
    another one with the same features, e.g. co-training) or ``overwrite`` (replace an
    export). ``env_state``: write ``observation.environment_state``; ``images=False``: no
    camera. ``objects``: a session's object poses (``truth``: ``/s2r/objects``, ``camera``:
    ``/s2r/objects/measured``; ``None``: the ground truth where recorded, else the camera's).
    ``image_storage``: ``video`` or ``images``, over ``export.image_storage``. ``framing``:
    the crop of every image before its resize, stored with the dataset for ``lerobot:DIR``
    (:mod:`s2r_cli.policy.framing`); ``workspace``: the one that frames the cubes' workspace
    through the camera the source was recorded with.
    ``colour_swap``: each episode also once with the cubes' colours and the task's colour
    swapped (:mod:`s2r_cli.export.colour_swap`). ``target_colour``: instead, each episode whose
    task names the other colour stored with the cubes' and the task's colours swapped, so that
    the cube to push is always this colour; part of the framing (:mod:`s2r_cli.policy.framing`),
    which ``lerobot:DIR`` applies at inference with the trial's task.
    ``export``: the ``export`` config section. Field names are the ``s2r
    export-lerobot`` parameters' (errors name them)."""

    source: Path
    out: Path
    repo_id: str
    resume: bool = False
    overwrite: bool = False
    include_failures: bool = False
    image_size: tuple[int, int] | None = None
    env_state: EnvStateSpec | None = None
    images: bool = True
    objects: str | None = None
    image_storage: str | None = None
    framing: Framing | Literal["workspace"] = FULL_FRAME
    colour_swap: bool = False
    target_colour: str | None = None
    export: ExportConfig = field(default_factory=ExportConfig)

    def __post_init__(self) -> None:
        if not _REPO_ID.match(self.repo_id):
            raise RequestError(
                f"{{repo_id}} {self.repo_id!r}: expected NAMESPACE/NAME, e.g. "
                f"local/{self.out.name or 'NAME'}"
            )
        if self.image_size is not None and min(self.image_size) < 16:
            raise RequestError(
                f"{{image_size}} {self.image_size[0]}x{self.image_size[1]}: expected at least "
                "16 pixels per side"
            )
        if self.image_storage not in (None, *IMAGE_STORAGES):
            raise RequestError(
                f"{{image_storage}} {self.image_storage!r}: expected {choices(IMAGE_STORAGES)}"
            )
        if self.framing != FULL_FRAME and not self.images:
            raise RequestError(
                f"{{crop}} {self.framing}: there are no images to crop (--no-images)"
            )
        if self.colour_swap and not self.images:
            raise RequestError("{colour_swap}: there are no images to recolour (--no-images)")
        if self.target_colour is not None:
            if self.target_colour not in COLORS:
                raise RequestError(
                    f"{{target_colour}} {self.target_colour!r}: expected {choices(COLORS)}"
                )
            if not self.images:
                raise RequestError("{target_colour}: there are no images to recolour (--no-images)")
            if self.colour_swap:
                raise RequestError(
                    "{target_colour} and {colour_swap}: expected one of the two (the swap adds "
                    "both colourings of every episode; the target colour keeps one)"
                )
        if self.objects not in (None, *OBJECT_TOPICS):
            raise RequestError(
                f"{{objects}} {self.objects!r}: expected {choices(tuple(OBJECT_TOPICS))}"
            )


@dataclass(frozen=True)
class ExportSummary:
    """What one export run did. ``episodes``/``frames``/``duration_s`` count this run;
    ``duration_s`` is the exported frames' length at the dataset fps; ``total_*`` and
    ``size_bytes`` describe the whole dataset on disk (earlier runs included)."""

    source: Path
    source_kind: str
    out: Path
    repo_id: str
    fps: int
    episodes: int
    frames: int
    duration_s: float
    size_bytes: int
    skipped: tuple[SkippedEpisode, ...]
    resumed: bool
    total_episodes: int
    total_frames: int
    wall_s: float
    written: tuple[WrittenEpisode, ...]


def _dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.exists() else 0


def export_lerobot(request: ExportRequest, progress: ProgressFn = no_progress) -> ExportSummary:
    """Export the request's source to its dataset (see :class:`ExportRequest`).

    Episodes the read side's rule leaves out (:mod:`s2r_cli.recorded`: aborted, or recorded
    when the lab lost real time) are skipped with its reason, and failures unless
    ``include_failures``. An error while reading a source episode stops the export with an
    :class:`ExportError`-family error; the episodes saved before it stay in a dataset that
    loads (rerun with ``resume``)."""
    t0 = time.perf_counter()
    config = request.export
    if request.image_storage is not None:
        config = config.model_copy(update={"image_storage": request.image_storage})
    source, out, repo_id = Path(request.source), Path(request.out), request.repo_id
    include_failures, image_size = request.include_failures, request.image_size
    env_state, images = request.env_state, request.images
    mode = claim_out(
        out,
        marker=SIDECAR_NAME,
        what="an s2r dataset export",
        resume=request.resume,
        overwrite=request.overwrite,
        create=False,
    )
    resume = mode is OutMode.RESUME
    if not resume and out.is_dir():
        out.rmdir()  # empty (or emptied by overwrite): LeRobot creates the dataset folder
    require_lerobot()  # fail before reading anything
    src = open_source(source, config, env_state, images, request.objects)
    framing = (
        workspace_crop(src.recorded_config()) if request.framing == "workspace" else request.framing
    )
    recolour = request.colour_swap or request.target_colour is not None
    all_colours = (
        cube_colours([(c.name, c.rgba) for c in src.recorded_config().scene.cubes])
        if recolour
        else {}
    )
    if request.target_colour is not None:
        framing = replace(
            framing, target_colour=request.target_colour, cube_rgb=tuple(all_colours.items())
        )
    colours = all_colours if request.colour_swap else None
    entries = src.episodes()
    skipped: list[SkippedEpisode] = []
    todo: list[SourceEpisode] = []
    done_ids = exported_source_ids(out) if out.exists() else frozenset()
    for e in entries:
        why = f"{e.status}" + (f": {e.reason}" if e.reason else "")
        if e.excluded is not None:
            skipped.append(SkippedEpisode(e.episode_id, e.source_id, e.excluded))
        elif e.source_id in done_ids and (colours is None or e.source_id + SWAP_SUFFIX in done_ids):
            skipped.append(SkippedEpisode(e.episode_id, e.source_id, "already exported"))
        elif e.frames == 0:  # a zero-frame episode (LeRobot has no empty episodes)
            skipped.append(
                SkippedEpisode(
                    e.episode_id,
                    e.source_id,
                    f"{why}; 0 frames: it stopped before its first action, nothing to export",
                )
            )
        elif e.status != "success" and not (include_failures and e.exportable_failure):
            skipped.append(
                SkippedEpisode(e.episode_id, e.source_id, why, failure=e.exportable_failure)
            )
        else:
            todo.append(e)
    if not todo and not out.exists():
        reasons = sorted({s.reason for s in skipped})
        failures = sum(s.failure for s in skipped)
        raise RequestError(
            f"{source}: no episodes to export ({len(entries)} in the {src.kind}"
            + (f"; skipped: {'; '.join(reasons)}" if reasons else "")
            + ")"
            + (f"; {{include_failures}} would export {failures} failure(s)" if failures else "")
        )

    def load_all() -> Iterator[ExportEpisode]:
        for e in todo:
            episode = src.load(e)
            if framing.target_colour is not None:
                episode = with_target_colour(episode, framing)
            if episode.source_id not in done_ids:
                yield episode
            if colours is not None and episode.source_id + SWAP_SUFFIX not in done_ids:
                yield colour_swapped(episode, colours)

    def on_episode(w: WrittenEpisode) -> None:
        written.append(w)
        progress(
            Progress(
                "export",
                len(written),
                len(todo) * (2 if colours is not None else 1),
                f"episode {w.episode_id}: {w.frames} frames",
                outcome=next(
                    e.status for e in todo if w.source_id.removesuffix(SWAP_SUFFIX) == e.source_id
                ),
            )
        )

    written: list[WrittenEpisode] = []
    result = write_lerobot(
        load_all(),
        out,
        repo_id,
        config=config,
        resume=resume,
        image_size=image_size,
        source=src.describe(),
        on_episode=on_episode,
        env_state=env_state,
        images=images,
        framing=framing,
    )
    frames = sum(w.frames for w in result.written)
    return ExportSummary(
        source=source,
        source_kind=src.kind,
        out=out,
        repo_id=repo_id,
        fps=result.fps,
        episodes=len(result.written),
        frames=frames,
        duration_s=frames / result.fps if result.fps else 0.0,
        size_bytes=_dir_size(out),
        skipped=tuple(skipped),
        resumed=result.resumed,
        total_episodes=result.total_episodes,
        total_frames=result.total_frames,
        wall_s=time.perf_counter() - t0,
        written=result.written,
    )
