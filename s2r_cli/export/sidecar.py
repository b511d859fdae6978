"""``<out>/s2r_export.json``: which source episode became which LeRobot dataset episode.

LeRobot's per-episode metadata cannot carry our own fields, so the export keeps this sidecar
(an :class:`~s2r_cli.storage.index.IndexFile`), rewritten atomically around every
``save_episode``: first with the episode as ``pending``, then as done. A crash between the two
is resolved on resume by comparing with the dataset's own episode count.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from s2r_cli.errors import ExportError, S2RError
from s2r_cli.storage.index import IndexFile

#: The sidecar, in the dataset folder.
SIDECAR_NAME = "s2r_export.json"
SIDECAR_FORMAT = "s2r-lerobot-export"


class ExportSidecar(IndexFile):
    """The sidecar's content; frozen: :meth:`with_pending` / :meth:`with_done` make the next."""

    FORMAT: ClassVar[str] = SIDECAR_FORMAT
    FORMAT_VERSION: ClassVar[int] = 1
    WHAT: ClassVar[str] = "LeRobot export"
    ERROR: ClassVar[type[S2RError]] = ExportError
    IDENTITY: ClassVar[tuple[str, ...]] = ("repo_id",)
    INDENT: ClassVar[int | None] = 1

    repo_id: str
    fps: int
    cameras: dict[str, tuple[int, int]]  # name -> (H, W)
    source: dict[str, Any] = Field(default_factory=dict)
    config: dict[str, Any] = Field(default_factory=dict)
    #: ``--env-state`` (``task``, ``objects``, ``positions``, ``task,objects``, ``task,positions``,
    #: each optionally ``,time``) or ``None``, and its feature names (``task.<name>``,
    #: ``<object>.<field>``, ``time.action_index``).
    env_state: str | None = None
    env_state_names: tuple[str, ...] = ()
    #: the images' crop (:class:`~s2r_cli.policy.framing.Framing`'s JSON form), which
    #: ``lerobot:DIR`` applies at inference; ``{"crop": null}``: full frames
    framing: dict[str, Any] = Field(default_factory=lambda: {"crop": None})
    #: Every source appended to the dataset, in order (``source`` is the first).
    sources: tuple[dict[str, Any], ...] = ()
    #: ``WrittenEpisode`` fields of each exported episode, in dataset order.
    episodes: tuple[dict[str, Any], ...] = ()
    #: The episode being saved (written before ``save_episode``, cleared after).
    pending: dict[str, Any] | None = None

    @classmethod
    def read(cls, out: Path) -> ExportSidecar:
        path = Path(out) / SIDECAR_NAME
        if not path.exists():
            raise ExportError(
                f"{path}: missing; {out} was not written by s2r export-lerobot, cannot resume it"
            )
        return cls.load(path)

    @property
    def source_ids(self) -> frozenset[str]:
        """Source ids of the exported episodes (not the pending one)."""
        return frozenset(str(e["source_id"]) for e in self.episodes)

    def with_pending(self, entry: dict[str, Any]) -> ExportSidecar:
        return self.model_copy(update={"pending": dict(entry)})

    def with_done(self, entry: dict[str, Any]) -> ExportSidecar:
        return self.model_copy(update={"episodes": (*self.episodes, dict(entry)), "pending": None})

    def save(self, out: Path) -> None:
        """Rewrite ``out/s2r_export.json`` atomically."""
        self.write(Path(out) / SIDECAR_NAME)
