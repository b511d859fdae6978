"""The index-file base: strict load listing every error in one line, atomic write, resume check."""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import pytest

from s2r_cli import __version__
from s2r_cli.errors import S2RError
from s2r_cli.storage import atomic
from s2r_cli.storage.index import IndexFile, Record


class DemoError(S2RError):
    pass


class Item(Record):
    ERROR: ClassVar[type[S2RError]] = DemoError
    n: int
    kind: Literal["a", "b"]
    x: float | None = None


class Demo(IndexFile):
    FORMAT: ClassVar[str] = "s2r-demo"
    FORMAT_VERSION: ClassVar[int] = 2
    WHAT: ClassVar[str] = "demo"
    ERROR: ClassVar[type[S2RError]] = DemoError
    IDENTITY: ClassVar[tuple[str, ...]] = ("name", "seed")
    name: str
    seed: int
    items: tuple[Item, ...] = ()


def demo(**over: object) -> Demo:
    args: dict = dict(name="x", seed=1, items=(Item(n=1, kind="a", x=np.float64(0.5)),))
    args.update(over)
    return Demo(**args)


def test_header_filled_in_and_round_trip(tmp_path: Path) -> None:
    d = demo()
    assert (d.format, d.format_version, d.s2r_version) == ("s2r-demo", 2, __version__)
    d.write(tmp_path / "demo.json")
    doc = json.loads((tmp_path / "demo.json").read_text())
    assert list(doc)[:3] == ["format", "format_version", "s2r_version"]
    assert doc["items"] == [{"n": 1, "kind": "a", "x": 0.5}]
    assert Demo.load(tmp_path / "demo.json") == d


def test_load_reports_every_error_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "demo.json"
    doc = json.loads(demo().to_text())
    doc.pop("name")
    doc["seed"] = "1"  # strict JSON: a string is not an int
    doc["items"] = [{"n": True, "kind": "c", "x": 1}, {"kind": "a"}]
    path.write_text(json.dumps(doc))
    with pytest.raises(DemoError) as err:
        Demo.load(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: 5 invalid fields: ")
    for part in (
        "name: missing",
        "seed '1': expected a valid integer",
        "items[0].n True: expected a valid integer",
        "items[0].kind 'c': expected 'a' or 'b'",
        "items[1].n: missing",
    ):
        assert part in msg


def test_load_checks_format_and_version_first(tmp_path: Path) -> None:
    path = tmp_path / "demo.json"
    for doc, expected in [
        ({"format": "s2r-session"}, "field 'format' is 's2r-session', expected 's2r-demo'"),
        (
            {"format": "s2r-demo", "format_version": 3, "s2r_version": "9.0"},
            r"is 3 \(written by s2r 9.0\), this s2r .* reads 2",
        ),
        ([], "expected a JSON object, got list"),
    ]:
        path.write_text(json.dumps(doc))
        with pytest.raises(DemoError, match=expected):
            Demo.load(path)
    path.write_text("{")
    with pytest.raises(DemoError, match="not a readable JSON file"):
        Demo.load(path)
    with pytest.raises(DemoError, match="demo index not found"):
        Demo.load(tmp_path / "nothing.json")


def test_build_names_where_and_every_field() -> None:
    with pytest.raises(DemoError) as err:
        Item.build("here", n=-0.5, kind="z", x=float("nan"))
    msg = str(err.value)
    assert msg.startswith("here: 3 invalid fields: ") and "x nan: expected a finite number" in msg


def test_failed_write_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "demo.json"
    demo().write(path)
    before = path.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", fail)
    with pytest.raises(DemoError, match=rf"{path}: cannot write demo index: .*No space left"):
        demo(name="y").write(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["demo.json"]  # no temporary file left


def test_identity_mismatch_names_the_field(tmp_path: Path) -> None:
    demo().check_same(demo(items=()), tmp_path)  # items are not identity
    with pytest.raises(DemoError) as err:
        demo().check_same(demo(seed=2), tmp_path)
    assert str(err.value) == (
        f"{tmp_path} holds another demo: field seed is 1, this run 2; choose another --out folder"
    )
