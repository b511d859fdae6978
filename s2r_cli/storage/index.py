"""Versioned JSON index files: one way to define, load, validate, write and resume-check them.

An *index file* (``session.json``, ``manifest.json``, ``s2r_export.json``, ``evaluation.json``)
records what a folder holds. Each is a frozen pydantic model derived from :class:`IndexFile`,
which gives it

- the header fields ``format``, ``format_version`` and ``s2r_version`` (filled in on
  construction from the class's :attr:`~IndexFile.FORMAT` / :attr:`~IndexFile.FORMAT_VERSION`
  and the running s2r; first in the file);
- :meth:`~IndexFile.load`: the file's ``format`` and ``format_version`` are checked first (a
  different kind of file, or one of another format version, is said so), then every field is
  validated at once and *all* problems are reported in one line naming the file and the fields
  (``<file>: 2 invalid fields: episodes[0].status 'done': expected 'success', 'failure' or
  'aborted'; episodes[1].task: missing``), raised as the class's :attr:`~IndexFile.ERROR`;
- :meth:`~IndexFile.write`: an atomic, Ctrl-C-safe rewrite (:mod:`s2r_cli.storage.atomic`);
- :meth:`~IndexFile.check_same`: the one resume check, comparing the
  :attr:`~IndexFile.IDENTITY` fields of the file found in a folder with this run's
  (``<folder> holds another session: field backend is 'sim', this run 'lab'; choose another
  --out folder``).

Nested records derive from :class:`Record` (frozen, NaN/inf refused; :meth:`~Record.build`
reports bad values as one line of the class's :attr:`~Record.ERROR`). Loading is strict JSON: ``true`` is not a number and
``"1"`` is not an integer. Unknown keys are ignored (a newer s2r may add optional ones without
changing ``format_version``; a change old readers cannot ignore bumps it).

Example, ``evaluation.json``::

    class EvaluationIndex(IndexFile):
        FORMAT: ClassVar[str] = "s2r-evaluation"
        FORMAT_VERSION: ClassVar[int] = 1
        WHAT: ClassVar[str] = "evaluation"
        ERROR: ClassVar[type[S2RError]] = SessionError
        IDENTITY: ClassVar[tuple[str, ...]] = ("policy", "seed")

        policy: str
        seed: int
        trials: tuple[Trial, ...] = ()  # Trial(Record)

    new = EvaluationIndex(policy=identity, seed=seed)
    if (path := folder / EVALUATION_NAME).is_file():
        old = EvaluationIndex.load(path)   # one line listing every bad field
        old.check_same(new, folder)        # "holds another evaluation: field seed is 1, this run 2"
    new.model_copy(update={"trials": trials}).write(path)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator
from pydantic_core import ErrorDetails

from s2r_cli import __version__
from s2r_cli.errors import S2RError
from s2r_cli.storage.atomic import write_text_atomic
from s2r_cli.storage.jsonable import to_jsonable

#: ``s2r_version`` of a loaded file that does not say (written before s2r recorded it).
UNKNOWN_VERSION = "unknown"


def _loc(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _one(e: ErrorDetails) -> str:
    where = _loc(e["loc"])
    if e["type"] == "missing":
        return f"{where}: missing"
    msg = e["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        msg = msg.removeprefix(prefix)
    msg = msg.replace("Input should be", "expected", 1)
    head = f"{where} {_short(e['input'])}" if where else _short(e["input"])
    return f"{head}: {msg}" if e["type"] != "value_error" or where else msg


def describe(err: ValidationError) -> str:
    """Every error of ``err`` on one line: ``N invalid fields: a.b 'x': expected ...; c: missing``."""
    parts = [_one(e) for e in err.errors(include_url=False)]
    n = len(parts)
    return f"{n} invalid field{'s' if n != 1 else ''}: " + "; ".join(parts)


class Record(BaseModel):
    """A frozen record of an index file (NaN/inf refused, unknown keys ignored).

    :meth:`build` constructs one with every problem as one line of :attr:`ERROR`; the plain
    constructor raises pydantic's ``ValidationError`` (a bug in the calling code)."""

    model_config = ConfigDict(frozen=True, allow_inf_nan=False, extra="ignore")

    #: The error class for this record's problems.
    ERROR: ClassVar[type[S2RError]] = S2RError

    @classmethod
    def build(cls, where: str | Path, **data: Any) -> Self:
        """Construct from ``data`` (lax: numpy numbers are fine); :attr:`ERROR` naming
        ``where`` and every bad field."""
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise cls.ERROR(f"{where}: {describe(err)}") from None


class IndexFile(Record):
    """Base of a versioned JSON index file (see the module docstring)."""

    #: ``format`` of the file: which kind of index it is.
    FORMAT: ClassVar[str] = "s2r-index"
    #: ``format_version`` this s2r reads and writes.
    FORMAT_VERSION: ClassVar[int] = 1
    #: What the folder holds, for messages ("session", "expert set").
    WHAT: ClassVar[str] = "index"
    #: Fields that make two files the same experiment (:meth:`check_same`).
    IDENTITY: ClassVar[tuple[str, ...]] = ()
    #: ``json.dumps`` indent of :meth:`write`.
    INDENT: ClassVar[int | None] = 2

    format: str = ""  # "": this class's FORMAT
    format_version: int = 0  # 0: this class's FORMAT_VERSION
    s2r_version: str = __version__

    @model_validator(mode="after")
    def _header(self) -> Self:
        # filled in after validation: a "before" validator would turn strict JSON input into
        # Python objects (then a JSON array is no longer a valid tuple)
        if not self.format:
            object.__setattr__(self, "format", self.FORMAT)
        if not self.format_version:
            object.__setattr__(self, "format_version", self.FORMAT_VERSION)
        if self.format != self.FORMAT:
            raise ValueError(f"format is {self.format!r}, expected {self.FORMAT!r}")
        if self.format_version != self.FORMAT_VERSION:
            raise ValueError(
                f"format_version is {self.format_version}, expected {self.FORMAT_VERSION}"
            )
        return self

    # -- reading -------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: Path | str) -> Self:
        """Read and validate ``path``; :attr:`ERROR` in one line naming the file and every bad
        field."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise cls.ERROR(f"{path}: {cls.WHAT} index not found") from None
        except (OSError, UnicodeDecodeError) as err:
            raise cls.ERROR(f"{path}: not a readable JSON file ({err})") from None
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as err:
            raise cls.ERROR(f"{path}: not a readable JSON file ({err})") from None
        return cls.parse(raw, path)

    @classmethod
    def parse(cls, raw: Any, where: Path | str) -> Self:
        """Validate an already decoded JSON document (strict JSON types); ``where`` names it."""
        if not isinstance(raw, dict):
            raise cls.ERROR(f"{where}: expected a JSON object, got {type(raw).__name__}")
        fmt = raw.get("format")
        if fmt != cls.FORMAT:
            raise cls.ERROR(
                f"{where}: field 'format' is {fmt!r}, expected {cls.FORMAT!r} "
                f"(not a {cls.WHAT} index)"
            )
        version = raw.get("format_version")
        if version != cls.FORMAT_VERSION or isinstance(version, bool):
            by = raw.get("s2r_version", "an unknown s2r")
            raise cls.ERROR(
                f"{where}: field 'format_version' is {version!r} (written by s2r {by}), "
                f"this s2r {__version__} reads {cls.FORMAT_VERSION}"
            )
        try:
            text = json.dumps({"s2r_version": UNKNOWN_VERSION, **raw})
            return cls.model_validate_json(text, strict=True)
        except ValidationError as err:
            raise cls.ERROR(f"{where}: {describe(err)}") from None

    # -- writing -------------------------------------------------------------------------------
    def to_text(self) -> str:
        """The file's JSON text: the fields in declaration order (header first), converted by
        :func:`~s2r_cli.storage.jsonable.to_jsonable` (pure Python: a Ctrl-C during it is a
        plain ``KeyboardInterrupt``, which pydantic's serializer would wrap)."""
        return json.dumps(to_jsonable(self), indent=self.INDENT, allow_nan=False) + "\n"

    def write(self, path: Path | str) -> None:
        """Replace ``path`` atomically (readers see the old or the new file, never a mix; a
        failed write leaves the old one); :attr:`ERROR` naming the file if it cannot."""
        path = Path(path)
        try:
            text = self.to_text()
        except (TypeError, ValueError) as err:
            raise self.ERROR(f"{path}: not JSON serialisable: {err}") from None
        try:
            write_text_atomic(path, text)
        except OSError as err:
            raise self.ERROR(f"{path}: cannot write {self.WHAT} index: {err}") from err

    # -- resuming ------------------------------------------------------------------------------
    def check_same(
        self, other: IndexFile, folder: Path | str, hint: str = "choose another --out folder"
    ) -> None:
        """Resume check: :attr:`ERROR` unless this (found) and ``other`` (this run's) agree on
        every :attr:`IDENTITY` field."""
        for name in self.IDENTITY:
            have, want = getattr(self, name), getattr(other, name)
            if have != want:
                raise self.ERROR(
                    f"{folder} holds another {self.WHAT}: field {name} is {have!r}, "
                    f"this run {want!r}; {hint}"
                )
