"""docs/cli.md is generated from --help; it must be current (run `make docs`)."""

import importlib.util
from pathlib import Path

from s2r_cli.cli.app import command_names

ROOT = Path(__file__).resolve().parents[1]


def test_cli_reference_is_current():
    spec = importlib.util.spec_from_file_location("gen_cli", ROOT / "docs" / "gen_cli.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert (ROOT / "docs" / "cli.md").read_text() == gen.render(), (
        "docs/cli.md is stale: run `make docs`"
    )


def test_every_command_has_examples_in_its_help():
    text = (ROOT / "docs" / "cli.md").read_text()
    for command in command_names():
        section = text.split(f"## `s2r {command}`", 1)[1].split("\n## ", 1)[0]
        assert "Example" in section, command
