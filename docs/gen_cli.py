"""Write docs/cli.md from the commands' own ``--help`` (run by ``make docs``; a test checks it is current)."""

from __future__ import annotations

import sys

from typer.testing import CliRunner

from s2r_cli.cli.app import app, command_names


def render() -> str:
    runner = CliRunner()
    parts = [
        "# s2r command reference\n",
        "Generated from `--help` by `make docs`; do not edit by hand.\n",
    ]
    env = {"COLUMNS": "100", "TERM": "dumb", "NO_COLOR": "1"}
    for args in ([], *([c] for c in command_names())):
        res = runner.invoke(app, [*args, "--help"], env=env, terminal_width=100)
        if res.exit_code != 0:
            raise SystemExit(f"s2r {' '.join(args)} --help failed: {res.output}")
        parts.append(f"\n## `s2r {' '.join(args)}`\n\n```text\n{res.output.rstrip()}\n```\n")
    return "".join(parts)


if __name__ == "__main__":
    sys.stdout.write(render())
