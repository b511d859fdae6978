"""The session folder of ``s2r replay`` / ``s2r evaluate``: one bag per episode + ``session.json``.

``session.json`` is the index of what is finished. It is rewritten atomically after every
episode (temporary file + ``os.replace``, Ctrl-C deferred during the write: see
:mod:`s2r_cli.storage.atomic`), so an interrupted or crashed run always leaves the index of the
episodes finished before it. Rerunning the same command resumes: finished episodes (``success``
or ``failure``) are skipped, ``aborted`` and unrecorded ones are (re)done.

A folder belongs to one session, identified by ``kind``, ``experts``, ``backend`` and
``executor``; :meth:`Session.create` refuses a folder that holds a different one (or files that
are not a session at all), so two experiments never mix in one index.
"""

from __future__ import annotations

import os
import shutil
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Literal, Self

from pydantic import field_serializer, field_validator, model_validator

from s2r_cli.errors import S2RError, SessionError, choices
from s2r_cli.recording.paths import aborted_path
from s2r_cli.storage.index import IndexFile, Record
from s2r_cli.storage.jsonable import to_jsonable

FORMAT = "s2r-session"
FORMAT_VERSION = 1
#: The session index file, in the session folder.
INDEX_NAME = "session.json"
#: The folder of the session's bags, in the session folder.
BAGS_DIR = "bags"
#: An evaluation session's plan and results (``s2r evaluate``; docs/FORMATS.md, "Evaluation"),
#: beside the index: named here so that a reader of sessions need not import the evaluator.
EVALUATION_FILE = "evaluation.json"

Kind = Literal["replay", "evaluate"]
Status = Literal["success", "failure", "aborted"]
KINDS: tuple[str, ...] = ("replay", "evaluate")
STATUSES: tuple[str, ...] = ("success", "failure", "aborted")
#: Statuses a rerun skips.
FINISHED: tuple[str, ...] = ("success", "failure")
#: The fields that make two sessions the same experiment.
IDENTITY_FIELDS: tuple[str, ...] = ("kind", "experts", "backend", "executor")

__all__ = [
    "BAGS_DIR",
    "EVALUATION_FILE",
    "FINISHED",
    "FORMAT",
    "FORMAT_VERSION",
    "IDENTITY_FIELDS",
    "INDEX_NAME",
    "KINDS",
    "STATUSES",
    "EpisodeEntry",
    "Kind",
    "Session",
    "SessionIndex",
    "SessionInfo",
    "Status",
    "bag_name",
]


def _read_only(value: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    return None if value is None else MappingProxyType(dict(value))


def _as_dict(value: Mapping[str, Any] | None) -> dict[str, Any] | None:
    return None if value is None else dict(value)


class EpisodeEntry(Record):
    """One episode of the session index (times in seconds; ``bag`` relative to the session).

    Frozen; construct it directly (keywords) and record it with :meth:`Session.put`."""

    ERROR: ClassVar[type[S2RError]] = SessionError

    episode_id: int
    task: str
    instruction: str
    #: ``bags/episode_000000`` (finished), ``bags/episode_000000.aborted`` or ``None`` (no bag).
    bag: str | None
    status: Status
    #: One line: why it failed or was aborted (empty for a success, or the label's reason).
    reason: str = ""
    t_start_unix: float | None = None
    duration_s: float | None = None
    motion_s: float | None = None
    calibration: Mapping[str, Any] | None = None
    placement_error_m: float | None = None
    #: the lab loop's real-time figures over the episode (``RealtimeFigures.to_json()``);
    #: ``None`` where the backend keeps its own time (sim, fr3)
    realtime: Mapping[str, Any] | None = None

    @field_validator("episode_id", mode="before")
    @classmethod
    def _not_bool(cls, v: Any) -> Any:
        if isinstance(v, bool):  # JSON true is not an episode id
            raise ValueError("expected an integer >= 0, not a boolean")
        return v

    @field_validator("episode_id")
    @classmethod
    def _non_negative(cls, v: int) -> int:
        if v < 0:
            raise ValueError("expected an integer >= 0")
        return v

    @field_validator("calibration", "realtime")
    @classmethod
    def _frozen_mapping(cls, v: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
        return _read_only(v)

    @field_serializer("calibration", "realtime")
    def _plain_mapping(self, v: Mapping[str, Any] | None) -> dict[str, Any] | None:
        return _as_dict(v)

    @property
    def finished(self) -> bool:
        return self.status in FINISHED


class SessionInfo(IndexFile):
    """The header of ``session.json``: what experiment this session is."""

    FORMAT: ClassVar[str] = FORMAT
    FORMAT_VERSION: ClassVar[int] = FORMAT_VERSION
    WHAT: ClassVar[str] = "session"
    IDENTITY: ClassVar[tuple[str, ...]] = IDENTITY_FIELDS
    ERROR: ClassVar[type[S2RError]] = SessionError

    kind: Kind
    experts: str | None
    backend: str
    executor: str
    config: Mapping[str, Any]

    @field_validator("config")
    @classmethod
    def _frozen_config(cls, v: Mapping[str, Any]) -> Mapping[str, Any]:
        return MappingProxyType(dict(v))

    @field_serializer("config")
    def _plain_config(self, v: Mapping[str, Any]) -> dict[str, Any]:
        return dict(v)


class SessionIndex(SessionInfo):
    """``session.json``: the header and the episodes, sorted by id."""

    episodes: tuple[EpisodeEntry, ...]

    @model_validator(mode="after")
    def _unique_ids(self) -> Self:
        seen: set[int] = set()
        for i, e in enumerate(self.episodes):
            if e.episode_id in seen:
                raise ValueError(f"episodes[{i}]: episode_id {e.episode_id} appears twice")
            seen.add(e.episode_id)
        return self

    @property
    def info(self) -> SessionInfo:
        return SessionInfo.model_construct(
            **{name: getattr(self, name) for name in SessionInfo.model_fields}
        )


def _jsonable(value: Any, what: str) -> Any:
    """A plain-JSON copy of ``value`` (numpy converted); refuses NaN/inf and other objects."""
    try:
        return to_jsonable(value)
    except (TypeError, ValueError) as err:
        raise SessionError(f"{what}: not JSON serialisable: {err}") from err


def _resolve_experts(experts: Path | str | None) -> str | None:
    return None if experts is None else str(Path(experts).expanduser().resolve())


def bag_name(episode_id: int) -> str:
    return f"episode_{episode_id:06d}"


class Session:
    """A session folder: its header (:attr:`info`), index entries and bag paths.

    Use :meth:`create` to start or resume a run, :meth:`open` to read a finished one.
    One process writes a session at a time; methods are safe to call from several threads.
    """

    def __init__(self, path: Path, info: SessionInfo, entries: Mapping[int, EpisodeEntry]):
        self.path = Path(path).absolute()  # bag paths built from it stay valid whatever the cwd
        self.info = info
        self._entries = dict(entries)
        self._lock = threading.Lock()

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: Path | str,
        *,
        kind: Kind,
        experts: Path | str | None,
        backend: str,
        executor: str,
        config: Mapping[str, Any],
    ) -> Session:
        """Create the session in ``path`` (new or empty folder), or resume the one already there
        if it is the same experiment (:data:`IDENTITY_FIELDS`); the stored config is kept.

        Raises :class:`SessionError` if ``path`` holds a different session or other files."""
        path = Path(path)
        if kind not in KINDS:
            raise SessionError(f"session kind {kind!r}: expected {choices(KINDS)}")
        index = path / INDEX_NAME
        info = SessionInfo.build(
            index,
            kind=kind,
            experts=_resolve_experts(experts),
            backend=str(backend),
            executor=str(executor),
            config=_jsonable(dict(config), f"{index}: config"),
        )
        if index.exists():
            existing = cls.open(path)
            existing.info.check_same(info, path)
            return existing
        if path.exists():
            if not path.is_dir():
                raise SessionError(f"{path}: exists and is not a folder")
            if any(path.iterdir()):
                raise SessionError(
                    f"{path}: folder holds files but no {INDEX_NAME}; choose an empty or new folder"
                )
        try:
            (path / BAGS_DIR).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise SessionError(f"{path}: cannot create session folder: {err}") from err
        session = cls(path, info, {})
        session._write()
        return session

    @classmethod
    def open(cls, path: Path | str) -> Session:
        """Load an existing session; :class:`SessionError` naming the file and every bad field."""
        path = Path(path)
        index = path / INDEX_NAME
        if not index.is_file():
            what = "does not exist" if not path.exists() else f"has no {INDEX_NAME}"
            raise SessionError(f"{path}: session folder {what}")
        doc = SessionIndex.load(index)
        return cls(path, doc.info, {e.episode_id: e for e in doc.episodes})

    # -- queries -------------------------------------------------------------------------------
    @property
    def index_path(self) -> Path:
        return self.path / INDEX_NAME

    @property
    def entries(self) -> Mapping[int, EpisodeEntry]:
        """Episode id -> entry, sorted by id (a read-only snapshot)."""
        with self._lock:
            return MappingProxyType(dict(sorted(self._entries.items())))

    def entry(self, episode_id: int) -> EpisodeEntry | None:
        with self._lock:
            return self._entries.get(episode_id)

    def pending(self, episode_ids: Iterable[int]) -> list[int]:
        """The ids (in the given order) still to run: not recorded or ``aborted``."""
        with self._lock:
            return [
                int(e)
                for e in episode_ids
                if (x := self._entries.get(int(e))) is None or not x.finished
            ]

    def bag_relpath(self, episode_id: int) -> str:
        """Final bag folder of an episode, relative to the session (``bags/episode_000000``)."""
        return f"{BAGS_DIR}/{bag_name(episode_id)}"

    def bag_path(self, episode_id: int) -> Path:
        return self.path / self.bag_relpath(episode_id)

    def relpath(self, bag: Path | None) -> str | None:
        """A bag path as stored in the index (relative to the session folder)."""
        if bag is None:
            return None
        try:
            return Path(bag).resolve().relative_to(self.path.resolve()).as_posix()
        except ValueError as err:
            raise SessionError(f"{bag}: bag is outside the session folder {self.path}") from err

    def prepare_bag(self, episode_id: int) -> Path:
        """The final bag path to record ``episode_id`` into, made free.

        A bag found there for an episode the index does not list as finished is the trace of
        a crash between closing the bag and writing the index: it has no label, so it is moved
        to the episode's ``.aborted`` path (replacing an older one) and recorded anew."""
        entry = self.entry(episode_id)
        if entry is not None and entry.finished:
            raise SessionError(
                f"{self.index_path}: episode {episode_id} is already {entry.status}; not re-recording"
            )
        final = self.bag_path(episode_id)
        if final.exists():
            stale = aborted_path(final)
            if stale.exists():
                shutil.rmtree(stale)
            os.rename(final, stale)
        return final

    def summary(self) -> dict[str, int]:
        """Number of episodes per status."""
        with self._lock:
            counts = dict.fromkeys(STATUSES, 0)
            for e in self._entries.values():
                counts[e.status] += 1
            return counts

    # -- updates -------------------------------------------------------------------------------
    def put(self, entry: EpisodeEntry) -> EpisodeEntry:
        """Validate and record one complete episode entry (replacing an earlier entry, e.g. an
        aborted one) and rewrite the index atomically; returns the entry as stored.

        ``entry.bag`` may be absolute (inside the session) or relative to it; the stored entry
        has it relative, ``reason`` on one line and numpy values in ``calibration``/``realtime``
        converted to plain JSON."""
        where = f"{self.index_path}: episode {entry.episode_id}"
        bag = entry.bag
        if bag is not None and Path(bag).is_absolute():
            bag = self.relpath(Path(bag))
        elif bag is not None:
            bag = Path(bag).as_posix()
        data = {name: getattr(entry, name) for name in EpisodeEntry.model_fields}
        data.update(
            bag=bag,
            reason=" ".join(str(entry.reason).split()),  # one line
            calibration=_jsonable(_as_dict(entry.calibration), f"{where}: calibration"),
            realtime=_jsonable(_as_dict(entry.realtime), f"{where}: realtime"),
        )
        stored = EpisodeEntry.build(where, **data)  # re-validated: model_construct'ed entries too
        with self._lock:
            self._entries[stored.episode_id] = stored
            self._write_locked()
        return stored

    def _write(self) -> None:
        with self._lock:
            self._write_locked()

    def _write_locked(self) -> None:
        header = {name: getattr(self.info, name) for name in SessionInfo.model_fields}
        episodes = tuple(e for _, e in sorted(self._entries.items()))
        SessionIndex.model_construct(**header, episodes=episodes).write(self.index_path)
