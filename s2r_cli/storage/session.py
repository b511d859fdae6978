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

import json
import math
import os
import shutil
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from s2r_cli import __version__
from s2r_cli.errors import SessionError, choices
from s2r_cli.recording.paths import aborted_path
from s2r_cli.storage.atomic import write_text_atomic
from s2r_cli.storage.jsonable import json_default

FORMAT = "s2r-session"
FORMAT_VERSION = 1
INDEX_NAME = "session.json"
BAGS_DIR = "bags"

Kind = Literal["replay", "evaluate"]
Status = Literal["success", "failure", "aborted"]
KINDS: tuple[str, ...] = ("replay", "evaluate")
STATUSES: tuple[str, ...] = ("success", "failure", "aborted")
#: Statuses a rerun skips.
FINISHED: tuple[str, ...] = ("success", "failure")
#: The fields that make two sessions the same experiment.
IDENTITY_FIELDS: tuple[str, ...] = ("kind", "experts", "backend", "executor")


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode of the session index (times in seconds; ``bag`` relative to the session)."""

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

    @property
    def finished(self) -> bool:
        return self.status in FINISHED


@dataclass(frozen=True)
class SessionInfo:
    """The header of ``session.json``: what experiment this session is."""

    kind: Kind
    experts: str | None
    backend: str
    executor: str
    config: Mapping[str, Any]
    s2r_version: str


def _jsonable(value: Any, what: str) -> Any:
    """A plain-JSON copy of ``value`` (numpy converted); refuses NaN/inf and other objects."""
    try:
        return json.loads(json.dumps(value, default=json_default, allow_nan=False))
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
        info = SessionInfo(
            kind=kind,
            experts=_resolve_experts(experts),
            backend=str(backend),
            executor=str(executor),
            config=MappingProxyType(_jsonable(dict(config), f"{path / INDEX_NAME}: config")),
            s2r_version=__version__,
        )
        index = path / INDEX_NAME
        if index.exists():
            existing = cls.open(path)
            for name in IDENTITY_FIELDS:
                have, want = getattr(existing.info, name), getattr(info, name)
                if have != want:
                    raise SessionError(
                        f"{path} holds another session ({name} {have!r}, this run {want!r}); "
                        "choose another --out folder"
                    )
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
        """Load an existing session; :class:`SessionError` naming the file and field if invalid."""
        path = Path(path)
        index = path / INDEX_NAME
        if not index.is_file():
            what = "does not exist" if not path.exists() else f"has no {INDEX_NAME}"
            raise SessionError(f"{path}: session folder {what}")
        try:
            raw = json.loads(index.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise SessionError(f"{index}: not a readable JSON file ({err})") from err
        info, entries = _parse(raw, str(index))
        return cls(path, info, entries)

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
        episode_id = entry.episode_id
        where = f"{self.index_path}: episode {episode_id}"
        if entry.status not in STATUSES:
            raise SessionError(f"{where}: status {entry.status!r}, expected {choices(STATUSES)}")
        if (
            isinstance(episode_id, bool)
            or not isinstance(episode_id, int | np.integer)
            or episode_id < 0
        ):
            raise SessionError(f"{where}: episode_id must be an int >= 0")
        bag = entry.bag
        bag_rel: str | None
        if bag is None:
            bag_rel = None
        elif Path(bag).is_absolute():
            bag_rel = self.relpath(Path(bag))
        else:
            bag_rel = Path(bag).as_posix()
        floats = {
            "t_start_unix": entry.t_start_unix,
            "duration_s": entry.duration_s,
            "motion_s": entry.motion_s,
            "placement_error_m": entry.placement_error_m,
        }
        for name, value in floats.items():
            if value is not None and not math.isfinite(float(value)):
                raise SessionError(f"{where}: {name} must be finite, got {value}")
        calibration, realtime = entry.calibration, entry.realtime
        stored = EpisodeEntry(
            episode_id=int(episode_id),
            task=str(entry.task),
            instruction=str(entry.instruction),
            bag=bag_rel,
            status=entry.status,
            reason=" ".join(str(entry.reason).split()),  # one line
            t_start_unix=_float(entry.t_start_unix),
            duration_s=_float(entry.duration_s),
            motion_s=_float(entry.motion_s),
            calibration=None
            if calibration is None
            else MappingProxyType(_jsonable(dict(calibration), f"{where}: calibration")),
            placement_error_m=_float(entry.placement_error_m),
            realtime=None
            if realtime is None
            else MappingProxyType(_jsonable(dict(realtime), f"{where}: realtime")),
        )
        with self._lock:
            self._entries[stored.episode_id] = stored
            self._write_locked()
        return stored

    def mark(
        self,
        episode_id: int,
        status: Status,
        *,
        task: str,
        instruction: str,
        bag: Path | str | None,
        reason: str = "",
        t_start_unix: float | None = None,
        duration_s: float | None = None,
        motion_s: float | None = None,
        calibration: Mapping[str, Any] | None = None,
        placement_error_m: float | None = None,
        realtime: Mapping[str, Any] | None = None,
    ) -> EpisodeEntry:
        """Record the outcome of one episode: :meth:`put` of the entry these fields make."""
        return self.put(
            EpisodeEntry(
                episode_id=episode_id,
                task=task,
                instruction=instruction,
                bag=None if bag is None else str(bag),
                status=status,
                reason=reason,
                t_start_unix=t_start_unix,
                duration_s=duration_s,
                motion_s=motion_s,
                calibration=calibration,
                placement_error_m=placement_error_m,
                realtime=realtime,
            )
        )

    def _write(self) -> None:
        with self._lock:
            self._write_locked()

    def _write_locked(self) -> None:
        doc = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "s2r_version": self.info.s2r_version,
            "kind": self.info.kind,
            "experts": self.info.experts,
            "backend": self.info.backend,
            "executor": self.info.executor,
            "config": dict(self.info.config),
            "episodes": [_entry_doc(e) for _, e in sorted(self._entries.items())],
        }
        text = json.dumps(doc, indent=2, default=json_default, allow_nan=False) + "\n"
        try:
            write_text_atomic(self.index_path, text)
        except OSError as err:
            raise SessionError(f"{self.index_path}: cannot write session index: {err}") from err


def _entry_doc(e: EpisodeEntry) -> dict[str, Any]:
    d = {f.name: getattr(e, f.name) for f in fields(e)}
    d["calibration"] = None if e.calibration is None else dict(e.calibration)
    d["realtime"] = None if e.realtime is None else dict(e.realtime)
    return d


# -- validation of a loaded index ---------------------------------------------------------------

_MISSING = object()


def _get(
    d: Mapping[str, Any], key: str, types: tuple[type, ...], where: str, *, nullable: bool = False
) -> Any:
    value = d.get(key, _MISSING)
    if value is _MISSING:
        raise SessionError(f"{where}: missing field {key!r}")
    if value is None and nullable:
        return None
    is_bad_bool = isinstance(value, bool) and bool not in types  # JSON true is not a number
    if is_bad_bool or not isinstance(value, types):
        names = "/".join(t.__name__ for t in types) + (" or null" if nullable else "")
        raise SessionError(f"{where}: field {key!r} must be {names}, got {value!r}")
    return value


def _parse(raw: Any, where: str) -> tuple[SessionInfo, dict[int, EpisodeEntry]]:
    if not isinstance(raw, dict):
        raise SessionError(f"{where}: expected a JSON object, got {type(raw).__name__}")
    fmt = raw.get("format")
    if fmt != FORMAT:
        raise SessionError(f"{where}: field 'format' is {fmt!r}, expected {FORMAT!r}")
    fv = raw.get("format_version")
    if fv != FORMAT_VERSION:
        raise SessionError(f"{where}: field 'format_version' is {fv!r}, expected {FORMAT_VERSION}")
    kind = _get(raw, "kind", (str,), where)
    if kind not in KINDS:
        raise SessionError(f"{where}: field 'kind' is {kind!r}, expected {choices(KINDS)}")
    info = SessionInfo(
        kind=kind,
        experts=_get(raw, "experts", (str,), where, nullable=True),
        backend=_get(raw, "backend", (str,), where),
        executor=_get(raw, "executor", (str,), where),
        config=MappingProxyType(_get(raw, "config", (dict,), where)),
        s2r_version=str(raw.get("s2r_version", "unknown")),
    )
    episodes = _get(raw, "episodes", (list,), where)
    entries: dict[int, EpisodeEntry] = {}
    num = (int, float)
    for i, e in enumerate(episodes):
        w = f"{where}: episodes[{i}]"
        if not isinstance(e, dict):
            raise SessionError(f"{w}: expected an object, got {type(e).__name__}")
        eid = _get(e, "episode_id", (int,), w)
        if eid < 0:
            raise SessionError(f"{w}: field 'episode_id' must be >= 0, got {eid}")
        if eid in entries:
            raise SessionError(f"{w}: episode_id {eid} appears twice")
        status = _get(e, "status", (str,), w)
        if status not in STATUSES:
            raise SessionError(f"{w}: field 'status' is {status!r}, expected {choices(STATUSES)}")
        calibration = _get(e, "calibration", (dict,), w, nullable=True)
        realtime = e.get("realtime")  # absent in sessions recorded before s2r 0.2
        if realtime is not None and not isinstance(realtime, dict):
            raise SessionError(f"{w}: field 'realtime' must be an object or null, got {realtime!r}")
        entries[eid] = EpisodeEntry(
            episode_id=eid,
            task=_get(e, "task", (str,), w),
            instruction=_get(e, "instruction", (str,), w),
            bag=_get(e, "bag", (str,), w, nullable=True),
            status=status,
            reason=_get(e, "reason", (str,), w),
            t_start_unix=_float(_get(e, "t_start_unix", num, w, nullable=True)),
            duration_s=_float(_get(e, "duration_s", num, w, nullable=True)),
            motion_s=_float(_get(e, "motion_s", num, w, nullable=True)),
            calibration=None if calibration is None else MappingProxyType(calibration),
            placement_error_m=_float(_get(e, "placement_error_m", num, w, nullable=True)),
            realtime=None if realtime is None else MappingProxyType(realtime),
        )
    return info, entries


def _float(v: Any) -> float | None:
    return None if v is None else float(v)
