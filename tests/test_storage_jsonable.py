"""The one numpy -> JSON encoder."""

from __future__ import annotations

import dataclasses
import json
from enum import Enum
from pathlib import Path

import numpy as np
import pytest

from s2r_cli.storage.jsonable import json_default, plain_metadata, to_jsonable


class Colour(Enum):
    RED = "red"


@dataclasses.dataclass(frozen=True)
class Row:
    a: np.float32
    hidden: object = dataclasses.field(default=None, metadata={"json": False})


def test_to_jsonable_converts_report_values() -> None:
    value = {
        1: (np.int64(2), np.array([[1.5, 2.0]])),
        "c": Colour.RED,
        "p": Path("/x"),
        "row": Row(np.float32(0.25)),
        "b": np.bool_(True),
    }
    out = to_jsonable(value)
    assert out == {"1": [2, [[1.5, 2.0]]], "c": "red", "p": "/x", "row": {"a": 0.25}, "b": True}
    json.dumps(out, allow_nan=False)


def test_non_finite_and_unknown_objects() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        to_jsonable({"x": np.array([np.nan])})
    assert to_jsonable([float("inf")], non_finite="null") == [None]
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        to_jsonable(object())
    assert plain_metadata({"o": Colour, "f": np.float64("nan"), "t": (1,)})["f"] is None
    assert plain_metadata({"t": (1, np.int8(2))}) == {"t": [1, 2]}


def test_json_default_hook() -> None:
    text = json.dumps({"a": np.arange(3), "m": {"k": np.float32(1)}}, default=json_default)
    assert json.loads(text) == {"a": [0, 1, 2], "m": {"k": 1.0}}
