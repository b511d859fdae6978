"""Expert sets on disk: the manifest, episode ids and seeds, shards, and loading a set.

Episode ids are stable: ``id = task_index * n_per_task + j`` with ``task_index`` the position of
the task in :data:`s2r_cli.tasks.ALL_TASKS`, and every episode draws from its own
``SeedSequence([seed, task_index, j])``. So an episode's content depends only on the config, the
seed and its id — not on the number of workers, the shard, or which episodes ran before.
``--shard I/N`` keeps the ids at positions ``I, I+N, I+2N, ..`` of the sorted id list; a folder
whose sub-folders are the shards of one set reads as that set.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from s2r_cli.config import Config, config_from_dict
from s2r_cli.errors import EpisodeFileError, InputError, RequestError, S2RError
from s2r_cli.experts.episodes import ExpertEpisode, load_episode
from s2r_cli.storage.index import IndexFile, Record
from s2r_cli.tasks import ALL_TASKS, Task

#: The index of an expert set, in its folder.
MANIFEST = "manifest.json"
FORMAT = "s2r-expert-set"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class EpisodeSpec:
    episode_id: int
    task: Task
    j: int  # index of the episode within its task

    def rng(self, seed: int) -> np.random.Generator:
        return np.random.default_rng(
            np.random.SeedSequence([seed, ALL_TASKS.index(self.task), self.j])
        )


@dataclass(frozen=True)
class Shard:
    index: int
    count: int

    @classmethod
    def parse(cls, spec: str) -> Shard:
        try:
            i_str, n_str = spec.split("/")
            index, count = int(i_str), int(n_str)
        except ValueError:
            raise RequestError(
                f"{{shard}} {spec!r}: expected I/N with integers, e.g. 0/4"
            ) from None
        if count < 1 or not 0 <= index < count:
            raise RequestError(f"{{shard}} {spec!r}: expected 0 <= I < N and N >= 1")
        return cls(index, count)


def episode_specs(
    tasks: tuple[Task, ...], n_per_task: int, shard: Shard | None = None
) -> list[EpisodeSpec]:
    """Every episode of the set (or of one shard), sorted by id."""
    if n_per_task < 1:
        raise RequestError(f"{{n_per_task}} {n_per_task}: expected a positive integer")
    specs = sorted(
        (
            EpisodeSpec(ALL_TASKS.index(t) * n_per_task + j, t, j)
            for t in tasks
            for j in range(n_per_task)
        ),
        key=lambda s: s.episode_id,
    )
    if shard is not None:
        specs = specs[shard.index :: shard.count]
    return specs


@dataclass(frozen=True)
class ManifestEntry:
    episode_id: int
    task: str
    file: str
    success: bool
    attempts: int
    #: the episode's drawn domain randomization (``--randomize``), else ``None``
    randomization: dict[str, Any] | None = None


class ManifestCounts(Record):
    episodes: int


class ManifestFile(IndexFile):
    """``manifest.json`` as stored (the :class:`Manifest` it holds, plus the header and counts)."""

    FORMAT: ClassVar[str] = FORMAT
    FORMAT_VERSION: ClassVar[int] = FORMAT_VERSION
    WHAT: ClassVar[str] = "expert set"
    ERROR: ClassVar[type[S2RError]] = EpisodeFileError
    IDENTITY: ClassVar[tuple[str, ...]] = (
        "seed",
        "tasks",
        "n_per_task",
        "images",
        "shard",
        "config",
        "randomize",
    )
    INDENT: ClassVar[int | None] = 1

    seed: int
    tasks: tuple[str, ...]
    n_per_task: int
    images: bool
    shard: Shard | None
    complete: bool
    counts: ManifestCounts
    config: dict[str, Any]
    episodes: tuple[ManifestEntry, ...]
    randomize: tuple[str, ...] = ()

    def manifest(self) -> Manifest:
        return Manifest(
            s2r_version=self.s2r_version,
            config=self.config,
            seed=self.seed,
            tasks=self.tasks,
            n_per_task=self.n_per_task,
            images=self.images,
            shard=self.shard,
            complete=self.complete,
            episodes=self.episodes,
            randomize=self.randomize,
        )


@dataclass(frozen=True)
class Manifest:
    s2r_version: str
    config: dict[str, Any]
    seed: int
    tasks: tuple[str, ...]
    n_per_task: int
    images: bool
    shard: Shard | None
    complete: bool
    episodes: tuple[ManifestEntry, ...]
    randomize: tuple[str, ...] = ()

    def to_file(self) -> ManifestFile:
        return ManifestFile.build(
            MANIFEST,
            s2r_version=self.s2r_version,
            seed=self.seed,
            tasks=self.tasks,
            n_per_task=self.n_per_task,
            images=self.images,
            shard=self.shard,
            complete=self.complete,
            counts=ManifestCounts(episodes=len(self.episodes)),
            config=self.config,
            episodes=self.episodes,
            randomize=self.randomize,
        )

    def to_json(self) -> str:
        return self.to_file().to_text()

    def write(self, folder: Path) -> None:
        """Replace ``folder/manifest.json`` atomically (Ctrl-C-safe; a failed write keeps the old)."""
        self.to_file().write(Path(folder) / MANIFEST)


def read_manifest(folder: Path) -> Manifest:
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise EpisodeFileError(f"{folder}: not an expert set (no {MANIFEST})")
    return ManifestFile.load(path).manifest()


@dataclass(frozen=True)
class ExpertSet:
    """A readable expert set: one folder, or a folder of shard folders of the same set."""

    root: Path
    config: Config
    seed: int
    tasks: tuple[str, ...]
    images: bool
    entries: dict[int, tuple[Path, ManifestEntry]]

    @property
    def episode_ids(self) -> list[int]:
        return sorted(self.entries)

    def path(self, episode_id: int) -> Path:
        if episode_id not in self.entries:
            raise InputError(
                f"episode {episode_id} not in expert set {self.root} (ids {self.episode_ids[0]}..{self.episode_ids[-1]})"
                if self.entries
                else f"expert set {self.root} holds no episodes"
            )
        return self.entries[episode_id][0]

    def load(self, episode_id: int, with_images: bool = True) -> ExpertEpisode:
        ep = load_episode(self.path(episode_id), with_images=with_images)
        if ep.episode_id != episode_id:
            raise EpisodeFileError(
                f"{self.path(episode_id)}: holds episode {ep.episode_id}, manifest says {episode_id}"
            )
        return ep


def load_expert_set(folder: Path) -> ExpertSet:
    """Open an expert set (validating the manifest(s); episode files are validated on load)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise EpisodeFileError(f"{folder}: expert set folder not found")
    if (folder / MANIFEST).is_file():
        parts = [(folder, read_manifest(folder))]
    else:
        parts = [
            (d, read_manifest(d)) for d in sorted(folder.iterdir()) if (d / MANIFEST).is_file()
        ]
        if not parts:
            raise EpisodeFileError(
                f"{folder}: not an expert set (no {MANIFEST}, and no shard folders holding one)"
            )
    first = parts[0][1]
    for d, m in parts[1:]:
        if (m.seed, m.tasks, m.n_per_task, m.config) != (
            first.seed,
            first.tasks,
            first.n_per_task,
            first.config,
        ):
            raise EpisodeFileError(
                f"{d}: shard of a different expert set than {parts[0][0]} (seed/tasks/config differ)"
            )
    entries: dict[int, tuple[Path, ManifestEntry]] = {}
    for d, m in parts:
        for e in m.episodes:
            if e.episode_id in entries:
                raise EpisodeFileError(
                    f"{d}: episode {e.episode_id} also in {entries[e.episode_id][0].parent}"
                )
            entries[e.episode_id] = (d / e.file, e)
    config = config_from_dict(first.config, f"{parts[0][0] / MANIFEST}: config")
    return ExpertSet(
        folder, config, first.seed, first.tasks, all(m.images for _, m in parts), entries
    )
