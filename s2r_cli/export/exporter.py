"""``s2r export-lerobot``: a session or an expert set -> a LeRobot v3.0 dataset.

The one engine function the CLI calls. It lists the source's episodes, drops the ones not to
export (failures unless asked for, episodes an earlier run already exported), loads the rest one
at a time and hands them to :func:`s2r_cli.export.lerobot_writer.write_lerobot`.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from s2r_cli.errors import ExportError
from s2r_cli.export.config import ExportConfig
from s2r_cli.export.lerobot_writer import (
    ExportEpisode,
    WrittenEpisode,
    exported_source_ids,
    require_lerobot,
    write_lerobot,
)
from s2r_cli.export.sources import SourceEpisode, open_source
from s2r_cli.policy.env_state import EnvStateSpec

_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class SkippedEpisode:
    episode_id: int
    source_id: str
    reason: str


@dataclass(frozen=True)
class ExportProgress:
    """Sent after each exported episode: ``done`` of ``total`` episodes of this run."""

    done: int
    total: int
    episode_id: int
    frames: int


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


def export_lerobot(
    source: Path,
    out: Path,
    repo_id: str,
    *,
    resume: bool = False,
    include_failures: bool = False,
    image_size: int | tuple[int, int] | None = None,
    config: ExportConfig | None = None,
    progress: Callable[[ExportProgress], None] | None = None,
    env_state: EnvStateSpec | None = None,
    images: bool = True,
) -> ExportSummary:
    """Export ``source`` (session folder or expert set) to the dataset at ``out``.

    ``image_size``: output ``(height, width)`` in pixels (an int: square), default the recorded
    size. Without ``resume`` ``out`` must not exist; with it, episodes already exported are
    skipped and the rest appended. An error while reading a source episode stops the export
    with an :class:`ExportError`-family error; the episodes saved before it stay in a dataset
    that loads (rerun with ``resume``). ``resume`` may append another source's episodes (an
    expert set to a session's export, or the reverse: a co-training set) when the features
    match. ``env_state``: write ``observation.environment_state``; ``images=False``: no camera.
    """
    t0 = time.perf_counter()
    config = config or ExportConfig()
    source, out = Path(source), Path(out)
    if not _REPO_ID.match(repo_id):
        raise ExportError(
            f"--repo-id {repo_id!r}: expected NAMESPACE/NAME, e.g. local/{out.name or 'NAME'}"
        )
    if out.exists() and not resume:
        raise ExportError(
            f"{out}: output exists; pass --resume to append to it, or choose another --out"
        )
    require_lerobot()  # fail before reading anything
    src = open_source(source, config, env_state, images)
    entries = src.episodes()
    skipped: list[SkippedEpisode] = []
    todo: list[SourceEpisode] = []
    done_ids = exported_source_ids(out) if out.exists() else frozenset()
    for e in entries:
        why = f"{e.status}" + (f": {e.reason}" if e.reason else "")
        if e.source_id in done_ids:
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
            hint = " (--include-failures keeps it)" if e.exportable_failure else " (never exported)"
            skipped.append(SkippedEpisode(e.episode_id, e.source_id, why + hint))
        else:
            todo.append(e)
    if not todo and not out.exists():
        reasons = sorted({s.reason for s in skipped})
        raise ExportError(
            f"{source}: no episodes to export ({len(entries)} in the {src.kind}"
            + (f"; skipped: {'; '.join(reasons)}" if reasons else "")
            + ")"
        )

    def load_all() -> Iterator[ExportEpisode]:
        for e in todo:
            yield src.load(e)

    def on_episode(w: WrittenEpisode) -> None:
        if progress is not None:
            progress(
                ExportProgress(
                    done=len(written) + 1, total=len(todo), episode_id=w.episode_id, frames=w.frames
                )
            )
        written.append(w)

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
