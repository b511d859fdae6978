"""The one numpy -> JSON encoder of s2r: what goes into indexes, metadata and reports.

:func:`to_jsonable` turns report and index values (dataclasses, pydantic models, enums,
mappings, tuples, numpy arrays and scalars, paths) into plain JSON data. Non-finite floats are
refused by default (``non_finite="raise"``, JSON has no NaN) or written as ``null``
(``non_finite="null"``); objects it does not know are refused (``other="raise"``) or written as
their ``str`` (``other="str"``). :func:`plain_metadata` is the lenient variant for free-form
metadata (a policy's): NaN as ``null``, unknown objects as strings. :func:`json_default` is the
hook for ``json.dumps(..., default=json_default)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel

NonFinite = Literal["raise", "null"]
Other = Literal["raise", "str"]


def to_jsonable(obj: Any, *, non_finite: NonFinite = "raise", other: Other = "raise") -> Any:
    """Plain JSON data (dict/list/str/int/float/bool/None) from ``obj``.

    Dataclass fields with ``metadata={"json": False}`` are left out. Raises ``ValueError`` for a
    non-finite float (unless ``non_finite="null"``) and ``TypeError`` for an object it cannot
    convert (unless ``other="str"``)."""

    def conv(v: Any) -> Any:
        if v is None or (isinstance(v, bool | int | str) and not isinstance(v, Enum)):
            return v
        if isinstance(v, float):
            if math.isfinite(v):
                return float(v)
            if non_finite == "null":
                return None
            raise ValueError(f"non-finite value {v!r}")
        if isinstance(v, np.ndarray):
            return conv(v.tolist())
        if isinstance(v, np.generic):
            return conv(v.item())
        if isinstance(v, Enum):
            return conv(v.value)
        if isinstance(v, Mapping):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [conv(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {
                f.name: conv(getattr(v, f.name))
                for f in dataclasses.fields(v)
                if f.metadata.get("json", True)
            }
        if isinstance(v, BaseModel):  # fields in declaration order; no pydantic serializer
            return {name: conv(getattr(v, name)) for name in type(v).model_fields}
        if other == "str":
            return str(v)
        raise TypeError(f"not JSON serialisable: {type(v).__name__}")

    return conv(obj)


def plain_metadata(d: Mapping[str, Any]) -> dict[str, Any]:
    """JSON-safe copy of free-form metadata: numpy converted, NaN/inf as ``null``, objects it
    does not know as strings (never raises)."""
    return {str(k): to_jsonable(v, non_finite="null", other="str") for k, v in d.items()}


def dumps(obj: Any, *, indent: int | None = 2) -> str:
    """``obj`` as JSON text via :func:`to_jsonable` (refuses NaN/inf and unknown objects)."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)


def json_default(obj: object) -> object:
    """``json.dumps(..., default=json_default)``: arrays and numpy scalars as lists and numbers,
    paths as strings, any mapping as a dict (the conversion of :func:`to_jsonable`)."""
    if obj is None or isinstance(obj, bool | int | float | str):  # pragma: no cover - json's own
        return obj
    return to_jsonable(obj)
