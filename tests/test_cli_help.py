"""``--help`` at 80 columns: prose re-wrapped as paragraphs, examples one command per line."""

from __future__ import annotations

import re

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from s2r_cli.cli.app import EXAMPLE_WIDTH, app, command_names, help_text

WIDTH = 80
COMMANDS = command_names()
#: a type shown as a metavar (typer's rich help: ``<bool>``, ``<path>``, ``<list[str]>``, ...)
TYPE_METAVAR = re.compile(
    r"<(bool|int|float|str|text|path|file|uuid|datetime|\w+ range|(list|tuple)\[[^>]*\])>"
)
#: A prose line that wraps onto the next must have been filled: rich wraps greedily, so only a
#: hard line break in the source leaves a short line inside a paragraph.
MIN_FILLED = 55


def _help(*args: str, width: int = WIDTH) -> str:
    env = {"COLUMNS": str(width), "TERM": "dumb", "NO_COLOR": "1"}
    res = CliRunner().invoke(app, [*args, "--help"], env=env, terminal_width=width)
    assert res.exit_code == 0, res.output
    return res.output


def _description(output: str) -> list[str]:
    """The lines between ``Usage:`` and the first panel (the command's own help text)."""
    lines = output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().startswith("Usage:")) + 1
    end = next((i for i, line in enumerate(lines) if line.lstrip().startswith("╭")), len(lines))
    return [line.rstrip() for line in lines[start:end]]


def _words(text: str) -> list[str]:
    return [w for w in text.split() if w != "\\"]


def test_the_root_help_names_every_command() -> None:
    assert set(COMMANDS) == set(get_command(app).commands)  # type: ignore[attr-defined]
    described = " ".join(_description(_help()))
    for command in COMMANDS:
        assert re.search(rf"(?<![\w-]){command}(?![\w-])", described), command


@pytest.mark.parametrize("command", ("", *COMMANDS))
def test_help_shows_no_type_metavars(command: str) -> None:
    output = _help(*([command] if command else []))
    assert TYPE_METAVAR.findall(output) == []
    assert re.search(r"--help +Show this message", output)  # a flag: nothing between


@pytest.mark.parametrize("command", COMMANDS)
def test_help_at_80_columns_keeps_paragraphs_and_examples_whole(command: str) -> None:
    output = _help(command)
    assert max(len(line) for line in output.splitlines()) <= WIDTH
    lines = _description(output)
    in_examples = False
    for line, after in zip(lines, [*lines[1:], ""], strict=True):
        if re.fullmatch(r" Examples?:", line):
            in_examples = True
            continue
        if not line:
            continue
        if in_examples:
            # every example line is indented (rich wraps a too-long one back to the margin) and
            # fits within the example width
            assert line.startswith("   "), f"{command}: an example wrapped: {line!r}"
            assert len(line) - 1 <= EXAMPLE_WIDTH, f"{command}: {line!r}"
            continues = line.endswith(" \\")
            assert not continues or after.startswith("     "), f"{command}: {line!r}"
        elif after and not after.startswith("   "):
            assert len(line) >= MIN_FILLED, (
                f"{command}: paragraph broken mid-sentence after {line!r} (next: {after!r})"
            )


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_every_word_of_the_docstring_in_order(command: str) -> None:
    callback = get_command(app).commands[command].callback  # type: ignore[attr-defined]
    doc_words = _words(callback.__doc__)
    shown = _words(" ".join(_description(_help(command))))
    # rich shows the help text's words in order, none lost or split
    assert shown == _words(help_text(callback.__doc__))
    # and the help text has the docstring's words (a long example's trailing comment moves
    # above its command, so compare as multisets)
    assert sorted(shown) == sorted(doc_words)


def test_root_help_at_80_columns() -> None:
    lines = _description(_help())
    for line, after in zip(lines, [*lines[1:], ""], strict=True):
        if line and after:
            assert len(line) >= MIN_FILLED, f"root help broken after {line!r}"


def test_help_text_joins_prose_and_keeps_examples() -> None:
    doc = """Summary line.

    First paragraph, hard
    wrapped in the
    source.

    Examples:

      s2r short --x 1

      s2r generate-experts -n 10 --tasks push_left_red,push_right_blue --images --out experts_img   # a note
    """
    text = help_text(doc)
    paragraphs = text.split("\n\n")
    assert paragraphs[:3] == [
        "Summary line.",
        "First paragraph, hard wrapped in the source.",
        "Examples:",
    ]
    assert paragraphs[3] == "  s2r short --x 1"
    long = paragraphs[4].splitlines()
    assert long[0] == "  # a note"
    assert all(len(line) <= EXAMPLE_WIDTH for line in long)
    assert all(line.endswith(" \\") for line in long[1:-1])
    assert all(line.startswith("      --") for line in long[2:])
    assert _words(" ".join(long[1:])) == [
        "s2r",
        "generate-experts",
        "-n",
        "10",
        "--tasks",
        "push_left_red,push_right_blue",
        "--images",
        "--out",
        "experts_img",
    ]


def test_help_text_of_nothing_is_empty() -> None:
    assert help_text(None) == ""


# --- one vocabulary: what a flag means is the same in every command ----------------------------

#: The commands that run the pipeline: all of them take ``--config``/``--set``.
PIPELINE = {
    "generate-experts",
    "calibrate",
    "replay",
    "evaluate",
    "serve-policy",
    "export-lerobot",
    "gap-report",
    "identify",
    "rank-agreement",
}


def _options(command: str) -> list[tuple[str, list[str]]]:
    """``(param name, its flags)`` of each option of ``command`` (``--x/--no-x`` both)."""
    cmd = get_command(app).commands[command]  # type: ignore[attr-defined]
    return [
        (p.name or "", [*p.opts, *p.secondary_opts])
        for p in cmd.params
        if p.param_type_name == "option"
    ]


def test_a_short_flag_means_one_long_flag_in_every_command() -> None:
    meaning: dict[str, dict[str, list[str]]] = {}
    for command in COMMANDS:
        for _, flags in _options(command):
            longs = [f for f in flags if f.startswith("--")]
            for short in (f for f in flags if not f.startswith("--")):
                meaning.setdefault(short, {}).setdefault(longs[0], []).append(command)
    ambiguous = {s: m for s, m in meaning.items() if len(m) > 1}
    assert ambiguous == {}


def test_a_long_flag_sets_the_parameter_of_its_name() -> None:
    """Engine errors name request fields, rendered as the flags whose parameter has the field's
    name (``S2RGroup``): ``--dry-run`` is ``dry_run``, ``--set`` is ``set_``."""
    wrong = []
    for command in COMMANDS:
        for name, flags in _options(command):
            longs = [f for f in flags if f.startswith("--") and not f.startswith("--no-")]
            if longs and longs[0][2:].replace("-", "_") not in (name, name.rstrip("_")):
                wrong.append(f"{command} {longs[0]} -> {name}")
    assert wrong == []


@pytest.mark.parametrize("command", sorted(PIPELINE & set(COMMANDS)))
def test_every_pipeline_command_takes_config_and_set(command: str) -> None:
    flags = {f for _, fs in _options(command) for f in fs}
    assert {"--config", "-c", "--set", "-s"} <= flags
