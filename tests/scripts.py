"""The repository's scripts (``experiments/``, ``bench/``, ``docs/``: folders that are no
package) loaded as modules, for their tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_script(relative: str) -> ModuleType:
    """The script ``ROOT/relative`` (e.g. ``experiments/trial_kinds.py``), executed afresh as
    a module named after its file and registered in ``sys.modules`` (dataclasses look their
    module up there)."""
    path = ROOT / relative
    name = path.stem
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
