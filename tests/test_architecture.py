"""The shape of the tree: the pipeline's stages as packages, small modules, no import cycles,
and a repository that stands on its own (docs/ARCHITECTURE.md, "The tree")."""

from __future__ import annotations

import ast
import re
from pathlib import Path
from types import ModuleType

from scripts import load_script

from s2r_cli.cli.app import command_names

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "s2r_cli"
#: a module is one concept: past this many lines it is split
MAX_MODULE_LINES = 420
#: what may sit at the top of the package besides the stage packages
TOP_LEVEL = {
    "__init__.py",
    "__main__.py",
    "errors.py",
    "tasks.py",
    "scheduling.py",
    "progress.py",
    "py.typed",
}
STAGES = {
    "geometry",
    "execution",
    "backends",
    "storage",
    "recording",
    "experts",
    "rollout",
    "evaluate",
    "policy",
    "export",
    "gap",
    "metrics",
    "cli",
    "config",
    "identify",
    "parallel",
    "recorded",
    "perception",
}


def modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        name = ".".join(p.relative_to(REPO).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = p
    return out


def import_time_deps(path: Path, known: dict[str, Path]) -> set[str]:
    """s2r_cli modules imported when ``path`` is imported (not inside functions, not for typing)."""
    deps: set[str] = set()
    stack: list[ast.AST] = list(ast.parse(path.read_text(encoding="utf-8")).body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            continue
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("s2r_cli"):
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                deps.add(sub if sub in known else node.module)
        elif isinstance(node, ast.Import):
            deps.update(a.name for a in node.names if a.name.startswith("s2r_cli"))
        stack.extend(ast.iter_child_nodes(node))
    return {d for d in deps if d in known}


def test_the_top_of_the_package_shows_the_stages():
    entries = {p.name for p in PKG.iterdir() if p.name != "__pycache__"}
    assert entries - TOP_LEVEL - STAGES == set(), (
        "modules at the top beyond config/errors/tasks/scheduling"
    )
    assert STAGES <= entries


def test_no_module_is_over_the_size_of_one_concept():
    long = {
        str(p.relative_to(REPO)): n
        for p in PKG.rglob("*.py")
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}


def test_no_import_cycles():
    known = modules()
    graph = {m: import_time_deps(p, known) - {m} for m, p in known.items()}
    # Tarjan's strongly connected components
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert cycles == []


def test_the_repository_refers_to_nothing_outside_it():
    pattern = re.compile(r"DESIGN\.md|\.\./shared|paper\.tex")
    hits = []
    for folder in ("s2r_cli", "tests", "bench", "docs"):
        for p in (REPO / folder).rglob("*"):
            if p.suffix in (".py", ".md", ".yaml") and p.name != Path(__file__).name:
                for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
                    if pattern.search(line):
                        hits.append(f"{p.relative_to(REPO)}:{i}")
    for name in ("README.md", "CHANGELOG.md", "Makefile", "pyproject.toml"):
        text = (REPO / name).read_text(encoding="utf-8")
        hits += [f"{name}:{i}" for i, ln in enumerate(text.splitlines(), 1) if pattern.search(ln)]
    assert hits == []


#: The engine packages the CLI reaches only through their entry points: a command may import
#: the package itself (``from s2r_cli.rollout import replay_session``), and only names its
#: ``__all__`` lists; never a module inside it (the runner, the drivers, a backend class).
THROUGH_ENTRY_POINTS = ("s2r_cli.backends", "s2r_cli.rollout")


def public_names(package: str) -> set[str]:
    """The ``__all__`` of ``package``'s ``__init__.py``, read without importing it."""
    init = PKG.joinpath(*package.split(".")[1:], "__init__.py")
    for node in ast.parse(init.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return set(ast.literal_eval(node.value))
    return set()


def test_commands_reach_backends_and_rollouts_only_through_entry_points():
    wrong = []
    for path in sorted((PKG / "cli" / "commands").glob("*.py")):
        where = path.relative_to(REPO)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):  # functions too
            if isinstance(node, ast.Import):
                wrong += [
                    f"{where}: import {a.name}"
                    for a in node.names
                    if a.name.startswith(THROUGH_ENTRY_POINTS)
                ]
            elif isinstance(node, ast.ImportFrom) and node.module:
                module = node.module
                if not module.startswith(THROUGH_ENTRY_POINTS):
                    continue
                if module not in THROUGH_ENTRY_POINTS:
                    wrong.append(f"{where}: from {module} import ...")
                    continue
                public = public_names(module)
                wrong += [
                    f"{where}: {a.name} is not in {module}.__all__"
                    for a in node.names
                    if a.name not in public
                ]
    assert wrong == []


def _doc_script(name: str) -> ModuleType:
    return load_script(f"docs/{name}.py")


def _tree_paths(block: str) -> set[str]:
    """The module and package paths a tree block names (two spaces of indent per level)."""
    paths, stack = set(), []
    for line in block.splitlines():
        depth = (len(line) - len(line.lstrip())) // 2
        name = line.split()[0]
        stack[depth:] = [name.rstrip("/")]
        paths.add("/".join(stack))
    return paths


def _architecture_block(heading: str) -> str:
    text = (REPO / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    found = re.search(rf"^{re.escape(heading)}\n.*?```\n(.*?)```", text, re.S | re.M)
    assert found is not None, heading
    return found.group(1)


def test_the_tree_in_the_architecture_names_every_module():
    tree = _tree_paths(_architecture_block("## The tree"))
    assert tree == _tree_paths(_doc_script("gen_tree").render()), (
        "docs/ARCHITECTURE.md, The tree: stale, run `make docs`"
    )


def test_the_pipeline_in_the_architecture_shows_every_command():
    shown = re.findall(r"^s2r ([a-z-]+)", _architecture_block("## The pipeline"), re.M)
    assert sorted(shown) == sorted(command_names())


def test_the_cli_reference_has_every_command():
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    assert tuple(re.findall(r"^## `s2r ([a-z-]+)`$", text, re.M)) == command_names()


def test_no_module_keeps_its_own_formatting():
    """``ruff format`` formats every module: no ``# fmt: skip`` / ``off``."""
    pattern = re.compile(r"#\s*fmt:\s*(skip|off)")
    hits = [
        f"{p.relative_to(REPO)}:{i}"
        for p in sorted(PKG.rglob("*.py"))
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if pattern.search(line)
    ]
    assert hits == []
