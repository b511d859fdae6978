"""The ``s2r`` program. Every :class:`~s2r_cli.errors.S2RError` becomes one red line on stderr
and exit code 1 here, in :class:`S2RGroup`, and nowhere else."""

from __future__ import annotations

import signal

import typer
from typer.core import TyperGroup

from s2r_cli import __version__
from s2r_cli.cli.common import err_console
from s2r_cli.errors import S2RError


class S2RGroup(TyperGroup):
    def invoke(self, ctx):  # type: ignore[no-untyped-def]
        try:
            return super().invoke(ctx)
        except S2RError as exc:
            err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            err_console.print(
                "[yellow]interrupted[/]: finished work is kept; rerun with --resume to continue"
            )
            raise typer.Exit(130) from None


app = typer.Typer(
    cls=S2RGroup,
    name="s2r",
    help="Sim-to-real toolkit for chunk-based VLA policies on a Franka FR3.\n\n"
    "Pipeline: generate-experts -> calibrate/replay -> export-lerobot -> gap-report; "
    "evaluate and serve-policy run trained policies on the same stack.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"s2r {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """s2r command-line interface."""


def _register() -> None:
    """Explicit registration of every command (no import side effects)."""
    from s2r_cli.cli.commands import (
        calibrate,
        evaluate,
        export,
        gap_report,
        generate,
        replay,
        serve,
    )

    app.command("generate-experts")(generate.generate_experts)
    app.command("calibrate")(calibrate.calibrate)
    app.command("replay")(replay.replay)
    app.command("evaluate")(evaluate.evaluate)
    app.command("serve-policy")(serve.serve_policy)
    app.command("export-lerobot")(export.export_lerobot)
    app.command("gap-report")(gap_report.gap_report)


_register()


def main() -> None:
    # A shell starts background jobs with SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler: Ctrl-C / SIGINT must still stop motions and close bags cleanly.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    app()
