"""Rewrite the module tree of docs/ARCHITECTURE.md ("The tree": every module of ``s2r_cli`` and
its line count, each package with its total) from the package itself (run by ``make docs``;
``tests/test_architecture.py`` checks that it names every module)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "s2r_cli"
DOC = ROOT / "docs" / "ARCHITECTURE.md"
#: the tree is the first ``` block after this heading
HEADING = "## The tree"
#: where a depth-0 module's line count ends (two columns more per level)
WIDTH = 27


def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def _total(folder: Path) -> int:
    return sum(_lines(p) for p in folder.rglob("*.py") if "__pycache__" not in p.parts)


def _block(folder: Path, depth: int) -> list[str]:
    indent = "  " * depth
    out = []
    for p in sorted(folder.glob("*.py")):
        n = _lines(p)
        if n > 1 or p.name != "__init__.py":  # a package's docstring alone is no module
            out.append(f"{indent}{p.name}{n:>{WIDTH - len(p.name)}}")
    for sub in sorted(d for d in folder.iterdir() if d.is_dir() and d.name != "__pycache__"):
        if any(sub.rglob("*.py")):
            out.append(f"{indent}{sub.name}/  ({_total(sub)} lines)")
            out += _block(sub, depth + 1)
    return out


def render() -> str:
    """The tree block's text (without the fences)."""
    return "\n".join(_block(PKG, 0)) + "\n"


def rewrite(text: str) -> str:
    """``text`` (ARCHITECTURE.md) with its tree block replaced by :func:`render`."""
    pattern = re.compile(rf"({re.escape(HEADING)}\n.*?```\n)(.*?)(```)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{DOC}: no ``` block after {HEADING!r}")
    return pattern.sub(lambda m: m.group(1) + render() + m.group(3), text, count=1)


if __name__ == "__main__":
    DOC.write_text(rewrite(DOC.read_text(encoding="utf-8")), encoding="utf-8")
    sys.stdout.write(
        f"{DOC.relative_to(ROOT)}: tree of {sum(1 for _ in PKG.rglob('*.py'))} files\n"
    )
