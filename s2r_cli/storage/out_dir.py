"""The one ``--out`` policy of every command that writes a folder.

A folder that is not empty is refused unless the request says ``resume`` (continue the work in
it, where the command can) or ``overwrite`` (replace it); a folder is only replaced if it holds
what this command writes (its ``marker`` file), never a folder of something else. What a
command writes in one go (a report, a ranking) is written into a temporary folder beside
``out`` and swapped in when complete (:func:`atomic_dir`), so a failed or interrupted write
leaves the old folder as it was and a new one holds nothing stale; what a command writes
episode by episode (a session, an expert set, a dataset, a study) is resumable instead.

Errors name request fields (``{out}``, ``{resume}``, ``{overwrite}``): see
:class:`~s2r_cli.errors.RequestError`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from enum import Enum
from pathlib import Path

from s2r_cli.errors import RequestError

__all__ = ["OutMode", "atomic_dir", "claim_out"]


class OutMode(Enum):
    """What :func:`claim_out` found and decided."""

    NEW = "new"  # missing or empty: start
    RESUME = "resume"  # holds this command's work: continue it
    REPLACE = "replace"  # held this command's work: emptied, start again


def claim_out(
    out: Path,
    *,
    marker: str,
    what: str,
    resume: bool = False,
    overwrite: bool = False,
    resumable: bool = True,
    clear: bool = True,
    create: bool = True,
) -> OutMode:
    """Check ``out`` against the policy and prepare it; returns what the command does there.

    ``marker``: the file (relative to ``out``) that says the folder is this command's ``what``
    (e.g. ``"session.json"``, "a session"). ``resumable=False``: the command has no ``resume``.
    ``clear=False``: on ``overwrite`` the folder is left for :func:`atomic_dir` to replace.
    ``create=False``: a missing folder is not created (a writer that creates it itself)."""
    if resume and overwrite:
        raise RequestError("{resume} and {overwrite} exclude each other")
    if out.exists() and not out.is_dir():
        raise RequestError(f"{{out}} {out}: exists and is not a folder")
    if not (out.is_dir() and any(out.iterdir())):
        if create:
            out.mkdir(parents=True, exist_ok=True)
        return OutMode.NEW
    ours = (out / marker).is_file()
    if resume:
        if not ours:
            raise RequestError(
                f"{{out}} {out}: cannot {{resume}}: it is not {what} (no {marker} there)"
            )
        return OutMode.RESUME
    if overwrite:
        if not ours:
            raise RequestError(
                f"{{out}} {out}: refusing to {{overwrite}} a folder that is not {what} "
                f"(no {marker} there)"
            )
        if clear:
            for child in out.iterdir():
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child)
                else:
                    child.unlink()
        return OutMode.REPLACE
    how = "pass {resume} to continue it or {overwrite} to replace it"
    raise RequestError(
        f"{{out}} {out}: folder is not empty; "
        + (how if resumable else "pass {overwrite} to replace it")
    )


@contextlib.contextmanager
def atomic_dir(out: Path) -> Iterator[Path]:
    """A temporary folder beside ``out`` to write into; when the block completes it becomes
    ``out`` (the old ``out``, if any, is removed), and when it raises it is removed and ``out``
    is left as it was. The swap is two renames on one filesystem."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.{os.getpid()}.old")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
