"""Deterministic ``.npz`` files: byte-identical for identical arrays.

``numpy.savez`` stamps every zip member with the current time, so two runs of the same seed
would differ. This writer uses a fixed timestamp, a fixed member order and no compression
(images compress poorly and speed matters more); ``numpy.load`` reads the files as usual.
Writes go to a temporary name and are renamed into place, so an interrupted write never leaves
a truncated file under the final name.
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

_FIXED_DATE = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` (in the mapping's order) to ``path`` atomically and deterministically."""
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_DATE)
            info.external_attr = 0o644 << 16
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)
