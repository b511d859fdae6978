"""docs/cli.md is generated from --help; it must be current (run `make docs`)."""

from pathlib import Path

from scripts import load_script

from s2r_cli.cli.app import command_names

ROOT = Path(__file__).resolve().parents[1]


def test_cli_reference_is_current():
    gen = load_script("docs/gen_cli.py")
    assert (ROOT / "docs" / "cli.md").read_text() == gen.render(), (
        "docs/cli.md is stale: run `make docs`"
    )


def test_every_command_has_examples_in_its_help():
    text = (ROOT / "docs" / "cli.md").read_text()
    for command in command_names():
        section = text.split(f"## `s2r {command}`", 1)[1].split("\n## ", 1)[0]
        assert "Example" in section, command
