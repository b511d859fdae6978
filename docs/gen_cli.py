"""Write docs/cli.md from the commands' own ``--help`` (run by ``make docs``; a test checks it is current)."""

from __future__ import annotations

import sys

from typer.testing import CliRunner

from s2r_cli.cli.app import app

COMMANDS = ("generate-experts", "calibrate", "replay", "evaluate", "serve-policy", "export-lerobot", "gap-report")


def render() -> str:
    runner = CliRunner()
    parts = ["# s2r command reference\n", "Generated from `--help` by `make docs`; do not edit by hand.\n"]
    for args in ([], *([c] for c in COMMANDS)):
        res = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "100", "TERM": "dumb", "NO_COLOR": "1"}, terminal_width=100)
        parts.append(f"\n## `s2r {' '.join(args)}`\n\n```text\n{res.output.rstrip()}\n```\n")
    return "".join(parts)


if __name__ == "__main__":
    sys.stdout.write(render())
